"""Building tables in the paper's layouts from run records (rendering is :mod:`stfbench.tables.render`).

A table has two blocks that are never mixed. *Measured*: one row per study row, each cell the mean
and sample standard deviation over seeds (:mod:`stfbench.stats`), then the paired difference in mIoU
against the study's baseline with its 95 % hierarchical-bootstrap interval and P(improvement); a
difference (and, in the weather table, a weather's cell) is marked only where its interval excludes
zero. *Reported by the paper*: the published numbers of ``stfbench/tables/paper/tableN.json``, labelled as
such; where a published row's per-class IoUs do not average to its stated mIoU (by more than
rounding, 0.1), the table says so. The LaTeX output bolds the best and underlines the second-best
measured mean of each column, as the paper does.

Below the measured block, a *reference* block (issue #12), never a baseline for a difference: the
baseline's in-domain scores (the source's held-out scans, clear), its clear-target scores (the STF-like
streets before the weather: what separates the sensor-and-world gap from the weather's) and the
study's reference rows (the Oracle, trained on the STF-like train split with its labels). Tables I and
IV add a *resilience* block: per row the three mIoUs and the ratios target / in-domain and target /
clear target, with paired intervals against the baseline (:func:`stfbench.stats.resilience`); the
weather table adds each weather's *drop* from the clear target over the same streets
(:func:`stfbench.stats.weather_drop`). Every table with class columns adds a *shift* block: for each row
paired with the baseline, the class whose target IoU moved most against it (the largest
``|mean_k IoU_c(k) - IoU_c^baseline(k)|`` over the common seeds), with both rows' precision, recall and
points labelled that class per point that is it (:func:`stfbench.metrics.precision_recall`), so that an
IoU lost to false positives is told apart from one lost to misses. It has no interval: read it beside
that class's cells and their spread. Every table with class columns also adds a *point-drop* block
(issue #12 item 6): for each row whose method drops points, the share of a training scan's points its
drop removed, from the ``drop_share`` its records logged at every step (:func:`point_drops`), and a
*loss-terms* block: for each row whose method minimises more than one named loss, each term's share of
the summed loss, from its records' learning curves (:func:`loss_terms`): a regulariser that is a
fraction of a percent of the loss tells why a row sits on its baseline.

Every record of a table must share one schedule and one data fingerprint (the protocol's identical
schedules); a table over mixed records is refused. A record that cannot be read fails the table, naming
the file and why, unless ``skip_unreadable`` (then it is left out and listed under the table); records
made in different environments (stfbench version, commit, threads, device, torch, CPU kernels) are
stated under the table with how many runs each has, and so is what the runs cost by their own clocks.
"""

from __future__ import annotations

import json
import math
from collections.abc import Collection
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path
from statistics import median
from typing import Any

import numpy as np

from ..errors import StfbenchError
from ..metrics import ALL, class_iou_of_counts, iou_counts, precision_recall_of_counts
from ..records import is_number, read_record, run_parts, seed_records, variant_folder
from ..registry import Registry
from ..stats import Cell, Difference, Runs, paired_difference, paired_resilience_difference, resilience, weather_drop
from ..studies import STUDIES, Study, data_flags
from ..taxonomy import CLASS_NAMES, SHORT_NAMES, WEATHER_LABELS, WEATHERS

PAPER_DIR = Path(__file__).resolve().parent / "paper"  # package data: an install has them too
_SHORT = dict(zip(CLASS_NAMES, SHORT_NAMES, strict=True))


@dataclass(frozen=True)
class TableKind:
    """What ``stfbench table NAME`` builds: one table per study of ``studies``, its columns the study's
    classes (with an mIoU column) or, ``by_weather``, each weather's mIoU and all weathers'."""

    name: str
    studies: tuple[str, ...]
    by_weather: bool = False


