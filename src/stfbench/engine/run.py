"""Running experiments: plan the (method variant, seed) jobs, reuse complete records, train, evaluate,
write records; several jobs at once in separate processes (``--jobs``), or one job over several
processes with ``torchrun``.
"""

from __future__ import annotations

import os
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import torch

from .. import __version__
from ..backbones import get_backbone
from ..config import as_dict, coerce
from ..errors import StfbenchError
from ..formats import output_folder, remove_stale_temporaries
from ..methods import METHODS, get_method, key_params, method_params, source_digest, variant_name
from ..paths import CHECKPOINTS
from ..records import (
    FORMAT,
    RecordLock,
    RunCosts,
    config_differences,
    config_hash,
    environment,
    metrics,
    read_record,
    record_path,
    run_seconds,
    step_statistics,
    write_record,
)
from .data import DataSpec, open_clear_target, open_source, open_target, parse_spec
from .ddp import SOLO, World, init_world
from .evaluate import evaluate
from .presets import Preset, get_preset
from .stop import Interrupted, NotStarted, init_worker, requested, sigint_blocked
from .train import check_device, configure_torch, load_checkpoint, train


@dataclass
class Request:
    methods: list[str]
    sets: dict[str, str] = field(default_factory=dict)  # applies to the one method named
    variants: list[tuple[str, dict[str, str]]] = field(default_factory=list)  # (method, sets); replaces both
    seeds: list[int] = field(default_factory=lambda: [0])
    preset: str = "quick"
    source: str = "synthetic-kitti"
    target: str = "synthetic-stf"
    split: str | None = None  # the target's split to evaluate (None: the dataset's eval_split)
    device: str = "cpu"
    jobs: int = 1
    threads: int = 1
    runs_dir: Path = Path("results/runs")
    checkpoints: Path = CHECKPOINTS
    force: bool = False


@dataclass
class Job:
    config: dict[str, Any]
    hash: str
    record: Path
    checkpoint: Path
    checkpoint_every: int = 100  # the preset's; changes no number, so it is not in the config


def resolve(request: Request) -> tuple[Preset, DataSpec, DataSpec, list[Job]]:
    """Check every name and parameter and plan the jobs (no data is touched)."""
    preset = get_preset(request.preset)
    source, target = parse_spec(request.source, "source"), parse_spec(request.target, "target")
    if request.split is not None and request.split not in target.dataset.SPLITS:
        raise StfbenchError(f"--split {request.split!r}: {target.dataset.format} has the splits "
                            f"{', '.join(target.dataset.SPLITS)}")  # fmt: skip
    split = request.split or target.dataset.eval_split
    where = [None if spec.path is None else spec.path.resolve() for spec in (source, target)]
    if source.kind == target.kind and where[0] == where[1] and split == source.dataset.train_split:
        raise StfbenchError(f"--target {target} --split {split}: that is the split --source {source} trains on; a "
                            "model scored on its own training scans measures nothing of generalisation (evaluate "
                            f"another split of {', '.join(target.dataset.SPLITS)})")  # fmt: skip
    check_device(request.device)
    names = list(METHODS) if request.methods == ["all"] else request.methods
    if request.sets and len(names) != 1:
        raise StfbenchError("--set applies to one method; name exactly one with --method")
    variants = request.variants or [(name, request.sets) for name in names]
    if not request.seeds:
        raise StfbenchError("--seeds needs at least one seed")
    bad_seeds = [s for s in request.seeds if not isinstance(s, int) or s < 0]
    if bad_seeds:
        raise StfbenchError(f"--seeds {bad_seeds[0]}: a seed is an integer >= 0")
    for name, value in (("--jobs", request.jobs), ("--threads", request.threads)):
        if not isinstance(value, int) or value < 1:
            raise StfbenchError(f"{name} {value}: expected an integer >= 1")
    backbone_cls = get_backbone(preset.backbone)
    jobs, planned = [], set()
    for name, sets in variants:
        cls = get_method(name)
        params = method_params(name, sets)
        if variant_name(cls, params) in planned:  # two table rows can be the same run
            continue
        planned.add(variant_name(cls, params))
        backbone_params = {**preset.backbone_params, **cls.backbone_options(params)}
        resolved_backbone = as_dict(coerce(backbone_cls.Config, backbone_params, f"backbone {preset.backbone}"))
        for seed in request.seeds:
            config = {
                "method": name, "params": key_params(params), "variant": variant_name(cls, params), "seed": int(seed),
                "preset": preset.name, "schedule": preset.schedule(), "backbone": preset.backbone,
                "backbone_params": resolved_backbone, "source": source.kind, "target": target.kind,
                "threads": request.threads, "device": request.device, "stfbench": __version__,
                "world_size": int(os.environ.get("WORLD_SIZE", "1")),
            }  # fmt: skip
            if request.split not in (None, target.dataset.eval_split):  # the default split adds no key
                config["target_split"] = request.split
            jobs.append(Job(config, "", Path(), Path(), preset.checkpoint_every))
    return preset, source, target, jobs


