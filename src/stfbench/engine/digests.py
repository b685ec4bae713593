"""What names a run's data: a digest of the contents of every file it reads, cached per file; and what
names a cached tree before it exists: a digest of the code that writes it."""

from __future__ import annotations

import ast
import hashlib
import json
from collections.abc import Sequence
from pathlib import Path

from ..datasets import LidarDataset
from ..errors import DataError, StfbenchError
from ..paths import cache_lock, cache_root

PACKAGE = Path(__file__).resolve().parents[1]  # the stfbench package folder


def code_digest(roots: Sequence[str]) -> str:
    """SHA-256 of the source of the stfbench modules ``roots`` (dotted names) and of every stfbench module
    they import, at any depth, function-level imports included (:func:`code_files`): the code that writes
    a cached tree, so that a change anywhere in it makes a new tree instead of serving the old one."""
    h = hashlib.sha256()
    for path in code_files(roots):
        h.update(f"{path.relative_to(PACKAGE).as_posix()}\0".encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def code_files(roots: Sequence[str]) -> list[Path]:
    """The source files of ``roots`` and of the stfbench modules they import, transitively, read from their
    ``import`` statements (nothing is imported), sorted."""
    found: dict[str, Path | None] = {}
    todo = list(roots)
    while todo:
        name = todo.pop()
        if name not in found:
            found[name] = path = _module_file(name)
            if path is not None:
                todo.extend(_imports(name, path))
    return sorted(p for p in found.values() if p is not None)


def _module_file(name: str) -> Path | None:
    """``stfbench.a.b`` -> ``a/b.py`` or ``a/b/__init__.py``; None for a name that is not a module."""
    base = PACKAGE.joinpath(*name.split(".")[1:])
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


def _imports(name: str, path: Path) -> set[str]:
    """The stfbench names ``path`` (module ``name``) imports: ``from ..x import y`` gives ``stfbench.x``
    and ``stfbench.x.y`` (y may be a module); relative imports are resolved against the module's package."""
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            parts = package[: len(package) - node.level + 1] if node.level else []
            base = ".".join(parts + ([node.module] if node.module else []))
            if node.module:
                out.add(base)
            out.update(f"{base}.{alias.name}" for alias in node.names)
    return {m for m in out if m.split(".")[0] == "stfbench"}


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
    even when the size stays. An unwritable cache folder just means no caching. Runs started together
    (``--jobs``) each add their new digests to what the file holds when they finish, under a lock, so
    none loses another's.
    """

    def __init__(self) -> None:
        self.path = cache_root() / "digests.json"
        self.entries: dict[str, list] = {}
        self.new: dict[str, list] = {}

    def __enter__(self) -> _DigestCache:
        self.entries = _read(self.path)
        return self

    def __exit__(self, *exc) -> None:
        if not self.new or exc[0] is not None:
            return
        from ..formats import write_bytes_atomic

        try:
            with cache_lock(self.path.name):
                write_bytes_atomic(self.path, json.dumps({**_read(self.path), **self.new}).encode())
        except (OSError, StfbenchError):
            pass  # a cache that cannot be written costs time, not correctness

    def digest(self, path: Path) -> str:
        try:
            st = path.stat()
            if not path.is_file():
                raise IsADirectoryError(21, "not a regular file")
            key = [st.st_size, st.st_ino, st.st_mtime_ns, st.st_ctime_ns]
            name = str(path.resolve())
            cached = self.entries.get(name)
            if isinstance(cached, list) and len(cached) == 5 and cached[:4] == key and isinstance(cached[4], str):
                return cached[4]
            with open(path, "rb") as f:
                value = _sha256(f)
        except FileNotFoundError:
            return "missing"  # reported, with the file's name, when the run reads it
        except OSError as err:
            raise DataError(path, f"cannot read: {err.strerror or err}") from None
        self.entries[name] = self.new[name] = [*key, value]
        return value


def _read(path: Path) -> dict[str, list]:
    """The digests kept at ``path``; none where it is missing, unreadable or not a JSON object (a cache:
    a damaged one costs a re-hash, and the next run rewrites it)."""
    try:
        entries = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return entries if isinstance(entries, dict) else {}


def _sha256(f) -> str:
    h = hashlib.sha256()
    for block in iter(lambda: f.read(1 << 20), b""):
        h.update(block)
    return h.hexdigest()