#: The tables ``stfbench table NAME``, ``stfbench study`` and the nox sessions know: ``weather`` is
#: ``compare`` (and its plain-CE companion, once run) by weather, ``ablation`` is ``wk`` and ``components``.
TABLES: Registry[TableKind] = Registry.of(
    "table",
    (
        TableKind("compare", ("compare", "plain_ce")),
        TableKind("weather", ("compare", "plain_ce"), by_weather=True),
        TableKind("ablation", ("wk", "components")),
        TableKind("synlidar", ("synlidar",)),
        TableKind("bridge", ("bridge",), by_weather=True),
    ),
)


@dataclass
class Line:
    label: str
    variant: str
    cells: dict[str, Cell]  # column -> cell
    miou: Cell
    diff: Difference | None  # against the baseline; None for the baseline itself
    marks: dict[str, Difference] = field(default_factory=dict)  # per-column differences (weather table)


@dataclass
class Resilience:
    """One row's resilience (:func:`stfbench.stats.resilience`): mIoUs of the three parts, the ratios, and
    their paired differences against the baseline (None for the baseline itself)."""

    label: str
    in_domain: Cell
    clear: Cell
    target: Cell
    vs_in_domain: Cell
    vs_clear: Cell
    diff_in_domain: Difference | None
    diff_clear: Difference | None


#: What a shift (:class:`Shift`) shows of a class, per row: IoU, precision and recall in percent, and
#: the points labelled the class per point that is it (a ratio).
RATES = ("iou", "precision", "recall", "labelled")


#: What the point-drop block (:class:`PointDrop`) shows of a row's logged ``drop_share``, per seed: the
#: mean over its steps, their median, 90th percentile and largest, and the share of steps dropping nothing.
DROP_SHARES = ("mean", "p50", "p90", "max", "none")


@dataclass
class PointDrop:
    """One row's drop share (:data:`DROP_SHARES`, in %), each a cell over the row's seeds."""

    label: str
    cells: dict[str, Cell]


@dataclass
class LossTerm:
    """One named loss of a row (``training.curve``'s keys): its share of the summed loss in %, over the
    whole run (``run``: the term's mean over the curve's chunks over the loss's) and in the chunk where it
    was largest (``largest``), each a cell over the row's seeds."""

    label: str
    term: str
    run: Cell
    largest: Cell


@dataclass
class Shift:
    """Where one row's target IoU moved most against the baseline (module docstring): that class's
    :data:`RATES` for the row and for the baseline, over the seeds both have."""

    label: str
    cls: str
    row: dict[str, Cell]
    base: dict[str, Cell]


#: The reference parts of the baseline's records shown in the reference block, with their row labels.
REFERENCE_PARTS = (
    ("in_domain", "In-domain: {baseline} on the held-out source scans (clear)"),
    ("clear_target", "Clear target: {baseline} on the same STF-like streets before the weather"),
)


@dataclass
class Table:
    name: str
    title: str
    columns: tuple[str, ...]
    headers: tuple[str, ...]
    lines: list[Line]
    study: Study
    preset: str
    protocol: str
    paper: dict[str, Any] | None = None
    missing: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # left-out records, mixed environments: said under the table
    ordering: list[tuple[str, str, Difference]] = field(default_factory=list)  # (higher, lower, higher - lower)
    unordered: list[str] = field(default_factory=list)  # rows of the paper's ranking not compared (not run...)
    miou_column: bool = True  # False where the columns are mIoUs themselves (by weather)
    references: list[Line] = field(default_factory=list)  # reference block: no differences (module docstring)
    resilience: list[Resilience] = field(default_factory=list)
    drops: list[Line] = field(default_factory=list)  # weather table: each weather's drop from the clear target
    shifts: list[Shift] = field(default_factory=list)  # class tables: where each row's IoU moved most
    point_drops: list[PointDrop] = field(default_factory=list)  # class tables: what each dropping row removed
    loss_terms: list[LossTerm] = field(default_factory=list)  # class tables: each term's share of the loss

    @property
    def baseline(self) -> str:
        return self.study.baseline

    @property
    def source(self) -> str:
        return self.study.source

    @property
    def target(self) -> str:
        return self.study.target

    @property
    def seeds(self) -> tuple[int, ...]:
        return tuple(sorted({s for line in self.lines for s in line.miou.seeds}))


