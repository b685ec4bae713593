"""What the stfbench cache holds (:func:`~stfbench.paths.cache_root`), and removing what this version no
longer reads (``stfbench cache``, ``stfbench cache --prune``).

The cache holds the synthetic twins (``<format>-<key>``, :func:`~stfbench.engine.data.synthetic_tree`),
the default corrupted trees (``synthetic-kitti-c-<key>``, :func:`~stfbench.robustness.default_tree`) and
the file digests (``digests.json``). A tree's key digests the code that wrote it, so every change to the
generators or the corruptions makes new trees beside the old ones, which nothing reads again: a few
gigabytes per change at the ``cpu`` preset. An entry is one such name with what belongs to it (an
interrupted write ``.<name>.<random>.partial`` or ``.tmp``, a replaced tree ``.<name>.old``; its writers'
lock ``.<name>.lock`` and readers' lock ``.<name>.readers`` are never removed), in one state:

- ``current``: this version of stfbench opens it (the key this code computes for the tree's own counts:
  :func:`~stfbench.engine.data.synthetic_key`; for a corrupted tree, the key of the held-out split of a
  current KITTI-like twin: :func:`~stfbench.robustness.default_tree_folder`);
- ``stale``: a complete tree this version never opens (another version's code wrote it);
- ``incomplete``: leftovers of an interrupted write, or a tree without its completion mark;
- ``unreadable`` (this user cannot read it), ``not stfbench's`` (a name stfbench does not write, or a
  folder without the mark of its writer): listed, never removed.

An entry is also *in use* while a process holds one of its locks: writing it, or reading it (every run
holds the readers' lock of each cached tree it opens, shared, until it ends:
:func:`~stfbench.paths.hold_for_reading`).
``--prune`` removes the stale and incomplete entries not in use and last used more than ``idle`` hours
ago, each judged again under its lock, and the digests of files that no longer exist (a re-hash, never a
wrong answer). *Last used* is the latest of the folder's modification time (stamped at each open:
:func:`~stfbench.paths.stamp_used`) and its files' access and modification times. Versions before
this module neither hold nor stamp; their runs move only the access times, under ``relatime`` at most a
day late, hence the default of 48 hours (under ``noatime`` never: do not prune while one runs).
"""

from __future__ import annotations

import fcntl
import functools
import json
import os
import re
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from .errors import StfbenchError
from .paths import cache_lock, cache_root

DIGESTS = "digests.json"
IDLE_HOURS = 48.0  # the default of ``--idle``: two days, as ``relatime`` moves access times once a day
_LEFTOVER = re.compile(r"^\.(?P<name>.+?)\.(?:[A-Za-z0-9_]+\.(?:partial|tmp)|old|lock|readers)$")
_KEYED = re.compile(r"^(?P<kind>.+)-[0-9a-f]{16}$")
STATES = ("current", "stale", "incomplete", "unreadable", "not stfbench's")
PRUNABLE = ("stale", "incomplete")  # the states --prune removes, where not in use and idle


@dataclass(frozen=True)
class Entry:
    """One name in the cache and everything on disk that belongs to it (its lock files aside: they stay,
    so that a process waiting on one never holds a file nobody else can see)."""

    name: str
    kind: str  # "semantickitti twin", "corrupted tree", "file digests", "leftovers", "other"
    state: str  # one of STATES
    in_use: bool  # a process holds a lock of it: writing it, or reading it (``paths.hold_for_reading``)
    paths: tuple[Path, ...]
    size: int  # bytes, the files' apparent sizes
    last_used: float  # seconds since the epoch
    note: str = ""

    def idle_hours(self, now: float) -> float:
        return max(0.0, (now - self.last_used) / 3600)

    @property
    def removable(self) -> bool:
        return self.state in PRUNABLE and not self.in_use


def _walk(path: Path) -> tuple[int, float]:
    """``(bytes, last used)`` of a file or a folder tree: the files' sizes, and the latest of the folders'
    modification times and the files' access and modification times (a folder's access time moves as
    anything lists it, this module included). Links are not followed."""
    try:
        st = path.lstat()
    except FileNotFoundError:
        return 0, 0.0
    if path.is_symlink() or not path.is_dir():
        return st.st_size, max(st.st_atime, st.st_mtime)
    size, last = 0, st.st_mtime
    for folder, _, files in os.walk(path):
        try:
            last = max(last, os.stat(folder).st_mtime)
        except OSError:
            continue
        for name in files:
            try:
                f = os.lstat(os.path.join(folder, name))
            except OSError:
                continue
            size, last = size + f.st_size, max(last, f.st_atime, f.st_mtime)
    return size, last


