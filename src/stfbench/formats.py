"""Binary encodings of the three datasets, and atomic file writes.

============  ==============================================  =====================================
format        ``.bin`` (points)                               ``.label``
============  ==============================================  =====================================
SemanticKITTI float32 ``(N, 4)`` x, y, z, remission in [0, 1]  uint32; semantic id in the lower 16
                                                              bits, instance id in the upper 16
SemanticSTF   float32 ``(N, 5)`` x, y, z, intensity 0..255,    int32 raw ids 0..20
              laser channel 0..63
SynLiDAR      float32 ``(N, 4)`` x, y, z, intensity            uint32; semantic id in the lower 16
============  ==============================================  =====================================

Sources: semantic-kitti-api ``auxiliary/laserscan.py``; PointDR ``core/datasets/semantic_stf.py`` and
SemanticSTF issue #5 (5 channels); SysCV/LiDAR_snow_sim (the 5th channel is the laser ring).

The loaders never raise on a bad file: they return ``(array or None, problems)`` so that
``stfbench data check`` can list every problem at once; the readers turn them into
:class:`~stfbench.errors.DataError`.
"""

from __future__ import annotations

import glob
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

Problems = list[str]


#: No LiDAR measures beyond this (HDL-64E: 120 m; the longest automotive sensors: about 500 m); a point
#: farther away is a corrupt file, and values near float32's limit would overflow the projection.
MAX_RANGE_M = 1000.0


def not_a_file(path: Path) -> str | None:
    """Why an existing name ``path`` cannot be read as a file (a dangling link, a folder), or None (a
    file, or nothing there: a missing file is the caller's own problem to word)."""
    if path.is_symlink() and not path.exists():
        return f"dangling symbolic link (to {os.readlink(path)})"
    if path.is_dir():
        return "is a folder, not a file"
    return None


def _read(path: Path, dtype) -> tuple[np.ndarray | None, Problems]:
    try:
        return np.fromfile(path, dtype=dtype), []
    except OSError as err:
        return None, [f"cannot read: {err.strerror or err}"]


def load_points(path: Path, channels: int) -> tuple[np.ndarray | None, Problems]:
    """Read a float32 ``.bin`` of ``channels`` values per point; reports size, finiteness and range problems."""
    odd = not_a_file(path)
    if odd:
        return None, [odd]
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        return None, ["file is missing"]
    record = 4 * channels
    if size == 0:
        return None, ["empty scan (0 bytes)"]
    if size % record:
        return None, [f"size {size} B is not a multiple of {record} B ({channels} float32 per point): truncated?"]
    data, problems = _read(path, np.float32)
    if data is None:
        return None, problems
    points = data.reshape(-1, channels)
    # max(|x|, |y|, |z|) per point, column by column: NaN propagates through np.maximum, so a point's extent
    # is finite exactly when its three coordinates are (a reduction along the 3-wide rows costs ~10x as much)
    x, y, z = np.abs(points[:, 0]), np.abs(points[:, 1]), np.abs(points[:, 2])
    extent = np.maximum(np.maximum(x, y), z)
    finite = np.isfinite(extent)
    if not finite.all():
        problems.append(f"{int((~finite).sum())} points have NaN or infinite coordinates")
    far = (extent > MAX_RANGE_M) & finite  # infinities are reported above
    if far.any():
        farthest = float(extent[far].max())
        problems.append(f"{int(far.sum())} points have a coordinate beyond {MAX_RANGE_M:g} m from the sensor "
                        f"(up to {farthest:.3g} m): corrupt coordinates?")  # fmt: skip
    if not np.isfinite(points[:, 3:]).all():
        problems.append("NaN or infinite intensity")
    return points, problems


def load_labels(path: Path, dtype: type, n_points: int | None) -> tuple[np.ndarray | None, Problems]:
    """Read a ``.label`` file of 4-byte integers and check that it has one label per point."""
    odd = not_a_file(path)
    if odd:
        return None, [odd]
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        return None, ["label file is missing"]
    if size % 4:
        return None, [f"size {size} B is not a multiple of 4 B (one 32-bit label per point): truncated?"]
    labels, problems = _read(path, dtype)
    if labels is None:
        return None, problems
    if n_points is not None and len(labels) != n_points:
        return None, [f"{len(labels)} labels for {n_points} points"]
    return labels, []


