"""Tables in the paper's layouts, built from run records, in Markdown, LaTeX (booktabs), CSV and JSON.

A table has two blocks that are never mixed. *Measured*: one row per study row, each cell the mean
and sample standard deviation over seeds (:mod:`stfbench.stats`), then the paired difference in mIoU
against the study's baseline with its 95 % hierarchical-bootstrap interval and P(improvement); a
difference (and, in the weather table, a weather's cell) is marked only where its interval excludes
zero. *Reported by the paper*: the published numbers of ``results/paper/tableN.json``, labelled as
such; where a published row's per-class IoUs do not average to its stated mIoU (by more than
rounding, 0.1), the table says so. The LaTeX output bolds the best and underlines the second-best
measured mean of each column, as the paper does.

Every record of a table must share one schedule and one data fingerprint (the protocol's identical
schedules); a table over mixed records is refused. A record that cannot be read fails the table, naming
the file and why, unless ``skip_unreadable`` (then it is left out and listed under the table); records
made in different environments (stfbench version, commit, threads, device, torch, CPU kernels) are
stated under the table with how many runs each has.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path
from typing import Any

from .engine.records import read_record
from .errors import StfbenchError
from .formats import write_bytes_atomic
from .methods import get_method, method_params, variant_name
from .metrics import ALL
from .stats import Cell, Difference, Runs, paired_difference
from .studies import STUDIES, TABLES, Study
from .taxonomy import CLASS_NAMES, SHORT_NAMES, WEATHERS

FORMATS = ("markdown", "latex", "csv", "json")
PAPER_DIR = Path(__file__).resolve().parents[2] / "results" / "paper"
_SHORT = dict(zip(CLASS_NAMES, SHORT_NAMES, strict=True))
_WEATHER_HEAD = {"dense_fog": "dense fog", "light_fog": "light fog", "rain": "rain", "snow": "snow", ALL: "all"}


@dataclass
class Line:
    label: str
    variant: str
    cells: dict[str, Cell]  # column -> cell
    miou: Cell
    diff: Difference | None  # against the baseline; None for the baseline itself
    marks: dict[str, Difference] = field(default_factory=dict)  # per-column differences (weather table)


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
    return variant_name(get_method(row.method), method_params(row.method, dict(row.sets)))


def load_runs(
    study: Study, runs_dir: Path, preset: str, skip_unreadable: bool = False
) -> tuple[list[Runs], list[str], list[str]]:
    """Every row's complete records under ``runs_dir``, the rows that have none, and the notes to state
    under the table (records left out, mixed environments). An unreadable record is an error naming it,
    unless ``skip_unreadable``."""
    base = Path(runs_dir) / f"{study.source}-to-{study.target}" / preset
    found, missing, bad = [], [], []
    for row in study.rows:
        variant = _variant(row)
        records = {}
        for path in sorted((base / variant).glob("seed*.json")):
            try:
                record = read_record(path)
            except StfbenchError as err:
                bad.append(str(err))
                continue
            records[int(record["config"]["seed"])] = record
        (found.append(Runs(row.label, variant, records)) if records else missing.append(row.label))
    if bad and not skip_unreadable:
        raise StfbenchError(
            f"{len(bad)} run record(s) of study {study.name} cannot be read: " + "; ".join(bad[:5])
            + (f"; and {len(bad) - 5} more" if len(bad) > 5 else "")
            + ". Fix or remove them, or pass --skip-unreadable to leave them out (they are then listed under the table)"
        )  # fmt: skip
    _same_schedule(found, base)
    notes = [f"Left out, unreadable: {'; '.join(bad)}."] if bad else []
    return found, missing, notes + environment_notes(found)


#: The environment fields that can change a run's numbers or say which code made it.
_ENVIRONMENT_KEYS = ("stfbench", "git_commit", "threads", "device", "torch", "numpy", "cpu_capability", "machine")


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


def _same_schedule(runs: list[Runs], where: Path) -> None:
    keys = {}
    for r in runs:
        for seed, record in r.records.items():
            cfg = record["config"]
            keys[(r.variant, seed)] = json.dumps([cfg["schedule"], cfg["data"], cfg["backbone"]], sort_keys=True)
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
) -> list[Table]:
    """The tables ``stfbench table NAME`` prints: compare, weather, ablation (two tables) or synlidar."""
    if name not in TABLES:
        raise StfbenchError(f"unknown table {name!r}; valid: {', '.join(TABLES)}")
    tables = []
    for study_name in TABLES[name]:
        study = STUDIES[study_name]
        runs, missing, notes = load_runs(study, runs_dir, preset, skip_unreadable)
        if not runs:
            raise StfbenchError(
                f"no complete records for study {study.name} under {runs_dir} (preset {preset}); "
                f"run `nox -s {name}` or `stfbench study {study.name} --preset {preset}` first"
            )
        base = next((r for r in runs if r.label == study.baseline), None)
        if name == "weather":
            tables.append(_weather_table(study, runs, base, missing, notes, preset, protocol, reps))
            continue
        lines = []
        for r in runs:
            diff = None if base is None or r is base else paired_difference(r, base, ALL, protocol, reps)
            iou = r.class_iou(ALL, protocol)
            lines.append(Line(r.label, r.variant, {c: iou[c] for c in study.columns}, r.miou(ALL, protocol), diff))
        headers = tuple(_SHORT[c] for c in study.columns)
        by_label = {r.label: r for r in runs}
        pairs = pairwise(study.ordering)  # adjacent rows of the paper's ranking
        ordering = [(hi, lo, paired_difference(by_label[hi], by_label[lo], ALL, protocol, reps))
                    for hi, lo in pairs if hi in by_label and lo in by_label]  # fmt: skip
        tables.append(Table(study.name, study.title, study.columns, headers, lines, study, preset, protocol,
                            paper=_paper(study), missing=missing, notes=notes, ordering=ordering))  # fmt: skip
    return tables


def _weather_table(study, runs, base, missing, notes, preset, protocol, reps) -> Table:
    columns = (*WEATHERS, ALL)
    lines = []
    for r in runs:
        cells = {w: r.miou(w, protocol) for w in columns}
        marks = {} if base is None or r is base else {w: paired_difference(r, base, w, protocol, reps) for w in columns}
        lines.append(Line(r.label, r.variant, cells, cells[ALL], marks.get(ALL), marks))
    title = "mIoU by weather: " + study.title.split(" (")[0]
    headers = tuple(_WEATHER_HEAD[w] for w in columns)
    return Table("weather", title, columns, headers, lines, study, preset, protocol, missing=missing, notes=notes)


def _paper(study: Study) -> dict[str, Any] | None:
    path = PAPER_DIR / f"{study.paper}.json"
    return json.loads(path.read_text()) if path.exists() else None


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


# --- rendering ---


def _pm(cell: Cell) -> str:
    if not cell.n:
        return "-"
    return f"{cell.mean:.1f}" if math.isnan(cell.sd) else f"{cell.mean:.1f} ± {cell.sd:.1f}"


def _diff(d: Difference | None) -> tuple[str, str]:
    if d is None:
        return "baseline", ""
    if math.isnan(d.mean):
        return "-", ""
    mark = (" ▲" if d.low > 0 else " ▼") if d.significant else ""
    return f"{d.mean:+.2f} [{d.low:+.2f}, {d.high:+.2f}]{mark}", f"{d.p_improvement:.2f}"


def _seeds(t: Table) -> str:
    """``0, 1, 2, 3, 4`` or, where rows ran different seeds, which rows ran which."""
    groups: dict[tuple[int, ...], list[str]] = {}
    for line in t.lines:
        groups.setdefault(line.miou.seeds, []).append(line.label)
    if len(groups) == 1:
        return ", ".join(map(str, t.seeds))
    return "; ".join(f"{', '.join(labels)}: {', '.join(map(str, seeds))}" for seeds, labels in groups.items())


def _caption(t: Table) -> str:
    seeds = _seeds(t)
    return (
        f"{t.title}. Measured here: {t.source} -> {t.target}, preset `{t.preset}`, seeds {seeds} "
        f"(mean ± sample sd over seeds; no best-of-seeds), {t.protocol} protocol, IoU in %. "
        f"Δ: paired difference in mIoU against {t.baseline} with its 95 % hierarchical bootstrap "
        "interval (seeds, then target scans); ▲/▼ only where the interval excludes zero."
    )


def markdown(tables: list[Table]) -> str:
    from tabulate import tabulate

    out = []
    for t in tables:
        head = ["method", *t.headers, "mIoU"] if t.name != "weather" else ["method", *t.headers]
        head += [f"Δ mIoU vs {t.baseline} [95% CI]", "P(improvement)"]
        rows = []
        for line in t.lines:
            cells = [_pm(line.cells[c]) + _mark(line.marks.get(c)) for c in t.columns]
            rows.append([line.label, *cells, *([_pm(line.miou)] if t.name != "weather" else []), *_diff(line.diff)])
        out.append(f"**{_caption(t)}**\n")
        out.append(tabulate(rows, headers=head, tablefmt="github", disable_numparse=True))
        if t.missing:
            out.append(f"\nNot run yet: {', '.join(t.missing)}.")
        out += [f"\n{note}" for note in t.notes]
        if t.ordering:
            out.append("\n" + ordering_text(t))
        if t.paper:
            out.append("\n" + _paper_markdown(t))
        out.append("")
    return "\n".join(out).rstrip() + "\n"


def ordering_verdict(t: Table) -> str:
    """``reproduces`` (every adjacent pair of the paper's ranking higher, its interval above zero),
    ``same order, not resolved`` (means in the paper's order, some interval includes zero), or
    ``does not reproduce`` (some pair reversed in the means)."""
    if any(d.mean <= 0 for _, _, d in t.ordering):
        return "does not reproduce"
    return "reproduces" if all(d.low > 0 for _, _, d in t.ordering) else "same order, not resolved"


def ordering_text(t: Table) -> str:
    chain = " > ".join([t.ordering[0][0], *[lo for _, lo, _ in t.ordering]])
    pairs = "; ".join(f"{hi} − {lo}: {d.mean:+.2f} [{d.low:+.2f}, {d.high:+.2f}], P(>0) {d.p_improvement:.2f}"
                      for hi, lo, d in t.ordering)  # fmt: skip
    return (
        f"The paper's ordering {chain}: **{ordering_verdict(t)}** here (paired differences of adjacent "
        f"rows, 95 % bootstrap intervals: {pairs})."
    )


def _mark(d: Difference | None) -> str:
    return ("▲" if d.low > 0 else "▼") if d is not None and d.significant else ""


def _paper_markdown(t: Table) -> str:
    from tabulate import tabulate

    paper = t.paper
    head = ["method (reported by the paper)", *[_SHORT[c] for c in paper["columns"]], "mIoU"]
    rows = [[r["label"], *[f"{r['iou'][c]:.1f}" for c in paper["columns"]], f"{r['miou']:.1f}"] for r in paper["rows"]]
    text = (
        f"*Reported by the paper, not measured here* (Table {paper['table']}: {paper['caption']}; "
        f"`{paper['source']}`):\n\n" + tabulate(rows, headers=head, tablefmt="github", disable_numparse=True)
    )
    notes = paper_notes(paper)
    if notes:
        text += "\n\nPublished rows whose per-class IoUs do not average to their mIoU: " + "; ".join(notes) + "."
    return text


def latex(tables: list[Table]) -> str:
    out = []
    for t in tables:
        cols = list(t.columns) + ([] if t.name == "weather" else ["mIoU"])
        means = {c: [(line.miou if c == "mIoU" else line.cells[c]).mean for line in t.lines] for c in cols}
        rank = {c: sorted({round(v, 1) for v in vals if not math.isnan(v)}, reverse=True) for c, vals in means.items()}
        rank = {c: r if len(r) > 1 and r[0] > 0 else [] for c, r in rank.items()}  # no marks on a tie of all
        heads = " & ".join(
            [
                r"\textbf{Method}",
                *[_tex(h) for h in t.headers],
                *([r"\textbf{mIoU}"] if t.name != "weather" else []),
                r"$\Delta$ mIoU [95\% CI]",
            ]
        )
        body = []
        for line in t.lines:
            cells = []
            for c in cols:
                cell = line.miou if c == "mIoU" else line.cells[c]
                v = f"{cell.mean:.1f}" if cell.n else "-"
                if cell.n and rank[c] and round(cell.mean, 1) == rank[c][0]:
                    v = rf"\textbf{{{v}}}"
                elif cell.n and rank[c] and round(cell.mean, 1) == rank[c][1] and rank[c][1] > 0:
                    v = rf"\underline{{{v}}}"
                if cell.n > 1:
                    v += rf"{{\scriptsize$\pm${cell.sd:.1f}}}"
                cells.append(v)
            d = line.diff
            delta = "--" if d is None else f"{d.mean:+.2f} [{d.low:+.2f}, {d.high:+.2f}]" + ("$^*$" * d.significant)
            body.append(" & ".join([_tex(line.label), *cells, delta]) + r" \\")
        paper = []
        if t.paper:
            paper.append(r"\midrule")
            note = rf"\emph{{Reported by the paper (Table {t.paper['table']}), not measured here}}"
            paper.append(rf"\multicolumn{{{len(cols) + 2}}}{{l}}{{{note}}} \\")
            for r in t.paper["rows"]:
                paper.append(
                    " & ".join(
                        [_tex(r["label"]), *[f"{r['iou'][c]:.1f}" for c in t.paper["columns"]], f"{r['miou']:.1f}", ""]
                    )
                    + r" \\"
                )
        spec = "l" + "c" * (len(cols) + 1)
        out.append(
            "\n".join(
                [
                    r"\begin{table*}[t]",
                    r"\centering",
                    rf"\caption{{{_tex(_caption(t))}}}",
                    rf"\begin{{tabular}}{{{spec}}}",
                    r"\toprule",
                    heads + r" \\",
                    r"\midrule",
                    *body,
                    *(paper if t.paper and t.paper["columns"] == list(t.columns) else []),
                    r"\bottomrule",
                    r"\end{tabular}",
                    *[rf"\par\footnotesize {_tex(note)}" for note in t.notes],
                    r"\end{table*}",
                ]
            )
        )
    return "\n\n".join(out) + "\n"


def _tex(s: str) -> str:
    for a, b in (
        ("\\", r"\textbackslash{}"),
        ("&", r"\&"),
        ("%", r"\%"),
        ("_", r"\_"),
        ("#", r"\#"),
        ("✓", r"$\checkmark$"),
        ("✗", r"$\times$"),
        ("±", r"$\pm$"),
        ("Δ", r"$\Delta$"),
        ("▲", r"$\blacktriangle$"),
        ("▼", r"$\blacktriangledown$"),
        ("->", r"$\rightarrow$"),
        ("`", ""),
    ):
        s = s.replace(a, b)
    return s


def as_json(tables: list[Table]) -> dict[str, Any]:
    def cell(c: Cell) -> dict[str, Any]:
        return {
            "mean": c.mean,
            "sd": None if math.isnan(c.sd) else c.sd,
            "n": c.n,
            "values": list(c.values),
            "seeds": list(c.seeds),
        }

    def diff(d: Difference | None) -> dict[str, Any] | None:
        return (
            None
            if d is None
            else {
                "mean": d.mean,
                "ci95": [d.low, d.high],
                "p_improvement": d.p_improvement,
                "significant": d.significant,
                "seeds": list(d.seeds),
            }
        )

    return {
        "format": "stfbench-tables/1",
        "tables": [
            {
                "name": t.name,
                "title": t.title,
                "preset": t.preset,
                "protocol": t.protocol,
                "source": t.source,
                "target": t.target,
                "baseline": t.baseline,
                "columns": list(t.columns),
                "missing": t.missing,
                "notes": t.notes,
                "measured": [
                    {
                        "label": ln.label,
                        "variant": ln.variant,
                        "cells": {c: cell(v) for c, v in ln.cells.items()},
                        "miou": cell(ln.miou),
                        "difference": diff(ln.diff),
                        "differences": {c: diff(d) for c, d in ln.marks.items()},
                    }
                    for ln in t.lines
                ],
                "paper_ordering": {
                    "verdict": ordering_verdict(t),
                    "pairs": [{"higher": hi, "lower": lo, "difference": diff(d)} for hi, lo, d in t.ordering],
                }
                if t.ordering
                else None,
                "reported_by_paper": t.paper,
                "paper_notes": paper_notes(t.paper) if t.paper else [],
            }
            for t in tables
        ],
    }


def csv_text(tables: list[Table]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(
        [
            "table",
            "block",
            "method",
            "variant",
            "column",
            "mean",
            "sd",
            "n",
            "per_seed",
            "seeds",
            "diff",
            "ci_low",
            "ci_high",
            "p_improvement",
        ]
    )
    for t in tables:
        for ln in t.lines:
            for c, v in [*ln.cells.items(), *([("mIoU", ln.miou)] if t.name != "weather" else [])]:
                d = ln.diff if c in ("mIoU", ALL) else ln.marks.get(c)
                w.writerow(
                    [
                        t.name,
                        "measured",
                        ln.label,
                        ln.variant,
                        c,
                        _num(v.mean),
                        _num(v.sd),
                        v.n,
                        ";".join(f"{x:.4f}" for x in v.values),
                        ";".join(map(str, v.seeds)),
                        *(
                            ["", "", "", ""]
                            if d is None
                            else [_num(d.mean), _num(d.low), _num(d.high), _num(d.p_improvement)]
                        ),
                    ]
                )
        for r in (t.paper or {}).get("rows", []):
            for c, v in [*r["iou"].items(), ("mIoU", r["miou"])]:
                w.writerow([t.name, "reported_by_paper", r["label"], "", c, v, "", "", "", "", "", "", "", ""])
    return buf.getvalue()


def _num(x: float) -> str:
    return "" if math.isnan(x) else f"{x:.4f}"


def render(tables: list[Table], fmt: str) -> str:
    if fmt not in FORMATS:
        raise StfbenchError(f"--format {fmt!r}: expected one of {', '.join(FORMATS)}")
    if fmt == "json":
        return json.dumps(as_json(tables), indent=1, ensure_ascii=False) + "\n"
    return {"markdown": markdown, "latex": latex, "csv": csv_text}[fmt](tables)


def write_all(name: str, tables: list[Table], out_dir: Path) -> list[Path]:
    """``out_dir/NAME.{md,tex,csv,json}``, each written atomically."""
    paths = []
    for fmt, ext in (("markdown", "md"), ("latex", "tex"), ("csv", "csv"), ("json", "json")):
        path = Path(out_dir) / f"{name}.{ext}"
        write_bytes_atomic(path, render(tables, fmt).encode())
        paths.append(path)
    return paths
