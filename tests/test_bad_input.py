"""Bad input and faults, as a new user meets them: every case is one line of :data:`CASES` (what to
break, the command, the exit code, words the message must hold). Each must end in one clear message on
stderr naming the file or parameter, the stated exit code, and no traceback. Commands run in-process
(``stfbench.cli.main``); argparse's refusals are exits with code 2.
"""

# ruff: noqa: E501 - the cases are a table, one row per line

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest
import tiny_preset  # tests/tiny_preset.py
import torch

from stfbench.cli import main
from stfbench.engine import presets
from stfbench.records import RecordLock
from stfbench.synth.worlds import write_semantickitti, write_semanticstf
from stfbench.tables import readme

TINY = replace(tiny_preset.TINY, checkpoint_every=2)


@dataclass
class World:
    """Small real trees, one finished run (record and checkpoint) and a scratch folder per case."""

    root: Path
    kitti: Path
    stf: Path
    runs: Path
    record: Path
    checkpoint: Path
    tmp: Path = Path()
    held: RecordLock | None = None

    def copy(self, name: str) -> Path:
        """A fresh copy of tree ``name`` (``kitti`` or ``stf``) to break."""
        out = self.tmp / name
        shutil.copytree(getattr(self, name), out)
        return out

    def run_args(self, *extra: str, source: Path | None = None, target: Path | None = None) -> list[str]:
        return ["run", "--method", "source_only", "--seeds", "0", "--preset", "tiny",
                "--source", f"semantickitti:{source or self.kitti}", "--target", f"semanticstf:{target or self.stf}",
                "--runs", str(self.tmp / "runs"), "--checkpoints", str(self.tmp / "ck"), *extra]  # fmt: skip


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> World:
    mp = pytest.MonkeyPatch()
    root = tmp_path_factory.mktemp("bad-input")
    mp.setenv("STFBENCH_CACHE", str(root / "cache"))
    mp.setitem(presets.PRESETS, "tiny", TINY)
    kitti = write_semantickitti(root / "kitti", 5, 0, splits={"train": 4, "val": 1})
    stf = write_semanticstf(root / "stf", 4, 0, splits={"train": 0, "val": 4, "test": 0})
    runs, ck = root / "runs", root / "ck"
    args = ["run", "--method", "source_only", "--seeds", "0", "--preset", "tiny", "--source", f"semantickitti:{kitti}",
            "--target", f"semanticstf:{stf}", "--runs", str(runs), "--checkpoints", str(ck)]  # fmt: skip
    assert main(args) == 0
    (record,) = runs.rglob("seed0.json")
    (checkpoint,) = ck.glob("*.pt")
    yield World(root, kitti, stf, runs, record, checkpoint)
    mp.undo()


# --- how to break things -----------------------------------------------------------------------------------


def _first(tree: Path, pattern: str) -> Path:
    return sorted(tree.rglob(pattern))[0]


def _points(w: World, fn: Callable[[np.ndarray], np.ndarray]) -> Path:
    stf = w.copy("stf")
    path = _first(stf / "val" / "velodyne", "*.bin")
    fn(np.fromfile(path, np.float32).reshape(-1, 5)).astype(np.float32).tofile(path)
    return stf


def _far_point(w: World) -> Path:
    def far(p):
        p[0, :3] = 3e38
        return p

    return _points(w, far)


def _labels(w: World, value: int) -> Path:
    stf = w.copy("stf")
    path = _first(stf / "val" / "labels", "*.label")
    labels = np.fromfile(path, np.int32)
    labels[0] = value
    labels.tofile(path)
    return stf


def _non_utf8_list(w: World) -> Path:
    stf = w.copy("stf")
    (stf / "val" / "val.txt").write_bytes(b"\xff\xfe not a list\n")
    return stf


def _label_is_folder(w: World) -> Path:
    stf = w.copy("stf")
    path = _first(stf / "val" / "labels", "*.label")
    path.unlink()
    path.mkdir()
    return stf


