"""Run records: one JSON file per (source, target, preset, method variant, seed), the source of truth.

``results/runs/<source>-to-<target>/<preset>/<method>[<variant>]/seed<k>.json`` holds the resolved
config and its hash, the summed 19 x 19 confusion matrices overall and per weather and per scan (so
every metric can be recomputed), per-class IoU and mIoU under each protocol, the training curve, wall
times, library versions, the git commit and the data fingerprints. Records are written atomically; a
complete record with the same config hash is reused unless ``--force``.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import platform
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .. import __version__
from ..formats import write_bytes_atomic
from ..metrics import PROTOCOLS, WeatherConfusion

FORMAT = "stfbench-run/1"


def config_hash(config: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()[:16]


def record_path(runs_dir: Path, config: dict[str, Any]) -> Path:
    return (
        Path(runs_dir) / f"{config['source']}-to-{config['target']}" / config["preset"] / config["variant"]
        / f"seed{config['seed']}.json"
    )  # fmt: skip


def load_record(path: Path) -> dict[str, Any] | None:
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return record if record.get("format") == FORMAT and record.get("status") == "complete" else None


def reusable(path: Path, hash_: str) -> dict[str, Any] | None:
    record = load_record(path)
    return record if record is not None and record.get("config_hash") == hash_ else None


def write_record(path: Path, record: dict[str, Any]) -> None:
    write_bytes_atomic(path, (json.dumps(record, indent=1, sort_keys=False) + "\n").encode())


def metrics(confusion: WeatherConfusion) -> dict[str, Any]:
    return {p: {tag: r.as_dict() for tag, r in confusion.scores(p).items()} for p in PROTOCOLS}


def git_commit() -> str | None:
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        status = ["git", "status", "--porcelain", "--untracked-files=no"]  # untracked logs do not change the code
        dirty = subprocess.run(status, cwd=here, capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode:
        return None
    return out.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def environment(device: str, threads: int) -> dict[str, Any]:
    return {
        "stfbench": __version__,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "numba": importlib.metadata.version("numba"),  # compiles the window KNN; read, not imported
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "machine": platform.machine(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),  # the kernels torch dispatches to
        "device": device,
        "threads": threads,
        "git_commit": git_commit(),
    }
