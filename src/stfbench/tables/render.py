"""Rendering built tables (:mod:`stfbench.tables.build`) as Markdown, LaTeX (booktabs), CSV and JSON;
every format holds the same numbers, and the measured and the published blocks stay apart.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

from ..errors import StfbenchError
from ..formats import write_bytes_atomic
from ..metrics import ALL
from ..stats import Cell, Difference
from .build import _SHORT, DROP_SHARES, LossTerm, PointDrop, Resilience, Shift, Table, paper_notes

FORMATS = ("markdown", "latex", "csv", "json")


def _pm(cell: Cell) -> str:
    if not cell.defined:
        return "-"
    return f"{cell.mean:.1f}" if math.isnan(cell.sd) else f"{cell.mean:.1f} ± {cell.sd:.1f}"


def _diff(d: Difference | None, baseline: bool) -> tuple[str, str]:
    if d is None:  # the baseline, or a row with nothing to compare against (its baseline not run yet)
        return "baseline" if baseline else "-", ""
    if math.isnan(d.mean):
        return "-", ""
    mark = (" ▲" if d.low > 0 else " ▼") if d.significant else ""
    return f"{d.mean:+.2f} [{d.low:+.2f}, {d.high:+.2f}]{mark}", f"{d.p_improvement:.2f}"


def _seeds(t: Table) -> str:
    return seeds_text([(line.label, line.miou.seeds) for line in t.lines])


def seeds_text(rows: list[tuple[str, tuple[int, ...]]]) -> str:
    """``0, 1, 2, 3, 4`` or, where rows ``(label, seeds)`` ran different seeds, which rows ran which."""
    groups: dict[tuple[int, ...], list[str]] = {}
    for label, seeds in rows:
        groups.setdefault(seeds, []).append(label)
    if len(groups) == 1:
        return ", ".join(map(str, next(iter(groups))))
    return "; ".join(f"{', '.join(labels)}: {', '.join(map(str, seeds))}" for seeds, labels in groups.items())


def _caption(t: Table) -> str:
    seeds = _seeds(t)
    return (
        f"{t.title}. Measured here: {t.source} -> {t.target}, preset `{t.preset}`, seeds {seeds} "
        f"(mean ± sample sd over seeds; no best-of-seeds), {t.protocol} protocol, IoU in %. "
        f"Δ: paired difference in mIoU against {t.baseline} with its 95 % hierarchical bootstrap "
        "interval (seeds, then target scans); ▲/▼ only where the interval excludes zero."
    )


def markdown(tables: list[Table], reported: bool = True) -> str:
    """The tables in GitHub Markdown; ``reported=False`` leaves out the paper's block (what ``stfbench
    study`` prints: the files hold both)."""
    from tabulate import tabulate

    out = []
    for t in tables:
        head = ["method", *t.headers, "mIoU"] if t.miou_column else ["method", *t.headers]
        head += [f"Δ mIoU vs {t.baseline} [95% CI]", "P(improvement)"]
        rows = []
        for line in t.lines:
            cells = [_pm(line.cells[c]) + _mark(line.marks.get(c)) for c in t.columns]
            miou = [_pm(line.miou)] if t.miou_column else []
            rows.append([line.label, *cells, *miou, *_diff(line.diff, line.label == t.baseline)])
        out.append(f"**{_caption(t)}**\n")
        out.append(tabulate(rows, headers=head, tablefmt="github", disable_numparse=True))
        if t.missing:
            out.append(f"\nNot run yet: {', '.join(t.missing)}.")
        out += [f"\n{note}" for note in t.notes]
        if t.references:
            refs = [[ln.label, *[_pm(ln.cells[c]) for c in t.columns], *([_pm(ln.miou)] if t.miou_column else [])]
                    for ln in t.references]  # fmt: skip
            out.append(f"\n*{REFERENCE_NOTE}*\n")
            out.append(tabulate(refs, headers=head[: len(refs[0])], tablefmt="github", disable_numparse=True))
        if t.drops:
            drops = [[ln.label, *[_pm(ln.cells[c]) + _interval(ln.marks.get(c)) for c in t.columns]] for ln in t.drops]
            out.append(f"\n*{DROP_NOTE}*\n")
            out.append(tabulate(drops, headers=head[: len(drops[0])], tablefmt="github", disable_numparse=True))
        for note, side_head, side_rows in _side_blocks(t):
            out.append(f"\n*{note}*\n")
            out.append(tabulate(side_rows, headers=side_head, tablefmt="github", disable_numparse=True))
        if t.ordering:
            out.append("\n" + ordering_text(t))
        if t.paper and reported:
            out.append("\n" + _paper_markdown(t))
        out.append("")
    return "\n".join(out).rstrip() + "\n"


REFERENCE_NOTE = ("Reference rows, not source-only comparisons: no difference is measured against them "
                  "(mean ± sd over seeds)")  # fmt: skip
DROP_NOTE = ("Each weather's drop from the clear target: the weather's mIoU minus the clear target's over the "
             "same streets, in points (mean ± sd over seeds [95 % bootstrap interval over seeds and "
             "streets])")  # fmt: skip
RESILIENCE_HEAD = ("method", "in-domain mIoU", "clear-target mIoU", "target mIoU", "target / in-domain",
                   "Δ [95% CI]", "target / clear", "Δ [95% CI]")  # fmt: skip


def resilience_note(t: Table) -> str:
    return (
        "Resilience: per seed, the target mIoU over the in-domain mIoU (the source's held-out scans) and over "
        "the clear-target mIoU (the same STF-like streets before the weather), mean ± sd over seeds; Δ: the "
        f"paired difference of the ratio against {t.baseline} with its 95 % hierarchical bootstrap interval. "
        "A method that only learns the source better keeps the baseline's ratios; one that resists the "
        "weather raises them"
    )


def _ratio(cell: Cell) -> str:
    if not cell.defined:
        return "-"
    return f"{cell.mean:.3f}" if math.isnan(cell.sd) else f"{cell.mean:.3f} ± {cell.sd:.3f}"


def _ratio_diff(d: Difference | None, baseline: bool) -> str:
    if d is None:
        return "baseline" if baseline else "-"
    if math.isnan(d.mean):
        return "-"
    mark = (" ▲" if d.low > 0 else " ▼") if d.significant else ""
    return f"{d.mean:+.3f} [{d.low:+.3f}, {d.high:+.3f}]{mark}"


def _resilience_row(r: Resilience) -> list[str]:
    baseline = r.diff_in_domain is None and r.diff_clear is None
    return [r.label, _pm(r.in_domain), _pm(r.clear), _pm(r.target),
            _ratio(r.vs_in_domain), _ratio_diff(r.diff_in_domain, baseline),
            _ratio(r.vs_clear), _ratio_diff(r.diff_clear, baseline)]  # fmt: skip


SHIFT_HEAD = ("method", "class", "IoU", "Δ IoU", "precision", "recall", "labelled / true")


def shift_note(t: Table) -> str:
    return (
        f"Where each row's target IoU moved most against {t.baseline}: the class of the largest mean change "
        "over the seeds both have, its IoU, precision (of the points labelled the class, the share that are "
        "it), recall (of the points that are it, the share labelled it) and points labelled it per point "
        f"that is it; {t.baseline}'s in parentheses, means over those seeds (a seed that labelled no point "
        "the class has no precision and is left out of its mean), no interval (read the class's cells above)"
    )


def _shift_row(x: Shift) -> list[str]:
    def pair(key: str, fmt: str) -> str:  # a seed that never labelled the class has no precision: left out
        mine, theirs = (_defined_mean(c) for c in (x.row[key], x.base[key]))
        return "-" if math.isnan(mine) else f"{mine:{fmt}} ({'-' if math.isnan(theirs) else format(theirs, fmt)})"

    change = x.row["iou"].mean - x.base["iou"].mean
    return [x.label, x.cls, pair("iou", ".1f"), f"{change:+.1f}", pair("precision", ".1f"), pair("recall", ".1f"),
            pair("labelled", ".2f")]  # fmt: skip


POINT_DROP_HEAD = ("method", "dropped per step, mean (%)", "median step (%)", "90th percentile (%)",
                   "largest step (%)", "steps dropping nothing (%)")  # fmt: skip
POINT_DROP_NOTE = ("Point drop: the share of a training scan's points each row's drop removed, from the "
                   "`drop_share` its records logged at every step: per seed the mean over the steps, their "
                   "median, 90th percentile and largest, and the share of steps that dropped nothing (mean "
                   "± sd over seeds, the mean to 3 significant digits). Rows whose method drops no points are not "
                   "listed")  # fmt: skip


def _share(cell: Cell) -> str:
    """A share in %: the mean to 3 significant digits (at least one decimal), the sd to as many decimals."""
    m = cell.mean
    d = 1 if m == 0 else max(1, 2 - math.floor(math.log10(abs(m))))
    return f"{m:.{d}f}" if math.isnan(cell.sd) else f"{m:.{d}f} ± {cell.sd:.{d}f}"


def _point_drop_row(x: PointDrop) -> list[str]:
    return [x.label, *(_share(x.cells[k]) for k in DROP_SHARES)]


LOSS_TERMS_HEAD = ("method", "term", "share of the loss over the run (%)", "in its largest chunk (%)")
LOSS_TERMS_NOTE = ("Loss terms: for each row that minimises more than one named loss, each term's share of the "
                   "summed loss, from the learning curves of its records (per chunk of steps, each term's mean): "
                   "over the whole run and in the chunk where the term's share was largest (mean ± sd over "
                   "seeds). A row of one loss is not listed")  # fmt: skip


def _loss_term_row(x: LossTerm) -> list[str]:
    return [x.label, x.term, _share(x.run), _share(x.largest)]


def _side_blocks(t: Table) -> list[tuple[str, tuple[str, ...], list[list[str]]]]:
    """The blocks printed under a class table, as (note, head, rows), in order; one that is empty is left out.
    The weather-drop block is not among them: its head is the table's own."""
    blocks = [
        (resilience_note(t), RESILIENCE_HEAD, [_resilience_row(r) for r in t.resilience]),
        (shift_note(t), SHIFT_HEAD, [_shift_row(x) for x in t.shifts]),
        (POINT_DROP_NOTE, POINT_DROP_HEAD, [_point_drop_row(x) for x in t.point_drops]),
        (LOSS_TERMS_NOTE, LOSS_TERMS_HEAD, [_loss_term_row(x) for x in t.loss_terms]),
    ]
    return [block for block in blocks if block[2]]


