"""Statistics over seeds: cells, paired differences, the hierarchical bootstrap.

A cell of a table is the mean and the sample standard deviation (``ddof=1``) over seeds of a metric
computed from each run's summed confusion matrix; the per-seed values are kept beside it. Nothing is
ever the best of several seeds.

A method is compared with a baseline over the seeds both have (the runs are paired: seed ``k`` gives
both the same initialisation, scan order and augmentation draws). The difference is the mean over
those seeds of ``mIoU_method(k) - mIoU_baseline(k)``. Its 95 % interval comes from a hierarchical
paired bootstrap (``shared/reference/harness.md`` section 2): draw the seeds with replacement, then,
for each drawn seed, the target scans with replacement (the same draw for method and baseline, which
saw the same scans), recompute both mIoUs from the summed per-scan confusion matrices (never a mean
of per-scan mIoUs), and average the differences. The percentile interval of ``reps`` such draws is
reported, with ``P(improvement)``, the share of draws whose difference is above zero. A difference is
marked only where its interval excludes zero and it spans two seeds or more: over one seed the interval
covers the target scans alone, not the training's own randomness. The generator is seeded, so tables are
reproducible.

A record holds per-scan matrices of three *parts* (:data:`PARTS`): the target, the source's held-out
scans (in-domain, clear) and, for a synthetic target, the clear target (the same streets before the
weather). Two statistics are built on them (issue #12):

* *Resilience* ``rho_ref(k) = mIoU_target(k) / mIoU_ref(k)`` per seed, ``ref`` the in-domain or the
  clear-target part: a method that only learns the source better keeps its ratio, one that resists the
  weather raises it. Its paired difference against the baseline, ``mean_k rho_m(k) - rho_b(k)`` (in ratio
  units), is bootstrapped as above with the seeds drawn once and the scans shared by method and
  baseline. Against the in-domain part the target scans and the held-out source scans are drawn each on
  their own; against the clear target a drawn street counts in both parts (target scan ``j`` is
  clear-target scan ``j`` after the weather), so the ratio's interval holds the weather's effect and
  not the spread between streets (where a target scan has no clear street, the two are drawn apart).
* *Weather drop* ``mIoU_w(target) - mIoU(clear target over the same streets)`` per seed: target scan
  ``j`` is clear-target scan ``j`` after the weather, so the pair differs by the weather alone; it is
  bootstrapped over seeds and streets, each drawn street counting in both terms.

The bootstrap itself (:func:`bootstrap_counts`) works on per-scan IoU counts (:func:`~stfbench.metrics.iou_counts`
of the matrices), so the robustness records, which keep those counts and no matrices per scan
(:mod:`stfbench.robustness`), get the same intervals.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from .errors import StfbenchError
from .metrics import ALL, class_iou, dense, iou_counts, mean_iou, mean_iou_of_counts

REPS = 2000

#: Where a record keeps each part's per-scan matrices (module docstring).
PARTS: Mapping[str, Callable[[dict], list | None]] = {
    "target": lambda record: record.get("per_scan"),
    "in_domain": lambda record: (record.get("source_val") or {}).get("per_scan"),
    "clear_target": lambda record: (record.get("clear_target") or {}).get("per_scan"),
}


@dataclass(frozen=True)
class Cell:
    """Mean and sample standard deviation (NaN for one seed) of per-seed values, in percent."""

    values: tuple[float, ...]
    seeds: tuple[int, ...]

    @property
    def n(self) -> int:
        return len(self.values)

    @property
    def mean(self) -> float:
        return float(np.mean(self.values)) if self.values else math.nan

    @property
    def defined(self) -> bool:
        """Whether there is a mean to show: some seeds, none undefined (under the ``mmdet3d`` protocol a
        class absent from the scans and never predicted has no IoU)."""
        return self.n > 0 and not math.isnan(self.mean)

    @property
    def sd(self) -> float:
        return float(np.std(self.values, ddof=1)) if self.n > 1 else math.nan


@dataclass(frozen=True)
class Difference:
    """Mean paired difference (percentage points) with its 95 % hierarchical bootstrap interval and
    P(improvement)."""

    mean: float
    low: float
    high: float
    p_improvement: float
    seeds: tuple[int, ...]

    @property
    def significant(self) -> bool:
        """The interval excludes zero, over two seeds or more (module docstring)."""
        return len(self.seeds) > 1 and (self.low > 0 or self.high < 0)


@dataclass
class Runs:
    """One table row's records: per seed, the target scans' confusion matrices in scan-id order."""

    label: str
    variant: str
    records: Mapping[int, dict]

    def __post_init__(self):
        self._scans: dict[tuple[int, str], tuple[list[str], list[str], np.ndarray]] = {}

    @property
    def seeds(self) -> tuple[int, ...]:
        return tuple(sorted(self.records))

    def scans(self, seed: int, part: str = "target") -> tuple[list[str], list[str], np.ndarray]:
        """``(ids, weathers, (N, C, C) matrices)`` of one seed's scans of ``part`` (:data:`PARTS`), sorted by
        scan id; none where the record does not have the part."""
        if (seed, part) not in self._scans:
            rows = sorted(PARTS[part](self.records[seed]) or [], key=lambda r: r["id"])
            cms = np.stack([dense(r["cm"]).matrix for r in rows]) if rows else np.zeros((0, 19, 19), np.int64)
            self._scans[seed, part] = ([r["id"] for r in rows], [r.get("weather") or "clear" for r in rows], cms)
        return self._scans[seed, part]

    def matrices(self, seed: int, weather: str = ALL, part: str = "target") -> np.ndarray:
        _, weathers, cms = self.scans(seed, part)
        return cms if weather == ALL else cms[np.asarray(weathers) == weather]

    def class_iou(self, weather: str = ALL, protocol: str = "semantickitti", part: str = "target") -> dict[str, Cell]:
        """Per-class IoU cells (percent) over seeds, keyed by class name."""
        from .taxonomy import CLASS_NAMES

        if not self.has(weather, part):
            return {c: Cell((), ()) for c in CLASS_NAMES}
        per_seed = np.stack(
            [class_iou(self.matrices(s, weather, part).sum(0), protocol, weather != ALL) for s in self.seeds]
        )
        return {c: _cell(100 * per_seed[:, i], self.seeds) for i, c in enumerate(CLASS_NAMES)}

    def has(self, weather: str, part: str = "target") -> bool:
        return all(len(self.matrices(s, weather, part)) for s in self.seeds)

    def miou(self, weather: str = ALL, protocol: str = "semantickitti", part: str = "target") -> Cell:
        if not self.has(weather, part):
            return Cell((), ())
        subset = weather != ALL
        return _cell(
            [100 * float(mean_iou(self.matrices(s, weather, part).sum(0), protocol, subset)) for s in self.seeds],
            self.seeds,
        )

    def streets(self, seed: int, weather: str = ALL) -> tuple[np.ndarray, np.ndarray]:
        """The target scans of ``weather`` and the clear-target scans of the same streets, aligned: scan
        ``j`` of both (the trailing number of the id; module docstring). Empty where a street is missing."""
        ids, weathers, cms = self.scans(seed)
        clear_ids, _, clear = self.scans(seed, "clear_target")
        at = {_street(i): k for k, i in enumerate(clear_ids)}
        keep = [k for k, w in enumerate(weathers) if weather in (ALL, w)]
        if not keep or any(_street(ids[k]) not in at for k in keep):
            return np.zeros((0, 19, 19), np.int64), np.zeros((0, 19, 19), np.int64)
        return cms[keep], clear[[at[_street(ids[k])] for k in keep]]


def _street(scan_id: str) -> int:
    """Scan ``j`` of a split: the number its id ends with (``val/synth_0000_00017``, ``08/000017``)."""
    m = re.search(r"(\d+)$", scan_id)
    return int(m.group(1)) if m else -1


def _cell(values: Sequence[float], seeds: Sequence[int]) -> Cell:
    return Cell(tuple(float(v) for v in values), tuple(seeds))


def paired_difference(
    method: Runs,
    baseline: Runs,
    weather: str = ALL,
    protocol: str = "semantickitti",
    reps: int = REPS,
    seed: int = 0,
) -> Difference:
    """``method - baseline`` in mIoU percentage points over their common seeds (module docstring)."""
    common = _common(method, baseline, ("target",))
    a, b = (iou_counts(np.stack([r.matrices(k, weather) for k in common])) for r in (method, baseline))
    return bootstrap_counts([[a, b]], lambda m: m[0][0] - m[0][1], protocol, weather != ALL, reps,
                            seed, common, scale=100.0)  # fmt: skip


def resilience(runs: Runs, reference: str, protocol: str = "semantickitti") -> Cell:
    """Per seed ``mIoU_target / mIoU_reference`` (a ratio, not percent), ``reference`` ``in_domain`` or
    ``clear_target`` (module docstring); empty where a record lacks the part."""
    target, ref = runs.miou(ALL, protocol), runs.miou(ALL, protocol, reference)
    if not target.n or not ref.n:
        return Cell((), ())
    return _cell([t / r if r > 0 else math.nan for t, r in zip(target.values, ref.values, strict=True)], runs.seeds)


def paired_resilience_difference(
    method: Runs, baseline: Runs, reference: str, protocol: str = "semantickitti", reps: int = REPS, seed: int = 0
) -> Difference:
    """``rho_method - rho_baseline`` over the common seeds, in ratio units (module docstring)."""
    common = _common(method, baseline, ("target", reference))
    if reference == "clear_target":
        streets = [[r.streets(k) for k in common] for r in (method, baseline)]
        if all(len(t) for pairs in streets for t, _ in pairs):  # every target scan has its clear street
            # one group, so one draw of streets: method target, method clear, baseline target, baseline clear
            group = [iou_counts(np.stack([pair[i] for pair in pairs])) for pairs in streets for i in (0, 1)]

            def by_street(m):
                with np.errstate(invalid="ignore", divide="ignore"):
                    return m[0][0] / m[0][1] - m[0][2] / m[0][3]

            return bootstrap_counts([group], by_street, protocol, False, reps, seed, common)
    groups = [[iou_counts(np.stack([r.matrices(k, ALL, part) for k in common])) for r in (method, baseline)]
              for part in ("target", reference)]  # fmt: skip

    def ratio(m):
        with np.errstate(invalid="ignore", divide="ignore"):
            return m[0][0] / m[1][0] - m[0][1] / m[1][1]

    return bootstrap_counts(groups, ratio, protocol, False, reps, seed, common)


def weather_drop(runs: Runs, weather: str = ALL, protocol: str = "semantickitti", reps: int = REPS, seed: int = 0):
    """Per seed, ``weather``'s target mIoU minus the clear target's over the same streets (percentage
    points), as a :class:`Cell`, and its bootstrap interval over seeds and streets as a
    :class:`Difference` (module docstring); both empty where a record has no clear target."""
    pairs = [runs.streets(k, weather) for k in runs.seeds]
    if not runs.seeds or any(len(t) == 0 for t, _ in pairs):
        return Cell((), ()), None
    sizes = {len(t) for t, _ in pairs}
    subset = weather != ALL
    values = [
        100 * float(mean_iou(t.sum(0), protocol, subset) - mean_iou(c.sum(0), protocol, subset)) for t, c in pairs
    ]
    if len(sizes) > 1:  # streets differ between seeds: no stacked bootstrap
        return _cell(values, runs.seeds), None
    groups = [[iou_counts(np.stack([t for t, _ in pairs])), iou_counts(np.stack([c for _, c in pairs]))]]
    diff = bootstrap_counts(groups, lambda m: m[0][0] - m[0][1], protocol, subset, reps, seed, runs.seeds, scale=100.0)
    return _cell(values, runs.seeds), diff


def _common(method: Runs, baseline: Runs, parts: Sequence[str]) -> list[int]:
    """The seeds both runs have, after checking that each seed saw the same scans of every part."""
    common = sorted(set(method.seeds) & set(baseline.seeds))
    if not common:
        raise StfbenchError(f"{method.label} and {baseline.label} share no seed; run the same --seeds for both")
    for part in parts:
        for k in common:
            if method.scans(k, part)[0] != baseline.scans(k, part)[0]:
                raise StfbenchError(f"{method.label} and {baseline.label}, seed {k}: evaluated on different "
                                    f"{part.replace('_', ' ')} scans")  # fmt: skip
    return common


def bootstrap_counts(
    groups: Sequence[Sequence[np.ndarray]],
    statistic: Callable[[list[list[np.ndarray]]], np.ndarray],
    protocol: str,
    subset: bool,
    reps: int,
    seed: int,
    seeds: Sequence[int],
    scale: float = 1.0,
    lower_is_better: bool = False,
) -> Difference:
    """The point value and the hierarchical bootstrap of ``statistic``, averaged over seeds.

    ``groups[g][j]`` is an ``(S, N_g, 3, C)`` stack of per-scan :func:`~stfbench.metrics.iou_counts`; the
    arrays of a group are evaluated on the same scans, so they share each draw of scans. Every draw picks
    ``S`` seeds with replacement (one pick for all groups), then for each group and picked seed ``N_g``
    scans with replacement; ``statistic`` gets the ``(..., S)`` mIoUs ``m[g][j]`` of the resampled sums.
    ``P(improvement)`` is the share of draws above zero, or below it where ``lower_is_better``. A draw
    whose statistic is undefined (NaN, a ratio over a zero mIoU) is left out of the interval and of
    ``P(improvement)`` alike, so that the two speak of the same draws.
    """
    return bootstrap_many(groups, [(statistic, scale, lower_is_better)], protocol, subset, reps, seed, seeds)[0]


def bootstrap_many(
    groups: Sequence[Sequence[np.ndarray]],
    statistics: Sequence[tuple[Callable[[list[list[np.ndarray]]], np.ndarray], float, bool]],
    protocol: str,
    subset: bool,
    reps: int,
    seed: int,
    seeds: Sequence[int],
) -> list[Difference]:
    """:func:`bootstrap_counts` of several ``(statistic, scale, lower_is_better)`` over the same draws
    (the resampled mIoUs are computed once): each result is the one its own call would give.

    The draws' products are small (a few hundred rows by 3C columns), so BLAS runs them on one thread:
    with the cores busy (a study, or test workers, beside it), numpy's default of a thread per core made
    each product 10-25x slower here (8-18 ms against 0.72 ms), and the cpu study's robustness table took
    111 s instead of 16 s. The sums are of integers in float64: exact on any number of threads."""
    if any(g[0].shape[1] == 0 for g in groups):  # no scan of this weather
        return [Difference(math.nan, math.nan, math.nan, math.nan, tuple(seeds)) for _ in statistics]
    whole = [[mean_iou_of_counts(a.sum(1), protocol, subset) for a in g] for g in groups]
    points = [float(np.mean(statistic(whole))) for statistic, _, _ in statistics]
    rng = np.random.default_rng(seed)
    s = groups[0][0].shape[0]
    classes = groups[0][0].shape[-1]
    flat = [[np.asarray(a).reshape(-1, 3 * classes).astype(np.float64) for a in g] for g in groups]  # (S*N, 3C)
    draws: list[list[np.ndarray]] = [[] for _ in statistics]
    with threadpool_limits(limits=1, user_api="blas"):
        for start in range(0, reps, 100):  # 100 draws at a time
            r = min(100, reps - start)
            picked = rng.integers(0, s, (r, s))  # seeds, with replacement
            mious = []
            for g, stacks in zip(flat, groups, strict=True):
                n = stacks[0].shape[1]
                scans = rng.integers(0, n, (r, s, n))  # each drawn seed's scans, with replacement
                offset = (np.arange(r * s) * n).reshape(r, s, 1)
                weights = np.bincount((scans + offset).ravel(), minlength=r * s * n).reshape(r, s, n).astype(np.float64)
                # draw (r, j) counts scan i of seed picked[r, j] weights[r, j, i] times: one matrix product of the
                # (r * S, S * N) counts with the scans' (S * N, 3C) IoU counts, exact (integers in float64)
                counts = np.zeros((r, s, s, n))
                counts[np.arange(r)[:, None], np.arange(s)[None, :], picked] = weights
                sums = [(counts.reshape(r * s, s * n) @ a).reshape(r, s, 3, classes) for a in g]
                mious.append([mean_iou_of_counts(m, protocol, subset) for m in sums])
            with np.errstate(invalid="ignore", divide="ignore"):
                for out, (statistic, _, _) in zip(draws, statistics, strict=True):
                    out.append(statistic(mious).mean(1))
    results = []
    for point, out, (_, scale, lower_is_better) in zip(points, draws, statistics, strict=True):
        values = np.concatenate(out)
        values = values[np.isfinite(values)]  # a draw whose statistic is undefined counts in neither number
        if values.size == 0:
            results.append(Difference(scale * point, math.nan, math.nan, math.nan, tuple(seeds)))
            continue
        low, high = np.percentile(values, [2.5, 97.5])
        better = np.mean(values < 0) if lower_is_better else np.mean(values > 0)
        results.append(Difference(scale * point, scale * float(low), scale * float(high), float(better), tuple(seeds)))
    return results
