"""Corruption robustness in Robo3D's protocol (Kong et al., ICCV 2023): saved models evaluated on a
corrupted tree (:mod:`stfbench.corruptions`), scored by mean corruption error and mean resilience rate.

For a model ``A``, corruption ``i`` at severities ``l = 1..L`` (``L = 3``) and the baseline ``B``
(``source_only`` by default), with every mIoU a fraction computed from the confusion matrix summed over
the level's scans (``shared/reference/weather.md`` section 3.3)::

    CE_i = sum_l (1 - mIoU_A(i, l)) / sum_l (1 - mIoU_B(i, l))      mCE = (1 / N) sum_i CE_i
    RR_i = sum_l mIoU_A(i, l) / (L * mIoU_A(clean))                  mRR = (1 / N) sum_i RR_i

over the ``N`` corruptions of the tree (eight). Lower mCE is better and the baseline scores 100 %
against itself; higher mRR is better. Robo3D has one baseline model (MinkUNet-18); here the baseline
is a row of the same study, so ``CE_i`` is computed per seed against the baseline's run of the same
seed (the runs are paired: same initialisation, scan order and augmentation draws), and a method's
cells are the mean and sample sd over seeds. ``clean`` is the tree's uncorrupted copy of the same scans;
for the default tree (the source's held-out scans) it is the record's in-domain part, bit for bit.

Evaluation trains nothing: it loads each run's final checkpoint (``<checkpoints>/<config hash>.pt``,
checked against the run record) and writes one *robustness record* per run,
``<out>/<tree>/<preset>/<variant>/seed<k>.json``: the summed confusion matrix of the clean scans and of
every corruption and severity, keyed by the run's config hash and the tree's content digest (a record of
another run or tree at that path is never replaced without ``force``). Per-scan matrices are not kept
(24 levels would make a record some 6 MB), so the intervals are over seeds only: a paired t interval
(:func:`stfbench.stats.paired_seed_difference`), not the comparison tables' scan bootstrap.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .corruptions import CorruptedTree, open_tree, write_tree
from .errors import StfbenchError
from .metrics import ConfusionMatrix, mean_iou
from .records import read_complete, write_record

FORMAT = "stfbench-robustness/1"
CLEAN = "clean"
DEFAULT_TREE = "synthetic-kitti-c"  # the name of the default tree (:func:`default_tree`)


def tree_name(tree: CorruptedTree) -> str:
    """The folder a tree's records go in: the name its manifest gives (``stfbench corrupt``: OUT's folder
    name; the default tree ``synthetic-kitti-c``, as SemanticKITTI-C is SemanticKITTI corrupted), or its
    source kind with ``-c``."""
    if tree.manifest.get("name"):
        return str(tree.manifest["name"])
    return (str(tree.manifest.get("source") or "").partition(":")[0] or "corrupted") + "-c"


def tree_digest(tree: CorruptedTree) -> str:
    """A digest of the tree's contents: each level's name and the contents of its files (a rewrite of the
    code that leaves every file the same keeps the digest, and so the records made on it)."""
    from .engine.digests import fingerprint

    h = hashlib.sha256()
    for level in [(None, None), *tree.levels]:
        data = tree.open(*level)
        h.update(f"{level}:{fingerprint(data, range(len(data)))};".encode())
    return h.hexdigest()[:16]


def clean_scans(source: str, preset_name: str, scans: int | None = None, progress=None):
    """The scans a corrupted tree is made of, read lazily: the source's held-out split (SemanticKITTI's val,
    sequence 08, as SemanticKITTI-C; for the synthetic KITTI-like source the preset's held-out scans, the
    records' in-domain part), all of them or ``scans`` evenly spaced."""
    from .engine.data import Subset, _spread, open_source, parse_spec
    from .engine.presets import get_preset

    spec = parse_spec(source, "source")
    if spec.dataset.format != "semantickitti":
        raise StfbenchError(
            f"{source}: the corrupted tree is written in SemanticKITTI's raw ids; corrupt a SemanticKITTI tree "
            "(ROOT --format semantickitti) or the synthetic KITTI-like one"
        )
    if spec.synthetic:
        preset = get_preset(preset_name)
        held_out = open_source(spec, preset, progress).val
        if held_out is None:
            raise StfbenchError(f"preset {preset.name} has no held-out source scans to corrupt")
        return Subset(held_out.dataset, [held_out.indices[i] for i in _spread(len(held_out), scans)])
    data = spec.dataset.open(spec.path, spec.dataset.heldout_split)
    if not len(data):
        raise StfbenchError(f"{spec.path}: no scans in its {spec.dataset.heldout_split} split to corrupt")
    return Subset(data, _spread(len(data), scans))