def _defined_mean(cell: Cell) -> float:
    values = [v for v in cell.values if not math.isnan(v)]
    return sum(values) / len(values) if values else math.nan


def _interval(d: Difference | None) -> str:
    return "" if d is None or math.isnan(d.mean) else f" [{d.low:+.1f}, {d.high:+.1f}]"


def ordering_verdict(t: Table) -> str:
    """``reproduces`` (every adjacent pair of the paper's ranking higher, its interval above zero),
    ``same order, not resolved`` (means in the paper's order, some interval includes zero), or
    ``does not reproduce`` (some pair reversed in the means)."""
    if any(d.mean <= 0 for _, _, d in t.ordering):
        return "does not reproduce"
    return "reproduces" if all(d.low > 0 for _, _, d in t.ordering) else "same order, not resolved"


def ordering_text(t: Table) -> str:
    """The verdict on the rows of the paper's ranking that the table has (adjacent ones compared, across a
    row not run yet), naming the rows it could not check."""
    chain = " > ".join([t.ordering[0][0], *[lo for _, lo, _ in t.ordering]])
    pairs = "; ".join(f"{hi} − {lo}: {d.mean:+.2f} [{d.low:+.2f}, {d.high:+.2f}], P(>0) {d.p_improvement:.2f}"
                      for hi, lo, d in t.ordering)  # fmt: skip
    unchecked = f"; not checked (not run yet, or no seed shared): {', '.join(t.unordered)}" if t.unordered else ""
    return (
        f"The paper's ordering {chain}{unchecked}: **{ordering_verdict(t)}** here (paired differences of "
        f"adjacent rows, 95 % bootstrap intervals: {pairs})."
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
        cols = list(t.columns) + ([] if not t.miou_column else ["mIoU"])
        means = {c: [(line.miou if c == "mIoU" else line.cells[c]).mean for line in t.lines] for c in cols}
        rank = {c: sorted({round(v, 1) for v in vals if not math.isnan(v)}, reverse=True) for c, vals in means.items()}
        rank = {c: r if len(r) > 1 and r[0] > 0 else [] for c, r in rank.items()}  # no marks on a tie of all
        heads = " & ".join(
            [
                r"\textbf{Method}",
                *[_tex(h) for h in t.headers],
                *([r"\textbf{mIoU}"] if t.miou_column else []),
                r"$\Delta$ mIoU [95\% CI]",
            ]
        )
        body = []
        for line in t.lines:
            cells = []
            for c in cols:
                cell = line.miou if c == "mIoU" else line.cells[c]
                v = f"{cell.mean:.1f}" if cell.defined else "-"
                if cell.defined and rank[c] and round(cell.mean, 1) == rank[c][0]:
                    v = rf"\textbf{{{v}}}"
                elif cell.defined and rank[c] and round(cell.mean, 1) == rank[c][1] and rank[c][1] > 0:
                    v = rf"\underline{{{v}}}"
                if cell.defined and cell.n > 1:
                    v += rf"{{\scriptsize$\pm${cell.sd:.1f}}}"
                cells.append(v)
            d = line.diff
            delta = "--" if d is None else f"{d.mean:+.2f} [{d.low:+.2f}, {d.high:+.2f}]" + ("$^*$" * d.significant)
            body.append(" & ".join([_tex(line.label), *cells, delta]) + r" \\")
        refs = []
        if t.references:
            refs.append(r"\midrule")
            refs.append(rf"\multicolumn{{{len(cols) + 2}}}{{l}}{{\emph{{{_tex(REFERENCE_NOTE)}}}}} \\")
            for line in t.references:
                vals = [line.miou if c == "mIoU" else line.cells[c] for c in cols]
                refs.append(" & ".join([_tex(line.label), *[_tex_cell(v) for v in vals], ""]) + r" \\")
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
                    *refs,
                    *(paper if t.paper and t.paper["columns"] == list(t.columns) else []),
                    r"\bottomrule",
                    r"\end{tabular}",
                    *[rf"\par\footnotesize {_tex(note)}" for note in t.notes],
                    r"\end{table*}",
                ]
            )
        )
        if t.drops:
            rows = [[ln.label, *[_pm(ln.cells[c]) + _interval(ln.marks.get(c)) for c in t.columns]] for ln in t.drops]
            out.append(_tex_block(DROP_NOTE, ["Method", *t.headers], rows))
        out += [_tex_block(note, list(side_head), side_rows) for note, side_head, side_rows in _side_blocks(t)]
    return "\n\n".join(out) + "\n"


