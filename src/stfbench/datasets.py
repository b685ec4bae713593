"""SemanticKITTI, SemanticSTF and SynLiDAR: lazy indexes over a dataset tree, one scan read at a time.

Each dataset class knows its tree layout for reading *and* writing (``write`` puts a :class:`Scan`
where the real dataset would hold it), so the synthetic worlds and the prediction exporter produce
exactly what the official tools read.

Layouts (``shared/reference/datasets.md`` sections 1-3)::

    SemanticKITTI  <root>/sequences/XX/velodyne/NNNNNN.bin, .../labels/NNNNNN.label
                   train = 00-07, 09, 10; val = 08; test = 11-21 (unlabelled)
    SemanticSTF    <root>/<split>/velodyne/<stem>.bin, <root>/<split>/labels/<stem>.label,
                   <root>/<split>/<split>.txt with one "<stem>,<weather>" line per scan
    SynLiDAR       <root>/XX/velodyne/NNNNNN.bin, <root>/XX/labels/NNNNNN.label (XX = 00..12);
                   a root holding sequences/XX (PointDR's SubSet/sequences) is accepted too;
                   train = 00-49, val = 50-99 (the synthetic twin's held-out scans; SynLiDAR has none)

Each class is a plug-in of the :data:`DATASETS` registry and knows its part in a run: ``--source``
trains on ``train_split`` and reports in-domain scores on ``heldout_split``; ``--target`` (and
``stfbench eval``) evaluates ``eval_split``; ``synthetic`` names its embedded synthetic twin, which
``write_synthetic`` generates (:mod:`stfbench.synth.worlds`). The engine only parses ``KIND[:PATH]``
specs and caches (:mod:`stfbench.engine.data`). To add a dataset, write a :class:`LidarDataset`
subclass with these and register it.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from .errors import DataError, StfbenchError
from .formats import encode_kitti_label, load_labels, load_points, not_a_file, write_atomic, write_bytes_atomic
from .registry import Registry
from .scan import Scan
from .taxonomy import WEATHERS, LabelMap, get_label_map, to_semantickitti_raw


@dataclass(frozen=True)
class Entry:
    """Where one scan lives: its id, its point file, its label file (``None``: unlabelled split)."""

    scan_id: str
    points: Path
    labels: Path | None
    weather: str | None = None


class LidarDataset(Sequence[Scan]):
    """A lazy, ordered index of scans; ``dataset[i]`` reads scan ``i`` from disk.

    Construction checks the tree's structure and raises on the first problem unless ``strict=False``,
    which keeps them in ``problems`` instead. Reading is strict: a truncated file, a label count that
    differs from the point count, an unknown label id or a non-finite coordinate raises
    :class:`~stfbench.errors.DataError` naming the file.
    """

    format: ClassVar[str]
    channels: ClassVar[int] = 4
    label_dtype: ClassVar[type] = np.uint32
    default_label_map: ClassVar[str]
    SPLITS: ClassVar[Iterable[str]]
    #: the kind of its embedded synthetic twin (``--source`` / ``--target`` without a path)
    synthetic: ClassVar[str]
    twin_writer: ClassVar[str]  # the twin's writer in synth.worlds.WRITERS (also a `stfbench synth` domain)
    train_split: ClassVar[str] = "train"  # what --source trains on
    heldout_split: ClassVar[str | None] = "val"  # the source's held-out scans (in-domain scores), if any
    eval_split: ClassVar[str] = "val"  # what --target and `stfbench eval` evaluate by default
    #: the kind of the synthetic twin's clear-weather counterpart, evaluated beside it as a reference
    clear_twin: ClassVar[str | None] = None

    def __init__(self, root: str | Path, entries: list[Entry], problems: list[DataError], label_map: str, strict: bool):
        self.root = Path(root)
        self.label_map: LabelMap = get_label_map(label_map)
        #: Problems of the tree's structure; non-empty only with ``strict=False`` (``data check``).
        self.problems: list[DataError] = problems
        self.entries: tuple[Entry, ...] = tuple(entries)
        if strict:
            self._raise_problems()
            if not entries:
                raise DataError(self.root, f"no {self.format} scans found for {self._selection()}")

    def _raise_problems(self) -> None:
        if self.problems:
            first, n = self.problems[0], len(self.problems)
            more = f" (and {n - 1} more problems: run `stfbench data check`)" if n > 1 else ""
            raise DataError(first.path, first.problem + more)

    def _selection(self) -> str:
        return "this selection"

    @classmethod
    def of_files(
        cls, points: str | Path, labels: str | Path | None = None, label_map: str | None = None
    ) -> LidarDataset:
        """A one-scan dataset over explicit files of this format (``stfbench viz``), with default options."""
        points = Path(points)
        self = cls.__new__(cls)
        self.__dict__.update(cls._defaults())
        entry = Entry(f"{points.parent.parent.name}/{points.stem}", points, None if labels is None else Path(labels))
        LidarDataset.__init__(self, points.parent, [entry], [], label_map or cls.default_label_map, True)
        return self

    @classmethod
    def _defaults(cls) -> dict:
        return {}

    @classmethod
    def open(cls, root: str | Path, split: str, strict: bool = True) -> LidarDataset:
        """Split ``split`` of the tree at ``root`` with the format's default options."""
        return cls(root, split, strict=strict)  # type: ignore[call-arg]

    @classmethod
    def open_if_present(cls, root: str | Path, split: str | None) -> LidarDataset | None:
        """Split ``split``, or None where the tree holds none of its scans (a split with scans that cannot
        be read is still an error)."""
        data = None if split is None else cls.open(root, split, strict=False)
        if data is None or not data.entries:
            return None
        data._raise_problems()
        return data

    @classmethod
    def write_synthetic(cls, out: Path, counts: Mapping[str, int], progress: Callable | None = None) -> None:
        """Write the synthetic twin at ``out`` with ``counts[split]`` scans in each split (seed 0), with
        the writer of :data:`stfbench.synth.worlds.WRITERS` named by ``twin_writer``."""
        from .synth.worlds import WRITERS

        WRITERS[cls.twin_writer](out, sum(counts.values()), 0, splits=counts, force=True, progress=progress)

    def __len__(self) -> int:
        return len(self.entries)

    def __getitem__(self, i: int) -> Scan:  # type: ignore[override]
        scan, problems = self.load(self.entries[i])
        if problems:
            first = problems[0].path
            raise DataError(first, "; ".join(p.problem if p.path == first else str(p) for p in problems))
        assert scan is not None
        return scan

    @property
    def ids(self) -> tuple[str, ...]:
        return tuple(e.scan_id for e in self.entries)

    @property
    def labelled(self) -> bool:
        return all(e.labels is not None for e in self.entries)

    def load(self, entry: Entry) -> tuple[Scan | None, list[DataError]]:
        """Read one entry; every problem found is returned instead of raised (for ``data check``)."""
        points, msgs = load_points(entry.points, self.channels)
        problems = [DataError(entry.points, m) for m in msgs]
        if points is not None:
            problems += [DataError(entry.points, m) for m in self._point_problems(points)]
        words = None
        if entry.labels is not None:
            words, msgs = load_labels(entry.labels, self.label_dtype, None if points is None else len(points))
            problems += [DataError(entry.labels, m) for m in msgs]
            if words is not None:
                unknown = self.label_map.unknown(words)
                if unknown.size:
                    shown = ", ".join(map(str, unknown[:10])) + (" ..." if unknown.size > 10 else "")
                    problems.append(DataError(entry.labels, f"unknown {self.format} label ids: {shown}"))
                problems += [DataError(entry.labels, m) for m in self._label_problems(words)]
        if problems or points is None:
            return None, problems
        return self._decode(entry, points, words), []

    def _point_problems(self, points: np.ndarray) -> list[str]:
        return []

    def _label_problems(self, words: np.ndarray) -> list[str]:
        return []

    def _decode(self, entry: Entry, points: np.ndarray, words: np.ndarray | None) -> Scan:
        raise NotImplementedError

    def _labels(self, raw: np.ndarray | None) -> np.ndarray | None:
        return None if raw is None else self.label_map.apply(raw)


