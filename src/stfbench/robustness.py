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
``<out>/<tree>/<preset>/<variant>/seed<k>.json``: for the clean scans and for every corruption and
severity the summed confusion matrix and, per scan (in the order of the record's ``scan_ids``, the same
scans at every level), its :func:`~stfbench.metrics.iou_counts` (true positive, ground-truth and predicted
points per class: all an IoU needs, 57 numbers where a matrix has 361), keyed by the run's config hash and
the tree's content digest and each level's (a record of another run or tree at that path is never replaced
without ``force``; one of an older format is evaluated again). Replaced with ``force``, a record of the same
run on a tree of which only some levels changed (one corruption's code was mended) lends the new record
its unchanged levels, which the new record names under ``copied``: only the changed levels are evaluated.

The intervals are the comparison tables' (:mod:`stfbench.stats`): a hierarchical paired bootstrap that
draws the seeds, then the tree's scans (one draw of scan ids for the clean scans, every level, the method
and the baseline: scan ``j`` of each level is clean scan ``j`` corrupted), and recomputes CE, mCE, RR and
mRR from the resampled sums (:func:`paired_differences`).
"""

from __future__ import annotations

import functools
import hashlib
import json
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from .corruptions import CorruptedTree, open_tree, write_tree
from .errors import StfbenchError
from .metrics import ConfusionMatrix, dense, iou_counts, mean_iou
from .records import LockedError, read_complete, retrain_command, write_record
from .stats import REPS, Difference, bootstrap_many

FORMAT = "stfbench-robustness/2"  # /1 kept no per-scan counts
CLEAN = "clean"
DEFAULT_TREE = "synthetic-kitti-c"  # the name of the default tree (:func:`default_tree`)


def tree_name(tree: CorruptedTree) -> str:
    """The folder a tree's records go in: the name its manifest gives (``stfbench corrupt``: OUT's folder
    name; the default tree ``synthetic-kitti-c``, as SemanticKITTI-C is SemanticKITTI corrupted), or its
    source kind with ``-c``."""
    if tree.manifest.get("name"):
        return str(tree.manifest["name"])
    return (str(tree.manifest.get("source") or "").partition(":")[0] or "corrupted") + "-c"


def level_digests(tree: CorruptedTree) -> dict[str, str]:
    """The digest of each level's files (:func:`~stfbench.engine.digests.fingerprint`), keyed ``clean`` and
    ``<corruption>/<severity>``; a robustness record keeps them, so that a tree of which only some levels
    changed re-evaluates those alone (:func:`plan`)."""
    from .engine.digests import fingerprint

    out = {}
    for level in [(None, None), *tree.levels]:
        data = tree.open(*level)
        out[level_key(*level)] = fingerprint(data, range(len(data)))
    return out


def level_key(corruption: str | None = None, severity: str | None = None) -> str:
    return CLEAN if corruption is None else f"{corruption}/{severity}"


def tree_digest(tree: CorruptedTree, levels: Mapping[str, str] | None = None) -> str:
    """A digest of the tree's contents: each level's name and the contents of its files (a rewrite of the
    code that leaves every file the same keeps the digest, and so the records made on it); ``levels``,
    its :func:`level_digests` where they are at hand."""
    levels = level_digests(tree) if levels is None else levels
    h = hashlib.sha256()
    for level in [(None, None), *tree.levels]:
        h.update(f"{level}:{levels[level_key(*level)]};".encode())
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
    a second process that wants it meanwhile waits for the first to write it)."""
    from .corruptions import MANIFEST
    from .paths import cache_root, open_cached, say_generating

    scans = clean_scans("synthetic-kitti", preset, None, progress)
    root = cache_root() / default_tree_folder(scans.fingerprint(), seed)

    def make() -> None:
        say_generating(f"the corrupted tree of {len(scans)} held-out scans ({preset})", root)
        write_tree(scans, root, seed, source="synthetic-kitti", name=DEFAULT_TREE, force=True, progress=progress)

    return open_tree(open_cached(root, MANIFEST, make))


def default_tree_folder(fingerprint: str, seed: int = 0) -> str:
    """The cache folder of the default tree of the clean scans with this fingerprint, as this code writes
    it: ``synthetic-kitti-c-<key>``, the key the first 16 hex digits of SHA-256 over the fingerprint, the
    seed and the corruption code's digest."""
    from .corruptions import code_digest

    key = hashlib.sha256(f"{fingerprint}:{seed}:{code_digest()}".encode()).hexdigest()[:16]
    return f"{DEFAULT_TREE}-{key}"