def _tex_cell(cell: Cell) -> str:
    if not cell.defined:
        return "-"
    return f"{cell.mean:.1f}" + (rf"{{\scriptsize$\pm${cell.sd:.1f}}}" if cell.n > 1 else "")


def _tex_block(caption: str, head: list[str], rows: list[list[str]]) -> str:
    """A plain booktabs table of text cells (the reference blocks beside a main table)."""
    lines = [r"\begin{table*}[t]", r"\centering", rf"\caption{{{_tex(caption)}}}",
             rf"\begin{{tabular}}{{l{'c' * (len(head) - 1)}}}", r"\toprule",
             " & ".join(_tex(h) for h in head) + r" \\", r"\midrule",
             *[" & ".join(_tex(c) for c in row) + r" \\" for row in rows],
             r"\bottomrule", r"\end{tabular}", r"\end{table*}"]  # fmt: skip
    return "\n".join(lines)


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


def _nulls(value: Any) -> Any:
    """``value`` with every NaN as None: JSON has no NaN (an undefined IoU, a difference with no draws)."""
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, dict):
        return {k: _nulls(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_nulls(v) for v in value]
    return value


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

    def drop(d: Difference | None) -> dict[str, Any] | None:
        """A weather's drop from the clear target is a change, not a comparison of methods: no
        P(improvement) (the share of draws in which the weather helped would read as a method's)."""
        return None if d is None else {k: v for k, v in diff(d).items() if k != "p_improvement"}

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
                "reference": [
                    {
                        "label": ln.label,
                        "variant": ln.variant,
                        "cells": {c: cell(v) for c, v in ln.cells.items()},
                        "miou": cell(ln.miou),
                    }
                    for ln in t.references
                ],
                "weather_drops": [
                    {
                        "label": ln.label,
                        "variant": ln.variant,
                        "cells": {c: cell(v) for c, v in ln.cells.items()},
                        "intervals": {c: drop(d) for c, d in ln.marks.items()},
                    }
                    for ln in t.drops
                ],
                "resilience": [
                    {
                        "label": r.label,
                        "in_domain": cell(r.in_domain),
                        "clear_target": cell(r.clear),
                        "target": cell(r.target),
                        "target_over_in_domain": cell(r.vs_in_domain),
                        "target_over_clear_target": cell(r.vs_clear),
                        "difference_in_domain": diff(r.diff_in_domain),
                        "difference_clear_target": diff(r.diff_clear),
                    }
                    for r in t.resilience
                ],
                "shifts": [
                    {
                        "label": x.label,
                        "class": x.cls,
                        "row": {k: cell(v) for k, v in x.row.items()},
                        "baseline": {k: cell(v) for k, v in x.base.items()},
                    }
                    for x in t.shifts
                ],
                "point_drops": [
                    {"label": x.label, "percent": {k: cell(v) for k, v in x.cells.items()}} for x in t.point_drops
                ],
                "loss_terms": [
                    {"label": x.label, "term": x.term, "percent_of_loss": cell(x.run), "largest_chunk": cell(x.largest)}
                    for x in t.loss_terms
                ],
                "paper_ordering": {
                    "verdict": ordering_verdict(t),
                    "pairs": [{"higher": hi, "lower": lo, "difference": diff(d)} for hi, lo, d in t.ordering],
                    "not_checked": t.unordered,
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
            for c, v in [*ln.cells.items(), *([("mIoU", ln.miou)] if t.miou_column else [])]:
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
        for ln in t.references:
            for c, v in [*ln.cells.items(), *([("mIoU", ln.miou)] if t.miou_column else [])]:
                w.writerow([t.name, "reference", ln.label, ln.variant, c, *_cell_csv(v), "", "", "", ""])
        for ln in t.drops:
            for c, v in ln.cells.items():
                d = ln.marks.get(c)
                interval = ["", "", "", ""] if d is None else [_num(d.mean), _num(d.low), _num(d.high), ""]
                w.writerow([t.name, "weather_drop", ln.label, ln.variant, c, *_cell_csv(v), *interval])
        for r in t.resilience:
            for c, v, d in (
                ("in_domain_miou", r.in_domain, None),
                ("clear_target_miou", r.clear, None),
                ("target_miou", r.target, None),
                ("target_over_in_domain", r.vs_in_domain, r.diff_in_domain),
                ("target_over_clear_target", r.vs_clear, r.diff_clear),
            ):
                diff = ["", "", "", ""] if d is None else [_num(x) for x in (d.mean, d.low, d.high, d.p_improvement)]
                w.writerow([t.name, "resilience", r.label, "", c, *_cell_csv(v), *diff])
        for x in t.shifts:  # the row's rates of its class, then the baseline's beside them
            for block, rates in (("shift", x.row), ("shift_baseline", x.base)):
                for k, v in rates.items():
                    w.writerow([t.name, block, x.label, "", f"{x.cls}:{k}", *_cell_csv(v), "", "", "", ""])
        for x in t.point_drops:  # percent of a training scan's points, per statistic of DROP_SHARES
            for k, v in x.cells.items():
                w.writerow([t.name, "point_drop", x.label, "", f"drop_share:{k}", *_cell_csv(v), "", "", "", ""])
        for x in t.loss_terms:  # percent of the summed loss
            for k, v in (("run", x.run), ("largest_chunk", x.largest)):
                w.writerow([t.name, "loss_term", x.label, "", f"{x.term}:{k}", *_cell_csv(v), "", "", "", ""])
        for r in (t.paper or {}).get("rows", []):
            for c, v in [*r["iou"].items(), ("mIoU", r["miou"])]:
                w.writerow([t.name, "reported_by_paper", r["label"], "", c, v, "", "", "", "", "", "", "", ""])
    return buf.getvalue()


def _cell_csv(v: Cell) -> list:
    return [_num(v.mean), _num(v.sd), v.n, ";".join(f"{x:.4f}" for x in v.values), ";".join(map(str, v.seeds))]


def _num(x: float) -> str:
    return "" if math.isnan(x) else f"{x:.4f}"


def render(tables: list[Table], fmt: str, reported: bool = True) -> str:
    """``tables`` in ``fmt`` (:data:`FORMATS`); ``reported=False`` (Markdown only) without the paper's rows."""
    if fmt == "markdown":
        return markdown(tables, reported)
    if fmt not in FORMATS:
        raise StfbenchError(f"--format {fmt!r}: expected one of {', '.join(FORMATS)}")
    if fmt == "json":
        return json.dumps(_nulls(as_json(tables)), indent=1, ensure_ascii=False, allow_nan=False) + "\n"
    return {"markdown": markdown, "latex": latex, "csv": csv_text}[fmt](tables)


def write_all(name: str, tables: Any, out_dir: Path, render_as=None) -> list[Path]:
    """``out_dir/NAME.{md,tex,csv,json}``, each written atomically; ``render_as(tables, fmt)`` renders
    (default :func:`render`; the robustness table has its own)."""
    paths = []
    for fmt, ext in (("markdown", "md"), ("latex", "tex"), ("csv", "csv"), ("json", "json")):
        path = Path(out_dir) / f"{name}.{ext}"
        write_bytes_atomic(path, (render_as or render)(tables, fmt).encode())
        paths.append(path)
    return paths