def _variant(row) -> str:
    from ..methods import get_method, method_params, variant_name  # the methods' defaults name the folder

    return variant_name(get_method(row.method), method_params(row.method, dict(row.sets)))


def _row_runs(row, study: Study, runs_dir: Path, preset: str, bad: list[str]) -> Runs | None:
    variant = _variant(row)
    records = {}
    for path in seed_records(variant_folder(runs_dir, row.source or study.source, study.target, preset, variant)):
        try:
            record = read_record(path)
        except StfbenchError as err:
            bad.append(str(err))
            continue
        if not study.common_seeds or int(record["config"]["seed"]) in study.seeds:
            records[int(record["config"]["seed"])] = record
    return Runs(row.label, variant, records) if records else None


def load_runs(
    study: Study, runs_dir: Path, preset: str, skip_unreadable: bool = False, offer_skip: bool = True
) -> tuple[list[Runs], list[str], list[str]]:
    """Every row's complete records under ``runs_dir``, the rows that have none, and the notes to state
    under the table (records left out, mixed environments). An unreadable record is an error naming it,
    unless ``skip_unreadable``; the error offers ``--skip-unreadable`` where the command has it
    (``offer_skip``)."""
    base = variant_folder(runs_dir, study.source, study.target, preset, "")
    found, missing, bad = [], [], []
    for row in study.rows:
        runs = _row_runs(row, study, runs_dir, preset, bad)
        (found.append(runs) if runs else missing.append(row.label))
    if bad and not skip_unreadable:
        raise StfbenchError(
            f"{len(bad)} run record(s) of study {study.name} cannot be read: " + "; ".join(bad[:5])
            + (f"; and {len(bad) - 5} more" if len(bad) > 5 else "")
            + ". Fix or remove them"
            + (", or pass --skip-unreadable to leave them out (they are then listed under the table)" if offer_skip
               else " (or remake them: the run again, with --force)")
        )  # fmt: skip
    _same_schedule(found, base)
    notes = [f"Left out, unreadable: {'; '.join(bad)}."] if bad else []
    return found, missing, notes + environment_notes(found) + cost_notes(found)


#: The environment fields that can change a run's numbers or say which code made it.
_ENVIRONMENT_KEYS = (
    "stfbench", "git_commit", "threads", "device", "torch", "numpy", "cpu_capability", "numpy_simd", "machine",
)  # fmt: skip


def environment_notes(runs: list[Runs]) -> list[str]:
    """One sentence naming every environment field whose value differs between the records, with the
    number of runs per value (commits shortened to 7 characters); none when all agree."""
    parts = []
    for key in _ENVIRONMENT_KEYS:
        counts: dict[str, int] = {}
        for r in runs:
            for record in r.records.values():
                value = str(record["environment"].get(key))
                value = value[:7] + ("+dirty" if value.endswith("+dirty") else "") if key == "git_commit" else value
                counts[value] = counts.get(value, 0) + 1
        if len(counts) > 1:
            parts.append(f"{key} " + ", ".join(f"{v} ({n} runs)" for v, n in sorted(counts.items())))
    return [f"Records made in different environments: {'; '.join(parts)}."] if parts else []


