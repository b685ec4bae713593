"""The protocol guard: target labels are read only by the final evaluation.

A :class:`GuardedTarget` owns the target dataset. Training and model selection get
:meth:`GuardedTarget.unlabelled`, a view whose scans are read *without opening a label file*
(``Scan.labels`` is ``None``); asking it for labels raises :class:`ProtocolError`. The final
evaluation calls :meth:`GuardedTarget.release`, which the engine does once, after training and after
the checkpoint that is evaluated has been fixed; only the released view reads labels. There is no
other way to the target's labels through the engine. One thing touches the label files before
training, as opaque bytes: the run's data fingerprint (:meth:`GuardedTarget.fingerprint`) hashes them, so that
a relabelled tree is another configuration; the digest only names the record and checkpoint, and no
random stream or training input derives from it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

from ..datasets import Entry, LidarDataset
from ..errors import StfbenchError
from ..scan import Scan
from .digests import fingerprint


class ProtocolError(StfbenchError):
    """Something tried to read target labels before the final evaluation."""


class _View(Sequence[Scan]):
    """Scans of a dataset read through a fixed list of entries."""

    def __init__(self, dataset: LidarDataset, entries: Sequence[Entry]):
        self._dataset = dataset
        self._entries = list(entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __getitem__(self, i: int) -> Scan:  # type: ignore[override]
        scan, problems = self._dataset.load(self._entries[i])
        if problems:
            raise problems[0]
        assert scan is not None
        return scan

    @property
    def ids(self) -> tuple[str, ...]:
        return tuple(e.scan_id for e in self._entries)


class UnlabelledTarget(_View):
    """Target scans as training may see them: points, ring and weather, never labels (no label file is
    even opened: the entries have none)."""

    def __init__(self, dataset: LidarDataset, indices: Sequence[int]):
        super().__init__(dataset, [replace(dataset.entries[i], labels=None) for i in indices])

    def labelled(self, i: int) -> Scan:
        raise ProtocolError(
            f"target labels are withheld until the final evaluation (asked for {self._entries[i].scan_id}); "
            "training and model selection may only use source labels"
        )


class LabelledTarget(_View):
    """The released target: scans with labels, for the final evaluation only."""

    def __getitem__(self, i: int) -> Scan:  # type: ignore[override]
        entry = self._entries[i]
        if entry.labels is None:
            raise StfbenchError(f"{entry.points}: the target has no labels to evaluate against")
        return super().__getitem__(i)


class GuardedTarget:
    """Holds the target; hands out the unlabelled view freely and the labelled one once, at the end."""

    def __init__(self, dataset: LidarDataset, indices: Sequence[int]):
        self._dataset = dataset
        self._indices = list(indices)
        self._released = False

    def unlabelled(self) -> UnlabelledTarget:
        return UnlabelledTarget(self._dataset, self._indices)

    def fingerprint(self) -> str:
        """The digest of the target's files, labels as opaque bytes (module docstring)."""
        return fingerprint(self._dataset, self._indices)

    @property
    def released(self) -> bool:
        return self._released

    def release(self) -> LabelledTarget:
        """The labelled target for the final evaluation; the engine calls this after training only."""
        if not all(self._dataset.entries[i].labels is not None for i in self._indices):
            missing = next(self._dataset.entries[i] for i in self._indices if self._dataset.entries[i].labels is None)
            raise StfbenchError(f"{missing.points}: the target has no labels, so it cannot be evaluated")
        self._released = True
        return LabelledTarget(self._dataset, [self._dataset.entries[i] for i in self._indices])
