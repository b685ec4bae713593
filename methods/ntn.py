"""``ntn``: No Thing, Nothing (Park, Lee, Kang and Shim, CVPR 2025): feature binding to superclass
prototypes and beam-wise feature distillation between a clean scan and its corrupted counterpart.

**An approximate re-implementation.** No code is published (the authors' repository holds a README
only); what is known comes from the abstract and third-party summaries (``shared/reference/methods.md``
section 3): under adverse weather, thing classes drift towards stuff; *Feature Binding* (FB) pulls point
features towards a memory bank of superclass prototypes, so a corrupted thing feature stays near its
superclass; *Beam-wise Feature Distillation* (BFD) aligns the features of the clean scan and of its
corrupted counterpart within each LiDAR beam (ring), which is robust to lost points because it compares
per-beam aggregates. Every choice below is ours, documented so it can be changed with ``--set``:

* The corrupted view: the training scan after a weather-like corruption of its own points: each point
  kept with probability ``keep`` ~ U(``keep_min``, 1) (one draw per scan), positions jittered by
  N(0, ``jitter`` m) per point, and every intensity of the scan scaled by one factor ~ U(0.5, 1) (fog
  and rain attenuate returns). Dropping and jittering keep every
  surviving point's beam, so the two views' beams correspond.
* Beams: the row of the point in a 64-row range image of the clean scan (the HDL-64's vertical field of
  view, +3 to -25 degrees, as :func:`stfbench.geometry.beam_rows`), since SemanticKITTI stores no ring.
  They are elevation bins, not lasers: the HDL-64's lasers are not evenly spaced, so on a synthetic
  ``hdl64e`` scan 48 bins hold one laser, 8 hold two and 8 none (counted against
  :func:`stfbench.geometry.stored_rings`); a beam's aggregate may then mix two lasers.
* Superclasses (:data:`SUPERCLASSES`): vehicle (car, truck, other-vehicle), two-wheeler (bicycle,
  motorcycle), human (person, bicyclist, motorcyclist), flat (road, parking, sidewalk, other-ground),
  construction (building, fence), nature (vegetation, trunk, terrain), object (pole, traffic-sign): the
  Cityscapes-style categories, which keep every thing class apart from every stuff class.
* Features: the backbone's last decoder features, L2-normalised per point. The bank holds one prototype
  per superclass, the mean clean-view feature of its labelled points, set at its first appearance and
  then updated with momentum ``momentum`` (0.99: ``P <- 0.99 P + 0.01 mean``) after each step.
* ``L_FB = mean_i ||z_i - P_S(y_i)||^2`` over the corrupted view's labelled points (the prototypes carry
  no gradient); ``L_BFD = mean_(b, r) ||m_corrupt(b, r) - sg(m_clean(b, r))||^2`` over the beams ``r`` of
  each scan ``b`` present in both views, ``m`` the mean normalised feature of a beam's points: zero for
  identical views, and only the beams a corruption touched contribute.
* Loss ``CE(clean) + CE(corrupted) + fb_weight L_FB + bfd_weight L_BFD``, defaults 1 and 1.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from stfbench.config import param
from stfbench.geometry import beam_rows
from stfbench.methods import METHODS, Method
from stfbench.scan import Scan
from stfbench.taxonomy import CLASS_NAMES, IGNORE, NUM_CLASSES

#: The superclass of each class (the docstring's partition), by name.
SUPERCLASSES: dict[str, tuple[str, ...]] = {
    "vehicle": ("car", "truck", "other-vehicle"),
    "two-wheeler": ("bicycle", "motorcycle"),
    "human": ("person", "bicyclist", "motorcyclist"),
    "flat": ("road", "parking", "sidewalk", "other-ground"),
    "construction": ("building", "fence"),
    "nature": ("vegetation", "trunk", "terrain"),
    "object": ("pole", "traffic-sign"),
}
_SUPER_OF = torch.full((256,), -1, dtype=torch.long)  # train id -> superclass index; ignore -> -1
for _k, _members in enumerate(SUPERCLASSES.values()):
    for _name in _members:
        _SUPER_OF[CLASS_NAMES.index(_name)] = _k
assert int((_SUPER_OF[:NUM_CLASSES] >= 0).sum()) == NUM_CLASSES  # a partition of the 19 classes


@dataclass(frozen=True)
class Params:
    fb_weight: float = param(1.0, "weight of feature binding L_FB", ge=0)
    bfd_weight: float = param(1.0, "weight of beam-wise distillation L_BFD", ge=0)
    momentum: float = param(0.99, "superclass prototype momentum", ge=0, le=1)
    keep_min: float = param(0.7, "corruption: least share of points kept", gt=0, le=1)
    jitter: float = param(0.02, "corruption: position noise sd, m", ge=0)


def corrupt(scan: Scan, rng: np.random.Generator, keep_min: float, jitter: float) -> tuple[Scan, np.ndarray]:
    """The corrupted view (docstring) and the indices of the clean points it keeps."""
    keep = np.flatnonzero(rng.random(len(scan)) < rng.uniform(keep_min, 1.0))
    view = scan.subset(keep)
    points = view.points.copy()
    points[:, :3] += rng.normal(0.0, jitter, (len(view), 3)).astype(np.float32)
    points[:, 3] *= np.float32(rng.uniform(0.5, 1.0))
    return replace(view, points=points), keep


def group_mean(z: torch.Tensor, group: torch.Tensor, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean of the rows of ``z`` per ``group`` id in ``0..n-1``, and which groups have rows."""
    counts = torch.bincount(group, minlength=n)
    sums = torch.zeros(n, z.shape[1], dtype=z.dtype, device=z.device).index_add_(0, group, z)
    return sums / counts.clamp_min(1)[:, None].to(z.dtype), counts > 0