def cost_notes(runs: list[Runs]) -> list[str]:
    """One sentence: how long the table's runs took in all, by their records' clocks."""
    records = [record for r in runs for record in r.records.values()]
    parts = [(record, run_parts(record)) for record in records]
    costs = [c for _, c in parts if c is not None]
    if not costs:
        return []
    seconds = [c.fixed + c.train for c in costs]
    one = all(r["config"].get("threads", 1) == 1 and r["config"].get("device", "cpu") == "cpu"
              and r["config"].get("world_size", 1) == 1 for r in records)  # fmt: skip
    each = "one CPU thread each; " if one else ""
    text = (f"Cost by the records' clocks: {len(seconds)} runs, {sum(seconds) / 3600:.1f} h in all ({each}median "
            f"{median(seconds) / 60:.1f} min a run, longest {max(seconds) / 60:.1f})")  # fmt: skip
    scaled = sum(c.scaled for c in costs)
    if scaled:
        text += (f"; {scaled} resumed from a checkpoint that kept no time, counted at their own rate over the "
                 "whole schedule")  # fmt: skip
    if len(costs) < len(records):
        text += f"; {len(records) - len(costs)} whose records cannot say are left out"
    timed = [r["timing"] for r, c in parts if c is not None and is_number(r["timing"].get("train_cpu_s"))
             and r["timing"]["train_s"] > 0]  # fmt: skip
    if one and timed:  # a one-thread run with a core to itself spends its wall seconds: the share says it had
        share = sum(t["train_cpu_s"] for t in timed) / sum(t["train_s"] for t in timed)
        text += (f"; training had {100 * share:.0f} % of a core (CPU over wall seconds of the "
                 f"{len(timed)} run{'s' * (len(timed) != 1)} that recorded it)")  # fmt: skip
    return [text + "."]


def load_references(study: Study, runs_dir: Path, preset: str, rows: list[Runs]) -> tuple[list[Runs], list[str]]:
    """The study's reference rows that have records (each on the study's schedule and target, trained on
    its own source), and the labels of those that have none. Unreadable records are an error."""
    found, missing, bad = [], [], []
    for row in study.references:
        runs = _row_runs(row, study, runs_dir, preset, bad)
        (found.append(runs) if runs else missing.append(row.label))
    if bad:
        raise StfbenchError(f"reference record(s) of study {study.name} cannot be read: " + "; ".join(bad[:5]))
    if found:
        _same_schedule([*rows, *found], variant_folder(runs_dir, study.source, study.target, preset, ""), source=False)
    return found, missing


def _same_schedule(runs: list[Runs], where: Path, source: bool = True) -> None:
    """Refuse records of different schedules, backbones or data (``source=False``: the source's data may
    differ, as a reference row's does)."""
    keys = {}
    for r in runs:
        for seed, record in r.records.items():
            cfg = record["config"]
            data = cfg["data"] if source else {k: v for k, v in cfg["data"].items() if k != "source"}
            keys[(r.variant, seed)] = json.dumps([cfg["schedule"], data, cfg["backbone"]], sort_keys=True)
    if len(set(keys.values())) > 1:
        first = next(iter(keys.values()))
        odd = sorted(f"{v} seed {s}" for (v, s), k in keys.items() if k != first)
        raise StfbenchError(
            f"{where}: records with different schedules or data cannot share a table ({', '.join(odd)}); "
            "rerun them with the same preset"
        )