def default_tree(preset: str, seed: int = 0, progress=None) -> CorruptedTree:
    """The corrupted tree of the synthetic KITTI-like source's held-out scans of ``preset``, every
    corruption at every severity, written once to the cache (keyed by the scans' and the code's digests;
    a second process writing it meanwhile is told so)."""
    from .corruptions import MANIFEST, code_digest
    from .paths import cache_root
    from .records import RecordLock

    scans = clean_scans("synthetic-kitti", preset, None, progress)
    key = hashlib.sha256(f"{scans.fingerprint()}:{seed}:{code_digest()}".encode()).hexdigest()[:16]
    root = cache_root() / f"synthetic-kitti-c-{key}"
    with RecordLock(root):
        if not (root / MANIFEST).is_file():
            write_tree(scans, root, seed, source="synthetic-kitti", name=DEFAULT_TREE, force=True,
                       progress=progress)  # fmt: skip
    return open_tree(root)


@dataclass(frozen=True)
class Job:
    """One run to evaluate: its record, where its robustness record goes, and its checkpoint."""

    label: str
    run: Mapping[str, Any]
    record: Path
    checkpoint: Path


def plan(
    study_runs: Sequence[tuple[str, Mapping[str, Any]]], tree: CorruptedTree, digest: str, out: Path,
    checkpoints: Path, force: bool = False,
) -> tuple[list[Job], list[Path]]:  # fmt: skip
    """The runs ``(label, run record)`` still to evaluate on ``tree`` (content digest ``digest``) and the
    robustness records that stand. A complete record of another run or another tree where one would be
    written is refused unless ``force``."""
    todo, done, conflicts = [], [], []
    name = tree_name(tree)
    for label, run in study_runs:
        path = robustness_path(out, name, run["config"])
        existing = None if force else _standing(path)
        if existing is not None:
            same = existing["run_hash"] == run["config_hash"] and existing["tree"].get("digest") == digest
            (done if same else conflicts).append(path)
            continue
        todo.append(_job(label, run, name, out, checkpoints))
    if conflicts:
        raise StfbenchError(f"robustness records of another run or tree exist where these would be written: "
                            f"{conflicts[0]}" + (f" and {len(conflicts) - 1} more" if len(conflicts) > 1 else "")
                            + "; pass --force to replace them, or give another --out")  # fmt: skip
    require_checkpoints(todo)
    return todo, done


def require_checkpoints(jobs: Sequence[Job]) -> None:
    """An error naming the first job whose checkpoint is not on this machine, and how to remake it."""
    missing = [j for j in jobs if not j.checkpoint.is_file()]
    if missing:
        j = missing[0]
        raise StfbenchError(
            f"{j.label} seed {j.run['config']['seed']}: checkpoint {j.checkpoint} is not here (checkpoints are not "
            f"committed; {len(missing)} of {len(jobs)} runs lack one): give --checkpoints, or retrain with "
            f"`stfbench study compare --preset {j.run['config']['preset']} --force` (the same numbers on this machine)"
        )  # fmt: skip


def unscored(study_runs: Sequence[tuple[str, Mapping[str, Any]]], name: str, out: Path, checkpoints: Path) -> list[Job]:
    """The runs with no robustness record of any tree named ``name`` yet: what needs a checkpoint whatever
    the tree's digest turns out to be (checked before a tree is written, which takes minutes)."""
    jobs = [_job(label, run, name, out, checkpoints) for label, run in study_runs]
    return [j for j in jobs if _standing(j.record) is None]