def _finish_plan(request: Request, jobs: list[Job], source_fp: str, target_fp: str) -> None:
    for job in jobs:
        job.config["data"] = {"source": source_fp, "target": target_fp}
        job.hash = config_hash(job.config)
        job.record = record_path(request.runs_dir, job.config)
        job.checkpoint = Path(request.checkpoints) / f"{job.hash}.pt"


def execute(
    job: Job, request: Request, world: World = SOLO, progress: Callable[[str, int, int], None] | None = None
) -> dict[str, Any]:
    """Train, evaluate and write the record of one job (data already generated), holding its lock."""
    if requested():
        raise NotStarted(f"{job.record}: not started (interrupted)")
    if not world.main:
        return _execute(job, request, world, progress)
    with RecordLock(job.record), RecordLock(job.checkpoint):  # runs into other --runs share the checkpoint
        for stale in (job.record, job.checkpoint):  # left by a write that was killed half-way
            remove_stale_temporaries(stale)
        standing = _standing(job, request.force)  # written by another process since the plan?
        if standing.record is not None:
            return standing.record
        if standing.differences is not None:
            differs = ", ".join(standing.differences[:4])
            raise StfbenchError(f"{job.record}: another process wrote a complete record of another configuration "
                                f"meanwhile ({differs}); pass --force to replace it")  # fmt: skip
        if standing.damage is not None:
            raise StfbenchError(f"{standing.damage}: written meanwhile by another process; pass --force to replace it")
        return _execute(job, request, world, progress)


def _execute(job: Job, request: Request, world: World, progress) -> dict[str, Any]:
    configure_torch(request.threads, request.device)
    device = torch.device(request.device)
    preset = Preset.from_schedule(job.config["schedule"])
    t0 = time.perf_counter()
    source = open_source(parse_spec(request.source, "source"), preset)
    target_spec, split = parse_spec(request.target, "target"), job.config.get("target_split")
    guarded = open_target(target_spec, preset, split=split)
    clear = open_clear_target(target_spec, preset, split=split)
    data_s = time.perf_counter() - t0

    def train_progress(done, total, loss):
        if progress:
            progress(f"train {job.config['variant']} seed {job.config['seed']} (loss {loss:.3f})", done, total)

    trained = train(job.config, job.hash, source.train, job.checkpoint, device, world, train_progress,
                    resume=not request.force, checkpoint_every=job.checkpoint_every)  # fmt: skip
    model = trained.method.deploy(trained.backbone)
    source_val = None
    if source.val is not None and len(source.val):
        sv = evaluate(model, source.val, device, world)
        source_val = {"scans": len(source.val), "miou": sv.confusion.all.score("semantickitti").miou,
                      "confusion": sv.confusion.all.to_list(), "per_scan": sv.per_scan}  # fmt: skip
    target = guarded.release()  # the one place target labels become readable: after training

    def eval_progress(done, total):
        if progress:
            progress(f"eval {job.config['variant']} seed {job.config['seed']}", done, total)

    result = evaluate(model, target, device, world, progress=eval_progress)
    clear_target = None
    if clear is not None:  # the same streets before the weather: the weather's own drop is measured from it
        ct = evaluate(model, clear.release(), device, world)
        clear_target = {"scans": len(ct.per_scan), "miou": ct.confusion.all.score("semantickitti").miou,
                        "confusion": ct.confusion.all.to_list(), "per_scan": ct.per_scan}  # fmt: skip
    record = {
        "format": FORMAT,
        "status": "complete",
        "config_hash": job.hash,
        "config": job.config,
        "metrics": metrics(result.confusion),
        "confusion": result.confusion.to_dict(),
        "per_scan": result.per_scan,
        "source_val": source_val,
        "clear_target": clear_target,
        "training": {
            "iterations": trained.iterations,
            "resumed_at": trained.resumed_at,
            "segments": trained.segments,  # who trained which steps: more than one where the run was resumed
            "curve": trained.curve,
            "stats": step_statistics(trained.stats),
        },  # fmt: skip
        "timing": {
            "data_s": round(data_s, 3),
            "train_s": round(trained.seconds, 3),  # this process's; a resumed run's earlier ones follow
            # its CPU seconds meanwhile: one thread that had a core to itself spent about train_s; one that
            # shared it with other work, less (the records' clocks are not the machine's pace alone)
            "train_cpu_s": round(trained.cpu_seconds, 3),
            "eval_s": round(result.seconds, 3),
        },
        "environment": environment(request.device, request.threads),
        "method_source": source_digest(job.config["method"]),  # not in the key: said when reused (cli)
        "checkpoint": str(job.checkpoint),
    }
    if trained.resumed_at and trained.seconds_before is not None:
        record["timing"]["train_s_before_resume"] = round(trained.seconds_before, 3)
    if world.main:
        _say_mixed(job, trained.segments)
        write_record(job.record, record)
    return record