def build(
    name: str,
    runs_dir: Path = Path("results/runs"),
    preset: str = "cpu",
    protocol: str = "semantickitti",
    reps: int = 2000,
    skip_unreadable: bool = False,
    real: Collection[str] = (),
) -> list[Table]:
    """The tables ``stfbench table NAME`` prints: compare, weather, ablation (two tables), synlidar or bridge,
    of the runs on the real datasets ``real`` where their studies read their synthetic twins
    (:meth:`~stfbench.studies.Study.on`)."""
    kind = TABLES.get(name)
    tables = []
    for study_name in kind.studies:
        study = STUDIES[study_name].on(real)
        study_preset = study.preset(preset)
        runs, missing, notes = load_runs(study, runs_dir, study_preset, skip_unreadable)
        if not runs and study_name != kind.studies[0]:
            continue  # a companion table (Table I under plain CE) not run yet: the main table still stands
        if not runs:
            raise StfbenchError(
                f"no complete records for study {study.name} under {runs_dir} (preset {preset}, "
                f"{study.source} -> {study.target}); run `stfbench study {kind.name} --preset {preset}"
                f"{data_flags(real)} --runs {runs_dir}` first"
            )
        base = next((r for r in runs if r.label == study.baseline), None)
        refs, refs_missing = load_references(study, runs_dir, study_preset, runs)
        if refs_missing:
            notes.append(f"Reference rows not run yet: {', '.join(refs_missing)}.")
        notes += seeds_notes(runs, base)
        if kind.by_weather:
            name = kind.name if study_name == kind.studies[0] else f"{kind.name}_{study_name}"  # weather_plain_ce
            tables.append(_weather_table(name, study, runs, base, refs, missing, notes, study_preset, protocol, reps))
            continue
        lines = []
        for r in runs:
            diff = paired_difference(r, base, ALL, protocol, reps) if _paired(r, base) else None
            lines.append(_class_line(r.label, r, study, protocol, diff=diff))
        references = [_class_line(label.format(baseline=base.label), base, study, protocol, part)
                      for part, label in REFERENCE_PARTS if base is not None and base.has(ALL, part)]  # fmt: skip
        references += [_class_line(r.label, r, study, protocol) for r in refs]
        if base is not None and base.has(ALL, "in_domain") and len(study.columns) == len(CLASS_NAMES):
            notes.append(learned_classes(base))
        headers = tuple(_SHORT[c] for c in study.columns)
        by_label = {r.label: r for r in runs}
        own = {row.label for row in study.rows}
        ranked, unordered = [], []  # the paper's ranking of the study's rows, best first: those compared, those not
        for label in (label for label in study.ordering if label in own):
            r = by_label.get(label)
            (ranked if r is not None and (not ranked or _paired(by_label[ranked[-1]], r)) else unordered).append(label)
        ordering = [(hi, lo, paired_difference(by_label[hi], by_label[lo], ALL, protocol, reps))
                    for hi, lo in pairwise(ranked)]  # fmt: skip
        paper = _paper(study)
        if study.paper is not None and paper is None:  # a damaged install
            notes.append(f"The paper's rows are not shown: {PAPER_DIR / study.paper}.json was not found.")
        tables.append(Table(study.name, study.title, study.columns, headers, lines, study, study_preset, protocol,
                            paper=paper, missing=missing, notes=notes, ordering=ordering, unordered=unordered,
                            references=references, resilience=_resilience(runs, base, protocol, reps),
                            shifts=shifts(runs, base, protocol), point_drops=point_drops(runs),
                            loss_terms=loss_terms(runs)))  # fmt: skip
    return tables


def _paired(r: Runs, base: Runs | None) -> bool:
    """Whether ``r`` gets a difference against ``base``: another row, with a seed in common."""
    return base is not None and r is not base and bool(set(r.seeds) & set(base.seeds))


def seeds_notes(runs: list[Runs], base: Runs | None) -> list[str]:
    """Where a row's seeds are not the baseline's, its cells and its Δ cover different seeds (a Δ pairs
    the seeds both have): one note naming those rows and the seeds of their Δ; none when all agree."""
    if base is None:
        return []
    odd = [r for r in runs if r is not base and set(r.seeds) != set(base.seeds)]
    if not odd:
        return []

    def seeds(values) -> str:
        return ", ".join(map(str, sorted(values)))

    groups: dict[str, list[str]] = {}
    for r in odd:
        common = set(r.seeds) & set(base.seeds)
        own = "" if common == set(r.seeds) else f", its cells over {seeds(r.seeds)}"
        groups.setdefault(f"over {seeds(common)}{own}" if common else "none (no seed in common)", []).append(r.label)
    said = "; ".join(f"{how}: {', '.join(labels)}" for how, labels in groups.items())
    return [
        f"Each Δ pairs a row with {base.label} over the seeds both have ({base.label}'s cells: seeds "
        f"{seeds(base.seeds)}). Δ {said}."
    ]