def _job(label: str, run: Mapping[str, Any], name: str, out: Path, checkpoints: Path) -> Job:
    return Job(label, run, robustness_path(out, name, run["config"]), Path(checkpoints) / f"{run['config_hash']}.pt")


def robustness_path(out: Path, tree: str, config: Mapping[str, Any]) -> Path:
    """``<out>/<tree>/<preset>/<variant>/seed<k>.json``."""
    return Path(out) / tree / config["preset"] / config["variant"] / f"seed{config['seed']}.json"


_KEYS = ("run_hash", "config", "tree", "clean", "levels")


def _part(entry: Any) -> bool:
    return isinstance(entry, dict) and isinstance(entry.get("confusion"), list)


def read_robustness(path: Path) -> dict[str, Any]:
    """The complete robustness record at ``path``, or an error naming the file and what is wrong."""
    record = read_complete(path, FORMAT, "robustness record")
    missing = [k for k in _KEYS if k not in record]
    if not missing:
        levels, config = record["levels"], record["config"]
        if not isinstance(config, dict) or not {"seed", "variant", "preset"} <= set(config):
            missing.append("config (seed, variant, preset)")
        if not isinstance(record["tree"], dict) or "digest" not in record["tree"]:
            missing.append("tree.digest")
        if not _part(record["clean"]):
            missing.append("clean.confusion")
        if (
            not isinstance(levels, dict)
            or not levels
            or not all(isinstance(v, dict) and v and all(_part(e) for e in v.values()) for v in levels.values())
        ):
            missing.append("levels (corruption -> severity -> confusion)")
    if missing:
        raise StfbenchError(f"{path}: a damaged robustness record (missing or malformed: {', '.join(missing)})")
    return record


def _standing(path: Path) -> dict[str, Any] | None:
    try:
        return read_robustness(path) if path.exists() else None
    except StfbenchError:
        return None  # damaged: evaluated again


def evaluate_run(job: Job, tree: CorruptedTree, digest: str, device: str = "cpu", progress=None) -> dict[str, Any]:
    """Evaluate one run's final checkpoint on the clean scans and every level of ``tree``; write and return
    its robustness record (module docstring)."""
    import torch

    from .engine.evaluate import evaluate
    from .engine.train import load_model
    from .records import environment

    t0 = time.perf_counter()
    state, model, _ = load_model(job.checkpoint)
    final = (job.run.get("training") or {}).get("iterations")
    if state["config_hash"] != job.run["config_hash"] or state["iteration"] != final:
        cfg = job.run["config"]
        raise StfbenchError(f"{job.checkpoint}: not the final model of {cfg['variant']} seed {cfg['seed']} "
                            "(config hash or iteration differs from its record)")  # fmt: skip
    levels = [(None, None), *tree.levels]
    parts: dict[str, Any] = {}
    for k, (corruption, severity) in enumerate(levels):
        scans = tree.open(corruption, severity)
        result = evaluate(model, scans, torch.device(device)).confusion.all
        entry = {"scans": len(scans), "points": int(result.total), "confusion": result.to_list(),
                 "miou": float(mean_iou(result.matrix))}  # fmt: skip
        if corruption is None:
            parts[CLEAN] = entry
        else:
            parts.setdefault(corruption, {})[severity] = entry
        if progress:
            progress(k + 1, len(levels))
    record = {
        "format": FORMAT, "status": "complete", "run_hash": job.run["config_hash"], "config": job.run["config"],
        "tree": {"name": tree_name(tree), "digest": digest, "root": str(tree.root), **tree.manifest},
        "clean": parts.pop(CLEAN), "levels": parts, "seconds": round(time.perf_counter() - t0, 3),
        "environment": environment(device, torch.get_num_threads()),
    }  # fmt: skip
    write_record(job.record, record)
    return record


