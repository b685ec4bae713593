"""The robustness table (``stfbench table robustness``): one row per method of the ``compare`` study, a
column per corruption, mCE and mRR (:mod:`stfbench.robustness` gives the formulas), mean ± sample sd over
seeds, with the paired differences of mCE and mRR against the baseline (``Source-only``) and their
hierarchical bootstrap intervals (seeds, then scans), in Markdown, LaTeX, CSV and JSON.

Three blocks: corruption errors ``CE_i`` with mCE and mRR (the Robo3D summary); each corruption's mIoU
(mean of its severities) beside the clean mIoU; resilience rates ``RR_i``. The JSON also holds every
corruption and severity's mIoU cell.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import StfbenchError
from ..stats import Cell, Difference
from ..studies import NAMES, STUDIES, Study
from .render import _nulls, _pm, _tex_block, seeds_text

NAME = "robustness"
LABELS = {"fog": "Fog", "wet_ground": "Wet ground", "snow": "Snow", "motion_blur": "Motion blur",
          "beam_missing": "Beam missing", "crosstalk": "Crosstalk", "incomplete_echo": "Incomplete echo",
          "cross_sensor": "Cross-sensor"}  # fmt: skip


@dataclass
class RobustLine:
    label: str
    variant: str
    clean: Cell  # clean mIoU, %
    ce: dict[str, Cell]  # CE_i, %
    mce: Cell
    mce_diff: Difference | None  # mCE - the baseline's (lower is better); None for the baseline
    rr: dict[str, Cell]  # RR_i, %
    mrr: Cell
    mrr_diff: Difference | None
    miou: dict[str, Cell]  # each corruption's mIoU, mean over its severities, %
    levels: dict[tuple[str, str], Cell]  # (corruption, severity) -> mIoU, %
    target: Cell = field(default_factory=lambda: Cell((), ()))  # the run records' STF-like target mIoU, same seeds


@dataclass
class RobustnessTable:
    title: str
    preset: str
    tree: dict[str, Any]  # name, digest, source, seed, number of scans
    baseline: str
    corruptions: list[str]
    severities: list[str]
    lines: list[RobustLine]
    missing: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    target: str = "STF-like"  # how the study's target is named (studies.NAMES): the target mIoU column's

    @property
    def seeds(self) -> tuple[int, ...]:
        return tuple(sorted({s for line in self.lines for s in line.mce.seeds}))

    @property
    def seeds_text(self) -> str:
        """``0, 1, 2`` or, where rows have different seeds, which rows have which."""
        return seeds_text([(ln.label, ln.mce.seeds) for ln in self.lines])


def _cell(values: dict[int, float]) -> Cell:
    seeds = sorted(values)
    return Cell(tuple(100 * float(values[k]) for k in seeds), tuple(seeds))


def row_label(study: Study, name: str) -> str:
    """The label of ``study``'s row named ``name`` (its method, variant or label); an error naming the
    rows where there is none."""
    from .build import _variant

    named = [r.label for r in study.rows if name in (r.method, r.label, _variant(r))]
    if not named:
        raise StfbenchError(f"--baseline {name}: not a row of the {study.name} study (its methods: "
                            f"{', '.join(r.method for r in study.rows)})")  # fmt: skip
    return named[0]


def build(
    robustness_dir: Path = Path("results/robustness"), preset: str = "cpu", tree: str = "synthetic-kitti-c",
    protocol: str = "semantickitti", study: Study | None = None, seeds: Sequence[int] | None = None,
    runs_dir: Path | None = None, baseline: str | None = None,
) -> RobustnessTable:  # fmt: skip
    """The robustness table of the ``compare`` study's rows from the records under
    ``robustness_dir/tree/preset``, over ``seeds`` (default: every seed the baseline has). Every cell of a
    row uses the same seeds, those the baseline also has (CE needs its run of the same seed); a method's
    seeds left out for want of the baseline's are named under the table. With ``runs_dir`` (the run
    records) each row also shows its STF-like target mIoU over the same seeds, and a note under the table
    gives the rank correlation between mCE and that mIoU: where the two benchmarks agree. An error names
    the folder where the baseline has no record. ``baseline`` is the row CE is measured against (its
    method name, variant or label; default the study's baseline, Source-only), as Robo3D's is one named
    model."""
    from .. import robustness as rb
    from .build import _variant

    study = study or STUDIES["compare"]
    if baseline is not None:
        study = replace(study, baseline=row_label(study, baseline))
    folder = Path(robustness_dir) / tree / preset
    wanted = None if seeds is None else set(seeds)
    rows, missing = [], []
    for row in study.rows:
        records = {k: r for k, r in rb.load_robustness(folder / _variant(row)).items() if wanted is None or k in wanted}
        (rows.append((row.label, _variant(row), records)) if records else missing.append(row.label))
    base = next((r for r in rows if r[0] == study.baseline), None)
    if base is None:
        which = "" if wanted is None else f" for seeds {', '.join(map(str, sorted(wanted)))}"
        raise StfbenchError(f"no robustness records of the baseline {study.baseline} under {folder}{which}: run "
                            f"`stfbench robustness --preset {preset}` (or `nox -s robustness`) first")  # fmt: skip
    notes = []
    for label, _, recs in rows:
        unpaired = sorted(set(recs) - set(base[2]))
        if unpaired:
            notes.append(f"{label}: seed(s) {', '.join(map(str, unpaired))} left out ({study.baseline} has no "
                         "record of them).")  # fmt: skip
            for k in unpaired:
                del recs[k]
    rows = [r for r in rows if r[2]]
    digests = {(label, k): r["tree"]["digest"] for label, _, recs in rows for k, r in recs.items()}
    first = base[2][min(base[2])]
    if len(set(digests.values())) > 1:
        odd = sorted(f"{label} seed {k}" for (label, k), d in digests.items() if d != first["tree"]["digest"])
        raise StfbenchError(f"{folder}: records of different corrupted trees cannot share a table ({', '.join(odd)}); "
                            "evaluate them again with `stfbench robustness --force`")  # fmt: skip
    corruptions = list(first["levels"])
    severities = list(first["levels"][corruptions[0]])
    lines = []
    for label, variant, recs in rows:
        ce = {k: rb.corruption_errors(r, base[2][k], protocol) for k, r in recs.items()}
        rr = {k: rb.resilience_rates(r, protocol) for k, r in recs.items()}
        mce = _cell({k: rb.mce(r, base[2][k], protocol) for k, r in recs.items()})
        mrr = _cell({k: rb.mrr(r, protocol) for k, r in recs.items()})
        level = {k: {(c, s): rb.level_miou(r, c, s, protocol) for c in corruptions for s in severities}
                 for k, r in recs.items()}  # fmt: skip
        is_base = label == study.baseline
        mce_diff, mrr_diff = (None, None) if is_base else rb.paired_differences(recs, base[2], protocol)
        lines.append(RobustLine(
            label, variant, _cell({k: rb.level_miou(r, protocol=protocol) for k, r in recs.items()}),
            {c: _cell({k: v[c] for k, v in ce.items()}) for c in corruptions}, mce,
            mce_diff,
            {c: _cell({k: v[c] for k, v in rr.items()}) for c in corruptions}, mrr,
            mrr_diff,
            {c: _cell({k: float(np.mean([v[c, s] for s in severities])) for k, v in level.items()})
             for c in corruptions},
            {(c, s): _cell({k: v[c, s] for k, v in level.items()}) for c in corruptions for s in severities},
        ))  # fmt: skip
    if runs_dir is not None:
        scored = {variant: {k: r["run_hash"] for k, r in recs.items()} for _, variant, recs in rows}
        notes += _agreement(lines, scored, study, Path(runs_dir), preset, protocol)
    info = {"name": tree, "digest": first["tree"]["digest"], "source": first["tree"].get("source"),
            "seed": first["tree"].get("seed"), "scans": len(first["tree"].get("scans", []))}  # fmt: skip
    title = f"Robustness to Robo3D's corruptions: {study.title.split(' (')[0]} models on {tree}"
    return RobustnessTable(title, preset, info, study.baseline, corruptions, severities, lines, missing, notes,
                           NAMES.get(study.target, study.target))  # fmt: skip


def _agreement(
    lines: list[RobustLine], scored: dict[str, dict[int, str]], study: Study, runs_dir: Path, preset: str,
    protocol: str,
) -> list[str]:  # fmt: skip
    """Fill each line's STF-like target mIoU from its run records (its own seeds), where they are the very
    runs its robustness records scored (``scored``: variant -> seed -> run hash; a run record of another
    configuration, from another study or an older rerun, is not paired), and say how the rankings by mCE
    and by that mIoU agree (Spearman's rho over the rows that have both)."""
    from scipy.stats import spearmanr

    from ..metrics import ALL
    from ..stats import Runs
    from .build import load_runs

    runs = {r.variant: r for r in load_runs(study, runs_dir, preset, offer_skip=False)[0]}
    unpaired = []
    for ln in lines:
        r = runs.get(ln.variant)
        if r is None or not all(k in r.records for k in ln.mce.seeds):
            continue
        if any(r.records[k]["config_hash"] != scored[ln.variant][k] for k in ln.mce.seeds):
            unpaired.append(ln.label)
            continue
        ln.target = Runs(ln.label, ln.variant, {k: r.records[k] for k in ln.mce.seeds}).miou(ALL, protocol)
    notes = [f"No target mIoU for {', '.join(unpaired)}: the run records under {runs_dir} are not the runs these "
             "robustness records scored (another configuration)."] if unpaired else []  # fmt: skip
    both = [ln for ln in lines if ln.target.n]
    if len(both) < 3:
        return notes
    mce, target = [ln.mce.mean for ln in both], [ln.target.mean for ln in both]
    name = NAMES.get(study.target, study.target)
    head = f"Agreement with the {name} table ({len(both)} methods, the same seeds): Spearman's rho"
    if len(set(mce)) < 2 or len(set(target)) < 2:
        return [*notes, f"{head} between mCE and {name} target mIoU is undefined: every method ties on one of them."]
    rho = float(spearmanr(mce, target).statistic)
    return [*notes, f"{head} between mCE and {name} target mIoU = {rho:+.2f} (−1: the lower a method's corruption "
            "error, the higher its target mIoU, always; 0: the two rankings are unrelated)."]  # fmt: skip


# -- rendering ---------------------------------------------------------------------------------------


def _diff(d: Difference | None, lower_is_better: bool = False) -> list[str]:
    if d is None:
        return ["baseline", ""]
    if math.isnan(d.low):
        return [f"{d.mean:+.1f}" if not math.isnan(d.mean) else "-", ""]
    better = d.high < 0 if lower_is_better else d.low > 0
    mark = (" ▲" if better else " ▼") if d.significant else ""
    return [f"{d.mean:+.1f} [{d.low:+.1f}, {d.high:+.1f}]{mark}", f"{d.p_improvement:.2f}"]


def caption(t: RobustnessTable) -> str:
    return (
        f"{t.title}. Preset `{t.preset}`, seeds {t.seeds_text} "
        "(mean ± sample sd over seeds), "
        f"{t.tree['scans']} held-out source scans of {t.tree['source']} corrupted at {', '.join(t.severities)} "
        f"(tree seed {t.tree['seed']}, digest {t.tree['digest']}). CE_i = Σ_l (1 − mIoU_l) / Σ_l (1 − mIoU_l of "
        f"{t.baseline}, same seed), mCE its mean over corruptions (lower is better; {t.baseline} is 100); "
        "RR_i = mean_l mIoU_l / clean mIoU, mRR its mean (higher is better); in %. Δ: paired difference "
        f"against {t.baseline} with its 95 % hierarchical paired bootstrap interval (seeds, then scans, the same "
        "scans at every level); ▲ better / ▼ worse only where it excludes 0"
    )


MIOU_NOTE = ("mIoU per corruption (mean of its severities) beside the clean mIoU and, from the run records, the "
             "{target} target mIoU of the same seeds, in % (mean ± sd over seeds)")  # fmt: skip
RR_NOTE = "Resilience rate RR_i per corruption and mRR, in % (mean ± sd over seeds)"


def blocks(t: RobustnessTable) -> list[tuple[str, list[str], list[list[str]]]]:
    """The three blocks as ``(caption, header, rows)`` of text cells, shared by Markdown and LaTeX."""
    names = [LABELS.get(c, c) for c in t.corruptions]
    head = ["method", "clean mIoU", *[f"CE {n}" for n in names], "mCE", f"Δ mCE vs {t.baseline} [95% CI]",
            "P(better)", "mRR", f"Δ mRR vs {t.baseline} [95% CI]", "P(better)"]  # fmt: skip
    rows = [[ln.label, _pm(ln.clean), *[_pm(ln.ce[c]) for c in t.corruptions], _pm(ln.mce),
             *_diff(ln.mce_diff, True), _pm(ln.mrr), *_diff(ln.mrr_diff)] for ln in t.lines]  # fmt: skip
    miou = [[ln.label, _pm(ln.clean), *[_pm(ln.miou[c]) for c in t.corruptions], _pm(ln.target)] for ln in t.lines]
    rr = [[ln.label, *[_pm(ln.rr[c]) for c in t.corruptions], _pm(ln.mrr)] for ln in t.lines]
    return [(caption(t), head, rows), (MIOU_NOTE.format(target=t.target), ["method", "clean", *names,
            f"{t.target} target"], miou),
            (RR_NOTE, ["method", *names, "mRR"], rr)]  # fmt: skip


def markdown(t: RobustnessTable) -> str:
    from tabulate import tabulate

    out = []
    for k, (text, head, rows) in enumerate(blocks(t)):
        out.append(f"**{text}**\n" if k == 0 else f"\n*{text}*\n")
        out.append(tabulate(rows, headers=head, tablefmt="github", disable_numparse=True))
        if k == 0:
            if t.missing:
                out.append(f"\nNot evaluated yet: {', '.join(t.missing)}.")
            out += [f"\n{note}" for note in t.notes]
    return "\n".join(out).rstrip() + "\n"


def latex(t: RobustnessTable) -> str:
    return "\n\n".join(_tex_block(text, head, rows) for text, head, rows in blocks(t)) + "\n"


def _c(cell: Cell) -> dict[str, Any]:
    return {"mean": None if not cell.n else cell.mean, "sd": None if cell.n < 2 else cell.sd,
            "per_seed": list(cell.values), "seeds": list(cell.seeds)}  # fmt: skip


def _d(d: Difference | None) -> dict[str, Any] | None:
    if d is None:
        return None
    num = lambda x: None if math.isnan(x) else x  # noqa: E731
    return {"mean": num(d.mean), "ci_low": num(d.low), "ci_high": num(d.high), "p_improvement": num(d.p_improvement),
            "seeds": list(d.seeds), "interval": "hierarchical paired bootstrap, 95 %"}  # fmt: skip


def as_json(t: RobustnessTable) -> dict[str, Any]:
    return {
        "table": NAME, "title": t.title, "caption": caption(t), "preset": t.preset, "tree": t.tree,
        "baseline": t.baseline, "corruptions": t.corruptions, "severities": t.severities, "unit": "percent",
        "rows": [{"method": ln.label, "variant": ln.variant, "clean_miou": _c(ln.clean),
                  "ce": {c: _c(v) for c, v in ln.ce.items()}, "mce": _c(ln.mce), "mce_diff": _d(ln.mce_diff),
                  "rr": {c: _c(v) for c, v in ln.rr.items()}, "mrr": _c(ln.mrr), "mrr_diff": _d(ln.mrr_diff),
                  "miou": {c: _c(v) for c, v in ln.miou.items()}, "stf_target_miou": _c(ln.target),
                  "levels": {c: {s: _c(ln.levels[c, s]) for s in t.severities} for c in t.corruptions}}
                 for ln in t.lines],
        "missing": t.missing, "notes": t.notes,
    }  # fmt: skip


def csv_text(t: RobustnessTable) -> str:
    """Long form: one line per method, block and column (``ce``, ``rr``, ``miou``, ``level``, ``summary``)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["table", "block", "method", "variant", "column", "severity", "mean", "sd", "n", "per_seed", "seeds",
                "diff", "ci_low", "ci_high", "p_improvement"])  # fmt: skip
    num = lambda x: "" if math.isnan(x) else f"{x:.4f}"  # noqa: E731

    def row(block, ln, column, cell, severity="", d=None):
        diff = ["", "", "", ""] if d is None else [num(d.mean), num(d.low), num(d.high), num(d.p_improvement)]
        w.writerow([NAME, block, ln.label, ln.variant, column, severity, num(cell.mean), num(cell.sd), cell.n,
                    ";".join(f"{x:.4f}" for x in cell.values), ";".join(map(str, cell.seeds)), *diff])  # fmt: skip

    for ln in t.lines:
        row("summary", ln, "clean_miou", ln.clean)
        row("summary", ln, "mce", ln.mce, d=ln.mce_diff)
        row("summary", ln, "mrr", ln.mrr, d=ln.mrr_diff)
        row("summary", ln, "stf_target_miou", ln.target)
        for c in t.corruptions:
            row("ce", ln, c, ln.ce[c])
            row("rr", ln, c, ln.rr[c])
            row("miou", ln, c, ln.miou[c])
            for s in t.severities:
                row("level", ln, c, ln.levels[c, s], s)
    return buf.getvalue()


def render(t: RobustnessTable, fmt: str) -> str:
    from .render import FORMATS

    if fmt not in FORMATS:
        raise StfbenchError(f"--format {fmt!r}: expected one of {', '.join(FORMATS)}")
    if fmt == "json":
        return json.dumps(_nulls(as_json(t)), indent=1, ensure_ascii=False, allow_nan=False) + "\n"
    return {"markdown": markdown, "latex": latex, "csv": csv_text}[fmt](t)


def write_all(t: RobustnessTable, out_dir: Path) -> list[Path]:
    """``out_dir/robustness.{md,tex,csv,json}``, each written atomically."""
    from .render import write_all as write

    return write(NAME, t, out_dir, render)