def learned_classes(base: Runs) -> str:
    """How many of the 19 classes the baseline learned in-domain, seed by seed: issue #12's floor for the
    study's recipe is every class above 0 IoU and 16 or more above 1 % (the reference row's means alone
    could hide a seed that missed a class). Counted under the ``semantickitti`` protocol whatever the
    table's, where a class absent from the scans scores 0 (``pointdr`` would score it 1, learned)."""
    iou = base.class_iou(ALL, "semantickitti", "in_domain")
    above = [[sum(iou[c].values[k] > floor for c in CLASS_NAMES) for k in range(len(base.seeds))] for floor in (0, 1)]
    seeds = ", ".join(map(str, base.seeds))
    return (f"Classes {base.label} learned in-domain (of {len(CLASS_NAMES)}; seeds {seeds}): above 0 IoU "
            f"{', '.join(map(str, above[0]))}; above 1 % {', '.join(map(str, above[1]))}.")  # fmt: skip


def _class_line(label: str, r: Runs, study: Study, protocol: str, part: str = "target", diff=None) -> Line:
    iou = r.class_iou(ALL, protocol, part)
    return Line(label, r.variant, {c: iou[c] for c in study.columns}, r.miou(ALL, protocol, part), diff)


def class_rates(r: Runs, seeds: tuple[int, ...], protocol: str) -> dict[str, np.ndarray]:
    """Per seed of ``seeds`` and class (``(S, C)`` arrays): the target's :data:`RATES`, each from the seed's
    summed confusion matrix (NaN where undefined: a class never predicted has no precision)."""
    out: dict[str, list[np.ndarray]] = {k: [] for k in RATES}
    for s in seeds:
        counts = iou_counts(r.matrices(s).sum(0))
        precision, recall = precision_recall_of_counts(counts)
        _, truth, predicted = counts.astype(np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            labelled = np.where(truth > 0, predicted / truth, math.nan)
        iou = class_iou_of_counts(counts, protocol)
        for k, v in zip(RATES, (100 * iou, 100 * precision, 100 * recall, labelled), strict=True):
            out[k].append(v)
    return {k: np.stack(v) for k, v in out.items()}


def shifts(runs: list[Runs], base: Runs | None, protocol: str) -> list[Shift]:
    """The shift block (module docstring): one :class:`Shift` per row paired with ``base``."""
    out = []
    for r in runs:
        if not _paired(r, base) or not (r.has(ALL) and base.has(ALL)):
            continue
        seeds = tuple(sorted(set(r.seeds) & set(base.seeds)))
        mine, theirs = class_rates(r, seeds, protocol), class_rates(base, seeds, protocol)
        # NaN where a protocol leaves the class out of some seed (mmdet3d: neither true nor predicted there),
        # so the class chosen has an IoU in every seed both have, and its change is always a number
        moved = np.abs((mine["iou"] - theirs["iou"]).mean(0))
        if np.isnan(moved).all():
            continue
        c = int(np.nanargmax(moved))

        def cells(rates: dict[str, np.ndarray], c=c, seeds=seeds) -> dict[str, Cell]:
            return {k: Cell(tuple(float(x) for x in v[:, c]), seeds) for k, v in rates.items()}

        out.append(Shift(r.label, CLASS_NAMES[c], cells(mine), cells(theirs)))
    return out


def point_drops(runs: list[Runs]) -> list[PointDrop]:
    """The point-drop block (module docstring): one :class:`PointDrop` per row whose records all logged
    ``drop_share`` (:func:`stfbench.records.step_statistics`: the share of the scan's points removed, at
    every step). A row that drops nothing logs none and is not listed; nor is one whose records predate
    the statistic."""
    out = []
    for r in runs:
        logged = [((r.records[s].get("training") or {}).get("stats") or {}).get("drop_share") for s in r.seeds]
        if any(x is None for x in logged):
            continue
        per_seed = {k: [100 * float(x[k]) for x in logged] for k in DROP_SHARES if k != "none"}
        per_seed["none"] = [100 * float(np.mean(np.asarray(x["values"]) == 0)) for x in logged]
        out.append(PointDrop(r.label, {k: Cell(tuple(per_seed[k]), r.seeds) for k in DROP_SHARES}))
    return out


def loss_terms(runs: list[Runs]) -> list[LossTerm]:
    """The loss-terms block (module docstring): one :class:`LossTerm` per term of each row whose records'
    curves (``training.curve``: per chunk of steps, each named loss's mean and their sum ``loss``, which
    the engine minimises) have two or more terms, the same in every seed; none for a row of one loss."""
    out = []
    for r in runs:
        curves = [(r.records[s].get("training") or {}).get("curve") or [] for s in r.seeds]
        terms = [tuple(k for k in curve[0] if k not in ("iteration", "loss")) if curve else () for curve in curves]
        if len(terms[0]) < 2 or any(t != terms[0] for t in terms):
            continue
        for term in terms[0]:
            run, largest = [], []
            for curve in curves:
                part, total = (np.array([chunk[k] for chunk in curve], np.float64) for k in (term, "loss"))
                run.append(100 * float(part.mean() / total.mean()))
                largest.append(100 * float(np.max(part / total)))
            out.append(LossTerm(r.label, term, Cell(tuple(run), r.seeds), Cell(tuple(largest), r.seeds)))
    return out


def _resilience(runs: list[Runs], base: Runs | None, protocol: str, reps: int) -> list[Resilience]:
    """The resilience block (module docstring); empty where no record has the in-domain part."""
    if not any(r.has(ALL, "in_domain") for r in runs):
        return []
    out = []
    for r in runs:
        paired = _paired(r, base)

        def diff(reference: str, r=r, paired=paired) -> Difference | None:
            if not paired or not (r.has(ALL, reference) and base.has(ALL, reference)):
                return None
            return paired_resilience_difference(r, base, reference, protocol, reps)

        out.append(Resilience(
            r.label, r.miou(ALL, protocol, "in_domain"), r.miou(ALL, protocol, "clear_target"), r.miou(ALL, protocol),
            resilience(r, "in_domain", protocol), resilience(r, "clear_target", protocol),
            diff("in_domain"), diff("clear_target"),
        ))  # fmt: skip
    return out


def _weather_table(name, study, runs, base, refs, missing, notes, preset, protocol, reps) -> Table:
    columns = (*WEATHERS, ALL)
    lines, drops = [], []
    for r in runs:
        cells = {w: r.miou(w, protocol) for w in columns}
        marks = {w: paired_difference(r, base, w, protocol, reps) for w in columns} if _paired(r, base) else {}
        lines.append(Line(r.label, r.variant, cells, cells[ALL], marks.get(ALL), marks))
        drop = {w: weather_drop(r, w, protocol, reps) for w in columns}
        if drop[ALL][0].n:  # the run has a clear target (a weather without scans shows none)
            drop_marks = {w: d for w, (_, d) in drop.items() if d is not None}
            drops.append(Line(r.label, r.variant, {w: c for w, (c, _) in drop.items()}, drop[ALL][0], None, drop_marks))
    references = [Line(r.label, r.variant, {w: r.miou(w, protocol) for w in columns}, r.miou(ALL, protocol), None)
                  for r in refs]  # fmt: skip
    title = "mIoU by weather: " + study.title.split(" (")[0]
    headers = tuple(WEATHER_LABELS.get(w, w) for w in columns)
    return Table(name, title, columns, headers, lines, study, preset, protocol, missing=missing, notes=notes,
                 miou_column=False, references=references, drops=drops)  # fmt: skip


def _paper(study: Study) -> dict[str, Any] | None:
    path = None if study.paper is None else PAPER_DIR / f"{study.paper}.json"
    return json.loads(path.read_text()) if path is not None and path.exists() else None


def paper_notes(paper: dict[str, Any]) -> list[str]:
    """Published rows whose per-class IoUs do not average to the stated mIoU (all 19 classes only)."""
    if len(paper["columns"]) != len(CLASS_NAMES):
        return []
    notes = []
    for row in paper["rows"]:
        mean = sum(row["iou"].values()) / len(row["iou"])
        if abs(mean - row["miou"]) > 0.1:
            notes.append(f"{row['label']}: the per-class IoUs average {mean:.2f}, the paper states {row['miou']:.1f}")
    return notes