@dataclass(frozen=True)
class Job:
    """One run to evaluate: its record, where its robustness record goes, and its checkpoint."""

    label: str
    run: Mapping[str, Any]
    record: Path
    checkpoint: Path
    force: bool = False  # replace a standing record of the same run and tree (``--force``)
    previous: Mapping[str, Any] | None = None  # the same run's record on another tree: its unchanged levels are copied


def plan(
    study_runs: Sequence[tuple[str, Mapping[str, Any]]], tree: CorruptedTree, digest: str, out: Path,
    checkpoints: Path, force: bool = False,
) -> tuple[list[Job], list[Path]]:  # fmt: skip
    """The runs ``(label, run record)`` still to evaluate on ``tree`` (content digest ``digest``) and the
    robustness records that stand. A complete record of another run or another tree where one would be
    written is refused unless ``force``. With ``force``, a standing record of the same run on another
    tree lends the new one its levels whose files are the same bytes (:func:`previous_levels`): after a
    change to one corruption, only that corruption is evaluated again."""
    todo, done, conflicts = [], [], []
    name = tree_name(tree)
    for label, run in study_runs:
        path = robustness_path(out, name, run["config"])
        existing = _standing(path)
        if existing is not None and not force:
            (done if _of(existing, run, digest) else conflicts).append(path)
            continue
        older = None if force else _older(path)
        if older is not None and older != (run["config_hash"], digest):
            conflicts.append(path)  # an older record of another run or tree: replaced only with force, as any other
            continue
        same_run = existing is not None and existing["run_hash"] == run["config_hash"]
        previous = existing if same_run and existing["tree"].get("digest") != digest else None
        todo.append(replace(_job(label, run, name, out, checkpoints, force), previous=previous))
    if conflicts:
        raise StfbenchError(f"robustness records of another run or tree exist where these would be written: "
                            f"{conflicts[0]}" + (f" and {len(conflicts) - 1} more" if len(conflicts) > 1 else "")
                            + "; pass --force to replace them (a record of the same run on another tree lends "
                            "the levels whose files are unchanged), or give another --out")  # fmt: skip
    require_checkpoints(todo)
    return todo, done


def previous_levels(record: Mapping[str, Any]) -> dict[str, str]:
    """The level digests of the tree ``record`` was evaluated on: the ones it keeps, or, for a record made
    before records kept them, those of its tree's folder where that is still the same tree (its digest
    matches); none otherwise, and then every level is evaluated again."""
    tree = record["tree"]
    if isinstance(tree.get("levels"), dict):
        return dict(tree["levels"])
    return dict(_levels_at(str(tree.get("root") or ""), str(tree.get("digest"))))


@functools.lru_cache(maxsize=8)  # the records of one study share one old tree: read it once
def _levels_at(root: str, digest: str) -> tuple[tuple[str, str], ...]:
    try:
        old = open_tree(root) if root else None
    except StfbenchError:
        return ()
    levels = level_digests(old) if old is not None else {}
    return tuple(levels.items()) if levels and tree_digest(old, levels) == digest else ()


def require_checkpoints(jobs: Sequence[Job]) -> None:
    """An error naming the first job whose checkpoint is not on this machine, and how to remake it."""
    missing = [j for j in jobs if not j.checkpoint.is_file()]
    if missing:
        j = missing[0]
        raise StfbenchError(
            f"{j.label} seed {j.run['config']['seed']}: checkpoint {j.checkpoint} is not here (checkpoints are not "
            f"committed; {len(missing)} of {len(jobs)} runs lack one): give --checkpoints, or remake it, and no "
            f"record, with `{retrain_command(j.run['config'], j.checkpoint.parent)}` (the same model on the "
            "machine that made the record)"
        )  # fmt: skip


def unscored(study_runs: Sequence[tuple[str, Mapping[str, Any]]], name: str, out: Path, checkpoints: Path) -> list[Job]:
    """The runs with no robustness record of any tree named ``name`` yet: what needs a checkpoint whatever
    the tree's digest turns out to be (checked before a tree is written, which takes minutes). A record
    of another run, of any format, is left for :func:`plan` to refuse."""
    todo = []
    for label, run in study_runs:
        job = _job(label, run, name, out, checkpoints)
        if _standing(job.record) is not None:
            continue
        older = _older(job.record)  # read only where no record of this format stands
        if older is None or older[0] == run["config_hash"]:
            todo.append(job)
    return todo