def beam_distillation(z_clean: torch.Tensor, z_corrupt: torch.Tensor, beam_clean: torch.Tensor,
                      beam_corrupt: torch.Tensor, n_beams: int) -> torch.Tensor:  # fmt: skip
    """``L_BFD``: mean over the beams present in both views of ``||m_corrupt - sg(m_clean)||^2``; beam ids
    are already unique per scan of the batch (``scan * rows + row``)."""
    m_clean, has_clean = group_mean(z_clean.detach(), beam_clean, n_beams)
    m_corrupt, has_corrupt = group_mean(z_corrupt, beam_corrupt, n_beams)
    both = has_clean & has_corrupt
    if not both.any():
        return z_corrupt.sum() * 0.0
    return ((m_corrupt[both] - m_clean[both]) ** 2).sum(1).mean()


def feature_binding(z: torch.Tensor, superclass: torch.Tensor, bank: torch.Tensor, seen: torch.Tensor) -> torch.Tensor:
    """``L_FB``: mean of ``||z_i - P_S(y_i)||^2`` over the points whose superclass has a prototype."""
    use = seen[superclass]
    if not use.any():
        return z.sum() * 0.0
    return ((z[use] - bank[superclass[use]]) ** 2).sum(1).mean()


class _Bank(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.register_buffer("bank", torch.zeros(len(SUPERCLASSES), dim))
        self.register_buffer("seen", torch.zeros(len(SUPERCLASSES), dtype=torch.bool))


@METHODS.register
class NTN(Method):
    name = "ntn"
    label = "NTN"
    paper_row = "No Thing, Nothing"
    drops_points = True
    Params = Params
    summary = "approximate: superclass feature binding + beam-wise distillation, clean vs corrupted view"

    def __init__(self, params, context):
        super().__init__(params, context)
        self.memory = _Bank(context.feature_dim)  # buffers only: saved in checkpoints, nothing to train
        self._prototypes: tuple[torch.Tensor, torch.Tensor] | None = None

    def modules(self):
        return self.memory

    def training_step(self, step):
        p, rows = self.params, 64
        corrupted, beam_clean, beam_corrupt = [], [], []
        for b, scan in enumerate(step.scans):
            view, keep = corrupt(scan, step.rng, p.keep_min, p.jitter)
            self.log("drop_share", 1.0 - len(keep) / len(scan) if len(scan) else 0.0)
            beam = beam_rows(scan.xyz, rows) + b * rows
            corrupted.append(view)
            beam_clean.append(beam)
            beam_corrupt.append(beam[keep])
        out_c, out_x = step.forward(), step.forward(corrupted)
        y_c, y_x = step.labels(), step.labels(corrupted)
        losses = {"ce": step.cross_entropy(out_c, y_c), "ce_corrupt": step.cross_entropy(out_x, y_x)}
        t = lambda a: torch.from_numpy(np.concatenate(a)).to(step.device)  # noqa: E731
        mc, mx = out_c.train_mask, out_x.train_mask
        z_c, z_x = F.normalize(out_c.features, dim=1), F.normalize(out_x.features, dim=1)
        n_beams = rows * len(step.scans)
        losses["bfd"] = p.bfd_weight * beam_distillation(z_c[mc], z_x[mx], t(beam_clean)[mc], t(beam_corrupt)[mx],
                                                          n_beams)  # fmt: skip
        sup = _SUPER_OF.to(step.device)
        lc, lx = mc & (y_c != IGNORE), mx & (y_x != IGNORE)
        self._prototypes = group_mean(z_c[lc].detach(), sup[y_c[lc]], len(SUPERCLASSES))
        bank, seen = self.memory.bank.clone(), self.memory.seen.clone()
        protos, present = self._prototypes
        bank[present & ~seen] = protos[present & ~seen]  # a prototype is set when its superclass first appears
        losses["fb"] = p.fb_weight * feature_binding(z_x[lx], sup[y_x[lx]], bank, seen | present)
        return losses

    def after_step(self, step, losses):
        protos, present = self._prototypes
        m = self.params.momentum
        with torch.no_grad():
            bank, seen = self.memory.bank, self.memory.seen
            old = present & seen
            bank[old] = m * bank[old] + (1 - m) * protos[old]
            bank[present & ~seen] = protos[present & ~seen]
            seen |= present