def _say_mixed(job: Job, segments: list[dict[str, Any]]) -> None:
    """One stderr line where the steps of a resumed run were trained by other code or kernels than its
    last steps (the record keeps every segment; the numbers are the same only where the code is)."""
    import sys

    last = segments[-1]
    keys = ("git_commit", "method_source", "cpu_capability", "numpy_simd")
    other = [s for s in segments[:-1] if any(s.get(k) != last.get(k) for k in keys)]
    if other:
        first = other[0]
        what = ", ".join(f"{k} {first.get(k)}" for k in keys if first.get(k) != last.get(k))
        print(f"  note: {job.record}: steps from {first.get('from_step')} were trained with {what} (the steps "
              f"from {last['from_step']} with this process's); the record's training.segments lists them",
              file=sys.stderr)  # fmt: skip


def prepare_data(request: Request, preset: Preset, source: DataSpec, target: DataSpec, progress=None):
    """Generate (or find) the data once, before any job runs; returns the source's and the target's
    fingerprints and the number of training scans."""
    src = open_source(source, preset, progress)
    fps = src.train.fingerprint() + (src.val.fingerprint() if src.val is not None else "")
    target_fp = open_target(target, preset, progress, split=request.split).fingerprint()
    clear = open_clear_target(target, preset, progress, split=request.split)
    return fps, target_fp + ("" if clear is None else clear.fingerprint()), len(src.train)


def _keyed(request: Request, preset: Preset, source: DataSpec, target: DataSpec, jobs: list[Job], progress):
    """Prepare the data, key every job by its digest, and sort the jobs into those to run and the complete
    records to reuse (:func:`_plan`); also the number of training scans. :func:`run` and :func:`preview`."""
    source_fp, target_fp, n_train = prepare_data(
        request, preset, source, target, (lambda d, t: progress("data", d, t)) if progress else None
    )
    _finish_plan(request, jobs, source_fp, target_fp)
    return (*_plan(request, jobs), n_train)


def _failure(err: BaseException) -> StfbenchError:
    """A failed run's error as the CLI prints it: a :class:`StfbenchError` as it is; any other (a
    plug-in's ``IndexError``) as its type, its message and the innermost line outside stfbench's core
    that raised it (the plug-in's own), so that one bug fails one run, readably. A ``--jobs`` worker
    makes it where the traceback is (:func:`_worker`)."""
    if isinstance(err, StfbenchError):
        return err
    core = str(Path(__file__).resolve().parents[1])  # the innermost line outside the core: the plug-in's
    frames = traceback.extract_tb(err.__traceback__)
    frames = [f for f in frames if not f.filename.startswith(core)] or frames
    where = f" (raised at {frames[-1].filename}:{frames[-1].lineno}, in {frames[-1].name})" if frames else ""
    wrapped = StfbenchError(f"{type(err).__name__}: {err}{where}")
    wrapped.__cause__ = err
    return wrapped