def _job(label: str, run: Mapping[str, Any], name: str, out: Path, checkpoints: Path, force: bool = False) -> Job:
    checkpoint = Path(checkpoints) / f"{run['config_hash']}.pt"
    return Job(label, run, robustness_path(out, name, run["config"]), checkpoint, force)


def robustness_path(out: Path, tree: str, config: Mapping[str, Any]) -> Path:
    """``<out>/<tree>/<preset>/<variant>/seed<k>.json``."""
    return Path(out) / tree / config["preset"] / config["variant"] / f"seed{config['seed']}.json"


_KEYS = ("run_hash", "config", "tree", "scan_ids", "clean", "levels")


def _part(entry: Any, scans: int) -> bool:
    if not isinstance(entry, dict):
        return False
    counts = entry.get("scan_counts")
    return isinstance(entry.get("confusion"), list) and isinstance(counts, list) and len(counts) == scans


def read_robustness(path: Path) -> dict[str, Any]:
    """The complete robustness record at ``path``, or an error naming the file and what is wrong."""
    record = read_complete(path, FORMAT, "robustness record")
    missing = [k for k in _KEYS if k not in record]
    if not missing:
        levels, config, ids = record["levels"], record["config"], record["scan_ids"]
        if not isinstance(config, dict) or not {"seed", "variant", "preset"} <= set(config):
            missing.append("config (seed, variant, preset)")
        if not isinstance(record["tree"], dict) or "digest" not in record["tree"]:
            missing.append("tree.digest")
        n = len(ids) if isinstance(ids, list) else -1
        if n < 0:
            missing.append("scan_ids (a list)")  # the parts' per-scan counts cannot be checked without it
        elif not _part(record["clean"], n):
            missing.append("clean (confusion, scan_counts of every scan)")
        if n >= 0 and (
            not isinstance(levels, dict)
            or not levels
            or not all(isinstance(v, dict) and v and all(_part(e, n) for e in v.values()) for v in levels.values())
        ):
            missing.append("levels (corruption -> severity -> confusion, scan_counts of every scan)")
    if missing:
        raise StfbenchError(f"{path}: a damaged robustness record (missing or malformed: {', '.join(missing)})")
    return record


def _of(record: Mapping[str, Any], run: Mapping[str, Any], digest: str) -> bool:
    """Whether a robustness record is of this run and of the tree with this digest."""
    return record["run_hash"] == run["config_hash"] and record["tree"].get("digest") == digest


def _standing(path: Path) -> dict[str, Any] | None:
    """The complete record at ``path``; None where there is none, or it is damaged or of an older format
    (evaluated again)."""
    try:
        return read_robustness(path) if path.exists() else None
    except StfbenchError:
        return None


def _older(path: Path) -> tuple[str, str | None] | None:
    """``(run hash, tree digest)`` of a complete robustness record of an older format at ``path`` (None
    where there is none): evaluated again if it is of the same run and tree, else never replaced without
    ``force``, as a record of this format."""
    try:
        record = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("status") != "complete" or record.get("format") == FORMAT:
        return None
    if not str(record.get("format", "")).startswith("stfbench-robustness/"):
        return None
    tree = record.get("tree")
    return str(record.get("run_hash")), tree.get("digest") if isinstance(tree, dict) else None


