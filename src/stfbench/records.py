"""Run records: one JSON file per (source, target, preset, method variant, seed), the source of truth,
and their layout on disk: the engine writes them, tables, statistics and regression checks read them, all
through this module (which imports no torch: ``import stfbench.tables`` stays light).

``results/runs/<source>-to-<target>/<preset>/<method>[<variant>]/seed<k>.json`` holds the resolved
config and its hash, the summed 19 x 19 confusion matrices overall and per weather and per scan (so
every metric can be recomputed), the same for the held-out source scans (``source_val``, in-domain)
and, for a synthetic target, its clear-weather counterpart (``clear_target``), per-class IoU and mIoU
under each protocol, the training curve, wall times, library versions, the git commit and the data
fingerprints. Records are written atomically; a
complete record with the same config hash is reused unless ``--force``, and one with another hash (other
data, threads, stfbench version, parameters) is never replaced without ``--force``
(:func:`config_differences` says what differs). While a run is in progress its process holds the
record's lock (:class:`RecordLock`), so two processes never train the same record at once.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import platform
import statistics
import subprocess
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from . import __version__
from .errors import StfbenchError
from .formats import write_bytes_atomic
from .metrics import PROTOCOLS, WeatherConfusion

FORMAT = "stfbench-run/1"


def config_hash(config: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()[:16]


def retrain_command(config: dict[str, Any], checkpoints: Path | str) -> str:
    """The ``stfbench run`` that remakes the checkpoint of the run ``config`` describes in ``checkpoints``
    (its name is the config's hash) and touches no record of it: the run again, into a scratch
    ``--runs``. On the machine that made the record, the model is the same bit for bit. A real dataset's
    kind needs its path after it (``semantickitti:PATH``: the record keeps the kind, not the path)."""
    import shlex

    # the variant's name lists the parameters that differ from the defaults (methods.variant_name); their
    # values come from the resolved params, so a value with a comma or a bracket in it is set as it was
    named = config["variant"].partition("[")[2]
    sets = "".join(f" --set {shlex.quote(f'{k}={v}')}" for k, v in config.get("params", {}).items()
                   if f"[{k}=" in f"[{named}" or f",{k}=" in named)  # fmt: skip

    def data(kind: str) -> str:
        return kind if kind.startswith("synthetic") else f"{kind}:PATH"

    split = f" --split {config['target_split']}" if "target_split" in config else ""
    return (f"stfbench run --method {config['method']}{sets} --seeds {config['seed']} --preset {config['preset']} "
            f"--source {data(config['source'])} --target {data(config['target'])}{split} "
            f"--threads {config.get('threads', 1)} --device {config.get('device', 'cpu')} "
            f"--checkpoints {checkpoints} --runs /tmp/stfbench-retrain")  # fmt: skip


def variant_folder(runs_dir: Path, source: str, target: str, preset: str, variant: str) -> Path:
    """``<runs>/<source>-to-<target>/<preset>/<variant>``: the records of one method variant, one per seed."""
    return Path(runs_dir) / f"{source}-to-{target}" / preset / variant


def record_path(runs_dir: Path, config: dict[str, Any]) -> Path:
    """Where a run's record lives; a target split other than the dataset's default names its own folder
    (``<target>-<split>``)."""
    target = config["target"] + (f"-{config['target_split']}" if "target_split" in config else "")
    folder = variant_folder(runs_dir, config["source"], target, config["preset"], config["variant"])
    return folder / f"seed{config['seed']}.json"


def seed_records(folder: Path) -> list[Path]:
    """The record files of a variant folder, in name order."""
    return sorted(Path(folder).glob("seed*.json"))


#: What every consumer of a record reads (tables, statistics, regress); a record lacking one is damaged.
_RECORD_KEYS = ("config_hash", "config", "metrics", "confusion", "per_scan", "environment")
_CONFIG_KEYS = ("method", "variant", "seed", "preset", "schedule", "backbone", "source", "target", "data")


def read_complete(path: Path, fmt: str, what: str = "run record") -> dict[str, Any]:
    """The JSON object at ``path`` if it is a complete ``what`` of format ``fmt``, else an error saying why
    (unreadable, not JSON, not an object, another format, not complete)."""
    path = Path(path)
    try:
        record = json.loads(path.read_text())
    except OSError as err:
        raise StfbenchError(f"{path}: cannot read ({err.strerror or err})") from None
    except UnicodeDecodeError:
        raise StfbenchError(f"{path}: not a {what} (not UTF-8 text)") from None
    except ValueError as err:
        raise StfbenchError(f"{path}: not a {what} (invalid JSON: {err}; truncated?)") from None
    if not isinstance(record, dict):
        raise StfbenchError(f"{path}: not a {what} (a JSON {type(record).__name__}, not an object)")
    if record.get("format") != fmt:
        raise StfbenchError(f"{path}: not a {what} of format {fmt} (format {record.get('format')!r})")
    if record.get("status") != "complete":
        raise StfbenchError(f"{path}: an incomplete {what} (status {record.get('status')!r})")
    return record


def read_record(path: Path) -> dict[str, Any]:
    """The complete run record at ``path``, or an error saying why it is not one (:func:`read_complete`,
    then missing keys)."""
    record = read_complete(path, FORMAT)
    missing = [k for k in _RECORD_KEYS if k not in record]
    config = record.get("config")
    if isinstance(config, dict):
        missing += [f"config.{k}" for k in _CONFIG_KEYS if k not in config]
    elif "config" not in missing:
        missing.append("config (not an object)")
    per_scan = record.get("per_scan")
    if "per_scan" not in missing and (
        not isinstance(per_scan, list) or not all(isinstance(r, dict) and {"id", "cm"} <= set(r) for r in per_scan)
    ):
        missing.append("per_scan (a list of {id, weather, cm})")
    if missing:
        raise StfbenchError(f"{path}: a damaged run record (missing or malformed: {', '.join(missing)})")
    return record


def load_record(path: Path) -> dict[str, Any] | None:
    """The complete record at ``path``, or None where there is none or it is damaged (the engine then
    reruns it; tables use :func:`read_record`, which says why)."""
    try:
        return read_record(path)
    except StfbenchError:
        return None


def config_differences(old: Any, new: Any, where: str = "") -> list[str]:
    """The dotted keys at which two configurations differ, each with both values (``threads: 1 -> 2``)."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for key in sorted(set(old) | set(new), key=str):
            name = f"{where}.{key}" if where else str(key)
            if key not in old or key not in new:
                out.append(f"{name}: {'absent' if key not in old else repr(old[key])} -> "
                           f"{'absent' if key not in new else repr(new[key])}")  # fmt: skip
            else:
                out += config_differences(old[key], new[key], name)
        return out
    return [] if old == new else [f"{where}: {old!r} -> {new!r}"]


class LockedError(StfbenchError):
    """Another process holds a record's lock (it is running that record)."""


class RecordLock:
    """An exclusive, non-blocking lock on one record (``.<name>.lock`` beside it), held while it runs.

    ``flock`` locks vanish with their process, so a killed run never leaves a record locked; the lock
    file says which process holds it.
    """

    def __init__(self, record: Path):
        self.path = Path(record).with_name(f".{Path(record).name}.lock")
        self.fd: int | None = None

    def __enter__(self) -> RecordLock:
        import fcntl
        import os

        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            while True:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
                    os.close(fd)
                    raise LockedError(
                        f"{self.path.with_name(self.path.name[1:-5])}: another stfbench process (pid {holder}) is "
                        "running this record; wait for it to finish or stop it"
                    ) from None
                try:
                    same = os.stat(self.path).st_ino == os.fstat(fd).st_ino  # not unlinked by a releasing holder
                except FileNotFoundError:
                    same = False
                if same:
                    break
                os.close(fd)
            try:
                os.ftruncate(fd, 0)
                os.pwrite(fd, str(os.getpid()).encode(), 0)
            except OSError:
                os.close(fd)
                raise
        except OSError as err:
            raise StfbenchError(f"{self.path}: cannot take the run's lock ({err.strerror or err})") from None
        self.fd = fd
        return self

    def __exit__(self, *exc) -> None:
        import os

        if self.fd is not None:
            self.path.unlink(missing_ok=True)
            os.close(self.fd)
            self.fd = None


def write_record(path: Path, record: dict[str, Any]) -> None:
    write_bytes_atomic(path, (json.dumps(record, indent=1, sort_keys=False) + "\n").encode())


def step_statistics(stats: dict[str, list[float]]) -> dict[str, dict[str, Any]]:
    """Each statistic a method logged (``drop_share``...): its value at every step it was logged (6 significant digits)
    and their distribution over the steps: mean, sample sd, min, 10/50/90th percentiles, max."""
    out = {}
    for name, values in stats.items():
        v = np.asarray(values, np.float64)
        p10, p50, p90 = (float(x) for x in np.percentile(v, [10, 50, 90]))
        out[name] = {
            "steps": len(v), "mean": float(v.mean()), "sd": float(v.std(ddof=1)) if len(v) > 1 else 0.0,
            "min": float(v.min()), "p10": p10, "p50": p50, "p90": p90, "max": float(v.max()),
            "values": [float(f"{x:.6g}") for x in values],
        }  # fmt: skip
    return out


class RunCost(NamedTuple):
    """What one run cost by its record's own clock (:func:`run_parts`)."""

    fixed: float  # data and evaluation seconds
    train: float  # training seconds over the whole schedule
    scaled: bool  # the training was timed only after a resume, and is counted at that rate


def is_number(value: Any) -> bool:
    """A JSON number (not a bool, which Python counts as an int)."""
    return isinstance(value, int | float) and not isinstance(value, bool)


def run_parts(record: dict[str, Any]) -> RunCost | None:
    """What one run cost by its record's own clock; None where the record cannot say. A run resumed from a
    checkpoint adds the training seconds the checkpoint kept (``train_s_before_resume``); records made
    before checkpoints kept them timed only the last ``T - r`` iterations after a resume at ``r`` of
    ``T``, and their training is counted at that rate over all ``T`` (``scaled``; unknown if ``r = T``)."""
    timing, training = record.get("timing"), record.get("training")
    training = training if isinstance(training, dict) else {}
    if not isinstance(timing, dict) or not is_number(timing.get("train_s")):
        return None
    if not all(is_number(timing[k]) for k in ("data_s", "eval_s", "train_s_before_resume") if k in timing):
        return None
    fixed = float(timing.get("data_s", 0.0)) + float(timing.get("eval_s", 0.0))
    total, resumed = training.get("iterations"), training.get("resumed_at")
    if not all(v is None or is_number(v) for v in (total, resumed)):
        return None
    if "train_s_before_resume" in timing:
        return RunCost(fixed, timing["train_s"] + timing["train_s_before_resume"], False)
    if not resumed:
        return RunCost(fixed, float(timing["train_s"]), False)
    if not total or resumed >= total:
        return None
    return RunCost(fixed, timing["train_s"] * total / (total - resumed), True)


def run_seconds(record: dict[str, Any]) -> float | None:
    """The whole of :func:`run_parts` (None where the record cannot say)."""
    cost = run_parts(record)
    return None if cost is None else cost.fixed + cost.train


class Estimate(NamedTuple):
    """A run's estimated seconds (None: nothing to go by) and what they are from; ``guessed`` where they
    are another method's pace, not this one's."""

    seconds: float | None
    basis: str
    guessed: bool = False


class RunCosts:
    """The cost (:func:`run_parts`) of the complete records under a folder, by variant, by method and by
    schedule, each for one schedule, device and thread count: what ``--dry-run`` estimates a run from."""

    def __init__(self, runs_dir: Path) -> None:
        self.by_variant: dict[tuple, list[RunCost]] = {}
        self.by_method: dict[tuple, list[RunCost]] = {}
        self.by_schedule: dict[tuple, list[RunCost]] = {}
        for path in sorted(Path(runs_dir).rglob("seed*.json")):
            record = load_record(path)
            parts = None if record is None else run_parts(record)
            if parts is None:
                continue
            config = record["config"]
            key = self._key(config)
            self.by_variant.setdefault((config["variant"], *key), []).append(parts)
            self.by_method.setdefault((config["method"], *key), []).append(parts)
            self.by_schedule.setdefault(key, []).append(parts)

    @staticmethod
    def _key(config: dict[str, Any]) -> tuple:
        return json.dumps(config["schedule"], sort_keys=True), config.get("device"), config.get("threads")

    def estimate(self, config: dict[str, Any], share: float = 1.0) -> Estimate:
        """The seconds of a run of ``config`` with ``share`` of its training left: the medians of the fixed
        and the training seconds of the records of its variant (any source and target), else of its
        method's variants, else (a guess: methods' steps differ, see ``nox -s bench``) of every method's
        records of the same schedule; and what the estimate is from."""
        key = self._key(config)
        tables = ((self.by_variant.get((config["variant"], *key)), "this variant"),
                  (self.by_method.get((config["method"], *key)), f"{config['method']}'s variants"),
                  (self.by_schedule.get(key), "other methods on this schedule"))  # fmt: skip
        for level, (parts, what) in enumerate(tables):
            if parts:
                fixed, train = statistics.median(p.fixed for p in parts), statistics.median(p.train for p in parts)
                plural = "s" * (len(parts) > 1)
                guessed = level == len(tables) - 1
                basis = f"{'a guess: ' * guessed}median of {len(parts)} record{plural} of {what}"
                return Estimate(fixed + share * train, basis, guessed)
        return Estimate(None, "no estimate: no complete record of this schedule, device and threads yet")


def metrics(confusion: WeatherConfusion) -> dict[str, Any]:
    return {p: {tag: r.as_dict() for tag, r in confusion.scores(p).items()} for p in PROTOCOLS}


#: What decides a run's numbers in the repository: ``+dirty`` means one of these has uncommitted changes
#: or a file git does not track (a new method file). Results (``results/``), the README and tests do not
#: count, so writing records never makes a run "dirty".
CODE_PATHS = ("src", "methods", "pyproject.toml")


def clone_root() -> Path | None:
    """The top of the git checkout this stfbench runs from; None outside one, or without git."""
    try:
        top = subprocess.run(["git", "rev-parse", "--show-toplevel"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=5)  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    return Path(top.stdout.strip()) if top.returncode == 0 and top.stdout.strip() else None


def git_commit() -> str | None:
    """The commit of the code that makes this run, ``+dirty`` where :data:`CODE_PATHS` have changes or
    untracked files (ignored ones, ``__pycache__``, do not count)."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        status = ["git", "status", "--porcelain", "--untracked-files=normal", "--", *CODE_PATHS]
        dirty = subprocess.run(status, cwd=clone_root() or here, capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode:
        return None
    return out.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def environment(device: str, threads: int) -> dict[str, Any]:
    """What made a run: versions, platform, the CPU kernels torch dispatches to, threads, commit."""
    import torch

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
        "numpy_simd": numpy_simd(),  # and numpy (its transcendental loops differ between them)
        "device": device,
        "threads": threads,
        "git_commit": git_commit(),
        "plugins": plugin_digests(),
    }


def numpy_cpu_targets() -> tuple[list[str], list[str]] | None:
    """numpy's compiled-in baseline and the SIMD targets beyond it that it dispatches to on this CPU (the
    tables ``np.show_runtime`` reads), or None for a numpy that moved them."""
    try:
        from numpy._core._multiarray_umath import __cpu_baseline__, __cpu_dispatch__, __cpu_features__
    except ImportError:
        try:  # numpy 1.x
            from numpy.core._multiarray_umath import __cpu_baseline__, __cpu_dispatch__, __cpu_features__
        except ImportError:
            return None
    return list(__cpu_baseline__), [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]


def numpy_simd() -> str:
    """numpy's baseline and the SIMD targets it dispatches to on this CPU, ``X86_V2+X86_V3``: ``np.sin``
    and the like pick their loop by it, so the training-side numpy arithmetic (augmentation) differs
    between, say, AVX2 and AVX-512 machines; the synthetic worlds do not (:mod:`stfbench.portable`)."""
    targets = numpy_cpu_targets()
    if targets is None:
        return "unknown"
    baseline, found = targets
    return "+".join([*baseline[-1:], *found]) or "none"


def plugin_digests() -> dict[str, str]:
    """Each plug-in module of ``$STFBENCH_PLUGINS`` (a ``.py`` file or a module name), with a digest of
    its source files: a method loaded from outside the repository is named by its contents, which its
    commit cannot do."""
    import importlib.util
    import os

    from .registry import ENV

    out = {}
    for name in (n.strip() for n in os.environ.get(ENV, "").split(",") if n.strip()):
        if name.endswith(".py"):
            files = [Path(name)]
        else:
            spec = importlib.util.find_spec(name)
            origin = Path(spec.origin) if spec is not None and spec.origin else None
            files = ([] if origin is None else sorted(origin.parent.rglob("*.py")) if origin.name == "__init__.py"
                     else [origin])  # fmt: skip
        h = hashlib.sha256()
        for f in files:
            if f.is_file():
                h.update(f.name.encode() + b"\0" + f.read_bytes())
        out[name] = h.hexdigest()[:16] if files else "not found"
    return out
