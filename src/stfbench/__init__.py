"""stfbench: source-only cross-weather LiDAR semantic segmentation, benchmarked honestly.

Train on clear-weather scans (SemanticKITTI or SynLiDAR), test on adverse-weather scans (SemanticSTF),
score 19-class mIoU. See README.md for the protocol.
"""

__version__ = "0.1.0"


def _ensure_numba_can_cache() -> None:
    import os
    from pathlib import Path

    from .paths import numba_cache_dir

    folder = numba_cache_dir(Path(__file__).resolve().parent)
    if folder is not None:
        os.environ["NUMBA_CACHE_DIR"] = folder


_ensure_numba_can_cache()  # before any module imports numba (its kernels compile with cache=True)