def evaluate_run(
    job: Job, tree: CorruptedTree, digest: str, device: str = "cpu", progress=None,
    levels: Mapping[str, str] | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Evaluate one run's final checkpoint on the clean scans and every level of ``tree`` (``levels``: its
    :func:`level_digests`, where at hand); write and return its robustness record (module docstring). A
    level whose files are those ``job.previous`` was evaluated on is copied from it, and the record names
    the levels copied."""
    import torch

    from .engine.train import load_model
    from .records import environment

    t0 = time.perf_counter()
    levels = level_digests(tree) if levels is None else levels
    before = previous_levels(job.previous) if job.previous is not None else {}
    lent = {key for key, value in levels.items() if before.get(key) == value}
    state, model, _ = load_model(job.checkpoint)
    model = model.to(device)  # the inputs go to ``device`` in the forward
    final = (job.run.get("training") or {}).get("iterations")
    if state["config_hash"] != job.run["config_hash"] or state["iteration"] != final:
        cfg = job.run["config"]
        raise StfbenchError(f"{job.checkpoint}: not the final model of {cfg['variant']} seed {cfg['seed']} "
                            "(config hash or iteration differs from its record)")  # fmt: skip
    order = [(None, None), *tree.levels]
    parts: dict[str, Any] = {}
    ids: list[str] | None = None
    for k, (corruption, severity) in enumerate(order):
        if level_key(corruption, severity) in lent:
            entry, level_ids = _entry(job.previous, corruption, severity), list(job.previous["scan_ids"])
        else:
            entry, level_ids = _evaluate_level(model, tree.open(corruption, severity), torch.device(device))
        if ids is None:
            ids = level_ids
        elif level_ids != ids:
            raise StfbenchError(f"{tree.root}: {corruption} {severity} holds other scans than the clean ones")
        if corruption is None:
            parts[CLEAN] = entry
        else:
            parts.setdefault(corruption, {})[severity] = entry
        if progress:
            progress(k + 1, len(order))
    record = {
        "format": FORMAT, "status": "complete", "run_hash": job.run["config_hash"], "config": job.run["config"],
        "tree": {"name": tree_name(tree), "digest": digest, "root": str(tree.root), **tree.manifest,
                 "levels": dict(levels)},
        "scan_ids": ids, "clean": parts.pop(CLEAN), "levels": parts, "seconds": round(time.perf_counter() - t0, 3),
        "environment": environment(device, torch.get_num_threads()),
    }  # fmt: skip
    if lent:
        record["copied"] = {"from_tree": job.previous["tree"].get("digest"), "levels": sorted(lent),
                            "seconds": job.previous.get("seconds")}  # fmt: skip
    write_record(job.record, record)
    return record


def _evaluate_level(model, scans, device) -> tuple[dict[str, Any], list[str]]:
    """One level's entry (summed matrix, per-scan IoU counts) and its scan ids."""
    from .engine.evaluate import evaluate

    result = evaluate(model, scans, device)
    summed = result.confusion.all
    rows = [dense(row["cm"]).matrix for row in result.per_scan]
    counts = iou_counts(np.stack(rows)) if rows else np.zeros((0, 3, summed.num_classes), np.int64)
    entry = {"scans": len(scans), "points": int(summed.total), "confusion": summed.to_list(),
             "miou": float(mean_iou(summed.matrix)), "scan_counts": counts.tolist()}  # fmt: skip
    return entry, [row["id"] for row in result.per_scan]


# -- the statistics (module docstring) ---------------------------------------------------------------


def _entry(record: Mapping[str, Any], corruption: str | None = None, severity: str | None = None) -> dict:
    return record["clean"] if corruption is None else record["levels"][corruption][severity]


def level_miou(record: Mapping[str, Any], corruption: str | None = None, severity: str | None = None,
               protocol: str = "semantickitti") -> float:  # fmt: skip
    """mIoU (a fraction) of the clean scans (no arguments) or of one level, from its summed matrix."""
    matrix = ConfusionMatrix.from_list(_entry(record, corruption, severity)["confusion"]).matrix
    return float(mean_iou(matrix, protocol))


def _ce(mine: Mapping[str, Sequence], base: Mapping[str, Sequence]) -> dict[str, Any]:
    """``CE_i`` from each corruption's per-severity mIoUs (fractions, or arrays of bootstrap draws)."""
    return {c: sum(1 - m for m in mine[c]) / sum(1 - b for b in base[c]) for c in mine}


def _rr(mine: Mapping[str, Sequence], clean: Any) -> dict[str, Any]:
    """``RR_i`` from each corruption's per-severity mIoUs and the clean mIoU (fractions or arrays)."""
    return {c: sum(mine[c]) / (len(mine[c]) * clean) for c in mine}


def _mious(record: Mapping[str, Any], protocol: str) -> dict[str, list[float]]:
    return {c: [level_miou(record, c, s, protocol) for s in levels] for c, levels in record["levels"].items()}


def corruption_errors(record: Mapping[str, Any], baseline: Mapping[str, Any], protocol: str = "semantickitti"):
    """``CE_i`` (fractions, 1.0 = the baseline) of every corruption of ``record``, against ``baseline``."""
    for c, levels in record["levels"].items():
        if c not in baseline["levels"] or set(baseline["levels"][c]) != set(levels):
            raise StfbenchError(f"the baseline's robustness record lacks {c} at some of {', '.join(levels)}")
    base = {c: [level_miou(baseline, c, s, protocol) for s in levels] for c, levels in record["levels"].items()}
    for c, values in base.items():
        if not sum(1 - b for b in values) > 0:  # a perfect (or NaN) baseline on every level: CE has no denominator
            raise StfbenchError(f"CE of {c}: the baseline's mIoU is {sum(values) / len(values):.4f} over its "
                                "levels; the corruption error is undefined")  # fmt: skip
    return {c: float(v) for c, v in _ce(_mious(record, protocol), base).items()}