def _worker(job: Job, request: Request) -> dict[str, Any]:
    """One job in a ``--jobs`` worker; its failure comes back as :func:`_failure` made it here, so that
    the report names the worker's line and a plug-in's unpicklable exception still comes back."""
    try:
        return execute(job, request)
    except StfbenchError:
        raise
    except Exception as err:
        raise _failure(err) from None


def _folders(request: Request, create: bool = True) -> None:
    """``--runs`` and ``--checkpoints`` must be folders this process can write, found before training
    (a dry run only checks them: :func:`~stfbench.formats.output_folder`)."""
    for flag, folder in (("--runs", request.runs_dir), ("--checkpoints", request.checkpoints)):
        output_folder(flag, folder, create)


class Standing(NamedTuple):
    """What stands at a job's record path: a complete ``record`` to reuse; or ``differences``, a complete
    record of another configuration; or ``damage``, a file that is no complete record (stfbench writes
    records whole, so it was edited, truncated or merged by hand); or nothing (all None): run it. The
    last two are never replaced without ``--force``."""

    record: dict[str, Any] | None = None
    differences: list[str] | None = None
    damage: str | None = None


def _standing(job: Job, force: bool) -> Standing:
    if force or not job.record.exists():
        return Standing()
    try:
        existing = read_record(job.record)
    except StfbenchError as err:
        return Standing(damage=str(err))
    if existing.get("config_hash") == job.hash:
        return Standing(record=existing)
    return Standing(differences=config_differences(existing.get("config", {}), job.config) or ["config hash"])


def _plan(request: Request, jobs: list[Job]) -> tuple[list[Job], list[tuple[Job, dict[str, Any]]]]:
    """Jobs to run, and complete records to reuse. A complete record of *another* configuration, or a
    file that is no complete record, at a job's path is never replaced without ``--force``: the whole
    request is refused, naming it and why."""
    todo, reuse, conflicts, damaged = [], [], [], []
    for job in jobs:
        standing = _standing(job, request.force)
        if standing.record is not None:
            reuse.append((job, standing.record))
        elif standing.differences is not None:
            conflicts.append((job, standing.differences))
        elif standing.damage is not None:
            damaged.append(standing.damage)
        else:
            todo.append(job)
    if damaged:
        more = f" (and {len(damaged) - 1} more)" if len(damaged) > 1 else ""
        raise StfbenchError(
            f"{damaged[0]}{more}; it stands where this run would write, and stfbench writes records whole (was "
            "it edited, truncated or merged?): nothing was run; move it away, or pass --force to replace it"
        )
    if conflicts:
        shown = "; ".join(f"{job.record} ({', '.join(diff[:4])})" for job, diff in conflicts[:3])
        more = f" and {len(conflicts) - 3} more" if len(conflicts) > 3 else ""
        raise StfbenchError(
            f"complete records of another configuration exist where this run would write: {shown}{more}; "
            "nothing was run: pass --force to replace them, or give another --runs folder to keep both"
        )
    return todo, reuse


@dataclass
class Planned:
    """What :func:`run` would do with one job: ``reuse`` its complete record, ``resume`` it from its
    checkpoint at step ``at`` of ``total``, ``run`` it, or ``fail`` (its checkpoint cannot be read: the
    run would stop there); ``estimate``: its seconds and what they are from, or why it would fail
    (:class:`~stfbench.records.RunCosts`; None: nothing to go by); for a reused record, what it cost by
    its own clock."""

    job: Job
    action: str
    at: int = 0
    total: int = 0
    estimate: float | None = None
    basis: str = ""
    guessed: bool = False  # the estimate is other methods' pace (no record of this method yet)


