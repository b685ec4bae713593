"""Regression check: rerun committed run records and compare every metric.

``results/regress/`` holds the ``ci``-preset records of every registered method. :func:`check` reruns
each record's configuration (method, parameters, seed, preset, source, target, threads) into a scratch
folder and compares the new record with the committed one: every confusion matrix (overall, per
weather, per scan, held-out source) and every IoU under every protocol.

On CPU, runs are deterministic (fixed threads, deterministic algorithms, seeded streams), so where
torch, numpy, the machine architecture, torch's CPU capability (AVX2, AVX512, ...), numpy's SIMD targets
and the thread count are those the record was made with, the check is exact: any difference is a
regression. The synthetic data are the same bytes on every machine (:mod:`stfbench.portable`), so the
configuration, data digests included, must match everywhere. Elsewhere floating-point results of
training may legitimately differ, and the check allows ``TOLERANCE`` percentage points on each mIoU and
ignores the matrices; it says which mode it used. ``update`` rewrites the committed records after an
intended change.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import StfbenchError
from ..records import config_differences, environment, read_record, write_record

TOLERANCE = 1.0  # mIoU percentage points, where the platform differs from the record's
#: what decides floating-point results: library versions, the kernels torch dispatches to, threads
_PLATFORM_KEYS = ("torch", "numpy", "machine", "cpu_capability", "numpy_simd", "threads", "device")


@dataclass
class Outcome:
    path: Path
    variant: str
    seed: int
    exact: bool
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def committed(records_dir: Path) -> Iterator[tuple[Path, dict[str, Any]]]:
    paths = sorted(Path(records_dir).rglob("seed*.json"))
    if not paths:
        raise StfbenchError(f"{records_dir}: no run records (seed*.json) to check; create them with --update")
    for path in paths:
        yield path, read_record(path)


def same_platform(record: dict[str, Any]) -> bool:
    env = record["environment"]
    now = environment(env["device"], env["threads"])
    return all(env.get(k) == now.get(k) for k in _PLATFORM_KEYS)


def compare(old: dict[str, Any], new: dict[str, Any], exact: bool) -> list[str]:
    """Every difference between two records of the same configuration, each naming the metric."""
    problems = []
    if old["config_hash"] != new["config_hash"]:
        changed = config_differences(old["config"], new["config"])
        problems.append(
            f"configuration changed (hash {old['config_hash']} -> {new['config_hash']}): "
            f"the code now resolves this record's settings differently ({'; '.join(changed[:4]) or 'same keys'})"
        )
    for protocol, by_weather in old["metrics"].items():
        for weather, report in by_weather.items():
            got = new["metrics"].get(protocol, {}).get(weather)
            if got is None:
                problems.append(f"{protocol} {weather}: missing from the rerun")
                continue
            delta = 100 * abs(got["miou"] - report["miou"])
            if (exact and got["miou"] != report["miou"]) or delta > TOLERANCE:
                problems.append(f"{protocol} {weather} mIoU {100 * report['miou']:.4f} -> {100 * got['miou']:.4f}")
            if exact:
                for cls, v in report["iou"].items():
                    if got["iou"].get(cls) != v:
                        problems.append(f"{protocol} {weather} IoU {cls} {v} -> {got['iou'].get(cls)}")
    if exact:
        if old["confusion"] != new["confusion"]:
            problems.append("target confusion matrices differ")
        if old["per_scan"] != new["per_scan"]:
            problems.append("per-scan confusion matrices differ")
        if (old["source_val"] or {}).get("confusion") != (new["source_val"] or {}).get("confusion"):
            problems.append("held-out source confusion matrix differs")
        if old["training"]["curve"] != new["training"]["curve"]:
            problems.append("training curve (logged losses) differs")
    return problems


def rerun(records: list[dict[str, Any]], scratch: Path, jobs: int = 1) -> list[dict[str, Any]]:
    """Rerun the configurations of ``records`` (runs that share schedule, data and seed go together)."""
    from .run import Request, run

    groups: dict[tuple, list[int]] = {}
    for i, record in enumerate(records):
        c = record["config"]
        groups.setdefault((c["preset"], c["source"], c["target"], c["device"], c["threads"], c["seed"]), []).append(i)
    out: list[dict[str, Any]] = [{}] * len(records)
    for (preset, source, target, device, threads, seed), members in groups.items():
        variants = [(records[i]["config"]["method"], records[i]["config"]["params"]) for i in members]
        request = Request(
            methods=[],
            variants=variants,
            seeds=[seed],
            preset=preset,
            source=source,
            target=target,
            device=device,
            threads=threads,
            jobs=jobs,
            runs_dir=scratch / "runs",
            checkpoints=scratch / "checkpoints",
            force=True,
        )
        by_variant = {}
        for job, new, err in run(request):
            if err is not None:
                raise StfbenchError(f"rerun of {job.config['variant']} seed {seed} failed: {err}")
            by_variant[job.config["variant"]] = new
        for i in members:
            out[i] = by_variant[records[i]["config"]["variant"]]
    return out


def check(records_dir: Path, jobs: int = 1) -> list[Outcome]:
    """Rerun every committed record and compare; a registered method without a record is a problem too."""
    from ..methods import METHODS

    found = list(committed(records_dir))
    scratch = Path(tempfile.mkdtemp(prefix="stfbench-regress-"))
    try:
        reruns = rerun([r for _, r in found], scratch, jobs)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    outcomes = []
    for (path, old), new in zip(found, reruns, strict=True):
        cfg = old["config"]
        exact = same_platform(old)
        outcomes.append(Outcome(path, cfg["variant"], cfg["seed"], exact, compare(old, new, exact)))
    covered = {r["config"]["method"] for _, r in found}
    outcomes += [
        Outcome(Path(records_dir), name, 0, True, [f"registered method {name} has no record; run --update"])
        for name in METHODS
        if name not in covered
    ]
    return outcomes


def update(
    records_dir: Path, jobs: int = 1, preset: str = "ci", seeds: tuple[int, ...] = (0,), names: list[str] | None = None
) -> list[Path]:
    """Write fresh records of every registered method, or of ``names`` (after an intended change of results)."""
    from .run import Request, run

    scratch = Path(tempfile.mkdtemp(prefix="stfbench-regress-"))
    try:
        request = Request(
            methods=names or ["all"],
            seeds=list(seeds),
            preset=preset,
            jobs=jobs,
            runs_dir=Path(records_dir),
            checkpoints=scratch,
            force=True,
        )
        results = run(request)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    failed = [f"{job.config['variant']}: {err}" for job, _, err in results if err is not None]
    if failed:
        raise StfbenchError("regression records not written for " + "; ".join(failed))
    for job, record, _ in results:
        record["checkpoint"] = None  # a scratch path: regression records keep no model
        write_record(job.record, record)
    return [job.record for job, _, _ in results]
