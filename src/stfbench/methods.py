"""The method plug-in API: a :class:`Method` is a training recipe, registered by name.

A method sees the backbone, the (augmented) source batch and its own random generators, nothing
global. It may

* transform each source scan (``augment``, with a generator the engine derives from the run's seed,
  and the labelled source for methods that mix scans);
* compute the training losses (``training_step``), calling the backbone as often as it likes;
* own training-only modules (``modules``: heads, prototype banks, policy networks) and state;
* ask for inference-neutral backbone options (``backbone_options``: dropout, which is the identity in
  ``eval()``).

It cannot change inference: the deployed model is the backbone alone (``Method.deploy``), and a test
checks that every registered method deploys the same parameters and forward as ``source_only``.

Registration: a method class is registered with the :data:`METHODS` registry by its decorator,
``@METHODS.register``, in the file that defines it; the files of the top-level ``methods/`` folder (the
``stfbench_methods`` plug-in) and any module named in ``$STFBENCH_PLUGINS`` are imported on the first
look-up (:mod:`stfbench.registry`), so the core never imports a method by name. To add a method, write
one file (a :class:`Method` subclass with a ``name``, a ``Params`` dataclass and its hooks) and import
it from ``methods/__init__.py``, or name it in ``$STFBENCH_PLUGINS``; Tables I and IV then have a row for it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace
from typing import Any, ClassVar, Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .backbones import Backbone, Output
from .config import coerce, describe
from .errors import StfbenchError
from .registry import Registry
from .scan import Scan
from .taxonomy import IGNORE, NUM_CLASSES


@dataclass(frozen=True)
class NoParams:
    """A method without parameters."""


@dataclass(frozen=True)
class MethodContext:
    """What a method may know when it is built: the schedule and the backbone's shape."""

    iterations: int
    batch_size: int  # scans one ``training_step`` of this process sees: the preset's batch / the ranks
    feature_dim: int
    num_classes: int = NUM_CLASSES
    seed: int = 0  # for the method's own initialisation (a DQN's weights): derived from the run's seed


def sample_rows(values: torch.Tensor, mask: torch.Tensor, n: int, rng: np.random.Generator) -> torch.Tensor:
    """The indices of ``n`` of the rows ``mask`` selects, drawn without replacement with ``rng``, in order
    (all where fewer), on ``values``' device: a batch's points subsampled for a loss whose cost grows with
    the square of their number."""
    rows = np.flatnonzero(mask.cpu().numpy())
    if len(rows) > n:
        rows = np.sort(rng.choice(rows, n, replace=False))
    return torch.from_numpy(rows).to(values.device)


def class_weights(labels: torch.Tensor) -> torch.Tensor:
    """``w_c = (n_c + 1)^-1/2`` over the labelled points of ``labels``, normalised to mean 1 over the
    classes present, counted in each batch: the reproduced paper's eq. 4, and our stand-in for the
    range-view literature's class weighting (RangeNet++, SalsaNext and CENet weight by the dataset-wide
    frequency, ``1 / (f_c + eps)`` from their configs' class contents; a synthetic world has no fixed
    contents table, and the inverse square root of a batch's counts is the milder of the two)."""
    counts = torch.bincount(labels[labels != IGNORE], minlength=NUM_CLASSES).float()
    w = (counts + 1).rsqrt()
    present = counts > 0
    return w / w[present].mean() if present.any() else torch.ones(NUM_CLASSES, device=labels.device)