def preview(
    request: Request, progress: Callable[[str, int, int], None] | None = None, costs: RunCosts | None = None
) -> list[Planned]:
    """What :func:`run` would do, training nothing (``--dry-run``). The data is prepared first (generated
    if synthetic and not cached, its digests cached), because a record is keyed by the digest of the data
    it read; nothing else is written, and a request :func:`run` would refuse is refused the same way.
    Estimates come from ``costs`` (default: the complete records under ``request.runs_dir``); a resumed
    job's counts the training steps left and the whole evaluation."""
    preset, source, target, jobs = resolve(request)
    _folders(request, create=False)
    todo, reuse, n_train = _keyed(request, preset, source, target, jobs, progress)
    total = preset.total_iterations(n_train)
    costs = costs or RunCosts(request.runs_dir)
    planned = {id(job): Planned(job, "reuse", total, total, run_seconds(record), "its record's clock")
               for job, record in reuse}  # fmt: skip
    for job in todo:
        at = 0
        if job.checkpoint.is_file() and not request.force:
            try:
                state = load_checkpoint(job.checkpoint)
            except StfbenchError as err:
                planned[id(job)] = Planned(job, "fail", basis=str(err))
                continue
            at = int(state["iteration"]) if state.get("config_hash") == job.hash else 0
        planned[id(job)] = Planned(
            job, "resume" if at else "run", at, total, *costs.estimate(job.config, (total - at) / total)
        )
    return [planned[id(job)] for job in jobs]


def once(jobs: Iterable[Job]) -> dict[Path, Job]:
    """Each record once, as the first job that names it (two studies can share a run: Table I's rows in
    the ablations); two jobs that would write one record with different configurations are refused."""
    seen: dict[Path, Job] = {}
    for job in jobs:
        other = seen.setdefault(job.record, job)
        if other.hash != job.hash:
            differs = ", ".join((config_differences(other.config, job.config) or ["config hash"])[:4])
            raise StfbenchError(f"{job.record}: two runs of this command would write it with different "
                                f"configurations ({differs}); nothing was run")  # fmt: skip
    return seen


def first_of_each(groups: Sequence[Sequence[Planned]]) -> list[Planned]:
    """Each run once, as the first request that names it plans it (:func:`once`: refused as :func:`run`
    refuses it where two requests would write one record differently)."""
    first = once(p.job for group in groups for p in group)
    return [p for group in groups for p in group if first[p.job.record] is p.job]


def wall_seconds(groups: Sequence[Sequence[Planned]], jobs: int) -> float:
    """About how long the requests' estimated runs take: :func:`run` runs every request's jobs, in order,
    ``jobs`` at a time, so at least the longest run and at least their sum over ``jobs`` (a run two
    requests name counts once). A lower bound: taken in order, runs of 10, 10 and 60 min on two
    workers end at 70 min, not 60 (at most one run more)."""
    mine = [p.estimate for p in first_of_each(groups) if p.action in ("run", "resume") and p.estimate is not None]
    return max(sum(mine) / jobs, max(mine)) if mine else 0.0


Result = tuple[Job, dict[str, Any] | None, BaseException | None]  # a job, its record or its error


def run(
    requests: Request | Sequence[Request],
    progress: Callable[[str, int, int], None] | None = None,
    report: Callable[[Job, dict[str, Any] | None, BaseException | None, bool], None] | None = None,
) -> list[Result]:
    """Run every job of ``requests`` (one request, or several: a study's, or those of every study of
    ``stfbench study all``); a failing job is reported and the others still run.

    Every request is checked and its data prepared before any job starts; then the jobs of all of them run
    in order, ``jobs`` at a time in one pool, so that no worker waits idle for the last run of one
    request while another request's runs are queued. A run that two requests name (Table I's rows in
    the ablations) runs once (:func:`once`); two requests that would write one record with different
    configurations are refused before anything runs. The requests share ``jobs`` and ``device``.

    Ctrl-C stops every running job after its current step (its checkpoint is kept), starts no queued
    job and raises :class:`~stfbench.engine.stop.Interrupted`; the same command resumes.
    """
    requests = [requests] if isinstance(requests, Request) else list(requests)
    if not requests:
        return []
    if len({(r.jobs, r.device) for r in requests}) > 1:
        raise ValueError("the requests of one run() share jobs and device")
    resolved = [(request, *resolve(request)) for request in requests]  # every name checked before any data
    for request in requests:
        _folders(request)
    world = init_world(requests[0].device)
    keyed = []  # (request, jobs to run, complete records to reuse), every request's data prepared
    for request, preset, source, target, planned in resolved:
        keyed.append((request, *_keyed(request, preset, source, target, planned, progress)[:2]))
    first = once(job for _, mine, reused in keyed for job in (*mine, *(job for job, _ in reused)))
    todo = [(job, request) for request, mine, _ in keyed for job in mine if first[job.record] is job]
    reuse = [(job, record) for _, _, reused in keyed for job, record in reused if first[job.record] is job]
    results: list[Result] = []

    def say_reused() -> None:  # a report may take minutes (a Scorer scoring a reused run): with a pool,
        for job, existing in reuse:  # it is said once the workers have their jobs, so they train
            results.append((job, existing, None))
            if report:
                report(job, existing, None, True)

    jobs = requests[0].jobs
    if jobs > 1 and world.size == 1 and (len(todo) > 1 or (todo and reuse)):
        results += _run_pool(jobs, todo, report, say_reused)
    else:
        say_reused()
        for job, request in todo:
            try:
                rec, err = execute(job, request, world, progress), None
            except Interrupted:
                raise
            except Exception as e:  # one failing run does not stop the others
                rec, err = None, _failure(e)
            results.append((job, rec, err))
            if report:
                report(job, rec, err, False)
    order = {id(job): k for k, job in enumerate(job for *_, planned in resolved for job in planned)}
    results.sort(key=lambda r: order[id(r[0])])
    return results


