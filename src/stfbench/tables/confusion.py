"""Where one class's points went, row by row of a study: ``stfbench confusion STUDY --class CLASS``.

The tables give a class's IoU, and their shift block its precision and recall; this reads the summed
confusion matrix ``M`` (rows: the truth, columns: the label given) of each seed's scans of one weather
and part, and shows, per study row, the share of the class's true points given each label,
``100 M[c, k] / sum_j M[c, j]`` (``by="truth"``: the first column is the class's recall), or the share
of the points labelled the class that truly are each class, ``100 M[k, c] / sum_j M[j, c]``
(``by="labelled"``: the first column is its precision). Columns: the class itself, the ``top`` other
classes with the largest mean share in any row, and the rest summed; each cell a mean ± sd over the
row's seeds. A seed with no such points has no share (NaN) and is left out of the mean, which the
``points`` column shows (the class's points per seed, mean over seeds). Runs nothing; target labels
are read only here, at evaluation, as in every table.
"""

from __future__ import annotations

import json
import math
from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import StfbenchError
from ..metrics import ALL
from ..stats import PARTS, Cell
from ..studies import STUDIES
from ..taxonomy import CLASS_NAMES, WEATHERS
from .build import load_runs
from .render import _defined_mean

REST = "other classes"
BY = ("truth", "labelled")


@dataclass
class Confusion:
    study: str
    preset: str
    cls: str
    weather: str
    part: str
    by: str
    columns: tuple[str, ...]  # the class, the top other classes, then REST
    rows: list[tuple[str, dict[str, Cell], Cell]]  # (row label, column -> share in %, the class's points)


def build(
    study_name: str, runs_dir: Path, preset: str, cls: str, weather: str = ALL, part: str = "target",
    by: str = "truth", top: int = 3, real: Collection[str] = (),
) -> Confusion:  # fmt: skip
    """The shares of the module docstring for every row of ``study_name`` with complete records (of its runs
    on the real datasets ``real``: :meth:`~stfbench.studies.Study.on`)."""
    study = STUDIES.get(study_name).on(real)
    for what, value, allowed in (("--class", cls, CLASS_NAMES), ("--weather", weather, (*WEATHERS, ALL)),
                                 ("--part", part, tuple(PARTS)), ("--by", by, BY)):  # fmt: skip
        if value not in allowed:
            raise StfbenchError(f"{what} {value!r}: expected one of {', '.join(allowed)}")
    if part != "target" and weather != ALL:
        raise StfbenchError(f"--weather {weather} applies to the target only: the {part} scans are clear")
    if top < 0:
        raise StfbenchError(f"--top {top}: expected 0 or more")
    runs, _, _ = load_runs(study, runs_dir, study.preset(preset), offer_skip=False)
    if not runs:
        raise StfbenchError(f"no complete records for study {study.name} under {runs_dir} (preset {preset})")
    c = CLASS_NAMES.index(cls)
    shares, points = [], []
    for r in runs:
        if not r.has(weather, part):
            scans = f"{part} scans" + (f" of weather {weather}" if weather != ALL else "")
            raise StfbenchError(f"{r.label}: its records under {runs_dir} have no {scans}")
        matrices = [r.matrices(s, weather, part).sum(0).astype(np.float64) for s in r.seeds]
        counts = np.stack([m[c] if by == "truth" else m[:, c] for m in matrices])  # (seeds, classes)
        points.append(Cell(tuple(float(n) for n in counts.sum(1)), r.seeds))
        with np.errstate(invalid="ignore", divide="ignore"):
            shares.append(100 * counts / counts.sum(1, keepdims=True))  # NaN where the seed has no such point
    means = [x[~np.isnan(x[:, c])].mean(0) for x in shares if not np.isnan(x[:, c]).all()]
    largest = np.max(means, 0) if means else np.zeros(len(CLASS_NAMES))
    others = [int(k) for k in np.argsort(-largest, kind="stable") if k != c][:top]
    columns = (cls, *(CLASS_NAMES[k] for k in others), REST)
    rows = []
    for r, x, n in zip(runs, shares, points, strict=True):
        x = np.column_stack([x[:, [c, *others]], np.delete(x, [c, *others], axis=1).sum(1)])
        rows.append((r.label, {k: Cell(tuple(float(v) for v in x[:, j]), r.seeds) for j, k in enumerate(columns)}, n))
    return Confusion(study.name, study.preset(preset), cls, weather, part, by, columns, rows)


def _share(cell: Cell) -> str:
    values = [v for v in cell.values if not math.isnan(v)]
    if not values:
        return "-"
    mean = _defined_mean(cell)
    if len(values) == 1:
        return f"{mean:.1f}"
    return f"{mean:.1f} ± {float(np.std(values, ddof=1)):.1f}"


def caption(t: Confusion) -> str:
    if t.part == "target":
        scans = f"the target's {'scans (all weathers)' if t.weather == ALL else t.weather + ' scans'}"
    else:
        scans = {"in_domain": "the held-out source scans (in-domain)", "clear_target": "the clear-target scans"}[t.part]
    if t.by == "truth":
        what, points = f"the {t.cls} points given each label (first column: its recall)", f"{t.cls} points"
    else:
        what = f"the points labelled {t.cls} that truly are each class (first column: its precision)"
        points = f"points labelled {t.cls}"
    seeds = sorted({s for _, cells, _ in t.rows for s in cells[t.cls].seeds})
    return (f"Study {t.study}, preset `{t.preset}`, {scans}: the share of {what}, in %, mean ± sd over seeds "
            f"{', '.join(map(str, seeds))} (a seed without such points left out); points: the {points} of a "
            "seed, mean over seeds")  # fmt: skip


def markdown(t: Confusion) -> str:
    from tabulate import tabulate

    head = ["method", *t.columns, "points"]
    rows = [[label, *(_share(cells[k]) for k in t.columns), f"{n.mean:.0f}"] for label, cells, n in t.rows]
    return f"*{caption(t)}*\n\n" + tabulate(rows, headers=head, tablefmt="github", disable_numparse=True) + "\n"


def as_json(t: Confusion) -> str:
    def cell(c: Cell) -> dict:
        return {"values": [None if math.isnan(v) else v for v in c.values], "seeds": list(c.seeds)}

    return json.dumps({
        "format": "stfbench-confusion/1", "study": t.study, "preset": t.preset, "class": t.cls,
        "weather": t.weather, "part": t.part, "by": t.by, "columns": list(t.columns),
        "rows": [{"label": label, "percent": {k: cell(cells[k]) for k in t.columns}, "points": cell(n)}
                 for label, cells, n in t.rows],
    }, indent=1, allow_nan=False) + "\n"  # fmt: skip
