"""Training: one seeded, resumable loop, the same for every method.

Iteration ``t`` uses source scans ``order[t * B : (t + 1) * B]`` (``Streams.order``), augmented by the
method with a per-iteration generator, then transformed by the preset's base augmentation, each scan
with its own generator (iteration, position in the batch: the same draws for every method and every
data-parallel split); the training step gets a per-iteration generator and torch seed (dropout), so a
run resumed from its checkpoint at ``t`` continues exactly as an uninterrupted one. The learning
rate is set each iteration from the preset (warm-up, cosine). A non-finite loss stops the run, names
the step and keeps the last good checkpoint; Ctrl-C finishes the current iteration, writes a
checkpoint and stops.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from .. import augment as A
from ..backbones import Backbone, build_backbone
from ..errors import StfbenchError
from ..formats import write_bytes_atomic
from ..methods import Method, MethodContext, Step, get_method, method_params
from .ddp import SOLO, World
from .presets import Preset
from .seeds import Streams
from .stop import Interrupted, catching, requested


class TrainingError(StfbenchError):
    """Training stopped: a non-finite loss or an interruption; the message says what was kept."""


@dataclass
class Trained:
    backbone: Backbone
    method: Method
    curve: list[dict[str, Any]] = field(default_factory=list)
    seconds: float = 0.0
    resumed_at: int = 0
    iterations: int = 0
    stats: dict[str, list[float]] = field(default_factory=dict)  # per-step values of what the method logged
    kept: list[tuple[int, float, dict[str, torch.Tensor]]] = field(default_factory=list)  # (iteration, s, weights)
    seconds_before: float | None = 0.0  # training seconds before a resume, from the checkpoint (None: unknown)
    segments: list[dict[str, Any]] = field(default_factory=list)  # who trained which steps (:func:`segment`)
    cpu_seconds: float = 0.0  # this process's CPU seconds over the same span as ``seconds`` (one thread: <= it)


def segment(config: dict[str, Any], start: int) -> dict[str, Any]:
    """What trains a run from step ``start`` in this process: the commit, the method file's digest and the
    CPU kernels torch and numpy dispatch to. A checkpoint keeps the list, so the record of a run resumed
    under other code or on another machine says so (the key names the parameters and the data, not the
    code)."""
    from ..methods import source_digest
    from ..records import git_commit, numpy_simd

    return {"from_step": start, "git_commit": git_commit(), "method_source": source_digest(config["method"]),
            "cpu_capability": torch.backends.cpu.get_cpu_capability(), "numpy_simd": numpy_simd()}  # fmt: skip


def check_device(device: str, option: str = "--device") -> str:
    """``device`` if this machine can run on it (``cpu``, or ``cuda[:N]`` with CUDA present); else an
    error naming the option, before any data is read or written."""
    if not (device == "cpu" or device == "cuda" or (device.startswith("cuda:") and device[5:].isdigit())):
        raise StfbenchError(f"{option} {device!r}: expected cpu or cuda[:N]")
    if device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise StfbenchError(f"{option} {device}: CUDA is not available on this machine")
        index = int(device[5:] or 0)
        if index >= torch.cuda.device_count():
            raise StfbenchError(f"{option} {device}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    return device


def configure_torch(threads: int, device: str) -> None:
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True, warn_only=device.startswith("cuda"))


def build(
    config: dict[str, Any], preset: Preset, n_source: int, device: torch.device, ranks: int = 1
) -> tuple[Backbone, Method]:
    """The backbone and the method of a run, initialised from the run's seed streams. The method is told
    the scans its process sees per step (``MethodContext.batch_size``: the preset's batch shared among
    ``ranks`` data-parallel processes), so that a schedule it sizes in samples (the DQNs' exploration)
    spans the same share of the run on every rank as in a single process."""
    streams = Streams(config["seed"])
    cls = get_method(config["method"])
    params = method_params(config["method"], config["params"])
    torch.manual_seed(streams.torch_seed("init"))
    backbone = build_backbone(config["backbone"], **config["backbone_params"]).to(device)
    total = preset.total_iterations(n_source)
    torch.manual_seed(streams.torch_seed("method-init"))
    own = streams.torch_seed("method-own")
    context = MethodContext(total, preset.batch_size // ranks, backbone.feature_dim, seed=own)
    method = cls(params, context)
    modules = method.modules()
    if modules is not None:
        modules.to(device)
    return backbone, method


def make_optimizer(preset: Preset, params: list[torch.nn.Parameter]) -> torch.optim.Optimizer:
    """The preset's optimizer over ``params`` (its learning rate is set every iteration)."""
    if preset.optimizer == "adamw":
        return torch.optim.AdamW(params, lr=preset.lr, weight_decay=preset.weight_decay)
    return torch.optim.SGD(
        params, lr=preset.lr, momentum=preset.momentum, nesterov=preset.nesterov, weight_decay=preset.weight_decay
    )


def _save(path: Path, payload: dict[str, Any]) -> None:
    import io

    buf = io.BytesIO()
    torch.save(payload, buf)
    write_bytes_atomic(path, buf.getvalue())


CHECKPOINT_FORMAT = "stfbench-checkpoint/1"
_CHECKPOINT_KEYS = ("config_hash", "config", "iteration", "backbone_name", "backbone_params", "backbone", "curve")
_CHECKPOINT_CONFIG_KEYS = ("method", "variant", "seed", "schedule")  # what `eval` and the figures read


def one_line(err: BaseException) -> str:
    """An error's message on one line (load_state_dict's spans several), at most 300 characters."""
    return " ".join(str(err).split())[:300] or type(err).__name__


def load_checkpoint(path: Path) -> dict[str, Any]:
    """A checkpoint's contents, loaded with torch's ``weights_only`` unpickler: tensors and plain
    containers only, so a ``.pt`` file can never run code. Anything else is refused, naming the file."""
    import pickle

    path = Path(path)
    if not path.is_file():
        raise StfbenchError(f"{path}: {'is a folder, not a' if path.is_dir() else 'no such'} checkpoint file")
    with open(path, "rb") as f:
        head = f.read(4)
    if not head.startswith((b"PK\x03\x04", b"\x80")):  # torch.save's zip archive, or a legacy pickle
        what = "an empty file" if not head else f"it starts with {head!r}"
        raise StfbenchError(f"{path}: not a torch file ({what}; a checkpoint is the zip archive torch.save writes)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        if "global" not in str(err).lower():  # not a forbidden object: a file that is no pickle at all
            raise StfbenchError(f"{path}: not a readable stfbench checkpoint ({one_line(err)})") from None
        why = next((line.strip() for line in str(err).splitlines() if "global" in line.lower()), "not plain data")
        raise StfbenchError(
            f"{path}: refused: it holds objects other than tensors and plain containers ({why}); "
            "stfbench checkpoints never do, and loading such a file could run code"
        ) from None
    except Exception as err:  # noqa: BLE001 - any unreadable file is the same problem to the user
        raise StfbenchError(f"{path}: not a readable stfbench checkpoint ({one_line(err)})") from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise StfbenchError(f"{path}: not an stfbench checkpoint (no format {CHECKPOINT_FORMAT!r})")
    missing = [k for k in _CHECKPOINT_KEYS if k not in state]
    missing += [f"config.{k}" for k in _CHECKPOINT_CONFIG_KEYS if isinstance(state.get("config"), dict)
                and k not in state["config"]]  # fmt: skip
    if missing or not isinstance(state["backbone"], dict) or not isinstance(state["config"], dict):
        raise StfbenchError(
            f"{path}: a damaged stfbench checkpoint (missing or malformed: {', '.join(missing) or 'backbone'})"
        )
    return state


def load_model(path: Path) -> tuple[dict[str, Any], Backbone, Preset]:
    """The checkpoint at ``path`` (:func:`load_checkpoint`), its deployed backbone in evaluation mode on the
    CPU, and the preset it was trained with (from its stored schedule: one source of truth)."""
    state = load_checkpoint(path)
    try:
        model = build_backbone(state["backbone_name"], **state["backbone_params"])
        model.load_state_dict(state["backbone"])
        preset = Preset.from_schedule(state["config"]["schedule"])
    except (KeyError, TypeError, RuntimeError, StfbenchError) as err:
        raise StfbenchError(f"{path}: a damaged stfbench checkpoint ({type(err).__name__}: {one_line(err)})") from None
    return state, model.eval(), preset


def step_scans(method: Method, source, order, it: int, preset: Preset, streams: Streams, world: World = SOLO):
    """This process's share of step ``it``'s training scans: the global batch ``order`` gives, each
    through the method's augmentation (one generator for the batch, drawn position by position), then
    the base augmentation (a generator per position). Every rank augments the whole global batch and
    keeps its own positions, so that a data-parallel run trains on exactly the scans a single process
    does (a rank that drew only its own positions would repeat rank 0's draws)."""
    batch = [int(i) for i in order[it * preset.batch_size : (it + 1) * preset.batch_size]]
    mine = world.shard(list(range(len(batch))))  # positions in the global batch
    aug_rng = streams.generator("augment", it)
    scans = [method.augment(source[i], aug_rng, source) for i in batch]
    base = preset.augmentation  # after the method's, as the loaders transform a mixed scan; same draws
    return [A.global_transform(scans[k], streams.generator("base-augment", it, k), base.rotate, base.scale, base.flip)
            for k in mine]  # fmt: skip


def train(
    config: dict[str, Any],
    config_hash: str,
    source,
    checkpoint: Path,
    device: torch.device,
    world: World = SOLO,
    progress: Callable[[int, int, float], None] | None = None,
    resume: bool = True,
    keep_every: int = 0,
    checkpoint_every: int = 100,
) -> Trained:
    """Train one run (module docstring) with the schedule its ``config`` records (the one source of truth
    for the record, the checkpoint and the training). ``keep_every`` > 0 also keeps a copy of the
    backbone's weights every that many iterations and at the last, with the training seconds spent so far
    (``Trained.kept``: learning curves, evaluated after training; :mod:`stfbench.recipe`)."""
    preset = Preset.from_schedule(config["schedule"])
    streams = Streams(config["seed"])
    total = preset.total_iterations(len(source))
    if preset.batch_size % world.size:
        raise StfbenchError(f"batch size {preset.batch_size} is not divisible by {world.size} processes")
    backbone, method = build(config, preset, len(source), device, world.size)
    modules = method.modules()
    params = list(backbone.parameters()) + (list(modules.parameters()) if modules is not None else [])
    optimizer = make_optimizer(preset, params)
    start, curve, stats, before, segments = 0, [], {}, 0.0, []
    sums: dict[str, float] = {}  # the loss sums of the curve's current chunk (kept across a resume)
    count = 0
    if resume and checkpoint.is_file():
        state = load_checkpoint(checkpoint)
        if state.get("config_hash") == config_hash:
            backbone.load_state_dict(state["backbone"])
            if modules is not None:
                modules.load_state_dict(state["modules"])
            optimizer.load_state_dict(state["optimizer"])
            method.load_state(state["method_state"])
            start, curve, stats = state["iteration"], state["curve"], state.get("stats", {})
            before = state.get("seconds")  # absent from checkpoints written before it was kept
            sums, count = dict(state.get("partial", {}).get("sums", {})), int(state.get("partial", {}).get("count", 0))
            segments = list(state.get("segments") or [{"from_step": 0, "git_commit": None}])  # None: not kept then
    segments.append(segment(config, start))
    order = streams.order(len(source), total * preset.batch_size)

    def snapshot(iteration: int) -> dict[str, Any]:
        return {
            "format": CHECKPOINT_FORMAT, "config_hash": config_hash, "config": config, "iteration": iteration,
            "backbone_name": config["backbone"], "backbone_params": config["backbone_params"],
            "backbone": backbone.state_dict(), "modules": None if modules is None else modules.state_dict(),
            "optimizer": optimizer.state_dict(), "method_state": method.state(), "curve": curve, "stats": stats,
            "partial": {"sums": dict(sums), "count": count},
            "seconds": None if before is None else before + time.perf_counter() - t0, "segments": segments,
        }  # fmt: skip

    t0, cpu0 = time.perf_counter(), time.process_time()
    chunk = max(1, total // 50)
    last_saved = start
    kept: list[tuple[int, float, dict[str, torch.Tensor]]] = []
    with catching():
        backbone.train()
        if modules is not None:
            modules.train()
        for it in range(start, total):
            scans = step_scans(method, source, order, it, preset, streams, world)
            rank = () if world.size == 1 else (world.rank,)  # each rank its own draws; one process: as ever
            torch.manual_seed(streams.torch_seed("step", it, *rank))
            step = Step(backbone, scans, it, total, streams.generator("method", it, *rank), device, source,
                        preset.class_weighting, preset.autocast, preset.lovasz)  # fmt: skip
            for g in optimizer.param_groups:
                g["lr"] = preset.learning_rate(it, total)
            losses = method.training_step(step)
            loss = sum(losses.values())
            if not torch.isfinite(loss):
                shown = ", ".join(f"{k}={float(v.detach()):.4g}" for k, v in losses.items())
                saved = (
                    f"the last good checkpoint (after step {last_saved}) is kept at {checkpoint}"
                    if last_saved
                    else "no checkpoint was written yet"
                )
                raise TrainingError(f"loss is not finite at step {it} ({shown}); stopped, {saved}")
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            world.average_gradients(params)
            optimizer.step()
            method.after_step(step, losses)
            logged = method.pop_logged()
            if method.drops_points and "drop_share" not in logged:
                raise StfbenchError(f"method {method.name} says it drops points (drops_points) but logged no "
                                    f"drop_share at step {it}: call self.log('drop_share', share) every step, "
                                    "0.0 where nothing was dropped")  # fmt: skip
            for k, v in logged.items():
                stats.setdefault(k, []).append(v)
            for k, v in losses.items():
                sums[k] = sums.get(k, 0.0) + float(v.detach())
            sums["loss"] = sums.get("loss", 0.0) + float(loss.detach())
            count += 1
            if (it + 1) % chunk == 0 or it + 1 == total:
                curve.append({"iteration": it + 1, **{k: v / count for k, v in sums.items()}})
                sums, count = {}, 0
            done = it + 1
            if progress:
                progress(done, total, float(loss.detach()))
            if keep_every and (done % keep_every == 0 or done == total):  # and the trained model itself
                kept.append((done, time.perf_counter() - t0, {k: v.clone() for k, v in backbone.state_dict().items()}))
            stopping = world.any(requested())  # every rank stops at the same step (or none does)
            if world.main and (done % checkpoint_every == 0 or done == total or stopping):
                _save(checkpoint, snapshot(done))
                last_saved = done
            if stopping:
                raise Interrupted(f"interrupted after step {done} of {total}; the checkpoint {checkpoint} is kept: "
                                  "run the same command again to resume")  # fmt: skip
    return Trained(backbone, method, curve, time.perf_counter() - t0, start, total, stats, kept, before, segments,
                   time.process_time() - cpu0)  # fmt: skip