def _run_pool(jobs: int, todo: list[tuple[Job, Request]], report, submitted: Callable[[], None]) -> list[Result]:
    """``todo`` in ``jobs`` worker processes (spawned: each one thread, its own torch), in order;
    ``submitted()`` is called in this process once every job is submitted."""
    import multiprocessing
    from concurrent.futures import wait

    ctx = multiprocessing.get_context("spawn")
    event = ctx.Event()
    results: list[Result] = []
    futures: dict[Any, Job] = {}
    killed = False
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=init_worker, initargs=(event,))
    try:
        with sigint_blocked():  # the workers start with SIGINT blocked, until init_worker handles it
            futures = {pool.submit(_worker, job, request): job for job, request in todo}
        submitted()
        for future in as_completed(futures):
            job = futures[future]
            err = future.exception()
            rec = None if err else future.result()
            err = None if err is None else _failure(err)
            results.append((job, rec, err))
            if report:
                report(job, rec, err, False)
    except KeyboardInterrupt:
        event.set()  # queued jobs start nothing; running ones stop after their current step
        for future in futures:
            future.cancel()
        try:
            wait(futures)
        except KeyboardInterrupt:  # a second Ctrl-C: do not wait for the current steps
            killed = True
            for process in list((getattr(pool, "_processes", None) or {}).values()):
                process.terminate()
        ended = [f.exception() for f in futures if f.done() and not f.cancelled()]
        stopped = sum(isinstance(e, Interrupted) and not isinstance(e, NotStarted) for e in ended)
        raise Interrupted(
            f"interrupted: {stopped} running job(s) stopped after their current step with their checkpoints "
            "kept, and no queued job was started; run the same command again to resume"
        ) from None
    finally:
        pool.shutdown(wait=not killed, cancel_futures=True)
    return results


def evaluate_checkpoint(
    checkpoint: Path, target_spec: str, device: str = "cpu", export: Path | None = None, threads: int = 1,
    scans: int | None = None, split: str | None = None,
) -> tuple[dict[str, Any], Any]:  # fmt: skip
    """Evaluate a saved model on split ``split`` of a target (default: the dataset's evaluated split; any
    registered dataset, SemanticKITTI's val sequence 08 included); optionally export predictions as the
    official semantic-kitti-api evaluator reads them (``sequences/<XX>/predictions/<stem>.label``)."""
    from ..datasets import export_predictions
    from .train import load_model

    if scans is not None and (not isinstance(scans, int) or scans < 1):
        raise StfbenchError(f"--scans {scans}: expected an integer >= 1")
    if export is not None and Path(export).exists() and not Path(export).is_dir():
        raise StfbenchError(f"--export-predictions {export}: is a file, not a folder")
    configure_torch(threads, check_device(device))
    state, model, preset = load_model(Path(checkpoint))
    model = model.to(device)
    if scans is not None:
        from dataclasses import replace

        preset = replace(preset, target_scans=scans)
    guarded = open_target(parse_spec(target_spec, "target"), preset, split=split)
    target = guarded.release()
    keep = None
    if export is not None:
        keep = lambda scan, pred: export_predictions(export, scan.scan_id, pred.astype("uint8"))  # noqa: E731
    return state, evaluate(model, target, torch.device(device), predictions=keep)


__all__ = ["Job", "Request", "evaluate_checkpoint", "execute", "resolve", "run"]