def _dangling_bin(w: World) -> Path:
    stf = w.copy("stf")
    path = _first(stf / "val" / "velodyne", "*.bin")
    path.unlink()
    path.symlink_to(w.tmp / "gone.bin")
    return stf


def _truncated_bin(w: World) -> Path:
    stf = w.copy("stf")
    path = _first(stf / "val" / "velodyne", "*.bin")
    path.write_bytes(path.read_bytes()[:-6])
    return stf


def _unreadable(w: World, monkeypatch, which: str) -> Path:
    """``which`` (a .bin file or the velodyne folder) made unreadable: by its mode where that binds, and
    by the OS call failing with EACCES where it does not (root reads anything)."""
    stf = w.copy("stf")
    velodyne = stf / "val" / "velodyne"
    target = _first(velodyne, "*.bin") if which == "bin" else velodyne
    target.chmod(0)
    if os.geteuid() == 0:
        if which == "bin":
            real = np.fromfile

            def fromfile(path, *a, **kw):
                if Path(path) == target:
                    raise PermissionError(13, "Permission denied", str(path))
                return real(path, *a, **kw)

            monkeypatch.setattr(np, "fromfile", fromfile)
        else:
            real_listdir = os.listdir

            def listdir(path="."):
                if Path(path) == target:
                    raise PermissionError(13, "Permission denied", str(path))
                return real_listdir(path)

            monkeypatch.setattr(os, "listdir", listdir)
    return stf


def _record(w: World, text: str | None = None, drop: str | None = None) -> Path:
    """A records folder for ``table compare --preset tiny``: a good seed 0 and a broken seed 1 (none if
    neither ``text`` nor ``drop`` is given)."""
    runs = w.tmp / "table-runs"
    folder = runs / "synthetic-kitti-to-synthetic-stf" / "tiny" / "source_only"
    folder.mkdir(parents=True)
    good = json.loads(w.record.read_text())
    (folder / "seed0.json").write_text(json.dumps(good))
    if drop:
        bad = {**good, "config": {**good["config"], "seed": 1}}
        del bad[drop]
        text = json.dumps(bad)
    if text is not None:
        (folder / "seed1.json").write_text(text)
    return runs


def _readme(w: World, text: str) -> Path:
    path = w.tmp / "README.md"
    path.write_text(text)
    return path


def _empty(path: Path) -> Path:
    path.write_bytes(b"")
    return path


def _json(w: World, payload) -> Path:
    path = w.tmp / "bench.json"
    path.write_text(json.dumps(payload))
    return path


def _damaged_record_where_the_run_writes(w: World) -> None:
    """``w.run_args()``'s records folder with the run's record truncated, as an interrupted copy leaves it."""
    shutil.copytree(w.runs, w.tmp / "runs")
    (record,) = (w.tmp / "runs").rglob("seed0.json")
    record.write_bytes(record.read_bytes()[:100])


def _foreign(w: World) -> Path:
    """A folder holding someone's own file, no tree stfbench wrote."""
    out = w.tmp / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    return out


def _full(w: World) -> Path:
    """A folder that holds someone's file."""
    (w.tmp / "full").mkdir(exist_ok=True)
    (w.tmp / "full" / "notes.txt").write_text("mine")
    return w.tmp / "full"


def _no_scan_read(m) -> None:
    """Make reading (or generating) the scans to corrupt fail the test: the case must be refused first."""

    def read(*args, **kwargs):
        raise AssertionError("the scans were read before OUT was checked")

    m.setattr("stfbench.robustness.clean_scans", read)


def _scan(w: World) -> str:
    return str(_first(w.stf / "val" / "velodyne", "*.bin"))


def _torch_file(w: World, payload) -> Path:
    path = w.tmp / "model.pt"
    torch.save(payload, path)
    return path


def _checkpoint_without(w: World, key: str) -> Path:
    state = torch.load(w.checkpoint, weights_only=True)
    if key.startswith("config."):
        state["config"].pop(key.removeprefix("config."))
        return _torch_file(w, state)
    state["backbone"].pop(next(k for k in state["backbone"] if k.endswith("weight")))
    return _torch_file(w, state) if key == "tensor" else _torch_file(w, {k: v for k, v in state.items() if k != key})