def _scan_files(folder: Path, suffix: str) -> tuple[list[Path], list[DataError]]:
    """The ``*suffix`` files of ``folder`` in name order, and what is wrong with the folder or its entries
    (unreadable folder, dangling links, folders named like scans): never silently fewer files."""
    try:
        names = sorted(os.listdir(folder))
    except OSError as err:
        return [], [DataError(folder, f"cannot list folder: {err.strerror or err}")]
    files, problems = [], []
    for name in names:
        if not name.endswith(suffix):
            continue
        p = folder / name
        if p.is_file():
            files.append(p)
        else:
            problems.append(DataError(p, not_a_file(p) or f"is not a regular {suffix} file"))
    return files, problems


def _orphan_labels(labels_dir: Path, stems: set[str]) -> list[DataError]:
    if not labels_dir.is_dir():
        return []
    files, problems = _scan_files(labels_dir, ".label")
    return problems + [DataError(p, "label file without a scan") for p in files if p.stem not in stems]


def _check_frame_name(seq: str, frame: str) -> None:
    if not (seq.isdigit() and len(seq) == 2 and frame.isdigit() and len(frame) == 6):
        raise StfbenchError(f"scan id {seq}/{frame!r}: expected 'XX/NNNNNN' (two- and six-digit numbers)")