def resilience_rates(record: Mapping[str, Any], protocol: str = "semantickitti") -> dict[str, float]:
    """``RR_i`` (fractions) of every corruption of ``record``: its mean level mIoU over its clean mIoU.
    A model with a clean mIoU of 0 has learned nothing, and its RR is refused, not NaN (as CE is)."""
    clean = level_miou(record, protocol=protocol)
    if not clean > 0:
        config = record.get("config", {})
        raise StfbenchError(f"RR of {config.get('variant', 'a model')} seed {config.get('seed', '?')}: its clean "
                            f"mIoU is {clean:.4f}, so the resilience rate is undefined")  # fmt: skip
    return {c: float(v) for c, v in _rr(_mious(record, protocol), clean).items()}


def mce(record: Mapping[str, Any], baseline: Mapping[str, Any], protocol: str = "semantickitti") -> float:
    return float(np.mean(list(corruption_errors(record, baseline, protocol).values())))


def mrr(record: Mapping[str, Any], protocol: str = "semantickitti") -> float:
    return float(np.mean(list(resilience_rates(record, protocol).values())))


def paired_differences(
    records: Mapping[int, Mapping[str, Any]], baseline: Mapping[int, Mapping[str, Any]],
    protocol: str = "semantickitti", reps: int = REPS, seed: int = 0,
) -> tuple[Difference, Difference]:  # fmt: skip
    """``mCE - mCE_baseline`` (the baseline's is 100 %) and ``mRR - mRR_baseline`` in percentage points over
    the seeds both have, each with its hierarchical paired bootstrap interval (module docstring): every draw
    resamples the seeds, then the scans (the same scan ids for every level, the method and the baseline),
    and recomputes both models' CE and RR from the resampled per-scan counts. Lower mCE is better."""
    common = sorted(set(records) & set(baseline))
    if not common:
        raise StfbenchError("the model and the baseline share no seed of robustness records")
    for k in common:
        if records[k]["scan_ids"] != baseline[k]["scan_ids"]:
            raise StfbenchError(f"seed {k}: the model and the baseline were evaluated on different scans")

    def pairs(record: Mapping[str, Any]) -> list[tuple[str, str]]:  # its (corruption, severity) levels
        return [(c, s) for c, severities in record["levels"].items() for s in severities]

    levels = pairs(baseline[common[0]])
    if any(pairs(recs[k]) != levels for k in common for recs in (records, baseline)):
        raise StfbenchError("the model and the baseline were evaluated on different levels")
    parts = [(None, None), *levels]

    def stacks(recs: Mapping[int, Mapping[str, Any]]) -> list[np.ndarray]:  # per part, (S, N, 3, C)
        return [np.stack([np.asarray(_entry(recs[k], *p)["scan_counts"], np.int64) for k in common]) for p in parts]

    def split(m: Sequence[np.ndarray]) -> tuple[np.ndarray, dict[str, list[np.ndarray]]]:
        by: dict[str, list[np.ndarray]] = {}
        for (c, _), value in zip(levels, m[1:], strict=True):
            by.setdefault(c, []).append(value)
        return m[0], by

    def halves(m: list[list[np.ndarray]]):
        return split(m[0][: len(parts)]), split(m[0][len(parts) :])

    def mce_diff(m):
        (_, mine), (_, base) = halves(m)
        return np.mean(list(_ce(mine, base).values()), axis=0) - 1.0

    def mrr_diff(m):
        (clean_a, mine), (clean_b, base) = halves(m)
        return np.mean(list(_rr(mine, clean_a).values()), axis=0) - np.mean(list(_rr(base, clean_b).values()), axis=0)

    group = [[*stacks(records), *stacks(baseline)]]
    ce, rr = bootstrap_many(group, [(mce_diff, 100.0, True), (mrr_diff, 100.0, False)], protocol, False, reps, seed,
                            common)  # fmt: skip
    return ce, rr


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
    report: Callable[[Job, float], None] | None = None, progress=None, levels: Mapping[str, str] | None = None,
) -> None:  # fmt: skip
    """Evaluate ``jobs`` one after another (each record is written as it finishes, so an interrupted
    evaluation keeps the finished ones and the same command goes on). Each holds its record's lock, as
    a training run does: a second process scoring the same runs skips those the first holds or has
    finished, and clears what an interrupted write left behind."""
    from .engine.train import configure_torch
    from .formats import remove_stale_temporaries
    from .records import RecordLock

    configure_torch(threads, device)
    levels = level_digests(tree) if jobs and levels is None else levels  # (the caller's, from its digest)
    for job in jobs:
        t0 = time.perf_counter()
        try:
            with RecordLock(job.record):
                remove_stale_temporaries(job.record)
                standing = None if job.force else _standing(job.record)
                if standing is not None and _of(standing, job.run, digest):
                    continue  # another process finished it meanwhile
                evaluate_run(job, tree, digest, device, progress, levels)
        except LockedError as err:
            print(f"skipped: {err}", file=sys.stderr)
            continue
        if report:
            report(job, time.perf_counter() - t0)


