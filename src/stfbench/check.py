"""``stfbench data check``: every problem in a dataset tree, reported at once, then what it holds.

It reads every point and label file (not just the index), so it finds truncated files, count
mismatches, unknown label ids and non-finite coordinates as well as structural problems (missing
folders, scans missing from SemanticSTF's weather list or listed without a file).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tabulate import tabulate

from .datasets import DATASETS, LidarDataset
from .errors import DataError, StfbenchError
from .taxonomy import NUM_CLASSES, SHORT_NAMES


@dataclass
class GroupSummary:
    """What one split (and weather) holds: scans, points and the train-id histogram."""

    split: str
    weather: str
    scans: int = 0
    points: int = 0
    labelled: bool = True
    histogram: np.ndarray = field(default_factory=lambda: np.zeros(NUM_CLASSES + 1, dtype=np.int64))  # + ignored

    def add(self, n_points: int, counts: np.ndarray | None) -> None:
        """One scan of ``n_points`` points; ``counts`` is the bincount of its train ids (None: unlabelled)."""
        self.scans += 1
        self.points += n_points
        if counts is None:
            self.labelled = False
            return
        self.histogram[:NUM_CLASSES] += counts[:NUM_CLASSES]
        self.histogram[NUM_CLASSES] += counts[NUM_CLASSES:].sum()


@dataclass
class CheckReport:
    root: Path
    format: str
    problems: list[DataError]
    groups: list[GroupSummary]

    @property
    def ok(self) -> bool:
        return not self.problems


def _datasets(root: Path, fmt: str, label_map: str | None) -> Iterator[tuple[str, LidarDataset]]:
    cls = DATASETS.get(fmt)
    kw = {} if label_map is None else {"label_map": label_map}
    for split in cls.SPLITS:
        yield split, cls(root, split, strict=False, **kw)  # type: ignore[call-arg]


def check_tree(
    root: str | Path,
    fmt: str,
    label_map: str | None = None,
    progress: Callable[[int, int], None] | None = None,
    jobs: int = 1,
) -> CheckReport:
    """Read every file of the ``fmt`` tree at ``root``; collect problems and per-group summaries.

    With ``jobs`` > 1 the files are read by that many processes, in chunks, and the results merged in
    the tree's order, so the report is the same as with one.
    """
    root = Path(root)
    DATASETS.get(fmt)  # an unknown format is an error naming the valid ones
    if not root.is_dir():
        raise StfbenchError(f"{root}: {'is a file, not a dataset folder' if root.exists() else 'no such directory'}")
    if jobs < 1:
        raise StfbenchError(f"jobs {jobs}: expected an integer >= 1")
    problems: dict[str, DataError] = {}  # keyed by message: a shared folder's problem is reported once
    groups: dict[tuple[str, str], GroupSummary] = {}
    datasets = list(_datasets(root, fmt, label_map))
    total, done = sum(len(d) for _, d in datasets), 0
    for _, dataset in datasets:
        for p in dataset.problems:
            problems.setdefault(str(p), p)
    chunks = [(k, a, min(a + _CHUNK, len(d))) for k, (_, d) in enumerate(datasets) for a in range(0, len(d), _CHUNK)]
    for (k, a, _), summaries in zip(chunks, _read_chunks([d for _, d in datasets], chunks, jobs), strict=True):
        split, dataset = datasets[k]
        for entry, (found, n_points, counts) in zip(dataset.entries[a:], summaries, strict=False):
            for p in found:
                problems.setdefault(str(p), p)
            if n_points is not None:
                for weather in (entry.weather, "all") if entry.weather else ("-",):
                    groups.setdefault((split, weather), GroupSummary(split, weather)).add(n_points, counts)
        done += len(summaries)
        if progress:
            progress(done, total)
    if total == 0 and not problems:
        problems["empty"] = DataError(root, f"no {fmt} scans found")
    return CheckReport(root, fmt, list(problems.values()), list(groups.values()))


_CHUNK = 64  # scans per task of a reading process
_Summary = tuple[list[DataError], "int | None", "np.ndarray | None"]
_WORKER_DATASETS: list[LidarDataset] = []


def _summarise(dataset: LidarDataset, i: int) -> _Summary:
    """What the check keeps of one scan: its problems, point count and train-id counts (not the arrays)."""
    scan, found = dataset.load(dataset.entries[i])
    if scan is None:
        return found, None, None
    return found, len(scan), None if scan.labels is None else np.bincount(scan.labels, minlength=256)


def _init_reader(datasets: list[LidarDataset]) -> None:
    _WORKER_DATASETS[:] = datasets


def _read_chunk(chunk: tuple[int, int, int]) -> list[_Summary]:
    k, a, b = chunk
    return [_summarise(_WORKER_DATASETS[k], i) for i in range(a, b)]


def _read_chunks(
    datasets: list[LidarDataset], chunks: list[tuple[int, int, int]], jobs: int
) -> Iterator[list[_Summary]]:
    if jobs == 1 or len(chunks) < 2:
        _init_reader(datasets)
        yield from map(_read_chunk, chunks)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    ctx = multiprocessing.get_context("spawn")  # the parent may hold torch's threads: never fork it
    with ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_init_reader, initargs=(datasets,)) as pool:
        yield from pool.map(_read_chunk, chunks)


def render(report: CheckReport) -> str:
    """Problems one per line, then a table of scans and points and a class histogram (percent)."""
    lines = [str(p) for p in report.problems]
    if report.groups:
        rows = [
            (
                g.split,
                g.weather,
                g.scans,
                g.points,
                f"{100 * g.histogram[-1] / max(g.points, 1):.1f}" if g.labelled else "-",
            )
            for g in report.groups
        ]
        lines += ["", tabulate(rows, headers=("split", "weather", "scans", "points", "ignored %"), tablefmt="github")]
        labelled = [g for g in report.groups if g.labelled and g.points]
        if labelled:
            head = ("class", *(f"{g.split}/{g.weather}" if g.weather != "-" else g.split for g in labelled))
            body = [
                (name, *(f"{100 * g.histogram[c] / g.points:.2f}" for g in labelled))
                for c, name in enumerate(SHORT_NAMES)
            ]
            lines += ["", "class histogram, % of points:", tabulate(body, headers=head, tablefmt="github")]
    status = "clean" if report.ok else f"{len(report.problems)} problem(s)"
    lines += ["", f"{report.format} tree {report.root}: {status}"]
    return "\n".join(lines).lstrip("\n")