class SemanticKITTI(LidarDataset):
    """SemanticKITTI ``split`` (``train``, ``val`` or ``test``), sequences in the official order.

    Only the sequences of the split that exist under ``<root>/sequences`` are indexed, so a partial
    download (or the synthetic tree) works; the test split is read without labels.
    """

    format = "semantickitti"
    default_label_map = "semantickitti"
    synthetic = "synthetic-kitti"
    twin_writer = "semantickitti"
    SPLITS: ClassVar[Mapping[str, tuple[str, ...]]] = {
        "train": ("00", "01", "02", "03", "04", "05", "06", "07", "09", "10"),
        "val": ("08",),
        "test": tuple(f"{s:02d}" for s in range(11, 22)),
    }

    def __init__(self, root: str | Path, split: str = "train", label_map: str = "semantickitti", strict: bool = True):
        if split not in self.SPLITS:
            raise StfbenchError(f"unknown SemanticKITTI split {split!r}; valid: {', '.join(self.SPLITS)}")
        self.split = split
        entries, problems = self.index(Path(root), split)
        super().__init__(root, entries, problems, label_map, strict)

    def _selection(self) -> str:
        return f"split {self.split} (sequences {', '.join(self.SPLITS[self.split])})"

    @classmethod
    def index(cls, root: Path, split: str) -> tuple[list[Entry], list[DataError]]:
        seq_root = root / "sequences"
        if not seq_root.is_dir():
            hint = " (pass the folder above sequences/)" if root.name == "sequences" else ""
            return [], [DataError(root, f"missing folder sequences/ (expected sequences/XX/velodyne/*.bin){hint}")]
        entries: list[Entry] = []
        problems: list[DataError] = []
        for seq in cls.SPLITS[split]:
            folder = seq_root / seq
            if not folder.is_dir():
                continue
            velodyne, labels = folder / "velodyne", folder / "labels"
            if not velodyne.is_dir():
                problems.append(DataError(folder, "missing folder velodyne/"))
                continue
            labelled = split != "test"
            if labelled and not labels.is_dir():
                problems.append(DataError(folder, "missing folder labels/ (train and val sequences are labelled)"))
                continue
            bins, unreadable = _scan_files(velodyne, ".bin")
            problems += unreadable
            entries += [Entry(f"{seq}/{b.stem}", b, labels / f"{b.stem}.label" if labelled else None) for b in bins]
            if labelled:
                problems += _orphan_labels(labels, {b.stem for b in bins})
        return entries, problems

    def _decode(self, entry: Entry, points: np.ndarray, words: np.ndarray | None) -> Scan:
        raw = None if words is None else words & np.uint32(0xFFFF)
        instance = None if words is None else (words >> np.uint32(16)).astype(np.uint16)
        return Scan(points, self._labels(raw), raw, instance=instance, scan_id=entry.scan_id)

    @staticmethod
    def write(root: str | Path, scan: Scan) -> None:
        """Write ``scan`` (id ``"XX/NNNNNN"``) as SemanticKITTI files; labels only if it has raw labels."""
        seq, frame = scan.scan_id.split("/")
        _check_frame_name(seq, frame)
        folder = Path(root) / "sequences" / seq
        write_atomic(folder / "velodyne" / f"{frame}.bin", scan.points.astype(np.float32))
        if scan.raw_labels is not None:
            write_atomic(folder / "labels" / f"{frame}.label", encode_kitti_label(scan.raw_labels, scan.instance))


