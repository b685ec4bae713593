"""Shared fixtures. ``../shared`` (real sample scans, reference notes) sits beside the repository in CI;
tests that need it skip with a clear reason in a user's clone, where it is absent.

``nox -s tests`` runs the tests in one process per core (pytest-xdist, ``--dist loadscope``: a module's
tests stay in one process, so its module fixtures are built once); each process then gets its share of
the cores for torch's own threads, so the processes do not oversubscribe the machine."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from stfbench.scan import Scan

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


def pytest_configure(config: pytest.Config) -> None:
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if workers > 1:
        import torch

        torch.set_num_threads(max(1, (os.cpu_count() or 1) // workers))


@pytest.fixture(autouse=True)
def _let_go_of_cached_trees():
    """Each run holds a lock file open per cached tree it reads, for the life of its process; a test's
    runs end with the test (tests use many temporary caches, and a worker process runs hundreds)."""
    yield
    from stfbench.paths import release_reading

    release_reading()


def _shared(rel: str) -> Path:
    path = SHARED / rel
    if not path.exists():
        pytest.skip(f"{path} is absent: ../shared ships beside the repository in CI, not in a clone")
    return path


@pytest.fixture
def kitti_tiny() -> Path:
    """The real 50-point SemanticKITTI sample (mmdetection3d test data) in the official layout."""
    return _shared("data/real/semantickitti_tiny")


@pytest.fixture
def kitti_object_scan() -> Path:
    """One real HDL-64E scan (KITTI object frame 000008), float32 x, y, z, remission."""
    return _shared("data/real/kitti_object_000008.bin")


@pytest.fixture
def datasets_md() -> str:
    return _shared("reference/datasets.md").read_text()


def random_scan(
    rng: np.random.Generator,
    n: int,
    scan_id: str,
    raw_ids: list[int],
    *,
    ring: bool = False,
    instance: bool = False,
    weather: str | None = None,
    intensity_levels: int | None = None,
) -> Scan:
    """A scan of random points with raw labels drawn from ``raw_ids`` (train ids left for the reader)."""
    points = rng.normal(0, 10, (n, 4)).astype(np.float32)
    i = rng.random(n)
    points[:, 3] = np.round(i * intensity_levels) / intensity_levels if intensity_levels else i
    return Scan(
        points,
        raw_labels=rng.choice(np.asarray(raw_ids, dtype=np.uint32), n),
        ring=rng.integers(0, 64, n).astype(np.uint8) if ring else None,
        instance=rng.integers(0, 2**16, n).astype(np.uint16) if instance else None,
        weather=weather,
        scan_id=scan_id,
    )


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)