class _Evil:
    """Unpickling this runs a command: what a malicious ``.pt`` file does."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _evil_checkpoint(w: World) -> Path:
    return _torch_file(w, {"format": "stfbench-checkpoint/1", "x": _Evil(w.tmp / "pwned")})


def _disk_full(w: World, monkeypatch) -> None:
    """Every atomic write fails as on a full disk (the module's ``os``, not the process's, is patched)."""
    import types

    import stfbench.formats as formats

    class Full:
        def __init__(self, fd):
            self.f = os.fdopen(fd, "wb")

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

        def fileno(self):
            return self.f.fileno()

        def write(self, data):
            raise OSError(28, "No space left on device")

    monkeypatch.setattr(formats, "os", types.SimpleNamespace(**{**vars(os), "fdopen": lambda fd, mode: Full(fd)}))


def _hold_lock(w: World) -> None:
    """This process takes the lock of the record the run would write, as a second process would."""
    lock = RecordLock(w.tmp / "runs" / w.record.relative_to(w.runs))
    lock.__enter__()
    w.held = lock


def _conflict(w: World) -> None:
    """A complete record of the same run made with another thread count already sits where it would go."""
    shutil.copytree(w.runs, w.tmp / "runs")
    (path,) = (w.tmp / "runs").rglob("seed0.json")
    rec = json.loads(path.read_text())
    rec["config"]["threads"] = 2
    rec["config_hash"] = "0" * 16
    path.write_text(json.dumps(rec))


# --- the cases --------------------------------------------------------------------------------------------


@dataclass
class Case:
    name: str
    argv: Callable[..., list[str]]  # (world, monkeypatch) -> argv, breaking things first
    code: int
    words: tuple[str, ...]


def C(name, argv, code, *words) -> Case:  # noqa: N802 - reads like a table row
    return Case(name, argv, code, words)


CASES = [
    # parameters: each names the parameter and its range
    C("polarmix copies < 0", lambda w, m: w.run_args("--method", "polarmix", "--set", "copies=-3"), 2, "copies", "[0, inf)"),
    C("perturbation prob > 1", lambda w, m: w.run_args("--method", "perturbation", "--set", "prob=7"), 2, "prob", "[0, 1]"),
    C("perturbation keep_min < 0", lambda w, m: w.run_args("--method", "perturbation", "--set", "keep_min=-2"), 2, "keep_min", "(0, 1]"),
    C("lga k = 0", lambda w, m: w.run_args("--method", "lga", "--set", "k=0"), 2, "parameter k", "[1, inf)"),
    C("lga pool = 0", lambda w, m: w.run_args("--method", "lga", "--set", "pool=0"), 2, "parameter pool", "(0, inf)"),
    C("lga window < 0", lambda w, m: w.run_args("--method", "lga", "--set", "window=-1"), 2, "parameter window"),
    C("dropout p = 1", lambda w, m: w.run_args("--method", "dropout", "--set", "p=1"), 2, "parameter p", "[0, 1)"),
    C("a NaN parameter", lambda w, m: w.run_args("--method", "pointdr", "--set", "weight=nan"), 2, "parameter weight"),
    C("a wrongly typed parameter", lambda w, m: w.run_args("--method", "polarmix", "--set", "copies=two"), 2, "copies", "integer"),
    C("an unknown parameter", lambda w, m: w.run_args("--method", "polarmix", "--set", "nope=1"), 2, "unknown parameter 'nope'"),
    C("a malformed --set", lambda w, m: w.run_args("--set", "x"), 2, "expected NAME=VALUE"),
    C("an unknown method", lambda w, m: w.run_args("--method", "nope"), 2, "unknown method 'nope'"),
    C("an unknown preset", lambda w, m: w.run_args("--preset", "fast"), 2, "unknown preset 'fast'"),
    C("an unknown device", lambda w, m: w.run_args("--device", "tpu"), 2, "expected cpu or cuda"),
    C("--jobs 0", lambda w, m: w.run_args("--jobs", "0"), 2, "--jobs", ">= 1"),
    C("--threads 0", lambda w, m: w.run_args("--threads", "0"), 2, "--threads", ">= 1"),
    C("--seeds -1", lambda w, m: w.run_args("--seeds", "0", "-1"), 2, "--seeds", ">= 0"),
    C("synth --seed -1", lambda w, m: ["synth", "semantickitti", str(w.tmp / "t"), "--scans", "1", "--seed", "-1"], 2, "--seed", ">= 0"),
    C("synth --scans 0", lambda w, m: ["synth", "semantickitti", str(w.tmp / "t"), "--scans", "0"], 2, "--scans", ">= 1"),
    C("eval --scans 0", lambda w, m: ["eval", str(w.checkpoint), "--scans", "0"], 2, "--scans", ">= 1"),
    C("eval --scans -2", lambda w, m: ["eval", str(w.checkpoint), "--scans", "-2"], 2, "--scans", ">= 1"),
    # data specs and output folders
    C("an unknown source kind", lambda w, m: w.run_args("--source", "kitti"), 2, "--source", "unknown kind 'kitti'"),
    C("a target without its path", lambda w, m: w.run_args("--target", "semanticstf"), 2, "--target", "needs a path"),
    C("a target folder that is missing", lambda w, m: w.run_args("--target", "semanticstf:/nonexistent"), 2, "/nonexistent", "not a folder"),
    C("--runs is a file", lambda w, m: w.run_args("--runs", str(w.record)), 2, "--runs", "is a file"),
    C("--checkpoints is a file", lambda w, m: w.run_args("--checkpoints", str(w.record)), 2, "--checkpoints", "is a file"),
    C("a record of another configuration", lambda w, m: (_conflict(w), w.run_args())[1], 2, "another configuration", "threads: 2 -> 1", "--force"),
    C("another process holds the record", lambda w, m: (_hold_lock(w), w.run_args())[1], 1, "another stfbench process", f"pid {os.getpid()}"),
    C("the disk fills while writing the checkpoint", lambda w, m: (_disk_full(w, m), w.run_args())[1], 1, ".pt", "No space left on device"),
    # broken trees, for `data check` (exit 1: problems found) and for `run` / `eval` (exit 2: unusable)
    C("coordinates of 3e38: data check", lambda w, m: ["data", "check", str(_far_point(w)), "--format", "semanticstf"], 1, ".bin", "1000 m", "3e+38"),
    C("coordinates of 3e38: eval", lambda w, m: ["eval", str(w.checkpoint), "--target", f"semanticstf:{_far_point(w)}"], 2, ".bin", "1000 m"),
    C("label id 1 << 20", lambda w, m: ["data", "check", str(_labels(w, 1 << 20)), "--format", "semanticstf"], 1, ".label", "16 bits"),
    C("a negative label id", lambda w, m: ["data", "check", str(_labels(w, -5)), "--format", "semanticstf"], 1, ".label", "unknown semanticstf label ids: -5"),
    C("non-UTF-8 weather list: data check", lambda w, m: ["data", "check", str(_non_utf8_list(w)), "--format", "semanticstf"], 1, "val.txt", "not UTF-8"),
    C("non-UTF-8 weather list: run", lambda w, m: w.run_args(target=_non_utf8_list(w)), 2, "val.txt", "not UTF-8"),
    C("a .label that is a folder", lambda w, m: ["data", "check", str(_label_is_folder(w)), "--format", "semanticstf"], 1, ".label", "folder"),
    C("a dangling symlink for a scan", lambda w, m: ["data", "check", str(_dangling_bin(w)), "--format", "semanticstf"], 1, ".bin", "dangling symbolic link"),
    C("a truncated scan", lambda w, m: ["data", "check", str(_truncated_bin(w)), "--format", "semanticstf"], 1, ".bin", "truncated"),
    C("an unreadable .bin", lambda w, m: ["data", "check", str(_unreadable(w, m, "bin")), "--format", "semanticstf"], 1, ".bin", "cannot read"),
    C("an unreadable velodyne/", lambda w, m: ["data", "check", str(_unreadable(w, m, "folder")), "--format", "semanticstf"], 1, "velodyne", "cannot list folder"),
    C("an unreadable velodyne/: run", lambda w, m: w.run_args(target=_unreadable(w, m, "folder")), 2, "velodyne", "cannot list folder"),
    C("data check of a missing root", lambda w, m: ["data", "check", str(w.tmp / "none"), "--format", "semanticstf"], 2, "no such directory"),
    # checkpoints
    C("eval of a missing checkpoint", lambda w, m: ["eval", str(w.tmp / "missing.pt")], 2, "missing.pt", "no such checkpoint file"),
    C("eval of a folder", lambda w, m: ["eval", str(w.tmp)], 2, "is a folder"),
    C("eval of a text file", lambda w, m: ["eval", str(w.record)], 2, "seed0.json", "not a torch file (it starts with b'{"),
    C("eval of an empty file", lambda w, m: ["eval", str(_empty(w.tmp / "empty.pt"))], 2, "empty.pt", "not a torch file (an empty file"),
    C("eval of a torch list", lambda w, m: ["eval", str(_torch_file(w, [1, 2]))], 2, "model.pt", "not an stfbench checkpoint"),
    C("eval of a dict without keys", lambda w, m: ["eval", str(_torch_file(w, {"format": "stfbench-checkpoint/1"}))], 2, "model.pt", "damaged", "config"),
    C("eval of a checkpoint whose config has no variant", lambda w, m: ["eval", str(_checkpoint_without(w, "config.variant"))], 2, "model.pt", "damaged", "config.variant"),
    C("eval of a checkpoint missing a tensor", lambda w, m: ["eval", str(_checkpoint_without(w, "tensor"))], 2, "model.pt", "damaged", "Missing key"),
    C("eval of a pickle that runs code", lambda w, m: ["eval", str(_evil_checkpoint(w))], 2, "model.pt", "refused", "posix.system"),
    C("--export-predictions is a file", lambda w, m: ["eval", str(w.checkpoint), "--target", f"semanticstf:{w.stf}", "--export-predictions", str(w.record)], 2, "--export-predictions", "is a file"),
    # records, for `table`
    C("table compare --seeds", lambda w, m: ["table", "compare", "--runs", str(w.runs), "--seeds", "0"], 2, "--seeds", "table robustness` only"),
    C("table robustness --skip-unreadable", lambda w, m: ["table", "robustness", "--skip-unreadable"], 2, "--skip-unreadable", "needs every record"),
    C("a truncated record", lambda w, m: ["table", "compare", "--runs", str(_record(w, '{"format": "stfb')), "--preset", "tiny"], 2, "seed1.json", "invalid JSON", "--skip-unreadable"),
    C("a record that is a JSON list", lambda w, m: ["table", "compare", "--runs", str(_record(w, "[1, 2]")), "--preset", "tiny"], 2, "seed1.json", "a JSON list"),
    C("a record without config", lambda w, m: ["table", "compare", "--runs", str(_record(w, drop="config")), "--preset", "tiny"], 2, "seed1.json", "config"),
    C("a record without per-scan matrices", lambda w, m: ["table", "compare", "--runs", str(_record(w, drop="per_scan")), "--preset", "tiny"], 2, "seed1.json", "per_scan"),
    C("a record without environment", lambda w, m: ["table", "compare", "--runs", str(_record(w, drop="environment")), "--preset", "tiny"], 2, "seed1.json", "environment"),
    C("a README that is not there", lambda w, m: ["table", "compare", "--runs", str(_record(w)), "--preset", "tiny", "--readme", str(w.tmp / "README.md")], 2, "--readme", "README.md", "cannot read"),
    C("a README without the table's block", lambda w, m: ["table", "compare", "--runs", str(_record(w)), "--preset", "tiny", "--readme", str(_readme(w, "# results\n"))], 2, "README.md", "'compare'", "<!-- end stfbench table compare -->"),
    C("a README with the table's block twice", lambda w, m: ["table", "compare", "--runs", str(_record(w)), "--preset", "tiny", "--readme", str(_readme(w, 2 * (readme.begin("compare") + "\n" + readme.end("compare") + "\n")))], 2, "README.md", "found 2 and 2"),
    C("a table over no records", lambda w, m: ["table", "compare", "--runs", str(w.tmp), "--preset", "tiny"], 2, "no complete records"),
    C("regress over no records", lambda w, m: ["regress", str(w.tmp)], 2, "no run records"),
    C("viz of a missing scan", lambda w, m: ["viz", str(w.tmp / "x.bin"), "--out", str(w.tmp / "x.png")], 2, "no such scan file"),
    # found by a new-user pass over the CLI (2026-12-17)
    C("a truncated record where the run would write", lambda w, m: (_damaged_record_where_the_run_writes(w), w.run_args())[1], 2, "seed0.json", "invalid JSON", "where this run would write", "--force"),
    C("a truncated record where the run would write: dry run", lambda w, m: (_damaged_record_where_the_run_writes(w), w.run_args("--dry-run"))[1], 2, "seed0.json", "where this run would write"),
    C("--runs is a file: dry run", lambda w, m: w.run_args("--runs", str(w.record), "--dry-run"), 2, "--runs", "is a file, not a folder"),
    C("--runs under a file: dry run", lambda w, m: w.run_args("--runs", str(w.record / "sub"), "--dry-run"), 2, "--runs", "cannot create it", "is a file"),
    C("study --tables is a file: dry run", lambda w, m: ["study", "compare", "--preset", "tiny", "--runs", str(w.tmp / "r"), "--tables", str(w.record / "t"), "--dry-run"], 2, "--tables", "is a file"),
    # a study on real datasets (--data)
    C("study --data of a synthetic twin", lambda w, m: ["study", "compare", "--preset", "tiny", "--data", "synthetic-kitti", "--dry-run"], 2, "--data", "synthetic twin", "semantickitti:PATH"),
    C("study --data of a dataset no study reads", lambda w, m: ["study", "compare", "--preset", "tiny", "--data", f"stf-clear:{w.kitti}", "--dry-run"], 2, "--data", "stf-clear", "not a dataset a study reads"),
    C("study --data without its path", lambda w, m: ["study", "compare", "--preset", "tiny", "--data", "semantickitti", "--dry-run"], 2, "--data", "needs a path"),
    C("study --data of a missing folder", lambda w, m: ["study", "compare", "--preset", "tiny", "--data", "semanticstf:/nonexistent", "--dry-run"], 2, "/nonexistent", "not a folder"),
    C("study --data of one dataset twice", lambda w, m: ["study", "compare", "--preset", "tiny", "--data", f"semantickitti:{w.kitti}", "--data", f"semantickitti:{w.kitti}", "--dry-run"], 2, "--data", "given twice"),
    C("study --data with --robustness", lambda w, m: ["study", "compare", "--preset", "tiny", "--data", f"semantickitti:{w.kitti}", "--robustness", str(w.tmp / "rob")], 2, "--robustness", "stfbench robustness --tree"),
    C("study --data of a dataset the study does not read", lambda w, m: ["study", "compare", "--preset", "tiny", "--data", f"synlidar:{w.kitti}", "--dry-run"], 2, "--data synlidar", "none of the studies asked for (compare, plain_ce) reads it"),
    C("study all on the paper preset without SynLiDAR", lambda w, m: ["study", "all", "--preset", "paper", "--data", f"semantickitti:{w.kitti}", "--data", f"semanticstf:{w.stf}", "--dry-run"], 2, "preset paper", "synthetic-synlidar", "--data synlidar:PATH"),
    C("table robustness --data without --tree", lambda w, m: ["table", "robustness", "--preset", "tiny", "--data", "semantickitti"], 2, "--data", "--tree"),
    C("robustness --data without --tree", lambda w, m: ["robustness", "--preset", "tiny", "--data", "semantickitti"], 2, "--data", "--tree"),
    C("a table of real-data runs that has none", lambda w, m: ["table", "compare", "--runs", str(w.tmp), "--preset", "tiny", "--data", "semanticstf"], 2, "synthetic-kitti -> semanticstf", "--data semanticstf:PATH"),
    C("an infinite parameter", lambda w, m: w.run_args("--method", "perturbation", "--set", "jitter_sigma=inf"), 2, "jitter_sigma", "finite number"),
    C("NaN where no range is declared", lambda w, m: w.run_args("--method", "lga", "--set", "eta=nan"), 2, "eta", "finite number"),
    C("--set given twice", lambda w, m: w.run_args("--method", "dropout", "--set", "p=0.1", "--set", "p=0.3"), 2, "--set p", "given twice"),
    C("a preset with an unknown change", lambda w, m: w.run_args("--preset", "tiny+nope"), 2, "unknown change 'nope'", "plain-ce"),
    C("table of an unknown preset", lambda w, m: ["table", "compare", "--preset", "nosuch"], 2, "--preset", "unknown preset 'nosuch'"),
    C("a split a synthetic world does not write", lambda w, m: w.run_args("--target", "synthetic-kitti", "--split", "test", "--dry-run"), 2, "split 'test' (--split)", "train, val"),
    C("synth --force over a folder it did not write", lambda w, m: ["synth", "semantickitti", str(_foreign(w)), "--scans", "1", "--force"], 2, "mine", "not a tree this command wrote", "even with --force"),
    C("synth --severity of a weather not written", lambda w, m: ["synth", "semanticstf", str(w.tmp / "t"), "--scans", "1", "--weathers", "rain", "--severity", "snow=1"], 2, "--severity snow", "not among --weathers"),
    C("viz --extent nan", lambda w, m: ["viz", _scan(w), "--out", str(w.tmp / "v.png"), "--extent", "nan"], 2, "--extent", "finite number above 0"),
    C("viz to a format that is no picture", lambda w, m: ["viz", _scan(w), "--out", str(w.tmp / "v.txt")], 2, "v.txt", "cannot write a picture as .txt"),
    C("viz into a file", lambda w, m: ["viz", _scan(w), "--out", str(w.record / "v.png")], 2, "seed0.json is a file, not a folder"),
    C("bench-report of a JSON without a list", lambda w, m: ["bench-report", str(_json(w, {"benchmarks": 5})), "--out", str(w.tmp / "b.md")], 2, "bench.json", "no 'benchmarks' list"),
    C("bench-report of an entry without stats", lambda w, m: ["bench-report", str(_json(w, {"benchmarks": [{"name": "x"}]})), "--out", str(w.tmp / "b.md")], 2, "bench.json", "benchmark 0"),
    C("data check of a file", lambda w, m: ["data", "check", str(w.record), "--format", "semanticstf"], 2, "seed0.json", "is a file, not a dataset folder"),
    C("table --runs is a file", lambda w, m: ["table", "compare", "--runs", str(w.record)], 2, "--runs", "is a file, not a folder"),
    C("regress of a file", lambda w, m: ["regress", str(w.record)], 2, "records", "is a file, not a folder"),
    C("corrupt of a missing ROOT", lambda w, m: ["corrupt", str(w.tmp / "none"), str(w.tmp / "out")], 2, "ROOT", "no such dataset folder"),
    C("corrupt into a folder that holds files, before any scan is read", lambda w, m: (_no_scan_read(m), ["corrupt", str(_full(w))])[1], 2, "full", "folder is not empty"),
    C("corrupt into a file, before any scan is read", lambda w, m: (_no_scan_read(m), ["corrupt", str(w.kitti), str(w.record)])[1], 2, "seed0.json", "exists and is not a folder"),
    C("viz of a folder", lambda w, m: ["viz", str(w.tmp), "--out", str(w.tmp / "v.png")], 2, "a folder, not a scan file"),
    C("table robustness of a tree that is not there", lambda w, m: ["table", "robustness", "--preset", "tiny", "--runs", str(w.runs), "--tree", str(w.tmp / "none")], 2, "none", "no such corrupted tree's folder"),
    C("table robustness over a --runs that is not there", lambda w, m: ["table", "robustness", "--preset", "tiny", "--runs", str(w.tmp / "none")], 2, "--runs", "no such folder of run records"),
    C("cache --idle nan", lambda w, m: ["cache", "--idle", "nan"], 2, "--idle", "not a finite number of hours"),
    C("a plug-in path that is a folder", lambda w, m: (m.setenv("STFBENCH_PLUGINS", str(w.tmp)), ["methods"])[1], 2, "STFBENCH_PLUGINS", "not a .py file"),
    C("a table over no records names the command that makes them", lambda w, m: ["table", "ablation", "--runs", str(w.tmp), "--preset", "tiny"], 2, "stfbench study ablation --preset tiny --runs "),
]  # fmt: skip


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_bad_input_gets_one_clear_message(case: Case, world: World, tmp_path, monkeypatch, capsys):
    world.tmp = tmp_path
    try:
        code = main(case.argv(world, monkeypatch))
    except SystemExit as exit_:  # argparse refuses before any command runs
        code = exit_.code
    finally:
        if world.held is not None:  # the lock a case took, released whatever happened
            world.held.__exit__(None, None, None)
            world.held = None
    out, err = capsys.readouterr()
    assert code == case.code, err
    assert "Traceback" not in out + err
    said = err if code == 2 else out + err  # `data check` reports its problems on stdout (exit 1)
    for word in case.words:
        assert word in said, f"{word!r} not in {said!r}"


def test_there_are_at_least_forty_cases():
    assert len(CASES) >= 40 and len({c.name for c in CASES}) == len(CASES)


def test_synth_force_leaves_a_folder_it_did_not_write_as_it_was(world, tmp_path, capsys):
    world.tmp = tmp_path
    out = _foreign(world)
    assert main(["synth", "semantickitti", str(out), "--scans", "1", "--force"]) == 2
    assert [p.name for p in out.iterdir()] == ["notes.txt"] and (out / "notes.txt").read_text() == "mine"
    written = tmp_path / "mine-synth"
    assert main(["synth", "semantickitti", str(written), "--scans", "1"]) == 0
    assert main(["synth", "semantickitti", str(written), "--scans", "1", "--force"]) == 0  # its own tree: replaced


def test_commands_without_skip_unreadable_never_suggest_it(world, tmp_path, capsys):
    world.tmp = tmp_path
    runs = _record(world, '{"format": "stfb')
    code = main(["robustness", "--runs", str(runs), "--preset", "tiny", "--checkpoints", str(tmp_path / "ck"),
                 "--out", str(tmp_path / "rob")])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and "seed1.json" in err and "--skip-unreadable" not in err and "--force" in err


def test_a_malicious_checkpoint_never_runs(world, tmp_path, capsys):
    world.tmp = tmp_path
    assert main(["eval", str(_evil_checkpoint(world))]) == 2
    assert not (tmp_path / "pwned").exists()


def test_a_truncated_record_can_be_left_out_explicitly_and_is_listed_under_the_table(world, tmp_path, capsys):
    world.tmp = tmp_path
    runs = _record(world, '{"format": "stfb')
    assert main(["table", "compare", "--runs", str(runs), "--preset", "tiny", "--skip-unreadable"]) == 0
    out = capsys.readouterr().out
    assert "Left out, unreadable" in out and "seed1.json" in out and "seeds 0 " in out


def test_a_full_disk_keeps_the_previous_checkpoint(world, tmp_path, monkeypatch, capsys):
    world.tmp = tmp_path
    first = world.run_args()
    assert main(first) == 0
    (checkpoint,) = (tmp_path / "ck").glob("*.pt")
    before = checkpoint.read_bytes()
    _disk_full(world, monkeypatch)
    assert main([*first, "--force"]) == 1
    assert checkpoint.read_bytes() == before and not list((tmp_path / "ck").glob(".*.tmp"))