def _held(lock: Path) -> bool:
    """Does an open file hold ``lock`` (an flock: :func:`~stfbench.paths.cache_lock` writing,
    :func:`~stfbench.paths.hold_for_reading` reading, :class:`~stfbench.records.RecordLock`)? A lock this
    user cannot open counts as held."""
    try:
        fd = os.open(lock, os.O_RDONLY)
    except FileNotFoundError:
        return False
    except OSError:
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)
    return False


def _kinds() -> set[str]:
    """The names' prefixes the cache writes: each dataset format's twin and the default corrupted tree."""
    from .datasets import DATASETS
    from .robustness import DEFAULT_TREE

    return {cls.format for cls in DATASETS.values()} | {DEFAULT_TREE}


def _twin_counts(cls, root: Path) -> dict[str, int]:
    """The scans per split of a synthetic twin, read from the tree (the splits of these formats are
    disjoint, so they add up to what the writer was asked for)."""
    counts = {}
    for split in cls.SPLITS:
        data = cls.open_if_present(root, split)
        if data is not None:
            counts[split] = len(data)
    return counts


def _corrupted_of(twin: Path) -> str | None:
    """The folder name of the default corrupted tree this version makes of a current KITTI-like twin: its
    held-out split corrupted with seed 0 (None where it has no held-out scans or cannot be read)."""
    from .datasets import SemanticKITTI
    from .engine.digests import fingerprint
    from .robustness import default_tree_folder

    try:
        data = SemanticKITTI.open_if_present(twin, SemanticKITTI.heldout_split)
        return None if data is None else default_tree_folder(fingerprint(data, range(len(data))))
    except Exception:  # a damaged twin or digests file: no corrupted tree is matched to it
        return None


def _state(name: str, kind: str, tree: Path) -> tuple[str, str]:
    """``(kind, state)`` of a name the cache writes; a corrupted tree is ``stale`` until matched to a
    current twin (:func:`entries`)."""
    from .corruptions import MANIFEST
    from .datasets import DATASETS
    from .engine.data import synthetic_key
    from .synth.worlds import MARK

    if not os.path.lexists(tree):
        return "leftovers", "incomplete"  # an interrupted write, a replaced tree's remains
    if tree.is_symlink() or not tree.is_dir():
        return "other", "not stfbench's"
    if kind not in DATASETS:
        return ("corrupted tree", "stale") if (tree / MANIFEST).is_file() else ("other", "not stfbench's")
    if not (tree / ".complete").is_file():
        return ("other", "not stfbench's") if not (tree / MARK).is_file() else (f"{kind} twin", "incomplete")
    cls = DATASETS[kind]
    try:
        current = name == f"{kind}-{synthetic_key(cls, _twin_counts(cls, tree))}"
    except StfbenchError:
        return f"{kind} twin", "stale"  # a damaged tree: no version reads it
    return f"{kind} twin", "current" if current else "stale"


def _groups(root: Path) -> dict[str, list[Path]]:
    try:
        children = list(root.iterdir())
    except FileNotFoundError:
        return {}
    except OSError as err:
        raise StfbenchError(f"{root}: cannot list the cache ({err.strerror or err})") from None
    groups: dict[str, list[Path]] = {}
    for child in children:
        match = _LEFTOVER.match(child.name)
        groups.setdefault(match["name"] if match else child.name, []).append(child)
    return groups