def write_atomic(path: Path, array: np.ndarray) -> None:
    """Write ``array``'s bytes to ``path`` via a temporary file and a rename: never half a file."""
    write_bytes_atomic(path, np.ascontiguousarray(array).tobytes())


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _umask()
#: The mode a plain ``open()`` would give a new file (``mkstemp`` makes 0600): others' tools read results.
FILE_MODE = 0o666 & ~_UMASK
DIR_MODE = 0o777 & ~_UMASK


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary sibling, flushed to disk, and a rename, with the user's umask.

    An ``OSError`` (a full disk, a read-only folder, a file where a folder is needed) becomes one
    :class:`~stfbench.errors.StfbenchError` naming ``path``; what ``path`` held before is untouched.
    """
    from .errors import StfbenchError

    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), FILE_MODE)
            f.write(data)
            f.flush()
            os.fsync(f.fileno())  # before the rename: a crash leaves the old file or the new, never an empty one
        os.replace(tmp, path)
    except OSError as err:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        blocker = next((p for p in path.absolute().parents if p.exists() and not p.is_dir()), None)
        why = f"{blocker} is a file, not a folder" if blocker is not None else (err.strerror or str(err))
        raise StfbenchError(f"cannot write {path}: {why}; what it held before is kept") from None
    except BaseException:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        raise


def output_folder(flag: str, folder: Path | str, create: bool = True) -> Path:
    """``folder`` (given as ``flag``) as a folder this process can write into: created, or where ``create``
    is false (a dry run), only checked (no file in the way, the nearest existing folder writable); else an
    error naming the flag, the path and what is in the way. Checked before any work that would write there."""
    from .errors import StfbenchError

    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise StfbenchError(f"{flag} {folder}: is a file, not a folder")
    if create:
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise StfbenchError(f"{flag} {folder}: cannot create it ({err.strerror or err})") from None
        return folder
    existing = next(p for p in (folder, *folder.absolute().parents) if p.exists())
    if not existing.is_dir():
        raise StfbenchError(f"{flag} {folder}: cannot create it ({existing} is a file)")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise StfbenchError(f"{flag} {folder}: cannot create it ({existing} is not writable)")
    return folder


def remove_stale_temporaries(path: Path) -> list[Path]:
    """Delete the ``.<name>.*.tmp`` siblings an interrupted :func:`write_bytes_atomic` of ``path`` left.

    Call it only while no other process can be writing ``path`` (the engine holds the record's lock).
    """
    path = Path(path)
    stale = sorted(path.parent.glob(f".{glob.escape(path.name)}.*.tmp")) if path.parent.is_dir() else []
    for p in stale:
        p.unlink(missing_ok=True)
    return stale


def encode_kitti_label(raw: np.ndarray, instance: np.ndarray | None) -> np.ndarray:
    """SemanticKITTI label words: ``instance << 16 | semantic``."""
    raw = np.asarray(raw, dtype=np.uint32)
    if raw.size and raw.max() > 0xFFFF:
        raise ValueError("semantic ids must fit in 16 bits")
    if instance is None:
        return raw
    return (np.asarray(instance, dtype=np.uint32) << np.uint32(16)) | raw


class AtomicTree:
    """A folder tree being written to a temporary folder beside ``out``, renamed into place on success (an
    interrupted write leaves nothing); an ``out`` that holds files is refused unless ``force``, and even
    then unless it holds the file ``owner`` that marks a tree of this kind's writer (so ``--force``
    replaces what stfbench wrote there, never a dataset or anyone's other files)."""

    def __init__(self, out: str | Path, force: bool, owner: str):
        from .errors import StfbenchError

        self.out = self.check(out, force, owner)
        try:
            self.out.parent.mkdir(parents=True, exist_ok=True)
            self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.", suffix=".partial", dir=self.out.parent))
        except OSError as err:
            raise StfbenchError(f"{self.out}: cannot write here ({err.strerror})") from None

    @staticmethod
    def check(out: str | Path, force: bool, owner: str) -> Path:
        """``out`` as a folder the tree may be written to (the class docstring's rules), or an error naming
        it: called first, and by a command before the work that makes the tree (it may take minutes)."""
        from .errors import StfbenchError

        out = Path(out)
        if out.exists() and not out.is_dir():
            raise StfbenchError(f"{out}: exists and is not a folder")
        if out.is_dir() and any(out.iterdir()):
            if not force:
                raise StfbenchError(f"{out}: folder is not empty (pass --force to replace it)")
            if not (out / owner).is_file():
                raise StfbenchError(
                    f"{out}: holds files but is not a tree this command wrote (no {owner}); refusing to replace "
                    "it even with --force: give an empty or new folder"
                )
        return out

    def __enter__(self) -> Path:
        self.tmp.chmod(DIR_MODE)  # mkdtemp makes it private; the finished tree is an ordinary folder (umask)
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            return
        old = None
        if self.out.exists():
            old = self.out.with_name(f".{self.out.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            self.out.rename(old)
        self.tmp.rename(self.out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
