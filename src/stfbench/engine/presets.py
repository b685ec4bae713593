"""Schedules, the same for every method: how many scans, iterations, which optimizer and backbone.

The ``ci`` and ``quick`` presets are sized for a 2-core machine (times are for a ``source_only`` run
with one thread while a second run shares the machine, excluding the one-off synthetic data
generation). ``cpu`` is the study behind the committed tables, its recipe chosen by measurement
(issue #12, ``results/recipe.md``): rangeunet 64 x 512 with 16 base channels, 1000 iterations of batch 2,
SGD 0.05 with warm-up and cosine, the cross-entropy weighted by ``(n_c + 1)^-1/2`` of each batch plus a
Lovász-softmax term (as SalsaNext and CENet train), and RangeNet++'s KNN post-processing when scoring.
Measured with bfloat16 autocast on an AMX-BF16 machine, on seeds 0 and 1 it reached 43.5 % and 40.0 %
in-domain mIoU with every class above 0 IoU (19 and 18 classes above 1 %), in 740 s of training with
another run on the machine; plain cross-entropy at width 8 (the old ``cpu``) learned 10 classes.

``cpu`` trains in float32: bfloat16 is fast only where the CPU computes it (AMX-BF16, AVX512-BF16). A
``cpu`` step (two scans, one thread) took 0.45-0.48 s in bf16 on the AMX machine (the step benchmark,
2026-12-16), and on an AVX2 machine (AMD EPYC, no AVX-512) 7.4 s in bf16 against 1.05 s in float32; a
study that spans sessions may be handed either machine, so it runs the arithmetic every CPU does at
speed. ``cpu+bf16`` (the change ``bf16`` of :data:`CHANGES`) is the recipe as measured, for AMX
machines; its records keep apart.

``paper`` is the papers' recipe for GPUs on the real datasets: MinkUNet, 15 epochs, SGD lr 0.24,
momentum 0.9, Nesterov, weight decay 1e-4, linear warm-up then cosine (LiDARWeather's released config,
``shared/reference/methods.md`` 2.3).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from ..errors import StfbenchError
from ..registry import Registry


@dataclass(frozen=True)
class BaseAugmentation:
    """What the engine does to every training scan of every method, after the method's own augmentation
    (so that a scan mixed from two, by PolarMix or SJ, is transformed as one, as the released loaders
    do): the reference loaders' scan-level transform. mmdetection3d's SemanticKITTI pipeline (RandomFlip3D with
    a horizontal and a vertical flip ratio of 0.5, GlobalRotScaleTrans over the full turn and 0.95-1.05);
    SPVNAS/PointDR's and LiDARWeather's loaders rotate and scale the same way without the flips. Each
    training scan gets its own draws from the run's ``base-augment`` stream (iteration, position in the
    batch), so every method sees the same transformed scans."""

    rotate: bool = True  # about z, U(0, 2 pi)
    scale: tuple[float, float] = (0.95, 1.05)  # isotropic, uniform
    flip: float = 0.5  # probability of mirroring x, and independently y


@dataclass(frozen=True)
class Preset:
    name: str
    description: str
    source_scans: int | None  # labelled source scans used for training (None: all)
    target_scans: int | None  # target scans evaluated (None: the whole val split)
    source_val_scans: int  # held-out source scans (reported, never used to pick a model)
    batch_size: int
    iterations: int | None = None  # or:
    epochs: int | None = None  # passes over the source scans
    lr: float = 0.05  # the peak learning rate
    momentum: float = 0.9  # SGD only
    nesterov: bool = True  # SGD only
    weight_decay: float = 1e-4
    warmup: float = 0.05  # share of the iterations with a linear warm-up (cosine) or the rising phase (onecycle)
    optimizer: Literal["sgd", "adamw"] = "sgd"  # AdamW: CENet's recipe
    lr_schedule: Literal["cosine", "onecycle"] = "cosine"
    class_weighting: Literal["none", "inverse_sqrt"] = "none"  # the base loss of every method (Step)
    autocast: bool = False  # bfloat16 autocast of the backbone in training (fast only with AMX-BF16)
    lovasz: float = 0.0  # weight of a Lovász-softmax term added to the base loss of every method (Step)
    backbone: str = "rangeunet"
    backbone_params: Mapping[str, Any] = field(default_factory=dict)
    augmentation: BaseAugmentation = BaseAugmentation()
    checkpoint_every: int = 100  # how often a checkpoint is written: not part of the schedule's hash

    def total_iterations(self, n_source: int) -> int:
        if self.iterations is not None:
            return self.iterations
        assert self.epochs is not None
        return max(1, math.ceil(self.epochs * n_source / self.batch_size))

    def learning_rate(self, iteration: int, total: int) -> float:
        """``cosine``: linear warm-up over ``warmup * total`` iterations, then cosine decay to zero.
        ``onecycle`` (Smith's one-cycle, as ``torch.optim.lr_scheduler.OneCycleLR`` with cosine annealing):
        from ``lr / 25`` up to ``lr`` over ``warmup * total`` iterations, then down to ``lr / 25e4``."""
        warm = max(1, int(self.warmup * total))
        if self.lr_schedule == "onecycle":
            low, final = self.lr / 25.0, self.lr / 25e4
            if iteration < warm:
                return low + (self.lr - low) * 0.5 * (1.0 - math.cos(math.pi * iteration / warm))
            progress = (iteration - warm) / max(1, total - warm)
            return final + (self.lr - final) * 0.5 * (1.0 + math.cos(math.pi * progress))
        if iteration < warm:
            return self.lr * (iteration + 1) / warm
        progress = (iteration - warm) / max(1, total - warm)
        return self.lr * 0.5 * (1.0 + math.cos(math.pi * progress))

    def schedule(self) -> dict[str, Any]:
        """The fields that decide a run's results, recorded and hashed into its record's key; the
        description and how often checkpoints are written change no number, so they are left out."""
        from dataclasses import asdict

        d = asdict(self)
        d["backbone_params"] = dict(self.backbone_params)
        for key in ("description", "checkpoint_every"):
            del d[key]
        return json.loads(json.dumps(d))  # as a record holds it (tuples become lists)

    @classmethod
    def from_schedule(cls, schedule: Mapping[str, Any]) -> Preset:
        """The preset a record or checkpoint was made with, from its stored schedule (one source of truth:
        a preset edited or removed since does not change what an old checkpoint is evaluated with)."""
        from dataclasses import fields

        known = {f.name for f in fields(cls)}
        values = {"description": "as recorded", **{k: v for k, v in schedule.items() if k in known}}
        if isinstance(values.get("augmentation"), Mapping):
            aug = dict(values["augmentation"])
            values["augmentation"] = BaseAugmentation(
                **{**aug, "scale": tuple(aug.get("scale", BaseAugmentation.scale))}
            )
        return cls(**values)


PRESETS: Registry[Preset] = Registry.of(
    "preset",
    (
        Preset(
            "ci",
            "regression checks: a run in under a minute",
            8,
            8,
            2,
            batch_size=2,
            iterations=20,
            checkpoint_every=10,
            backbone_params={"width": 256, "channels": 4},  # the unit tests' net: trains 2.6x faster than 512 x 8
        ),
        Preset(
            "quick",
            "try the protocol: a run in about a minute",
            48,
            24,
            8,
            batch_size=2,
            iterations=200,
        ),
        Preset(
            "cpu",
            "the CPU-scale study behind the committed tables (the recipe of results/recipe.md)",
            320,
            96,
            64,
            batch_size=2,
            iterations=1000,
            class_weighting="inverse_sqrt",
            lovasz=1.0,
            backbone_params={"channels": 16, "knn": True},
        ),
        Preset(
            "paper",
            "the papers' GPU recipe on the real datasets (MinkUNet, 15 epochs)",
            None,
            None,
            1000,  # in-domain: 1,000 evenly spaced of SemanticKITTI's 4,071 val scans (sequence 08)
            batch_size=4,
            epochs=15,
            lr=0.24,
            backbone="minkunet",
            backbone_params={"voxel": 0.05, "cr": 1.0},
            checkpoint_every=1000,
        ),
    ),
)  # fmt: skip


#: Named recipe changes: preset ``BASE+NAME`` is ``BASE`` with them (``cpu+plain-ce``). A study that
#: changes the recipe for all its rows (:attr:`stfbench.studies.Study.schedule`) names one, and its records
#: keep apart, under their own preset folder, each stating the change in its schedule.
CHANGES: dict[str, dict[str, Any]] = {
    "plain-ce": {"class_weighting": "none", "lovasz": 0.0},  # the papers' loss: no class weights, no Lovász
    "bf16": {"autocast": True},  # bfloat16 autocast of the backbone: for CPUs with AMX-BF16 (7x slower on AVX2)
}


def get_preset(name: str) -> Preset:
    """The preset ``name``: a registered one, or ``BASE+CHANGE`` with a change of :data:`CHANGES` (so that a
    record's preset, ``cpu+plain-ce``, is also a ``--preset`` that remakes it)."""
    base, plus, change = name.partition("+")
    if plus and name not in PRESETS:
        if not base:
            raise StfbenchError(f"preset {name!r}: no preset before the '+'; valid: {', '.join(PRESETS)}")
        if change not in CHANGES:
            raise StfbenchError(
                f"preset {name!r}: unknown change {change!r} after the '+'; valid: {', '.join(CHANGES)}"
            )
        return PRESETS.get(derived(base, change))
    return PRESETS.get(name)


def derived(base: str, change: str) -> str:
    """The name of preset ``base`` with the named change (:data:`CHANGES`), ``BASE+CHANGE``, registered
    on first use."""
    from dataclasses import replace

    name = f"{base}+{change}"
    if name not in PRESETS:
        p = PRESETS.get(base)
        PRESETS.register(replace(p, name=name, description=f"{p.description}; {change}", **CHANGES[change]))
    return name