def _judge(
    root: Path, name: str, found: Sequence[Path], holding: str | None, corrupted: Callable[[], set[str | None]]
) -> Entry | None:
    """The entry of ``name`` (None for lock files alone); ``corrupted()``: the current corrupted trees."""
    locks = _locks(root, name)
    paths = tuple(sorted(p for p in found if p not in locks))
    if not paths:
        return None
    size, last = 0, 0.0
    for p in paths:
        s, t = _walk(p)
        size, last = size + s, max(last, t)
    keyed, note = _KEYED.match(name), ""
    if name == DIGESTS:
        kind, state = "file digests", "current"
    elif keyed and keyed["kind"] in _kinds():
        try:
            kind, state = _state(name, keyed["kind"], root / name)
        except OSError as err:
            kind, state, note = "tree", "unreadable", f"{err.strerror or err}"
        if kind == "corrupted tree" and name in corrupted():
            state = "current"
    else:
        kind, state = "other", "not stfbench's"
    in_use = state != "not stfbench's" and name != holding and any(_held(lock) for lock in locks)
    e = Entry(name, kind, state, in_use, paths, size, last, note)
    return _with_digest_note(e, root) if name == DIGESTS else e


def _current_corrupted(root: Path, groups: Mapping[str, Sequence[Path]]) -> set[str | None]:
    """The corrupted trees this version opens: one per current KITTI-like twin (:func:`_corrupted_of`)."""
    out = set()
    for name in groups:
        keyed = _KEYED.match(name)
        if keyed and keyed["kind"] == "semantickitti":
            try:
                current = _state(name, "semantickitti", root / name)[1] == "current"
            except OSError:
                continue
            if current:
                out.add(_corrupted_of(root / name))
    return out


def entries(holding: str | None = None) -> list[Entry]:
    """Every name in the cache (:func:`~stfbench.paths.cache_root`), sorted; lock files alone are no
    entry. ``holding``: the name whose locks the caller holds itself (:func:`prune`), not counted in use."""
    root = cache_root()
    groups = _groups(root)
    corrupted = functools.cache(lambda: _current_corrupted(root, groups))
    found = (_judge(root, name, paths, holding, corrupted) for name, paths in sorted(groups.items()))
    return [e for e in found if e is not None]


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
        return replace(e, state="incomplete", note=str(err))
    missing = sum(not os.path.exists(p) for p in digests)
    return replace(e, note=f"{len(digests)} files, {missing} of them gone")


@dataclass(frozen=True)
class Pruned:
    removed: tuple[Entry, ...]
    kept: tuple[tuple[Entry, str], ...]  # stale or incomplete entries left, and why
    digests_dropped: int


def prune(
    idle_hours: float = IDLE_HOURS, now: float | None = None, said: Callable[[str], None] | None = None
) -> Pruned:
    """Remove the stale and incomplete entries idle for more than ``idle_hours`` and not in use, then the
    digests of files that are gone (module docstring). Each is taken under its lock and judged again
    there (a run may have remade it meanwhile); a tree is renamed to a ``.partial`` leftover (so an
    interrupted prune leaves an incomplete entry, never a half tree under its name) and deleted."""
    if not idle_hours >= 0:  # nan too
        raise StfbenchError(f"--idle {idle_hours:g}: hours must be 0 or more")
    root = cache_root()
    now = time.time() if now is None else now
    removed, kept = [], []
    for e in entries():
        if e.state not in PRUNABLE:
            continue
        try:
            why = _why_kept(e, idle_hours, now) or _remove(root, e.name, idle_hours, now)
        except StfbenchError as err:
            why = str(err)
        if why:
            kept.append((e, why))
            continue
        removed.append(e)
        if said:
            said(f"removed {e.name} ({e.kind}, {e.state}, {human(e.size)})")
    return Pruned(tuple(removed), tuple(kept), _prune_digests(root) if (root / DIGESTS).exists() else 0)


def _why_kept(e: Entry | None, idle_hours: float, now: float) -> str | None:
    if e is None or e.state not in PRUNABLE:
        return "remade or replaced meanwhile"
    if e.in_use:
        return "in use: a process is writing or reading it"
    if e.idle_hours(now) < idle_hours:
        return f"used {e.idle_hours(now):.1f} h ago (--idle {idle_hours:g})"
    return None


def _locks(root: Path, name: str) -> tuple[Path, Path]:
    """The writers' and the readers' lock of ``name`` (:func:`~stfbench.paths.cache_lock`,
    :func:`~stfbench.paths.readers_lock`)."""
    return root / f".{name}.lock", root / f".{name}.readers"


