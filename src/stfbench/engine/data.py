"""Where the scans of a run come from: ``--source`` and ``--target`` specs, subsets and fingerprints.

A spec is a registered dataset with a path, ``KIND:PATH`` (``semantickitti:/data/kitti``), or a dataset's
embedded synthetic twin, ``KIND`` alone (``synthetic-kitti``, ``synthetic-stf``, ``synthetic-synlidar``).
Each dataset class says which split a role reads (:mod:`stfbench.datasets`): the source trains on its
``train_split`` and reports in-domain scores on its ``heldout_split``; the target is its ``eval_split``
(SemanticSTF val, the split published numbers use; SemanticKITTI val, sequence 08) unless a split is
given. Synthetic twins are generated once per size and cached by content hash under
``$STFBENCH_CACHE`` (default ``~/.cache/stfbench``): the hash covers the generator's source code and
that of every stfbench module it imports, so a change to any of it makes a new tree. A preset that
uses fewer scans than a split holds takes them evenly spaced, in order.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..datasets import DATASETS, LidarDataset
from ..errors import StfbenchError
from ..paths import cache_root, open_cached, say_generating
from ..scan import Scan
from .digests import PACKAGE, code_digest, fingerprint
from .guard import GuardedTarget
from .presets import Preset


def kinds() -> dict[str, tuple[type[LidarDataset], bool]]:
    """Every spec kind: ``kind -> (dataset class, synthetic)``, the synthetic twins first."""
    out = {cls.synthetic: (cls, True) for cls in DATASETS.values()}
    return out | {name: (cls, False) for name, cls in DATASETS.items()}


@dataclass(frozen=True)
class DataSpec:
    kind: str
    path: Path | None = None

    @property
    def dataset(self) -> type[LidarDataset]:
        return kinds()[self.kind][0]

    @property
    def synthetic(self) -> bool:
        return self.path is None

    def __str__(self) -> str:
        return self.kind if self.path is None else f"{self.kind}:{self.path}"


def parse_spec(text: str, role: str) -> DataSpec:
    """``KIND`` for a synthetic twin or ``KIND:PATH`` for a real tree; ``role`` (source, target) names the
    flag in messages."""
    valid = kinds()
    kind, sep, path = text.partition(":")
    if kind not in valid:
        raise StfbenchError(f"--{role} {text!r}: unknown kind {kind!r}; valid: {', '.join(valid)}")
    if valid[kind][1]:
        if sep:
            raise StfbenchError(f"--{role} {text!r}: {kind} takes no path")
        return DataSpec(kind)
    if not path:
        raise StfbenchError(f"--{role} {text!r}: {kind} needs a path, e.g. {kind}:/data/{kind}")
    root = Path(path).expanduser()
    if not root.is_dir():
        raise StfbenchError(f"--{role} {text!r}: {root} is not a folder")
    return DataSpec(kind, root)


_GENERATOR_DIGESTS: dict[str, str] = {}  # the package's sources -> their generator digest, in this process


def _generator_digest() -> str:
    """A digest of the code that writes synthetic trees and of all it imports (a change to it means new
    data): the synthetic worlds, the dataset writers and the label maps.

    Finding what they import parses each module they reach (0.15 s here), and a run asks three times
    (one per dataset it opens); the answer is kept for the process, keyed by the bytes of every source
    file of the package (4 ms to read and hash), so an edit anywhere is still seen. The memo is here,
    not in :func:`code_digest`, because ``engine/digests.py`` is part of the corruption code's digest:
    editing it would make every robustness record stale."""
    sources = hashlib.sha256(str(PACKAGE).encode())
    for path in sorted(PACKAGE.rglob("*.py")):
        sources.update(f"{path.relative_to(PACKAGE).as_posix()}\0".encode() + path.read_bytes())
    key = sources.hexdigest()
    if key not in _GENERATOR_DIGESTS:
        synth = sorted(f"stfbench.synth.{p.stem}" for p in (PACKAGE / "synth").glob("*.py"))
        _GENERATOR_DIGESTS[key] = code_digest([*synth, "stfbench.datasets", "stfbench.formats", "stfbench.taxonomy"])
    return _GENERATOR_DIGESTS[key]


def synthetic_key(dataset: type[LidarDataset], counts: Mapping[str, int]) -> str:
    """The key of the synthetic twin of ``dataset`` with ``counts[split]`` scans per split (seed 0), as this
    code writes it: the first 16 hex digits of SHA-256 over the format, the counts and
    :func:`_generator_digest`. The twin lives at ``<cache>/<format>-<key>``."""
    counts = {split: int(n) for split, n in sorted(counts.items()) if n}
    return hashlib.sha256(
        json.dumps([dataset.format, counts, 0, _generator_digest()], sort_keys=True).encode()
    ).hexdigest()[:16]


def synthetic_tree(dataset: type[LidarDataset], counts: Mapping[str, int], progress=None) -> tuple[Path, str]:
    """The cached synthetic twin of ``dataset`` with ``counts[split]`` scans per split (generated if
    missing), and its key (:func:`synthetic_key`)."""
    counts = {split: int(n) for split, n in sorted(counts.items()) if n}
    key = synthetic_key(dataset, counts)
    out = cache_root() / f"{dataset.format}-{key}"

    def make() -> None:
        splits = ", ".join(f"{split}: {n} scans" for split, n in counts.items())
        say_generating(f"the synthetic {dataset.format} twin ({splits})", out)
        dataset.write_synthetic(out, counts, progress)
        (out / ".complete").write_text(key)

    return open_cached(out, ".complete", make), key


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


@dataclass
class Source:
    train: Subset
    val: Subset | None
    spec: DataSpec
    root: Path


def open_source(spec: DataSpec, preset: Preset, progress=None) -> Source:
    """The source's training scans and held-out scans (None where the dataset or the preset has none)."""
    cls = spec.dataset
    if spec.synthetic:
        if preset.source_scans is None:
            raise StfbenchError(f"preset {preset.name} trains on whole datasets; give --source {cls.format}:PATH")
        counts = {cls.train_split: preset.source_scans}
        if cls.heldout_split:
            counts[cls.heldout_split] = preset.source_val_scans
        root, _ = synthetic_tree(cls, counts, progress)
    else:
        assert spec.path is not None
        root = spec.path
    train = cls.open(root, cls.train_split)
    val = cls.open_if_present(root, cls.heldout_split) if preset.source_val_scans else None
    v_sub = Subset(val, _spread(len(val), preset.source_val_scans)) if val is not None else None
    return Source(Subset(train, _spread(len(train), preset.source_scans)), v_sub, spec, root)


