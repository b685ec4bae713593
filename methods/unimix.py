"""``unimix``: UniMix (Zhao et al., CVPR 2024, "UniMix: Towards Domain Adaptive and Generalizable LiDAR
Semantic Segmentation in Adverse Weather"), in its source-only (domain generalisation) form: a
physically simulated adverse-weather *bridge domain* and *universal mixing* of source and bridge scans.

**An approximate re-implementation.** No code is released (the authors' repository holds a README); what
we could read is the abstract and summaries: the bridge domain applies weather physics (fog, rain, snow;
the SemanticSTF weathers) to source scans, and universal mixing combines scans over their spatial,
intensity and semantic distributions; the full method is a two-stage teacher-student framework.
Our choices, each a ``--set`` parameter where it is a number:

* Bridge: another source scan (drawn with the run's generator, as PolarMix draws its partner) through one
  of the four weathers, uniformly, at a severity drawn from that weather's range
  (:func:`stfbench.augment.adverse_weather`: the synthetic worlds' own fog, rain and snow; the clutter
  it creates is labelled ignore).
* Universal mixing of the training scan ``A`` and the bridge scan ``B``: *spatial*, the pitch range
  (+3 to -25 degrees) cut into ``k ~ U{bands_min .. bands_max}`` equal bands, alternately from ``A`` and
  ``B`` (LaserMix's partition); *semantic*, every point of ``B``'s thing classes pasted in (the rare
  classes the weather hurts most); *intensity* comes with the points: the bridge bands carry the
  weather's attenuated returns beside clear ones. Labels move with their points. Applied to each
  training scan with probability ``p``; the engine's base augmentation then transforms the mix.
* Source-only restricts it: UniMix's teacher-student stage, its target pseudo-labels and every mix with
  target scans need target data, which the protocol forbids; what remains is training on source and
  bridge mixes with the source labels.
* On the synthetic STF-like target the bridge's weather is the very simulator that made the target's
  (the same fog, rain and snow models and severity ranges), which real physics simulators never are for
  SemanticSTF: its synthetic rows measure how much a method gains when its augmentation matches the
  target's corruption model, which is likely more than it would gain on real scans (not measured here).
  No target scan or label is read.
* A check of that (not in the paper): ``without`` holds one weather family (``fog``: dense and light
  fog, ``rain`` or ``snow``) out of the bridge, which then draws uniformly among the other weathers.
  The study ``bridge`` (:mod:`stfbench.studies`) trains one such variant per family and shows each
  weather's mIoU: where UniMix's gain on a weather needs that weather in its bridge, the variant without
  it loses the gain on that weather alone. Unset (``None``, the default) it is not part of a run's key
  (:func:`stfbench.methods.key_params`), so the records made before it are this method's records.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from stfbench import augment as A
from stfbench.config import param
from stfbench.errors import StfbenchError
from stfbench.methods import METHODS, Method
from stfbench.taxonomy import THINGS, WEATHERS


@dataclass(frozen=True)
class Params:
    p: float = param(1.0, "probability a training scan is mixed", ge=0, le=1)
    bands_min: int = param(2, "fewest pitch bands", ge=1)
    bands_max: int = param(6, "most pitch bands", ge=1)
    without: Literal["fog", "rain", "snow"] | None = param(
        None, "a weather family left out of the bridge (a check, not in the paper; module docstring)"
    )

    def __post_init__(self) -> None:
        if self.bands_min > self.bands_max:
            raise StfbenchError(f"method unimix: bands_min {self.bands_min} is above bands_max {self.bands_max}")


def bridge_weathers(without: str | None) -> tuple[str, ...]:
    """The weathers a bridge scan is drawn from: all four, or those not of the family ``without``."""
    return tuple(w for w in WEATHERS if without is None or w.split("_")[-1] != without)


def pitch_bands(xyz: np.ndarray, k: int, up: float = 3.0, down: float = -25.0) -> np.ndarray:
    """The band of each point among ``k`` equal pitch bands from ``up`` to ``down`` degrees (clamped)."""
    pitch = np.degrees(A.pitch(xyz))
    return np.clip(((up - pitch) / (up - down) * k).astype(np.int64), 0, k - 1)


def universal_mix(a, b, rng: np.random.Generator, bands: tuple[int, int]):
    """``a``'s even pitch bands, ``b``'s odd ones, and every thing point of ``b`` (module docstring)."""
    k = int(rng.integers(bands[0], max(bands[0], bands[1]) + 1))
    band_a, band_b = pitch_bands(a.xyz, k), pitch_bands(b.xyz, k)
    from_b = (band_b % 2 == 1) | np.isin(b.labels, THINGS)
    return A.concat(a.subset(band_a % 2 == 0), b.subset(from_b))


@METHODS.register
class UniMix(Method):
    name = "unimix"
    label = "UniMix"
    paper_row = "UniMix"
    Params = Params
    summary = "approximate, source-only: weather-simulated bridge scans, pitch-band + thing mixing with the source"

    def augment(self, scan, rng, source):
        p = self.params
        if rng.random() >= p.p:
            return scan
        other = source[int(rng.integers(len(source)))]
        weathers = bridge_weathers(p.without)
        bridge = A.adverse_weather(other, rng, weathers[int(rng.integers(len(weathers)))])
        return universal_mix(scan, bridge, rng, (p.bands_min, p.bands_max))