class Said(NamedTuple):
    """What :class:`Scorer` did with one run: one line, and whether it is a failure (for stderr)."""

    line: str
    failed: bool = False


class Scorer:
    """Scores each Table I run of ``seeds`` on the default corrupted tree as soon as it is trained, while
    its checkpoint is on this machine (``stfbench study compare --robustness``): checkpoints are not
    committed, so a study that spans sessions, and machines, would otherwise have to train again every
    model whose session ended before ``stfbench robustness`` ran. A run whose checkpoint is gone is said
    and left (``stfbench robustness`` names the command that remakes it); a scoring that fails is said
    and does not stop the study."""

    def __init__(self, preset: str, seeds: Sequence[int], out: Path, checkpoints: Path, progress=None) -> None:
        from .studies import STUDIES

        self.preset, self.seeds, self.out, self.checkpoints = preset, set(seeds), Path(out), Path(checkpoints)
        study = STUDIES["compare"]
        self.source = study.source
        self.labels = {r.method: r.label for r in study.rows if not r.sets and r.source is None}
        self.progress = progress
        self._tree: tuple[CorruptedTree, str, dict[str, str]] | None = None

    def wants(self, run: Mapping[str, Any]) -> bool:
        """Whether ``run`` is a row of Table I on this preset and of a scored seed."""
        c = run["config"]
        return (c["preset"] == self.preset and c["source"] == self.source and c["seed"] in self.seeds
                and c["variant"] == c["method"] and c["method"] in self.labels)  # fmt: skip

    def __call__(self, run: Mapping[str, Any]) -> Said | None:
        """Score ``run`` if it is wanted and not scored yet; what happened, or None when nothing did."""
        if not self.wants(run):
            return None
        label = self.labels[run["config"]["method"]]
        what = f"{label} seed {run['config']['seed']}"
        try:
            tree, digest, levels = self.tree()
            todo, _ = plan([(label, run)], tree, digest, self.out, self.checkpoints)
            t0 = time.perf_counter()
            run_all(todo, tree, digest, progress=self.progress, levels=levels)
        except StfbenchError as err:
            return Said(f"robustness: {what} not scored: {err}", failed=True)
        except Exception as err:  # a damaged checkpoint, a full disk: said, and the study goes on
            return Said(f"robustness: {what} not scored: {type(err).__name__}: {err}", failed=True)
        if not todo:
            return None
        standing = _standing(todo[0].record)
        if standing is None or not _of(standing, run, digest):  # another process holds it (run_all said so)
            return None
        return Said(f"robustness: wrote {todo[0].record} ({time.perf_counter() - t0:.0f} s)")

    def tree(self) -> tuple[CorruptedTree, str, dict[str, str]]:
        """The default tree, its digest and its levels' digests: hashed once a study."""
        if self._tree is None:
            tree = default_tree(self.preset, progress=self.progress)
            levels = level_digests(tree)
            self._tree = tree, tree_digest(tree, levels), levels
        return self._tree


__all__ = [
    "Said", "Scorer",
    "DEFAULT_TREE", "Job", "clean_scans", "corruption_errors", "default_tree", "default_tree_folder", "evaluate_run",
    "level_miou", "load_robustness", "mce", "mrr", "paired_differences", "plan", "read_robustness",
    "require_checkpoints", "resilience_rates", "robustness_path", "run_all", "tree_digest", "tree_name", "unscored",
]  # fmt: skip
