"""Figures of a study (PNG, matplotlib): per-class IoU bars per method, mIoU bars per weather, mIoU per
ablation row, the robustness heat map (mIoU drop per method and corruption), and the qualitative figure
of the paper's Figure 5 (one street in each weather: ground truth, source-only and lga in bird's-eye
view with the SemanticKITTI palette). Bars are means over seeds with the sample standard deviation as
error bars; the measured rows only, never published ones.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from .tables import Table
from .viz import _figure, _save


def _bars(table: Table, out: Path, columns: Sequence[str], headers: Sequence[str], title: str) -> Path:
    plt = _figure()
    fig, ax = plt.subplots(figsize=(max(6.0, 0.55 * len(columns) * max(1, len(table.lines)) / 3), 3.8), dpi=110)
    width = 0.8 / len(table.lines)
    x = np.arange(len(columns))
    for i, line in enumerate(table.lines):
        cells = [line.miou if c == "mIoU" else line.cells[c] for c in columns]
        means = [c.mean for c in cells]
        sds = [0.0 if np.isnan(c.sd) else c.sd for c in cells]
        ax.bar(
            x + (i - (len(table.lines) - 1) / 2) * width,
            means,
            width,
            yerr=sds,
            label=line.label,
            capsize=1.5,
            error_kw={"elinewidth": 0.6},
        )
    ax.set_xticks(x, headers, rotation=45 if len(columns) > 6 else 0, ha="right" if len(columns) > 6 else "center")
    ax.set_ylabel("IoU (%)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, ncol=min(4, len(table.lines)), frameon=False)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return _save(fig, out, plt)


def class_bars(table: Table, out: Path) -> Path:
    return _bars(
        table,
        out,
        [*table.columns, "mIoU"],
        [*table.headers, "mIoU"],
        f"{table.title}: per-class IoU, mean ± sd over seeds {', '.join(map(str, table.seeds))}",
    )


def weather_bars(table: Table, out: Path) -> Path:
    return _bars(
        table,
        out,
        list(table.columns),
        list(table.headers),
        f"{table.title}: mIoU per weather, mean ± sd over seeds {', '.join(map(str, table.seeds))}",
    )


def study_figures(tables: Mapping[str, list[Table]], out_dir: Path) -> list[Path]:
    """The bar figures of the tables just built: ``compare_classes.png``, ``weather_miou.png``, ..."""
    out = []
    for name, group in tables.items():
        for t in group:
            if not t.miou_column:  # by weather: weather, bridge
                out.append(weather_bars(t, Path(out_dir) / f"{t.name}_miou.png"))  # weather, weather_plain_ce
            elif name in ("compare", "synlidar"):
                out.append(class_bars(t, Path(out_dir) / f"{t.name}_classes.png"))  # compare, plain_ce, synlidar
            else:
                out.append(
                    _bars(
                        t,
                        Path(out_dir) / f"{t.name}_miou.png",
                        ["mIoU", *t.columns],
                        ["mIoU", *t.headers],
                        f"{t.title}: mean ± sd over seeds {', '.join(map(str, t.seeds))}",
                    )
                )
    return out


def robustness_heatmap(table, out: Path) -> Path:
    """A heat map of the robustness table (:mod:`stfbench.tables.robustness`): per method and corruption,
    the drop from the clean mIoU to the corruption's mIoU (mean of its severities), in points, mean over
    seeds; darker is a larger drop."""
    from .tables.robustness import LABELS

    plt = _figure()
    drops = np.array([[ln.clean.mean - ln.miou[c].mean for c in table.corruptions] for ln in table.lines])
    fig, ax = plt.subplots(figsize=(1.0 + 0.9 * len(table.corruptions), 0.9 + 0.32 * len(table.lines)), dpi=110)
    image = ax.imshow(drops, cmap="Reds", aspect="auto", vmin=min(0.0, float(np.nanmin(drops))))
    for (i, j), v in np.ndenumerate(drops):
        dark = v > 0.6 * np.nanmax(drops)
        ax.text(j, i, f"{v:.1f}", ha="center", va="center", fontsize=7, color="white" if dark else "black")
    ax.set_xticks(range(len(table.corruptions)), [LABELS.get(c, c) for c in table.corruptions], rotation=35,
                  ha="right", fontsize=8)  # fmt: skip
    ax.set_yticks(range(len(table.lines)), [ln.label for ln in table.lines], fontsize=8)
    fig.colorbar(image, ax=ax, label="clean mIoU − corrupted mIoU (points)")
    ax.set_title(f"mIoU drop per corruption (mean of {len(table.severities)} severities), seeds "
                 f"{table.seeds_text}", fontsize=9)  # fmt: skip
    fig.tight_layout()
    return _save(fig, out, plt)


def qualitative(checkpoints: Iterable[tuple[str, Path]], out: Path, seed: int = 0, layout: str | None = None) -> Path:
    """Figure 5's layout: one synthetic street in each weather; ground truth, then each model's prediction.

    ``checkpoints`` are ``(row label, checkpoint file)``; the street is not a scan any model trained on."""
    import torch

    from .engine.train import load_model
    from .synth.worlds import weather_series
    from .viz import render_grid

    _, series = weather_series(seed, layout)
    scans = [scan for _, _, scan in series]
    rows = [("ground truth", scans)]
    for label, path in checkpoints:
        _, model, _ = load_model(Path(path))
        with torch.no_grad():
            preds = model.predict([s.without_labels() for s in scans])
        rows.append(
            (label, [replace(s, labels=p.numpy().astype(s.labels.dtype)) for s, p in zip(scans, preds, strict=True)])
        )
    titles = [f"{w.replace('_', ' ')} ({what})" for w, what, _ in series]
    return render_grid(rows, titles, out)


def study_checkpoints(runs_dir: Path, preset: str, seed: int, labels: Sequence[str]) -> list[tuple[str, Path]]:
    """The checkpoints of the ``compare`` study's rows ``labels`` for one seed, from their records."""
    from .errors import StfbenchError
    from .records import retrain_command
    from .studies import STUDIES
    from .tables import load_runs

    runs, _, _ = load_runs(STUDIES["compare"], runs_dir, preset, offer_skip=False)
    by_label = {r.label: r for r in runs}
    out = []
    for label in labels:
        record = by_label.get(label, None)
        record = None if record is None else record.records.get(seed)
        if record is None:
            raise StfbenchError(
                f"no {preset} record of {label} seed {seed} under {runs_dir}: run `stfbench study compare`"
            )
        path = Path(record["checkpoint"] or "")
        if not path.is_file():
            raise StfbenchError(
                f"{label} seed {seed}: checkpoint {path} is not on this machine (checkpoints are not committed); "
                f"remake it, and no record, with `{retrain_command(record['config'], path.parent)}`"
            )
        out.append((label, path))
    return out