class SemanticSTF(LidarDataset):
    """SemanticSTF ``split`` (``train``, ``val`` or ``test``), optionally one or more weathers.

    Points have 5 float32 channels; intensity (0..255) is divided by 255 and the 5th channel becomes
    ``Scan.ring``. Labels are int32 raw ids 0..20 (``& 0xFFFF`` applied defensively). The weather of
    each scan comes from ``<split>/<split>.txt``; a scan missing from that list, or a listed stem
    without a scan, is an error. Published numbers are on ``val`` (PointDR's "test" loader reads val).
    """

    format = "semanticstf"
    default_label_map = "semanticstf"
    synthetic = "synthetic-stf"
    twin_writer = "semanticstf"
    clear_twin = "synthetic-stf-clear"
    heldout_split = None  # trained on (the Oracle), its val split is the evaluation itself
    channels = 5
    label_dtype = np.int32
    SPLITS: ClassVar[tuple[str, ...]] = ("train", "val", "test")

    def __init__(
        self,
        root: str | Path,
        split: str = "val",
        weather: str | Iterable[str] | None = None,
        label_map: str = "semanticstf",
        strict: bool = True,
    ):
        if split not in self.SPLITS:
            raise StfbenchError(f"unknown SemanticSTF split {split!r}; valid: {', '.join(self.SPLITS)}")
        weathers = (weather,) if isinstance(weather, str) else tuple(weather or WEATHERS)
        for w in weathers:
            if w not in WEATHERS:
                raise StfbenchError(f"unknown weather {w!r}; valid: {', '.join(WEATHERS)}")
        self.split, self.weathers = split, weathers
        entries, problems = self.index(Path(root), split)
        super().__init__(root, [e for e in entries if e.weather in weathers], problems, label_map, strict)

    def _selection(self) -> str:
        return f"split {self.split}, weather {', '.join(self.weathers)}"

    @classmethod
    def read_weather_list(cls, path: Path) -> tuple[dict[str, str], list[DataError]]:
        """Parse ``<split>.txt``: one ``stem,weather`` per line; blank lines are skipped."""
        weathers: dict[str, str] = {}
        problems: list[DataError] = []
        try:
            text = path.read_bytes().decode("utf-8")
        except OSError as err:
            return {}, [DataError(path, f"cannot read: {err.strerror or err}")]
        except UnicodeDecodeError as err:
            return {}, [
                DataError(path, f"not UTF-8 text (byte {err.start}: {err.object[err.start : err.start + 1]!r})")
            ]
        for k, line in enumerate(text.splitlines(), start=1):
            if not line.strip():
                continue
            parts = [s.strip() for s in line.split(",")]
            if len(parts) != 2 or not parts[0]:
                problems.append(DataError(path, f"line {k}: expected 'stem,weather', got {line!r}"))
            elif parts[1] not in WEATHERS:
                problems.append(
                    DataError(path, f"line {k}: unknown weather {parts[1]!r}; valid: {', '.join(WEATHERS)}")
                )
            elif parts[0] in weathers:
                problems.append(DataError(path, f"line {k}: scan {parts[0]} listed twice"))
            else:
                weathers[parts[0]] = parts[1]
        return weathers, problems

    @classmethod
    def index(cls, root: Path, split: str) -> tuple[list[Entry], list[DataError]]:
        folder = root / split
        if not folder.is_dir():
            return [], [DataError(root, f"missing folder {split}/")]
        velodyne, labels, listing = folder / "velodyne", folder / "labels", folder / f"{split}.txt"
        problems = [DataError(folder, f"missing folder {d.name}/") for d in (velodyne, labels) if not d.is_dir()]
        if not listing.is_file():
            problems.append(DataError(folder, f"missing weather list {listing.name}"))
        if problems:
            return [], problems
        weather_of, problems = cls.read_weather_list(listing)
        bins, unreadable = _scan_files(velodyne, ".bin")
        problems += unreadable
        stems = {b.stem for b in bins}
        entries = []
        for b in bins:
            if b.stem in weather_of:
                entries.append(Entry(f"{split}/{b.stem}", b, labels / f"{b.stem}.label", weather_of[b.stem]))
            else:
                problems.append(DataError(b, f"scan missing from the weather list {listing}"))
        problems += [DataError(listing, f"scan {s} is listed but {velodyne / s}.bin is missing")
                     for s in weather_of if s not in stems]  # fmt: skip
        problems += _orphan_labels(labels, stems)
        return entries, problems

    def _point_problems(self, points: np.ndarray) -> list[str]:
        problems = []
        intensity, ring = points[:, 3], points[:, 4]
        if ((intensity < 0) | (intensity > 255)).any():
            problems.append("intensity outside 0..255")
        if ((ring < 0) | (ring > 255) | (ring != np.round(ring))).any():
            problems.append("laser channel (5th value) is not an integer in 0..255")
        return problems

    def _label_problems(self, words: np.ndarray) -> list[str]:
        """SemanticSTF labels are plain ids (no instance bits above them): an id beyond 16 bits is corrupt,
        not an instance, and must not be read as its lower bits (``1 << 20`` would become 0)."""
        wide = words[words > 0xFFFF]
        if not wide.size:
            return []
        return [f"{wide.size} label ids do not fit in 16 bits (e.g. {int(wide[0])}); SemanticSTF ids are 0..20"]

    def _decode(self, entry: Entry, points: np.ndarray, words: np.ndarray | None) -> Scan:
        xyzi = np.ascontiguousarray(points[:, :4])
        xyzi[:, 3] /= np.float32(255.0)
        raw = None if words is None else words & 0xFFFF
        ring = points[:, 4].astype(np.uint8)
        return Scan(xyzi, self._labels(raw), raw, ring=ring, weather=entry.weather, scan_id=entry.scan_id)

    @staticmethod
    def write(root: str | Path, scan: Scan) -> None:
        """Write ``scan`` (id ``"<split>/<stem>"``): intensity x 255 rounded, ring as 5th channel."""
        split, stem = scan.scan_id.split("/")
        if split not in SemanticSTF.SPLITS or not stem:
            raise StfbenchError(f"scan id {scan.scan_id!r}: expected '<train|val|test>/<stem>'")
        if scan.ring is None:
            raise StfbenchError(f"scan {scan.scan_id}: SemanticSTF stores the laser ring; Scan.ring is missing")
        data = np.empty((len(scan), 5), dtype=np.float32)
        data[:, :3] = scan.xyz
        data[:, 3] = np.round(np.clip(scan.intensity, 0.0, 1.0) * np.float32(255.0))
        data[:, 4] = scan.ring
        folder = Path(root) / split
        write_atomic(folder / "velodyne" / f"{stem}.bin", data)
        raw = np.zeros(len(scan), np.int32) if scan.raw_labels is None else scan.raw_labels.astype(np.int32)
        write_atomic(folder / "labels" / f"{stem}.label", raw)

    @staticmethod
    def write_weather_list(root: str | Path, split: str, weather_of: Mapping[str, str]) -> None:
        """Write ``<split>/<split>.txt`` (sorted by stem) for the scans of a split."""
        bad = sorted({w for w in weather_of.values() if w not in WEATHERS})
        if bad:
            raise StfbenchError(f"unknown weather {bad[0]!r}; valid: {', '.join(WEATHERS)}")
        text = "".join(f"{stem},{weather_of[stem]}\n" for stem in sorted(weather_of))
        write_bytes_atomic(Path(root) / split / f"{split}.txt", text.encode())


