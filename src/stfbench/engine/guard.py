"""The protocol guard: target labels are read only by the final evaluation.

A :class:`GuardedTarget` owns the target dataset (and another owns the clear target). Training never
receives either: it gets the labelled source alone. The final evaluation calls
:meth:`GuardedTarget.release`, which the engine does once per guard, after training and after the
checkpoint that is evaluated has been fixed; a second release is a :class:`ProtocolError`, and only the
released view reads labels. There is no other way to the target's labels through the engine (a test
traces every label file read against each guard's release). One thing touches the label files before
training, as opaque bytes: the run's data fingerprint (:meth:`GuardedTarget.fingerprint`) hashes them, so that
a relabelled tree is another configuration; the digest only names the record and checkpoint, and no
random stream or training input derives from it.
"""

from __future__ import annotations

from collections.abc import Sequence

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


class LabelledTarget(_View):
    """The released target: scans with labels, for the final evaluation only."""

    def __getitem__(self, i: int) -> Scan:  # type: ignore[override]
        entry = self._entries[i]
        if entry.labels is None:
            raise StfbenchError(f"{entry.points}: the target has no labels to evaluate against")
        return super().__getitem__(i)


class GuardedTarget:
    """Holds the target; hands out its labelled view once, at the end."""

    def __init__(self, dataset: LidarDataset, indices: Sequence[int]):
        self._dataset = dataset
        self._indices = list(indices)
        self._released = False

    def fingerprint(self) -> str:
        """The digest of the target's files, labels as opaque bytes (module docstring)."""
        return fingerprint(self._dataset, self._indices)

    @property
    def released(self) -> bool:
        return self._released

    def release(self) -> LabelledTarget:
        """The labelled target for the final evaluation; the engine calls this after training only, once."""
        if self._released:
            raise ProtocolError(f"{self._dataset.root}: the target was released once already; its labels go to "
                                "one final evaluation")  # fmt: skip
        if not all(self._dataset.entries[i].labels is not None for i in self._indices):
            missing = next(self._dataset.entries[i] for i in self._indices if self._dataset.entries[i].labels is None)
            raise StfbenchError(f"{missing.points}: the target has no labels, so it cannot be evaluated")
        self._released = True
        return LabelledTarget(self._dataset, [self._dataset.entries[i] for i in self._indices])
