"""What the stfbench cache holds (:func:`~stfbench.paths.cache_root`), and removing what this version no
longer reads (``stfbench cache``, ``stfbench cache --prune``).

The cache holds the synthetic twins (``<format>-<key>``, :func:`~stfbench.engine.data.synthetic_tree`),
the default corrupted trees (``synthetic-kitti-c-<key>``, :func:`~stfbench.robustness.default_tree`) and
the file digests (``digests.json``). A tree's key digests the code that wrote it, so every change to the
generators or the corruptions makes new trees beside the old ones, which nothing reads again: a few
gigabytes per change at the ``cpu`` preset. Each entry is grouped with what belongs to its name (its lock
``.<name>.lock``, an interrupted write ``.<name>.<random>.partial`` or ``.tmp``, a replaced tree ``.<name>.old``) and
given one state:

- ``current``: this version of stfbench opens it (the key this code computes for the tree's own counts:
  :func:`~stfbench.engine.data.synthetic_key`; for a corrupted tree, the key of the held-out split of a
  current KITTI-like twin: :func:`~stfbench.robustness.default_tree_folder`);
- ``in use``: a process holds its lock (it is being written);
- ``stale``: a complete tree this version never opens (another version's code wrote it);
- ``incomplete``: leftovers of an interrupted write, or a tree without its completion mark.

``--prune`` removes the stale and incomplete entries that are not in use and were last used more than
``idle`` hours ago, and the digests of files that no longer exist (they cost a re-hash, never a wrong
answer). *Last used* is the latest of the folder's modification time (stamped at each open by this
version: :func:`~stfbench.engine.data.stamp_used`) and its files' access and modification times, which
another stfbench version sharing the cache moves as it reads (under ``relatime`` at most a day late,
hence the default of 48 hours; under ``noatime`` never: there only this version's stamps count). Files
the cache does not name as its own are listed and left alone.
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import shutil
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from .errors import StfbenchError
from .paths import cache_lock, cache_root

DIGESTS = "digests.json"
IDLE_HOURS = 48.0  # the default of ``--idle``: two days, as ``relatime`` moves access times once a day
_LEFTOVER = re.compile(r"^\.(?P<name>.+?)\.(?:[A-Za-z0-9_]+\.(?:partial|tmp)|old|lock)$")
_KEYED = re.compile(r"^(?P<kind>.+)-[0-9a-f]{16}$")
STATES = ("current", "in use", "stale", "incomplete", "not stfbench's")


@dataclass(frozen=True)
class Entry:
    """One name in the cache and everything on disk that belongs to it."""

    name: str
    kind: str  # "semantickitti twin", "corrupted tree", "file digests", "other"
    state: str  # one of STATES
    paths: tuple[Path, ...]
    size: int  # bytes, the files' apparent sizes
    last_used: float  # seconds since the epoch
    note: str = ""

    def idle_hours(self, now: float) -> float:
        return max(0.0, (now - self.last_used) / 3600)

    @property
    def removable(self) -> bool:
        return self.state in ("stale", "incomplete")


def _walk(path: Path) -> tuple[int, float]:
    """``(bytes, last used)`` of a file or a folder tree: the files' sizes, and the latest of the folders'
    modification times and the files' access and modification times (a folder's access time moves as
    anything lists it, this module included)."""
    try:
        st = path.lstat()
    except FileNotFoundError:
        return 0, 0.0
    if not path.is_dir() or path.is_symlink():
        return st.st_size, max(st.st_atime, st.st_mtime)
    size, last = 0, st.st_mtime
    for folder, _, files in os.walk(path):
        try:
            last = max(last, os.stat(folder).st_mtime)
        except FileNotFoundError:
            continue
        for name in files:
            try:
                f = os.lstat(os.path.join(folder, name))
            except FileNotFoundError:
                continue
            size, last = size + f.st_size, max(last, f.st_atime, f.st_mtime)
    return size, last


def _held(lock: Path) -> bool:
    """Does another open file hold ``lock`` (an flock, as :func:`~stfbench.paths.cache_lock` and
    :class:`~stfbench.records.RecordLock` take it)?"""
    try:
        fd = os.open(lock, os.O_RDONLY)
    except FileNotFoundError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)
    return False


def _twin_counts(cls, root: Path) -> dict[str, int]:
    """The scans per split of a synthetic twin, read from the tree (the splits of these formats are
    disjoint, so they add up to what the writer was asked for)."""
    counts = {}
    for split in cls.SPLITS:
        data = cls.open_if_present(root, split)
        if data is not None:
            counts[split] = len(data)
    return counts


def _current_corrupted(twins: Iterable[Path]) -> set[str]:
    """The corrupted trees' folder names this version opens: one per current KITTI-like twin with a
    held-out split (the default tree of a preset is its held-out scans, corrupted with seed 0)."""
    from .datasets import SemanticKITTI
    from .engine.digests import fingerprint
    from .robustness import default_tree_folder

    names = set()
    for root in twins:
        data = SemanticKITTI.open_if_present(root, SemanticKITTI.heldout_split)
        if data is not None:
            names.add(default_tree_folder(fingerprint(data, range(len(data)))))
    return names


def _tree_state(name: str, root: Path, kind: str) -> tuple[str, str]:
    """``(kind, state)`` of a complete-looking tree folder, before the corrupted trees are matched."""
    from .corruptions import MANIFEST
    from .datasets import DATASETS
    from .engine.data import synthetic_key

    if (root / MANIFEST).is_file():
        return "corrupted tree", "stale"  # made current by _current_corrupted
    cls = DATASETS.get(kind, None)
    if cls is None:
        return "other", "not stfbench's"
    if not (root / ".complete").is_file():
        return f"{kind} twin", "incomplete"
    try:
        current = name == f"{kind}-{synthetic_key(cls, _twin_counts(cls, root))}"
    except (StfbenchError, OSError):
        current = False  # a damaged tree is read by no version
    return f"{kind} twin", "current" if current else "stale"


def entries(root: Path | None = None) -> list[Entry]:
    """Every name in the cache at ``root`` (default :func:`~stfbench.paths.cache_root`), sorted."""
    root = Path(root) if root is not None else cache_root()
    if not root.is_dir():
        return []
    groups: dict[str, list[Path]] = {}
    for child in root.iterdir():
        match = _LEFTOVER.match(child.name)
        groups.setdefault(match["name"] if match else child.name, []).append(child)
    out, twins = [], []
    for name, paths in sorted(groups.items()):
        tree = root / name
        lock = root / f".{name}.lock"
        size, last = 0, 0.0
        for p in paths:
            s, t = _walk(p)
            size, last = size + s, max(last, t)
        keyed = _KEYED.match(name)
        if name == DIGESTS:
            kind, state = "file digests", "current"
        elif tree.is_dir() and keyed:
            kind, state = _tree_state(name, tree, keyed["kind"])
        elif tree.exists():
            kind, state = "other", "not stfbench's"
        else:
            kind, state = "leftovers", "incomplete"
        if state != "not stfbench's" and _held(lock):
            state = "in use"
        if state == "current" and kind.endswith(" twin") and keyed["kind"] == "semantickitti":
            twins.append(tree)
        out.append(Entry(name, kind, state, tuple(sorted(paths)), size, last))
    current = _current_corrupted(twins)
    out = [Entry(e.name, e.kind, "current", e.paths, e.size, e.last_used)
           if e.kind == "corrupted tree" and e.state == "stale" and e.name in current else e
           for e in out]  # fmt: skip
    return [_with_digest_note(e, root) if e.name == DIGESTS else e for e in out]


def _read_digests(path: Path) -> dict[str, list]:
    try:
        entries = json.loads(path.read_text())
    except FileNotFoundError:
        return {}
    except (OSError, ValueError) as err:
        raise StfbenchError(f"{path}: unreadable file digests ({err}); delete it (it is only a cache)") from None
    if not isinstance(entries, dict):
        raise StfbenchError(f"{path}: not a JSON object of file digests; delete it (it is only a cache)")
    return entries


def _with_digest_note(e: Entry, root: Path) -> Entry:
    try:
        digests = _read_digests(root / DIGESTS)
    except StfbenchError as err:
        return Entry(e.name, e.kind, "incomplete", e.paths, e.size, e.last_used, str(err))
    missing = sum(not os.path.exists(p) for p in digests)
    return Entry(e.name, e.kind, e.state, e.paths, e.size, e.last_used,
                 f"{len(digests)} files, {missing} of them gone")  # fmt: skip


@dataclass(frozen=True)
class Pruned:
    removed: tuple[Entry, ...]
    kept: tuple[tuple[Entry, str], ...]  # removable entries left, and why
    digests_dropped: int


def prune(
    root: Path | None = None, idle_hours: float = IDLE_HOURS, now: float | None = None,
    said: Callable[[str], None] | None = None,
) -> Pruned:  # fmt: skip
    """Remove the stale and incomplete entries idle for more than ``idle_hours`` and not in use, then the
    digests of files that are gone (module docstring). Each tree is taken under its lock, renamed to a
    ``.partial`` leftover (so an interrupted prune leaves an incomplete entry, never a half tree under its
    name) and deleted."""
    if idle_hours < 0:
        raise StfbenchError(f"--idle {idle_hours:g}: hours must be 0 or more")
    root = Path(root) if root is not None else cache_root()
    now = time.time() if now is None else now
    removed, kept = [], []
    for e in entries(root):
        if not e.removable:
            continue
        if e.idle_hours(now) < idle_hours:
            kept.append((e, f"used {e.idle_hours(now):.1f} h ago (--idle {idle_hours:g})"))
            continue
        if _remove(root, e):
            removed.append(e)
            if said:
                said(f"removed {e.name} ({e.kind}, {e.state}, {human(e.size)})")
        else:
            kept.append((e, "taken by another process meanwhile"))
    return Pruned(tuple(removed), tuple(kept), _prune_digests(root) if (root / DIGESTS).exists() else 0)


def _remove(root: Path, e: Entry) -> bool:
    lock = root / f".{e.name}.lock"
    fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        for path in e.paths:
            if path == lock or not path.exists():
                continue
            if path.is_dir() and not path.is_symlink():
                doomed = path.with_name(f".{e.name}.pruning.partial")
                shutil.rmtree(doomed, ignore_errors=True)
                path.rename(doomed)
                shutil.rmtree(doomed)
            else:
                path.unlink()
        lock.unlink(missing_ok=True)  # the lock's takers check that they hold the file under its name
        return True
    except OSError as err:
        raise StfbenchError(f"{root / e.name}: cannot remove ({err.strerror or err})") from None
    finally:
        os.close(fd)


def _prune_digests(root: Path) -> int:
    """Drop the digests of files that no longer exist, under the digests' lock (runs adding theirs meanwhile
    merge under the same lock)."""
    from .formats import write_bytes_atomic

    path = root / DIGESTS
    with cache_lock(DIGESTS):
        try:
            digests = _read_digests(path)
        except StfbenchError:
            return 0  # a damaged file is an incomplete entry: removed whole once idle
        kept = {p: v for p, v in digests.items() if os.path.exists(p)}
        if len(kept) < len(digests):
            write_bytes_atomic(path, json.dumps(kept).encode())
    return len(digests) - len(kept)


def human(size: float) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if size < 1000 or unit == "GB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1000
    raise AssertionError


def _ago(hours: float) -> str:
    if hours < 1:
        return f"{hours * 60:.0f} min ago"
    return f"{hours:.1f} h ago" if hours < 48 else f"{hours / 24:.1f} d ago"


def render(found: Sequence[Entry], root: Path, now: float | None = None) -> str:
    """The listing ``stfbench cache`` prints: one row per entry, and what ``--prune`` would free."""
    from tabulate import tabulate

    now = time.time() if now is None else now
    if not found:
        return f"cache {root}: empty"
    total = sum(e.size for e in found)
    removable = [e for e in found if e.removable]
    rows = [(e.name, e.kind, human(e.size), e.state, _ago(e.idle_hours(now)), e.note) for e in found]
    table = tabulate(rows, headers=("name", "kind", "size", "state", "last used", "note"), tablefmt="github")
    lines = [f"cache {root}: {human(total)} in {len(found)} entries", "", table, ""]
    if removable:
        lines.append(f"{len(removable)} stale or incomplete entries hold {human(sum(e.size for e in removable))}: "
                     f"`stfbench cache --prune` removes those idle for more than {IDLE_HOURS:g} h "
                     "(--idle HOURS to change)")  # fmt: skip
    else:
        lines.append("nothing stale: every tree is one this version of stfbench opens")
    return "\n".join(lines)


__all__ = ["DIGESTS", "Entry", "IDLE_HOURS", "Pruned", "STATES", "entries", "human", "prune", "render"]