def _try_lock(path: Path) -> int | None:
    """An open descriptor of ``path`` locked exclusively, or None where a process holds it; the file is
    checked to be the one under the name (a writer may unlink its lock as it lets go)."""
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as err:
            raise StfbenchError(f"{path}: cannot take the lock ({err.strerror or err})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return None
        try:
            if os.stat(path).st_ino == os.fstat(fd).st_ino:
                return fd
        except FileNotFoundError:
            pass
        os.close(fd)  # unlinked meanwhile: lock the file under the name


def _remove(root: Path, name: str, idle_hours: float, now: float) -> str | None:
    """Remove ``name``'s files under both its locks, if it is still removable there; None, or why it
    was kept."""
    fds: list[int] = []
    try:
        for lock in _locks(root, name):
            fd = _try_lock(lock)
            if fd is None:
                return "in use: a process is writing or reading it"
            fds.append(fd)
        groups = _groups(root)
        e = _judge(root, name, groups.get(name, []), name, lambda: _current_corrupted(root, groups))
        why = _why_kept(e, idle_hours, now)
        if why or e is None:
            return why
        for path in e.paths:
            if path.is_dir() and not path.is_symlink():
                doomed = path.with_name(f".{name}.pruning.partial")
                if doomed != path:
                    shutil.rmtree(doomed, ignore_errors=True)
                    path.rename(doomed)
                shutil.rmtree(doomed)
            else:
                path.unlink(missing_ok=True)
        return None
    except OSError as err:
        raise StfbenchError(f"{root / name}: cannot remove ({err.strerror or err})") from None
    finally:
        for fd in fds:
            os.close(fd)  # the lock files stay: a process waiting on one must never hold a file gone from sight


def _prune_digests(root: Path) -> int:
    """Drop the digests of files that no longer exist, under the digests' lock (runs adding theirs meanwhile
    merge under the same lock)."""
    from .formats import write_bytes_atomic

    path = root / DIGESTS
    try:
        with cache_lock(DIGESTS):
            try:
                digests = _read_digests(path)
            except StfbenchError:
                return 0  # a damaged file is an incomplete entry: removed whole once idle
            kept = {p: v for p, v in digests.items() if os.path.exists(p)}
            if len(kept) < len(digests):
                write_bytes_atomic(path, json.dumps(kept).encode())
    except OSError as err:
        raise StfbenchError(f"{path}: cannot rewrite the file digests ({err.strerror or err})") from None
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


def render(found: Sequence[Entry], root: Path, idle_hours: float = IDLE_HOURS, now: float | None = None) -> str:
    """The listing ``stfbench cache`` prints: one row per entry, and what ``--prune --idle idle_hours``
    would free."""
    from tabulate import tabulate

    now = time.time() if now is None else now
    if not found:
        return f"cache {root}: empty"
    total = sum(e.size for e in found)
    stale = [e for e in found if e.state in PRUNABLE]
    removable = [e for e in found if e.removable]
    rows = [(e.name, e.kind, human(e.size), e.state + (", in use" if e.in_use else ""), _ago(e.idle_hours(now)), e.note)
            for e in found]  # fmt: skip
    table = tabulate(rows, headers=("name", "kind", "size", "state", "last used", "note"), tablefmt="github")
    lines = [f"cache {root}: {human(total)} in {len(found)} entries", "", table, ""]
    if removable:
        idle = [e for e in removable if e.idle_hours(now) >= idle_hours]
        held, freed = human(sum(e.size for e in removable)), human(sum(e.size for e in idle))
        flag = "" if idle_hours == IDLE_HOURS else f" --idle {idle_hours:g}"
        lines.append(f"{len(removable)} stale or incomplete entries not in use hold {held}; {len(idle)} of "
                     f"them ({freed}) idle for {idle_hours:g} h or more, which `stfbench cache --prune{flag}` "
                     "removes")  # fmt: skip
    if len(stale) > len(removable):
        lines.append(f"{len(stale) - len(removable)} stale or incomplete entries are in use: --prune keeps them")
    if not stale:
        lines.append("nothing stale: every tree is one this version of stfbench opens")
    return "\n".join(lines)


__all__ = ["DIGESTS", "Entry", "IDLE_HOURS", "Pruned", "STATES", "entries", "human", "prune", "render"]
