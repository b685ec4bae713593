"""Pictures of scans: a bird's-eye view and a range image, coloured with the SemanticKITTI palette."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .errors import StfbenchError
from .geometry import project
from .scan import Scan
from .taxonomy import CLASS_NAMES, IGNORE, NUM_CLASSES, PALETTE


def colours(scan: Scan) -> np.ndarray:
    """RGB in [0, 1] per point: the class colour, grey for ignored points, intensity if unlabelled."""
    if scan.labels is None:
        i = np.clip(scan.intensity, 0, 1)
        return np.stack([i, i, i], 1) * 0.8 + 0.2
    idx = np.where(scan.labels == IGNORE, NUM_CLASSES, scan.labels)
    rgb = PALETTE[idx].astype(np.float64) / 255
    rgb[scan.labels == IGNORE] = 0.55
    return rgb


def _bev(ax, scan: Scan, extent: float, title: str) -> None:
    keep = (np.abs(scan.xyz[:, 0]) < extent) & (np.abs(scan.xyz[:, 1]) < extent)
    ax.scatter(scan.xyz[keep, 0], scan.xyz[keep, 1], c=colours(scan)[keep], s=0.15, linewidths=0, rasterized=True)
    ax.set_xlim(-extent, extent)
    ax.set_ylim(-extent, extent)
    ax.set_aspect("equal")
    ax.set_facecolor("black")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title, fontsize=9)


def _range_image(ax, scan: Scan, width: int = 1024) -> None:
    proj = project(scan.xyz, 64, width)
    img = np.zeros((64, width, 3))
    owned = proj.index >= 0
    img[owned] = colours(scan)[proj.index[owned]]
    ax.imshow(img, aspect="auto", interpolation="nearest")
    ax.set_xticks([])
    ax.set_yticks([])


def _legend(fig, present: np.ndarray) -> None:
    from matplotlib.patches import Patch

    handles = [Patch(color=PALETTE[c] / 255, label=CLASS_NAMES[c]) for c in range(NUM_CLASSES) if present[c]]
    handles.append(Patch(color=(0.55, 0.55, 0.55), label="ignored / weather noise"))
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 7), fontsize=7, frameon=False)


def _figure():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as err:  # pragma: no cover - matplotlib is a dependency
        raise StfbenchError(f"pictures need matplotlib ({err})") from None
    return plt


def render_scan(scan: Scan, out: str | Path, title: str = "", extent: float = 40.0) -> Path:
    """``out`` (PNG): the scan's bird's-eye view above its 64-row range image."""
    plt = _figure()
    fig = plt.figure(figsize=(8, 10), dpi=110)
    bev = fig.add_axes((0.05, 0.3, 0.9, 0.65))
    _bev(bev, scan, extent, title or scan.scan_id)
    _range_image(fig.add_axes((0.05, 0.14, 0.9, 0.12)), scan)
    if scan.labels is not None:
        _legend(fig, np.bincount(scan.labels, minlength=256)[:NUM_CLASSES] > 0)
    return _save(fig, out, plt)


def render_row(scans: Sequence[Scan], titles: Sequence[str], out: str | Path, extent: float = 35.0) -> Path:
    """``out`` (PNG): bird's-eye views side by side, range images underneath (the weather gallery)."""
    plt = _figure()
    n = len(scans)
    fig = plt.figure(figsize=(3.2 * n, 5.2), dpi=110)
    present = np.zeros(NUM_CLASSES, bool)
    for k, (scan, title) in enumerate(zip(scans, titles, strict=True)):
        _bev(fig.add_axes((k / n + 0.005, 0.38, 1 / n - 0.01, 0.56)), scan, extent, title)
        _range_image(fig.add_axes((k / n + 0.005, 0.2, 1 / n - 0.01, 0.14)), scan, 512)
        if scan.labels is not None:
            present |= np.bincount(scan.labels, minlength=256)[:NUM_CLASSES] > 0
    _legend(fig, present)
    return _save(fig, out, plt)


def render_grid(rows: Sequence[tuple[str, Sequence[Scan]]], titles: Sequence[str], out: str | Path,
                extent: float = 35.0) -> Path:  # fmt: skip
    """``out`` (PNG): bird's-eye views, one row per ``(row label, scans)``, one column per title."""
    plt = _figure()
    n, m = len(titles), len(rows)
    fig = plt.figure(figsize=(3.0 * n + 0.6, 3.0 * m + 0.8), dpi=110)
    present = np.zeros(NUM_CLASSES, bool)
    left, width, height = 0.6 / (3.0 * n + 0.6), (3.0 * n) / (3.0 * n + 0.6) / n, (1 - 0.8 / (3.0 * m + 0.8)) / m
    for i, (label, scans) in enumerate(rows):
        bottom = 1 - (i + 1) * height
        for k, (scan, title) in enumerate(zip(scans, titles, strict=True)):
            ax = fig.add_axes((left + k * width + 0.003, bottom + 0.01, width - 0.006, height - 0.03))
            _bev(ax, scan, extent, title if i == 0 else "")
            if k == 0:
                ax.set_ylabel(label, fontsize=10)
            if scan.labels is not None:
                present |= np.bincount(scan.labels, minlength=256)[:NUM_CLASSES] > 0
    _legend(fig, present)
    return _save(fig, out, plt)


def _save(fig, out: str | Path, plt) -> Path:
    """Render ``fig`` in memory, then write it atomically (an interrupted write leaves the old picture)."""
    import io

    from .formats import write_bytes_atomic

    out = Path(out)
    buf = io.BytesIO()
    kind = out.suffix.lstrip(".").lower() or "png"
    supported = fig.canvas.get_supported_filetypes()
    if kind not in supported:
        plt.close(fig)
        raise StfbenchError(f"{out}: cannot write a picture as .{kind}; name it .png, or one of {', '.join(supported)}")
    try:
        fig.savefig(buf, format=kind, facecolor="white")
    finally:
        plt.close(fig)
    write_bytes_atomic(out, buf.getvalue())
    return out