def lovasz_softmax(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """The Lovász-softmax loss (Berman, Rannen Triki and Blaschko, CVPR 2018, eq. 12 and Algorithm 1): the
    Lovász extension of the Jaccard loss of each class present in ``labels``, averaged over those classes,
    for ``logits`` (N, C) of labelled points.

    For class c, with ``m_i = |[y_i = c] - p_i(c)|`` sorted decreasingly (``pi``), the extension is
    ``sum_k m_pi(k) g_k`` with ``g_k = J_k - J_(k-1)``, ``J_k = 1 - (G - F_k) / (G + k - F_k)``, ``G`` the
    class's points and ``F_k`` those among the ``k`` largest errors: the Jaccard loss of predicting c on
    exactly the ``k`` points with the largest errors. SalsaNext and CENet add it to the weighted
    cross-entropy to raise the IoU of the rare classes, which the cross-entropy leaves to the frequent ones.
    """
    if not len(labels):
        return logits.sum() * 0.0
    probs = logits.float().softmax(1)
    present = torch.unique(labels)  # sorted
    fg = (labels[None, :] == present[:, None]).float()  # (P, N): one row per class present
    errors = (fg - probs.t()[present]).abs()
    if errors.device.type == "cpu":  # numpy's argsort is several times faster than torch's sort here
        order = torch.from_numpy(np.argsort(-errors.detach().numpy(), axis=1))
    else:
        order = errors.detach().argsort(1, descending=True)
    errors, fg = errors.gather(1, order), fg.gather(1, order)  # the gradient flows through the sorted errors
    g = fg.sum(1, keepdim=True)
    cum = fg.cumsum(1)
    ranks = torch.arange(1, fg.shape[1] + 1, device=fg.device, dtype=torch.float32)
    jaccard = 1.0 - (g - cum) / (g + ranks - cum)
    grad = torch.cat([jaccard[:, :1], jaccard[:, 1:] - jaccard[:, :-1]], 1)
    return (errors * grad).sum(1).mean()


@dataclass
class Step:
    """One training iteration, as a method sees it. ``class_weighting``, ``lovasz`` and ``autocast`` are the
    preset's recipe (the same for every method): the base loss of :meth:`cross_entropy` (class weights, and
    the weight of a Lovász-softmax term, :meth:`lovasz_term`), and whether the backbone runs under bfloat16
    autocast (its outputs come back in float32). A method whose loss is not built on :meth:`cross_entropy`
    adds :meth:`lovasz_term` to each of its supervised terms itself (``lga``)."""

    backbone: Backbone
    scans: list[Scan]  # the augmented source batch, labelled
    iteration: int
    iterations: int
    rng: np.random.Generator  # the method's generator for this iteration
    device: torch.device
    source: Sequence[Scan]  # the labelled training source
    class_weighting: str = "none"  # "none" or "inverse_sqrt" (class_weights of each batch)
    autocast: bool = False
    lovasz: float = 0.0  # weight of the Lovász-softmax term of the base loss (0: none)

    def forward(self, scans: Sequence[Scan] | None = None, backbone: Backbone | None = None) -> Output:
        """Run the backbone (in training mode) on ``scans`` (default: this step's batch); ``backbone``: another
        network of the same kind instead (a method's EMA teacher)."""
        scans = self.scans if scans is None else list(scans)
        net = self.backbone if backbone is None else backbone
        inputs = net.prepare(scans).to(self.device)
        if not self.autocast:
            return net(inputs)
        with torch.autocast(self.device.type, dtype=torch.bfloat16):
            out = net(inputs)
        features = None if out.features is None else out.features.float()
        return replace(out, logits=out.logits.float(), features=features)

    def labels(self, scans: Sequence[Scan] | None = None) -> torch.Tensor:
        """Train ids of every point of ``scans`` (default: the batch), concatenated, on the device."""
        scans = self.scans if scans is None else list(scans)
        return torch.from_numpy(np.concatenate([s.labels for s in scans]).astype(np.int64)).to(self.device)

    def cross_entropy(
        self,
        out: Output,
        labels: torch.Tensor | None = None,
        weight: torch.Tensor | None = None,
        point_weight: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """:func:`cross_entropy` of ``out`` against ``labels`` (default: the batch's) with the recipe's class
        weights (``class_weighting``: none, or :func:`class_weights` of the supervised labels) unless
        ``weight`` is given."""
        labels = self.labels() if labels is None else labels
        weight = "batch" if weight is None and self.class_weighting == "inverse_sqrt" else weight
        ce = cross_entropy(out, labels, weight, point_weight)
        return ce + self.lovasz_term(out, labels) if self.lovasz else ce

    def lovasz_term(self, out: Output, labels: torch.Tensor) -> torch.Tensor | float:
        """``lovasz`` times :func:`lovasz_softmax` over the supervised, labelled points of ``out`` (0.0 where
        the recipe has none)."""
        if not self.lovasz:
            return 0.0
        mask = out.train_mask & (labels != IGNORE)
        return self.lovasz * lovasz_softmax(out.logits[mask], labels[mask])


def cross_entropy(
    out: Output,
    labels: torch.Tensor,
    weight: torch.Tensor | Literal["batch"] | None = None,
    point_weight: torch.Tensor | None = None,
    mean: Literal["weights", "points"] = "weights",
) -> torch.Tensor:
    """Cross-entropy over the points the backbone supervises (``out.train_mask``) that have a label; the one
    loss every method's terms are built from.

    ``weight`` are class weights (``"batch"``: :func:`class_weights` of the supervised labels),
    ``point_weight`` multiplies each point's loss. ``mean="weights"`` (torch's convention):
    ``sum_i w_i CE_i / sum_i w_i`` with ``w_i`` the product of the two (so the weights only move emphasis
    between points). ``mean="points"``: ``sum_i c_i p_i CE_i / sum_i c_i`` with ``c_i`` the class weight
    and ``p_i`` the point weight of point ``i``: the class weights normalised to mean 1 over the N
    supervised points, then ``(1 / N) sum_i p_i [c_i CE_i]`` as the reproduced paper's eqs 4-5 write it.
    With no point weights it is torch's weighted mean (the recipe's base loss, whatever the class
    weights' scale); point weights scale the loss (``p_i = 1 + kappa`` everywhere: ``1 + kappa`` times).
    """
    mask = out.train_mask & (labels != IGNORE)
    if not mask.any():
        return out.logits.sum() * 0.0
    if isinstance(weight, str):
        if weight != "batch":
            raise StfbenchError(f"cross_entropy weight={weight!r}: expected a tensor of class weights, 'batch' or None")
        weight = class_weights(labels[mask])
    if mean == "points":
        ce = F.cross_entropy(out.logits[mask], labels[mask], reduction="none")
        c = torch.ones_like(ce) if weight is None else weight[labels[mask]]
        return (c * (1.0 if point_weight is None else point_weight[mask]) * ce).sum() / c.sum()
    loss = F.cross_entropy(out.logits[mask], labels[mask], weight=weight, reduction="none")
    if point_weight is None:
        if weight is None:
            return loss.mean()
        return loss.sum() / weight[labels[mask]].sum()
    w = point_weight[mask] * (1.0 if weight is None else weight[labels[mask]])  # the product of the two
    return (loss * point_weight[mask]).sum() / w.sum().clamp_min(1e-12)


class Method:
    """Base class: plain supervised training on the source (which is what ``source_only`` is)."""

    name: ClassVar[str]
    Params: ClassVar[type] = NoParams
    summary: ClassVar[str] = ""
    label: ClassVar[str] = ""  # its row's label in Tables I and IV (default: the name)
    paper_row: ClassVar[str | None] = None  # the published row of the paper's tables it corresponds to
    # it removes points from training scans and logs "drop_share" every step, 0.0 where it dropped nothing
    # (the engine stops a run whose step logged none, rather than record a share it did not measure); an
    # instance whose parameters turn its drop off says so (lga with drop=false)
    drops_points: bool = False

    def __init__(self, params: Any, context: MethodContext) -> None:
        self.params = params
        self.context = context
        self._logged: dict[str, list[float]] = {}

    def log(self, name: str, value: float) -> None:
        """Record a statistic of the current step (``drop_share``: the share of a scan's points a drop
        removed), from any hook. Several values in one step are averaged; the record keeps each step's
        value and their distribution (``training.stats``)."""
        self._logged.setdefault(name, []).append(float(value))

    def pop_logged(self) -> dict[str, float]:
        """The step's statistics (mean of each name's values), cleared for the next step; the engine's."""
        out = {k: float(np.mean(v)) for k, v in self._logged.items()}
        self._logged = {}
        return out

    # --- hooks ---
    @classmethod
    def backbone_options(cls, params: Any) -> dict[str, Any]:
        """Inference-neutral options for the backbone's constructor (only ``dropout`` exists)."""
        return {}

    def modules(self) -> nn.Module | None:
        """Training-only modules whose parameters the optimizer trains with the backbone's."""
        return None

    def augment(self, scan: Scan, rng: np.random.Generator, source: Sequence[Scan]) -> Scan:
        """Transform one labelled source scan; labels must stay aligned with points.

        ``source`` is the labelled training source, for methods that mix in other scans (drawn with
        ``rng``, so the draw is part of the seeded schedule).
        """
        return scan

    def training_step(self, step: Step) -> dict[str, torch.Tensor]:
        """Named losses; the engine minimises their sum."""
        return {"ce": step.cross_entropy(step.forward())}

    def after_step(self, step: Step, losses: Mapping[str, torch.Tensor]) -> None:
        """Called after the optimizer step (policy updates, momentum banks)."""

    def state(self) -> dict[str, Any]:
        """Non-parameter state for checkpoints (replay memories, counters)."""
        return {}

    def load_state(self, state: Mapping[str, Any]) -> None:
        if state:
            raise StfbenchError(f"method {self.name}: unexpected checkpoint state {sorted(state)}")

    # --- fixed ---
    @staticmethod
    def deploy(backbone: Backbone) -> Backbone:
        """The deployed model: the backbone alone, in evaluation mode."""
        return backbone.eval()


def variant_name(method: type[Method], params: Any) -> str:
    """``name`` or ``name[k=v,...]`` listing the parameters that differ from the defaults."""
    default = method.Params()
    changed = [
        f"{f.name}={getattr(params, f.name)}"
        for f in fields(params)
        if getattr(params, f.name) != getattr(default, f.name)
    ]
    return method.name + (f"[{','.join(changed)}]" if changed else "")


def source_digest(name: str) -> str | None:
    """A digest of the file that defines method ``name`` (None where it cannot be read). A record keeps
    it, so that reusing a record made before that file changed is said: the key names the parameters
    and the data, not the code, so an edited plug-in would otherwise reuse its old records in silence."""
    return source_file(name)[1]


def source_file(name: str) -> tuple[str | None, str | None]:
    """The file that defines method ``name`` and its :func:`source_digest` (None where it cannot be read)."""
    import hashlib
    import inspect
    from pathlib import Path

    try:
        path = inspect.getsourcefile(get_method(name))
        return (path, hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]) if path else (None, None)
    except (TypeError, OSError):
        return None, None


def key_params(params: Any) -> dict[str, Any]:
    """The parameters as a run's key holds them (``config["params"]``, hashed into the record's name):
    every field except those at ``None``. ``None`` is *unset*, the default of an optional parameter
    that switches a check on (``unimix``'s ``without``), so a parameter added that way leaves the keys,
    and so the records, of every run made before it as they were."""
    return {f.name: getattr(params, f.name) for f in fields(params) if getattr(params, f.name) is not None}


def _check(cls: Any) -> None:
    if not (isinstance(cls, type) and issubclass(cls, Method)) or not isinstance(getattr(cls, "name", None), str):
        raise StfbenchError(f"{cls!r} cannot be registered as a method: not a Method subclass with a name")


#: Every registered method, in registration order (the order tables print them).
METHODS: Registry[type[Method]] = Registry("method", plugins=True, check=_check)
get_method = METHODS.get


def method_params(name: str, values: Mapping[str, Any]) -> Any:
    cls = get_method(name)
    return coerce(cls.Params, values, f"method {name}")


def describe_methods() -> list[tuple[str, str, list[tuple[str, str, str, str]]]]:
    return [(name, cls.summary, describe(cls.Params)) for name, cls in METHODS.items()]
