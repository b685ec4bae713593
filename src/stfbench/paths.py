"""Where stfbench keeps its caches, with a fallback for machines whose home folder cannot be written.

Two caches exist: the synthetic trees and file digests (``$STFBENCH_CACHE``, default
``$XDG_CACHE_HOME/stfbench`` or ``~/.cache/stfbench``) and numba's compiled kernels (beside the
source, or numba's user cache under the same cache home). On a read-only install with an unwritable
``$HOME`` (containers, CI sandboxes) numba cannot cache at all and raises at import, so every command,
``--help`` included, would fail: there both caches move to a per-user temporary folder instead.
Checkpoints are not a cache (a stopped run resumes from one): they go below the working directory.
"""

from __future__ import annotations

import fcntl
import os
import sys
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

CHECKPOINTS = Path(".stfbench/checkpoints")  # the default checkpoint folder, below the working directory


def _writable(folder: Path) -> bool:
    """Can a file be created in ``folder`` (made if missing)? Tried, not guessed from the mode bits."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


def _temporary(name: str) -> Path:
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    return Path(tempfile.gettempdir()) / f"stfbench-{uid}" / name


def _user_cache() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME") or Path("~/.cache").expanduser())


def cache_home() -> Path:
    """``$XDG_CACHE_HOME`` or ``~/.cache`` if stfbench can write there, else a per-user temporary folder."""
    home = _user_cache()
    return home if _writable(home) else _temporary("cache")


def cache_root() -> Path:
    """The stfbench cache: ``$STFBENCH_CACHE`` if set, else ``cache_home() / "stfbench"``."""
    given = os.environ.get("STFBENCH_CACHE")
    return Path(given) if given else cache_home() / "stfbench"


def say_generating(what: str, where: Path) -> None:
    """One line on stderr as a cached tree starts to be generated (minutes, once): the progress bars are
    hidden off a terminal, so a log would otherwise say nothing for that long."""
    print(f"stfbench: generating {what} in {where} (once: later runs reuse it)", file=sys.stderr, flush=True)


@contextmanager
def cache_lock(name: str) -> Iterator[None]:
    """Hold ``<cache>/.<name>.lock`` exclusively, waiting for a process that holds it: processes that make
    the same cached thing at once (the ranks of ``torchrun``, two commands started together) make it one
    after the other, and the later one finds it made. ``flock`` locks vanish with their process."""
    lock = _take(cache_root() / f".{name}.lock", fcntl.LOCK_EX)
    try:
        yield
    finally:
        lock.close()


def _take(path: Path, how: int) -> IO:
    """The open lock file ``path``, locked ``how`` (waiting). A file unlinked while this waited on it is
    taken again from a fresh one, so two processes never hold one name exclusively."""
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        lock = open(path, "a")
        fcntl.flock(lock, how)
        try:
            if os.stat(path).st_ino == os.fstat(lock.fileno()).st_ino:
                return lock
        except FileNotFoundError:
            pass
        lock.close()


def readers_lock(name: str) -> Path:
    """``<cache>/.<name>.readers``: held shared by every process that reads the cached tree ``name``
    (:func:`hold_for_reading`), exclusively by ``stfbench cache --prune`` as it removes it. Apart from
    the writers' ``.<name>.lock``, so that making a tree never waits for a process reading another copy."""
    return cache_root() / f".{name}.readers"


_READING: dict[Path, IO] = {}  # readers' lock -> the open file by which this process holds it shared


def hold_for_reading(name: str) -> None:
    """Hold :func:`readers_lock` of ``name`` shared until the process ends (or :func:`release_reading`),
    as a run reads the cached tree ``name``: ``stfbench cache --prune``, of this version or a later one,
    then sees the tree in use however long the run reads it. Waits while a prune removes the tree: the
    caller checks afterwards that it is still there."""
    path = readers_lock(name)
    held = _READING.get(path)
    if held is not None:
        try:
            if os.stat(path).st_ino == os.fstat(held.fileno()).st_ino:
                return
        except FileNotFoundError:
            pass
        held.close()  # its file was deleted by hand: hold the one under the name
    try:
        _READING[path] = _take(path, fcntl.LOCK_SH)
    except OSError:
        _READING.pop(path, None)  # a read-only cache: nothing can prune it from here either


def release_reading(name: str | None = None) -> None:
    """Let go of this process's read hold on ``name`` in the cache (on every tree of every cache: None)."""
    for held in [readers_lock(name)] if name is not None else list(_READING):
        lock = _READING.pop(held, None)
        if lock is not None:
            lock.close()


def stamp_used(tree: Path) -> None:
    """Set the modification time of a cached tree's folder to now, as it is opened: ``stfbench cache``
    reads it as the tree's last use (the files' access times alone lag by up to a day under ``relatime``
    and never move under ``noatime``). Nothing reads a folder's own times otherwise; a cache that cannot
    be written is not stamped."""
    try:
        os.utime(tree)
    except OSError:
        pass


def open_cached(tree: Path, mark: str, make: Callable[[], None]) -> Path:
    """The cached ``tree`` once ``tree / mark`` exists, made by ``make`` under its lock if missing (another
    process making it meanwhile finishes it first); held for reading (:func:`hold_for_reading`, checked
    again after the hold, which waits while a prune removes it) and stamped (:func:`stamp_used`)."""
    while True:
        if (tree / mark).is_file():
            hold_for_reading(tree.name)
            if (tree / mark).is_file():
                stamp_used(tree)
                return tree
        with cache_lock(tree.name):
            if not (tree / mark).is_file():
                make()


def numba_cache_dir(package: Path) -> str | None:
    """A ``NUMBA_CACHE_DIR`` for numba where it has nowhere to cache (None: numba's own choice works).

    numba caches in the source's ``__pycache__`` or, failing that, under the user's cache home.
    """
    if os.environ.get("NUMBA_CACHE_DIR"):
        return None
    if _writable(package / "__pycache__"):
        return None
    if _writable(_user_cache() / "numba"):
        return None
    return str(_temporary("numba"))