def open_target(spec: DataSpec, preset: Preset, progress=None, split: str | None = None) -> GuardedTarget:
    """The guarded target: ``split`` (default the dataset's ``eval_split``) of ``spec``'s tree."""
    cls = spec.dataset
    split = split or cls.eval_split
    if split not in cls.SPLITS:
        raise StfbenchError(f"--split {split!r}: {cls.format} has the splits {', '.join(cls.SPLITS)}")
    if spec.synthetic:
        if preset.target_scans is None:
            raise StfbenchError(f"preset {preset.name} evaluates whole datasets; give --target {cls.format}:PATH")
        root, _ = synthetic_tree(cls, {split: preset.target_scans}, progress)
    else:
        assert spec.path is not None
        root = spec.path
    dataset = cls.open(root, split)
    return GuardedTarget(dataset, _spread(len(dataset), preset.target_scans))


def open_clear_target(spec: DataSpec, preset: Preset, progress=None, split: str | None = None) -> GuardedTarget | None:
    """The clear-weather counterpart of a synthetic target (``clear_twin``: the same streets before the
    weather), guarded like the target; None for a real target, another split, or a dataset without one."""
    cls = spec.dataset
    if not spec.synthetic or cls.clear_twin is None or split not in (None, cls.eval_split):
        return None
    return open_target(parse_spec(cls.clear_twin, "target"), preset, progress)