# -- the statistics (module docstring) ---------------------------------------------------------------


def level_miou(record: Mapping[str, Any], corruption: str | None = None, severity: str | None = None,
               protocol: str = "semantickitti") -> float:  # fmt: skip
    """mIoU (a fraction) of the clean scans (no arguments) or of one level, from its summed matrix."""
    part = record["clean"] if corruption is None else record["levels"][corruption][severity]
    return float(mean_iou(ConfusionMatrix.from_list(part["confusion"]).matrix, protocol))


def corruption_errors(record: Mapping[str, Any], baseline: Mapping[str, Any], protocol: str = "semantickitti"):
    """``CE_i`` (fractions, 1.0 = the baseline) of every corruption of ``record``, against ``baseline``."""
    out = {}
    for c, levels in record["levels"].items():
        if c not in baseline["levels"] or set(baseline["levels"][c]) != set(levels):
            raise StfbenchError(f"the baseline's robustness record lacks {c} at some of {', '.join(levels)}")
        mine = sum(1 - level_miou(record, c, s, protocol) for s in levels)
        base = sum(1 - level_miou(baseline, c, s, protocol) for s in levels)
        if not base > 0:  # a perfect (or NaN) baseline on every level: CE has no denominator
            raise StfbenchError(f"CE of {c}: the baseline's mIoU is {1 - base / len(levels):.4f} over its levels; "
                                "the corruption error is undefined")  # fmt: skip
        out[c] = mine / base
    return out


def resilience_rates(record: Mapping[str, Any], protocol: str = "semantickitti") -> dict[str, float]:
    """``RR_i`` (fractions) of every corruption of ``record``: its mean level mIoU over its clean mIoU.
    A model with a clean mIoU of 0 has learned nothing, and its RR is refused, not NaN (as CE is)."""
    clean = level_miou(record, protocol=protocol)
    if not clean > 0:
        config = record.get("config", {})
        raise StfbenchError(f"RR of {config.get('variant', 'a model')} seed {config.get('seed', '?')}: its clean "
                            f"mIoU is {clean:.4f}, so the resilience rate is undefined")  # fmt: skip
    return {c: float(np.mean([level_miou(record, c, s, protocol) for s in levels])) / clean
            for c, levels in record["levels"].items()}  # fmt: skip


def mce(record: Mapping[str, Any], baseline: Mapping[str, Any], protocol: str = "semantickitti") -> float:
    return float(np.mean(list(corruption_errors(record, baseline, protocol).values())))


def mrr(record: Mapping[str, Any], protocol: str = "semantickitti") -> float:
    return float(np.mean(list(resilience_rates(record, protocol).values())))


def load_robustness(folder: Path) -> dict[int, dict[str, Any]]:
    """The complete robustness records of one variant's folder, by seed (unreadable ones are an error)."""
    from .records import seed_records

    out = {}
    for path in seed_records(folder):
        record = read_robustness(path)
        out[int(record["config"]["seed"])] = record
    return out


def run_all(
    jobs: Sequence[Job], tree: CorruptedTree, digest: str, device: str = "cpu", threads: int = 1,
    report: Callable[[Job, float], None] | None = None, progress=None,
) -> None:  # fmt: skip
    """Evaluate ``jobs`` one after another (each record is written as it finishes, so an interrupted
    evaluation keeps the finished ones and the same command goes on)."""
    from .engine.train import configure_torch

    configure_torch(threads, device)
    for job in jobs:
        t0 = time.perf_counter()
        evaluate_run(job, tree, digest, device, progress)
        if report:
            report(job, time.perf_counter() - t0)


__all__ = [
    "DEFAULT_TREE", "Job", "clean_scans", "corruption_errors", "default_tree", "evaluate_run", "level_miou",
    "load_robustness", "mce", "mrr", "plan", "read_robustness", "require_checkpoints", "resilience_rates",
    "robustness_path", "run_all", "tree_digest", "tree_name", "unscored",
]  # fmt: skip
