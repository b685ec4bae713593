"""Where the scans of a run come from: ``--source`` and ``--target`` specs, subsets and fingerprints.

``synthetic-kitti``, ``synthetic-synlidar`` and ``synthetic-stf`` are the embedded synthetic worlds,
generated once per size and cached by content hash under ``$STFBENCH_CACHE`` (default
``~/.cache/stfbench``): the hash covers the generator's source code, so a change to the generator makes
a new tree. ``semantickitti:PATH``, ``synlidar:PATH`` and ``semanticstf:PATH`` are real trees.

The source is the SemanticKITTI train split (SynLiDAR: all sequences); its held-out part is the val
split (synthetic SynLiDAR: the last scans). The target is SemanticSTF's val split, the split published
numbers use. A preset that uses fewer scans than a split holds takes them evenly spaced, in order.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..datasets import LidarDataset, SemanticKITTI, SemanticSTF, SynLiDAR
from ..errors import DataError, StfbenchError
from ..paths import cache_root
from ..scan import Scan
from .guard import GuardedTarget
from .presets import Preset

SOURCES = ("synthetic-kitti", "synthetic-synlidar", "semantickitti", "synlidar")
TARGETS = ("synthetic-stf", "semanticstf")
_SYNTH_DOMAIN = {"synthetic-kitti": "semantickitti", "synthetic-synlidar": "synlidar", "synthetic-stf": "semanticstf"}


@dataclass(frozen=True)
class DataSpec:
    kind: str
    path: Path | None = None

    @property
    def synthetic(self) -> bool:
        return self.kind.startswith("synthetic-")

    def __str__(self) -> str:
        return self.kind if self.path is None else f"{self.kind}:{self.path}"


def parse_spec(text: str, role: str) -> DataSpec:
    """``KIND`` for the synthetic worlds or ``KIND:PATH`` for a real tree; ``role`` is source or target."""
    valid = SOURCES if role == "source" else TARGETS
    kind, sep, path = text.partition(":")
    if kind not in valid:
        raise StfbenchError(f"--{role} {text!r}: unknown kind {kind!r}; valid: {', '.join(valid)}")
    if kind.startswith("synthetic-"):
        if sep:
            raise StfbenchError(f"--{role} {text!r}: {kind} takes no path")
        return DataSpec(kind)
    if not path:
        raise StfbenchError(f"--{role} {text!r}: {kind} needs a path, e.g. {kind}:/data/{kind}")
    root = Path(path).expanduser()
    if not root.is_dir():
        raise StfbenchError(f"--{role} {text!r}: {root} is not a folder")
    return DataSpec(kind, root)


def _generator_digest() -> str:
    """A digest of the code that writes synthetic trees (a change to it means new data)."""
    here = Path(__file__).resolve().parents[1]
    files = sorted((here / "synth").glob("*.py")) + [here / n for n in ("datasets.py", "formats.py", "taxonomy.py")]
    h = hashlib.sha256()
    for f in files:
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def synthetic_tree(kind: str, counts: dict[str, int], progress=None) -> tuple[Path, str]:
    """The cached synthetic tree for ``kind`` with split ``counts`` (generated if missing), and its key."""
    from ..synth import worlds

    domain = _SYNTH_DOMAIN[kind]
    key = hashlib.sha256(json.dumps([domain, counts, 0, _generator_digest()], sort_keys=True).encode()).hexdigest()[:16]
    out = cache_root() / f"{domain}-{key}"
    if out.is_dir() and (out / ".complete").is_file():
        return out, key
    total = sum(counts.values())
    if domain == "semantickitti":
        worlds.write_semantickitti(out, total, 0, val_scans=counts["val"], force=True, progress=progress)
    elif domain == "synlidar":
        worlds.write_synlidar(out, total, 0, force=True, progress=progress)
    else:
        worlds.write_semanticstf(out, total, 0, splits=counts, force=True, progress=progress)
    (out / ".complete").write_text(key)
    return out, key


def _spread(n_available: int, wanted: int | None) -> list[int]:
    """``wanted`` indices evenly spaced over ``range(n_available)`` (all of them for None)."""
    if wanted is None or wanted >= n_available:
        return list(range(n_available))
    return sorted({int(i) for i in np.linspace(0, n_available - 1, wanted).round()})


class Subset(Sequence[Scan]):
    def __init__(self, dataset: LidarDataset, indices: Sequence[int]):
        self.dataset, self.indices = dataset, list(indices)

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i: int) -> Scan:  # type: ignore[override]
        return self.dataset[self.indices[i]]

    @property
    def ids(self) -> tuple[str, ...]:
        return tuple(self.dataset.entries[i].scan_id for i in self.indices)

    def fingerprint(self) -> str:
        return fingerprint(self.dataset, self.indices)


def fingerprint(dataset: LidarDataset, indices: Sequence[int]) -> str:
    """A digest of the *contents* of every file a run reads (points and labels), in the run's order.

    A tree whose labels were rewritten in place, with the same sizes, gets another fingerprint, so a
    record made on the old tree is never reused for the new one. Each file's SHA-256 is cached by
    path, size, inode and modification times (:class:`_DigestCache`), so only new or changed files are
    read. Target label files are hashed here as opaque bytes, before training: the digest only keys the
    record (no random stream derives from it) and they are never decoded before the final evaluation.
    """
    h = hashlib.sha256(dataset.format.encode())
    with _DigestCache() as cache:
        for i in indices:
            e = dataset.entries[i]
            h.update(e.scan_id.encode())
            for p in (e.points, e.labels):
                if p is not None:
                    h.update(f"{p.name}:{cache.digest(p)};".encode())
    return h.hexdigest()[:16]


class _DigestCache:
    """SHA-256 digests of files, kept in ``<cache>/digests.json`` keyed by what changes with a file's bytes.

    The key is (size, inode, mtime_ns, ctime_ns): a rewrite in place changes the modification times
    even when the size stays. An unwritable cache folder just means no caching.
    """

    def __init__(self) -> None:
        self.path = cache_root() / "digests.json"
        self.entries: dict[str, list] = {}
        self.dirty = False

    def __enter__(self) -> _DigestCache:
        try:
            self.entries = json.loads(self.path.read_text())
        except (OSError, ValueError):
            self.entries = {}
        return self

    def __exit__(self, *exc) -> None:
        if self.dirty and exc[0] is None:
            from ..formats import write_bytes_atomic

            try:
                write_bytes_atomic(self.path, json.dumps(self.entries).encode())
            except StfbenchError:
                pass  # a cache that cannot be written costs time, not correctness

    def digest(self, path: Path) -> str:
        try:
            st = path.stat()
            if not path.is_file():
                raise IsADirectoryError(21, "not a regular file")
            key = [st.st_size, st.st_ino, st.st_mtime_ns, st.st_ctime_ns]
            name = str(path.resolve())
            cached = self.entries.get(name)
            if cached is not None and cached[:4] == key:
                return cached[4]
            with open(path, "rb") as f:
                value = _sha256(f)
        except FileNotFoundError:
            return "missing"  # reported, with the file's name, when the run reads it
        except OSError as err:
            raise DataError(path, f"cannot read: {err.strerror or err}") from None
        self.entries[name] = [*key, value]
        self.dirty = True
        return value


def _sha256(f) -> str:
    h = hashlib.sha256()
    for block in iter(lambda: f.read(1 << 20), b""):
        h.update(block)
    return h.hexdigest()


@dataclass
class Source:
    train: Subset
    val: Subset | None
    spec: DataSpec
    root: Path


def open_source(spec: DataSpec, preset: Preset, progress=None) -> Source:
    if spec.synthetic:
        if preset.source_scans is None:
            raise StfbenchError(f"preset {preset.name} trains on whole datasets; give --source semantickitti:PATH")
        n_val = preset.source_val_scans
        root, _ = synthetic_tree(spec.kind, {"train": preset.source_scans, "val": n_val}, progress)
    else:
        assert spec.path is not None
        root = spec.path
    if spec.kind in ("synthetic-kitti", "semantickitti"):
        train = SemanticKITTI(root, "train")
        val = SemanticKITTI(root, "val") if (root / "sequences" / "08").is_dir() else None
        t_idx = _spread(len(train), preset.source_scans)
        v_sub = Subset(val, _spread(len(val), preset.source_val_scans)) if val and preset.source_val_scans else None
        return Source(Subset(train, t_idx), v_sub, spec, root)
    data = SynLiDAR(root)
    if spec.synthetic:  # the generator appended the held-out scans
        n_train = preset.source_scans or 0
        train = Subset(data, range(n_train))
        val = Subset(data, range(n_train, len(data))) if len(data) > n_train else None
        return Source(train, val, spec, root)
    return Source(Subset(data, _spread(len(data), preset.source_scans)), None, spec, root)


def open_target(spec: DataSpec, preset: Preset, progress=None) -> tuple[GuardedTarget, Path, str]:
    """The guarded target (SemanticSTF val), its root and the fingerprint of what it reads."""
    if spec.synthetic:
        if preset.target_scans is None:
            raise StfbenchError(f"preset {preset.name} evaluates whole datasets; give --target semanticstf:PATH")
        root, _ = synthetic_tree(spec.kind, {"val": preset.target_scans, "train": 0, "test": 0}, progress)
    else:
        assert spec.path is not None
        root = spec.path
    val = SemanticSTF(root, "val")
    indices = _spread(len(val), preset.target_scans)
    return GuardedTarget(val, indices), root, fingerprint(val, indices)