class STFClear(SemanticKITTI):
    """The STF-like world in clear weather (:func:`stfbench.synth.worlds.write_stf_clear`): the SemanticSTF
    twin's val scans before the weather, in the SemanticKITTI layout (val = sequence 08). A reference
    target only: the weather's drop is measured from it."""

    format = "stf-clear"
    synthetic = "synthetic-stf-clear"
    twin_writer = "semanticstf-clear"
    heldout_split = None


def _minmax(i: np.ndarray) -> np.ndarray:
    lo, hi = (i.min(), i.max()) if i.size else (0.0, 0.0)
    return np.zeros_like(i) if hi <= lo else (i - lo) / (hi - lo)


#: How SynLiDAR intensity becomes ``Scan.intensity``; the range SynLiDAR stores is not documented.
SYNLIDAR_INTENSITY: Mapping[str, Callable[[np.ndarray], np.ndarray]] = {
    "minmax": _minmax,  # per-scan min-max to [0, 1], as LiDARWeather (norm_intensity_minmax=True)
    "raw": lambda i: i,  # as stored, as PointDR feeds it
    "clip": lambda i: np.clip(i, 0.0, 1.0),  # stored values clipped to [0, 1]
}


class SynLiDAR(LidarDataset):
    """SynLiDAR ``split`` (``train``: every ``XX`` folder from 00 to 49 present; PointDR trains on all of
    00-12), or the given ``sequences``. SynLiDAR has no held-out split; ``val`` (sequences 50-99) is where
    the synthetic twin keeps its held-out scans.

    ``intensity`` is one of :data:`SYNLIDAR_INTENSITY`; default ``minmax`` as LiDARWeather, the pipeline
    the paper builds on.
    """

    format = "synlidar"
    default_label_map = "synlidar"
    synthetic = "synthetic-synlidar"
    twin_writer = "synlidar"
    SPLITS: ClassVar[Mapping[str, tuple[str, ...]]] = {
        "train": tuple(f"{s:02d}" for s in range(50)),
        "val": tuple(f"{s:02d}" for s in range(50, 100)),
    }

    @classmethod
    def _defaults(cls) -> dict:
        return {"intensity": "minmax"}

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        sequences: Iterable[str] | None = None,
        intensity: str = "minmax",
        label_map: str = "synlidar",
        strict: bool = True,
    ):
        if split not in self.SPLITS:
            raise StfbenchError(f"unknown SynLiDAR split {split!r}; valid: {', '.join(self.SPLITS)}")
        if intensity not in SYNLIDAR_INTENSITY:
            raise StfbenchError(
                f"unknown SynLiDAR intensity option {intensity!r}; valid: {', '.join(SYNLIDAR_INTENSITY)}"
            )
        self.split, self.intensity = split, intensity
        self.sequences = None if sequences is None else tuple(sequences)
        entries, problems = self.index(Path(root), self.sequences, self.SPLITS[split])
        super().__init__(root, entries, problems, label_map, strict)

    def _selection(self) -> str:
        return "sequences " + (", ".join(self.sequences) if self.sequences else f"of split {self.split}")

    @staticmethod
    def sequence_root(root: Path) -> Path:
        return root / "sequences" if (root / "sequences").is_dir() else root

    @classmethod
    def index(
        cls, root: Path, sequences: Sequence[str] | None, split: Sequence[str] = ()
    ) -> tuple[list[Entry], list[DataError]]:
        """The scans of ``sequences``, or of the sequences of ``split`` that are present."""
        if not root.is_dir():
            return [], [DataError(root, "missing folder")]
        seq_root = cls.sequence_root(root)
        present = sorted(p.name for p in seq_root.iterdir() if p.is_dir() and p.name.isdigit())
        problems = [DataError(seq_root / s, "missing sequence folder") for s in (sequences or ()) if s not in present]
        entries: list[Entry] = []
        for seq in sequences or [s for s in present if s in split]:
            folder = seq_root / seq
            if not folder.is_dir():
                continue
            velodyne, labels = folder / "velodyne", folder / "labels"
            missing = [DataError(folder, f"missing folder {d.name}/") for d in (velodyne, labels) if not d.is_dir()]
            if missing:
                problems += missing
                continue
            bins, unreadable = _scan_files(velodyne, ".bin")
            problems += unreadable
            entries += [Entry(f"{seq}/{b.stem}", b, labels / f"{b.stem}.label") for b in bins]
            problems += _orphan_labels(labels, {b.stem for b in bins})
        return entries, problems

    def _decode(self, entry: Entry, points: np.ndarray, words: np.ndarray | None) -> Scan:
        raw = None if words is None else words & np.uint32(0xFFFF)
        points[:, 3] = SYNLIDAR_INTENSITY[self.intensity](points[:, 3])
        return Scan(points, self._labels(raw), raw, scan_id=entry.scan_id)

    @staticmethod
    def write(root: str | Path, scan: Scan) -> None:
        """Write ``scan`` (id ``"XX/NNNNNN"``) as ``<root>/XX/velodyne`` and ``<root>/XX/labels`` files."""
        seq, frame = scan.scan_id.split("/")
        _check_frame_name(seq, frame)
        folder = Path(root) / seq
        write_atomic(folder / "velodyne" / f"{frame}.bin", scan.points.astype(np.float32))
        if scan.raw_labels is not None:
            write_atomic(folder / "labels" / f"{frame}.label", encode_kitti_label(scan.raw_labels, None))


#: The dataset formats, by name; each is also a ``--source`` / ``--target`` kind (``KIND:PATH``), and its
#: synthetic twin a kind without a path.
DATASETS: Registry[type[LidarDataset]] = Registry.of(
    "dataset format", (SemanticKITTI, SemanticSTF, SynLiDAR, STFClear), key=lambda cls: cls.format
)


def guess_format(scan: Path) -> str:
    """The format of a lone scan file by where it lies: SemanticSTF keeps ``<split>/<split>.txt`` two levels
    above its scans; anything else is read as SemanticKITTI (SynLiDAR's files are the same format)."""
    split = Path(scan).parent.parent
    return "semanticstf" if (split / f"{split.name}.txt").is_file() else "semantickitti"


def export_predictions(out: str | Path, scan_id: str, train_ids: np.ndarray) -> Path:
    """Write predictions as ``<out>/sequences/<XX>/predictions/<stem>.label`` in SemanticKITTI raw ids.

    ``scan_id`` is ``"<sequence or split>/<stem>"``; ignore (255) is written as 0 (unlabeled), which
    the official evaluator counts as a miss for the ground-truth class.
    """
    group, _, stem = scan_id.partition("/")
    if not group or not stem or "/" in stem:
        raise StfbenchError(f"scan id {scan_id!r}: expected '<sequence>/<stem>'")
    path = Path(out) / "sequences" / group / "predictions" / f"{stem}.label"
    write_atomic(path, to_semantickitti_raw(np.asarray(train_ids)))
    return path


__all__ = [
    "DATASETS", "Entry", "LidarDataset", "STFClear", "SYNLIDAR_INTENSITY", "SemanticKITTI", "SemanticSTF",
    "SynLiDAR", "export_predictions", "guess_format",
]  # fmt: skip
