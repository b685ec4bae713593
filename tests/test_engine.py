"""The engine: identical seeded schedules, bit-identical reruns, exact resume, the target-label guard,
records, bad input, and data-parallel training."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import tiny_preset  # tests/tiny_preset.py
import torch

import stfbench.datasets
import stfbench.methods
from stfbench import registry
from stfbench.cli import main
from stfbench.engine import presets
from stfbench.engine.guard import GuardedTarget, ProtocolError
from stfbench.engine.run import Request, run
from stfbench.engine.train import build
from stfbench.errors import StfbenchError
from stfbench.methods import METHODS, Method, get_method
from stfbench.metrics import dense
from stfbench.records import run_seconds
from stfbench.scan import Scan

TINY = replace(tiny_preset.TINY, iterations=6, checkpoint_every=3)


@pytest.fixture(autouse=True, scope="module")
def cache(tmp_path_factory):
    """One synthetic-data cache for the module (and for torchrun children, through the environment)."""
    path = tmp_path_factory.mktemp("cache")
    old = os.environ.get("STFBENCH_CACHE")
    os.environ["STFBENCH_CACHE"] = str(path)
    yield path
    if old is None:
        del os.environ["STFBENCH_CACHE"]
    else:
        os.environ["STFBENCH_CACHE"] = old


@pytest.fixture
def tiny(monkeypatch):
    monkeypatch.setitem(presets.PRESETS, "tiny", TINY)
    return TINY


SEEN: list[tuple[str, str]] = []
POINTS: list[tuple[str, str, np.ndarray]] = []


class Recorder(Method):
    """Records which source scans the engine hands it, in order."""

    name = "recorder"

    def augment(self, scan, rng, source):
        SEEN.append((self.name, scan.scan_id))
        return scan

    def training_step(self, step):
        POINTS.extend((self.name, s.scan_id, s.points.copy()) for s in step.scans)  # after the base augmentation
        return super().training_step(step)


class Twin(Recorder):
    name = "twin_recorder"


class Other(Recorder):
    name = "other_recorder"

    def augment(self, scan, rng, source):  # consumes randomness differently: the schedule must not move
        super().augment(scan, rng, source)
        rng.random(1000)
        return source[int(rng.integers(len(source)))] if rng.random() < 0.5 else scan


class Diverges(Method):
    name = "diverges"

    def training_step(self, step):
        loss = super().training_step(step)["ce"]
        return {"ce": loss * float("nan") if step.iteration == 4 else loss}


class Sleeper(Method):
    """Waits a tenth of a second each step, as a run does whose core another process holds."""

    name = "sleeper"

    def training_step(self, step):
        time.sleep(0.1)
        return super().training_step(step)


class Buggy(Method):
    name = "buggy"

    def augment(self, scan, rng, source):
        return source[len(source)]  # a plug-in's bug: IndexError


@pytest.fixture
def test_methods(monkeypatch):
    for cls in (Recorder, Twin, Other, Diverges, Sleeper, Buggy):
        monkeypatch.setitem(METHODS, cls.name, cls)
    SEEN.clear()


def request(tmp_path: Path, **kw) -> Request:
    base = {"methods": ["source_only"], "seeds": [0], "preset": "ci", "runs_dir": tmp_path / "runs",
            "checkpoints": tmp_path / "ck"}  # fmt: skip
    base.update(kw)
    return Request(**base)


def only(results):
    ((job, record, err),) = results
    assert err is None, err
    return job, record


# --- schedules and determinism ------------------------------------------------------------------------------


def test_every_method_sees_the_same_scans_in_the_same_order(tmp_path, tiny, test_methods):
    run(request(tmp_path, methods=["recorder", "other_recorder"], preset="tiny", seeds=[3]))
    first = [i for name, i in SEEN if name == "recorder"]
    assert first == [i for name, i in SEEN if name == "other_recorder"]
    assert len(first) == 6 * 2  # iterations x batch
    POINTS.clear()
    SEEN.clear()
    run(request(tmp_path, methods=["recorder"], preset="tiny", seeds=[4]))
    assert [i for _, i in SEEN] != first  # another seed, another order


def test_the_engine_rotates_scales_and_flips_every_training_scan_alike_for_every_method(tmp_path, tiny, test_methods):
    from stfbench.engine.data import open_source, parse_spec

    POINTS.clear()
    methods = ["recorder", "twin_recorder", "other_recorder"]
    results = run(request(tmp_path, methods=methods, preset="tiny", seeds=[0]))
    mine = [p for name, _, p in POINTS if name == "recorder"]
    theirs = [p for name, _, p in POINTS if name == "twin_recorder"]
    assert len(mine) == 12 and all(np.array_equal(a, b) for a, b in zip(mine, theirs, strict=True))  # one draw
    # a method that draws its own randomness differently (and swaps some scans) gets the same base draws
    # at every (step, position) where it kept the scan: the transform does not hang on the method's draws
    ours = [(i, p) for name, i, p in POINTS if name == "recorder"]
    other = [(i, p) for name, i, p in POINTS if name == "other_recorder"]
    kept = [np.array_equal(a, b) for (i, a), (j, b) in zip(ours, other, strict=True) if i == j]
    assert all(kept) and 0 < len(kept) < len(ours)  # some scans kept (all alike), some swapped
    source = open_source(parse_spec("synthetic-kitti", "source"), tiny).train
    by_id = {s.scan_id: s for s in (source[i] for i in range(len(source)))}
    determinants = []
    for _, scan_id, points in POINTS:
        raw = by_id[scan_id].xyz
        ratio = np.linalg.norm(points[:, :3], axis=1) / np.linalg.norm(raw, axis=1)
        assert 0.95 <= ratio.min() and ratio.max() <= 1.05 and np.ptp(ratio) < 1e-4  # one isotropic scale
        assert np.allclose(points[:, 2], raw[:, 2] * ratio[0], atol=1e-4)  # z only scaled
        m, *_ = np.linalg.lstsq(raw[:, :2], points[:, :2], rcond=None)  # the 2 x 2 map of the plane
        assert np.allclose(m @ m.T, ratio[0] ** 2 * np.eye(2), atol=1e-4)  # a rotation or a mirror, scaled
        determinants.append(np.sign(np.linalg.det(m)))
    assert {-1.0, 1.0} <= set(determinants)  # some scans mirrored (one flip), some not
    job = results[0][0]
    on_disk = json.loads(job.record.read_text())["config"]["schedule"]["augmentation"]
    assert on_disk == {"rotate": True, "scale": [0.95, 1.05], "flip": 0.5}  # what was applied
    POINTS.clear()
    SEEN.clear()


def test_every_method_starts_from_the_same_backbone_and_deploys_it(tiny):
    configs = []
    for name in METHODS:
        job_config = {"seed": 0, "method": name, "params": {}, "backbone": "rangeunet",
                      "backbone_params": {"width": 256, "channels": 4}}  # fmt: skip
        configs.append(build(job_config, tiny, 4, torch.device("cpu")))
    reference = configs[0][0].state_dict()
    scan = stfbench.datasets.Scan(np.random.default_rng(0).normal(0, 10, (500, 4)).astype(np.float32))
    x = configs[0][0].eval().predict([scan])
    for backbone, method in configs:
        deployed = method.deploy(backbone)
        assert type(deployed) is type(configs[0][0]) and not deployed.training
        state = deployed.state_dict()
        assert state.keys() == reference.keys()
        assert all(torch.equal(state[k], reference[k]) for k in reference)
        assert torch.equal(deployed.predict([scan])[0], x[0])


@pytest.fixture(scope="module")
def ci_root(tmp_path_factory):
    """Where :func:`ci_runs` writes: ``a/runs`` holds seed 0's record."""
    return tmp_path_factory.mktemp("ci")


@pytest.fixture(scope="module")
def ci_runs(ci_root):
    """source_only on the ci preset: seed 0 twice, seed 1 once."""
    root = ci_root
    first = only(run(request(root / "a")))[1]
    second = only(run(request(root / "b")))[1]
    other = only(run(request(root / "c", seeds=[1])))[1]
    return first, second, other


def test_a_rerun_gives_bit_identical_metrics(ci_runs):
    first, second, _ = ci_runs
    assert first["confusion"] == second["confusion"]
    assert first["training"]["curve"] == second["training"]["curve"]
    assert first["metrics"] == second["metrics"]


def test_a_record_keeps_the_cpu_seconds_of_its_training_beside_its_wall_seconds(tmp_path, tiny, test_methods):
    """One thread: about its wall seconds where it had a core, fewer where it waited (here: slept)."""
    _, record = only(run(request(tmp_path, methods=["sleeper"], preset="tiny")))
    timing = record["timing"]  # 6 steps, each 0.1 s asleep: at least 0.6 s of wall time that uses no CPU
    assert 0 < timing["train_cpu_s"] <= timing["train_s"] - 0.5


def test_another_seed_gives_another_run(ci_runs):
    first, _, other = ci_runs
    assert first["training"]["curve"] != other["training"]["curve"]


@pytest.mark.parametrize(
    ("preset", "method", "sets", "flags"),
    [("tiny", "dropout", {"p": "0.3"}, ["--set", "p=0.3"]),  # a variant: its non-default parameters
     ("tiny+plain-ce", "lga", {"window": "128", "k": "4"}, ["--set", "window=128", "--set", "k=4"])],  # a study's
)  # fmt: skip
def test_the_retrain_command_a_missing_checkpoint_names_remakes_it_and_touches_no_record(
    tmp_path, tiny, capsys, preset, method, sets, flags
):
    import shlex

    from stfbench.records import retrain_command

    job, record = only(run(request(tmp_path, preset=preset, methods=[method], sets=sets)))
    kept, before = job.record.read_bytes(), torch.load(job.checkpoint, weights_only=False)
    job.checkpoint.unlink()
    command = shlex.split(retrain_command(record["config"], job.checkpoint.parent))
    assert command[:2] == ["stfbench", "run"] and command[command.index("--preset") + 1] == preset
    assert [c for i, c in enumerate(command) if "--set" in command[i - 1 : i + 1]] == flags  # only the variant's
    command[command.index("--runs") + 1] = str(tmp_path / "scratch")
    assert main(command[1:]) == 0
    capsys.readouterr()
    after = torch.load(job.checkpoint, weights_only=False)
    assert after["config_hash"] == before["config_hash"] and job.record.read_bytes() == kept
    assert all(torch.equal(after["backbone"][k], v) for k, v in before["backbone"].items())  # the model, bit for bit


def test_reusing_a_record_made_before_its_methods_file_changed_is_said(tmp_path, tiny, monkeypatch, capsys):
    # a method of the clone's methods/: the note names the diff that shows what changed
    sets = ["run", "--method", "source_only", "--preset", "tiny", "--runs", str(tmp_path / "runs"), "--checkpoints",
            str(tmp_path / "ck")]  # fmt: skip
    assert main(sets) == 0
    (path,) = (tmp_path / "runs").rglob("source_only/seed0.json")
    record = json.loads(path.read_text())
    record["method_source"] = "0" * 16  # as if made by another version of methods/source_only.py
    path.write_text(json.dumps(record))
    capsys.readouterr()
    assert main(sets) == 0
    commit, err = record["environment"]["git_commit"], capsys.readouterr().err
    if commit is None:  # not a git clone (an unpacked archive): nothing to diff against
        assert "note:" in err and "git" not in err
    elif commit.endswith("+dirty"):  # made from uncommitted code: no diff shows it
        assert f"(made from uncommitted changes to {commit[:12]}: no diff shows the code that made it)" in err
    else:
        assert f" diff {commit[:12]} -- methods/source_only.py` shows what changed" in err and "`git -C " in err
    from stfbench.cli import _diff_hint
    from stfbench.methods import source_file

    here = Path(__file__).resolve().parents[1]
    head = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    if head:  # in a clone: each case of the hint
        file = source_file("source_only")[0]
        assert f"`git -C {here} diff {head[:12]} -- methods/source_only.py` shows" in _diff_hint(
            {"environment": {"git_commit": head}}, file)  # fmt: skip
        assert _diff_hint({"environment": {"git_commit": "0" * 40}}, file) == ""  # a commit this clone lacks
        assert "uncommitted" in _diff_hint({"environment": {"git_commit": head + "+dirty"}}, file)
        assert _diff_hint({"environment": {"git_commit": head}}, str(tmp_path / "x.py")) == ""  # outside the clone
    # a plug-in outside the clone: no history to diff against; two records of one version, one note
    plugin = tmp_path / "edited.py"
    plugin.write_text("from stfbench.methods import METHODS, Method\n\n\n@METHODS.register\nclass E(Method):\n"
                      "    name = 'edited'\n")  # fmt: skip
    monkeypatch.setenv("STFBENCH_PLUGINS", str(plugin))
    argv = ["run", "--method", "edited", "--preset", "tiny", "--seeds", "0", "1", "--runs", str(tmp_path / "runs"),
            "--checkpoints", str(tmp_path / "ck")]  # fmt: skip
    try:
        assert main(argv) == 0
        capsys.readouterr()
        assert main(argv) == 0  # the same file: reused, nothing to say
        assert "note:" not in capsys.readouterr().err
        plugin.write_text(plugin.read_text() + "    # a changed loss would go here\n")
        assert main(argv) == 0
        err = capsys.readouterr().err
    finally:
        del METHODS["edited"]
        registry._loaded.discard(str(plugin))
    assert "was made by another version of method edited's file; pass --force to rerun it" in err
    assert err.count("note:") == 1 and "said once for all of edited's records of that version" in err  # 2 records
    assert "git diff" not in err


def _readme_plugin() -> str:
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = readme.split("### A method in one file", 1)[1]
    return section.split("```python\n", 1)[1].split("```", 1)[0]


def test_the_readmes_plugin_runs_as_written_and_a_drop_it_does_not_log_stops_the_run(tmp_path, tiny, monkeypatch):
    """The README's one-file method, copied as it stands, trains and records the share it drops; the same
    file without its ``self.log`` line is stopped at its first step with a message naming it."""
    code = _readme_plugin()
    assert "drops_points = True" in code and 'self.log("drop_share"' in code
    runs = []
    for name, text in (("as_written", code), ("unlogged", code.replace('self.log("drop_share"', "(None"))):
        plugin = tmp_path / f"{name}.py"
        plugin.write_text(text.replace('"my_method"', f'"{name}"'))
        monkeypatch.setenv("STFBENCH_PLUGINS", str(plugin))
        try:
            runs.append(run(request(tmp_path, preset="tiny", methods=[name], sets={"keep": "0.9"})))
        finally:
            if name in METHODS:
                del METHODS[name]
            registry._loaded.discard(str(plugin))
    _, record = only(runs[0])
    share = record["training"]["stats"]["drop_share"]
    assert share["steps"] == TINY.iterations and 0.05 < share["mean"] < 0.15  # it drops about 10 %
    ((_, _, err),) = runs[1]
    assert "method unlogged says it drops points (drops_points) but logged no drop_share at step 0" in str(err)


def test_a_drop_turned_off_by_a_parameter_trains_and_claims_no_share(tmp_path, tiny):
    _, record = only(run(request(tmp_path, preset="tiny", methods=["lga"], sets={"drop": "false"})))
    assert "drop_share" not in record["training"]["stats"]  # Table III's Drop ✗ rows: nothing dropped


def test_a_records_environment_names_each_plugin_by_its_contents(tmp_path, monkeypatch):
    from stfbench.records import plugin_digests

    plugin = tmp_path / "mine.py"
    plugin.write_text("X = 1\n")
    monkeypatch.setenv("STFBENCH_PLUGINS", f"{plugin}, stfbench_methods")
    first = plugin_digests()
    plugin.write_text("X = 2\n")
    second = plugin_digests()
    assert set(first) == {str(plugin), "stfbench_methods"} and first[str(plugin)] != second[str(plugin)]
    assert first["stfbench_methods"] == second["stfbench_methods"] != "not found"  # the methods/ package


def test_an_interrupted_run_resumes_to_the_same_metrics(tmp_path, ci_runs, capsys):
    from stfbench.engine.train import _save, load_checkpoint

    calls = {"n": 0}

    def progress(label, done, total):
        if label.startswith("train"):
            calls["n"] += 1
            if done == 13:  # past the first checkpoint (every 10 steps) of the 20
                signal.raise_signal(signal.SIGINT)

    with pytest.raises(StfbenchError, match="interrupted after step 13 of 20.*resume"):
        run(request(tmp_path), progress=progress)
    assert not list((tmp_path / "runs").rglob("*.json"))  # no record for an unfinished run
    (checkpoint,) = (tmp_path / "ck").glob("*.pt")
    state = load_checkpoint(checkpoint)  # as if the first 13 steps had been trained by another commit
    first = state["segments"][0]
    state["segments"] = [{**first, "git_commit": "0" * 40}]
    _save(checkpoint, state)
    capsys.readouterr()
    _, resumed = only(run(request(tmp_path)))
    assert resumed["training"]["resumed_at"] == 13
    segments = resumed["training"]["segments"]  # who trained which steps, and a line that says they differ
    assert [s["from_step"] for s in segments] == [0, 13] and segments[0]["git_commit"] == "0" * 40
    assert segments[1] == {**first, "from_step": 13} and first["method_source"] == resumed["method_source"]
    assert f"steps from 0 were trained with git_commit {'0' * 40}" in capsys.readouterr().err
    assert resumed["confusion"] == ci_runs[0]["confusion"]
    assert resumed["training"]["curve"] == ci_runs[0]["training"]["curve"]
    timing = resumed["timing"]  # the checkpoint kept the first 13 steps' seconds: the record has the whole run's
    assert timing["train_s_before_resume"] > 0 and "train_s_before_resume" not in ci_runs[0]["timing"]
    whole = timing["data_s"] + timing["train_s"] + timing["train_s_before_resume"] + timing["eval_s"]
    assert run_seconds(resumed) == pytest.approx(whole)  # the same four parts, summed in another order


def test_a_dry_run_says_what_would_be_reused_resumed_and_run_with_estimates_and_runs_nothing(tmp_path, tiny, capsys):
    from stfbench.engine.run import preview

    only(run(request(tmp_path, preset="tiny")))  # seed 0 complete

    def progress(label, done, total):
        if label.startswith("train") and done == 3:
            signal.raise_signal(signal.SIGINT)

    with pytest.raises(StfbenchError, match="interrupted after step 3 of 6"):
        run(request(tmp_path, preset="tiny", seeds=[1]), progress=progress)  # seed 1 checkpointed at step 3
    files = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*") if p.is_file()}
    planned = preview(request(tmp_path, preset="tiny", seeds=[0, 1, 2]))
    assert [(p.job.config["seed"], p.action, p.at, p.total) for p in planned] == [
        (0, "reuse", 6, 6), (1, "resume", 3, 6), (2, "run", 0, 6)]  # fmt: skip
    timing = json.loads(planned[0].job.record.read_text())["timing"]
    assert planned[2].estimate == pytest.approx(timing["data_s"] + timing["train_s"] + timing["eval_s"])
    assert planned[2].basis == "median of 1 record of this variant"
    resumed = timing["data_s"] + timing["train_s"] / 2 + timing["eval_s"]  # half the steps left, all the evaluation
    assert planned[1].estimate == pytest.approx(resumed)
    argv = ["run", "--method", "source_only", "--seeds", "0", "1", "2", "--preset", "tiny", "--runs",
            str(tmp_path / "runs"), "--checkpoints", str(tmp_path / "ck"), "--dry-run"]  # fmt: skip
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "reuse  source_only seed 0: complete" in out and "resume source_only seed 1 at step 3 of 6: about" in out
    assert "3 runs: 1 complete, 2 to run (1 resumed from a checkpoint); nothing was run." in out
    spent = timing["data_s"] + timing["train_s"] + timing["eval_s"]  # what the complete one cost, by its clock
    assert f"The complete ones took {spent / 3600:.1f} h by their records' clocks (1 run, median {spent / 60:.1f}" in (
        out
    )
    assert {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*") if p.is_file()} == files  # nothing written
    (tmp_path / "ck" / f"{planned[1].job.hash}.pt").write_bytes(b"not a checkpoint")
    assert main(argv) == 1  # the run would stop at that checkpoint: the dry run says so, and fails
    out = capsys.readouterr().out
    assert "fail   source_only seed 1:" in out and "not a torch file" in out and "1 would fail" in out
    assert main([*argv[:2], "dropout", *argv[3:]]) == 0  # no record of dropout: source_only's pace, said so
    out = capsys.readouterr().out
    assert "run    dropout seed 2: about 0 min (a guess: median of 1 record of other methods on this schedule)" in out
    assert "(3 of them, 0.0 h, guessed from other methods' records: a method's step can cost several" in out


def test_a_dry_runs_total_counts_a_shared_run_once_and_every_request_in_one_pool():
    from stfbench.engine.run import Job, Planned, first_of_each, wall_seconds

    def planned(record: str, action: str, estimate: float | None) -> Planned:
        return Planned(Job({}, "", Path(record), Path()), action, estimate=estimate)

    shared = planned("a", "run", 600.0)  # a record the second request plans too (it will find it made)
    groups = [[planned("a", "run", 600.0), planned("b", "resume", 200.0), planned("c", "reuse", None)],
              [shared, planned("d", "run", 100.0), planned("e", "run", None)]]  # fmt: skip
    assert [p.job.record.name for p in first_of_each(groups)] == ["a", "b", "c", "d", "e"]
    assert first_of_each(groups)[0] is groups[0][0]
    # one pool: a, b and d (a once; c is complete, e has no estimate): max((600 + 200 + 100) / 2, 600) = 600
    assert wall_seconds(groups, 2) == 600.0
    assert wall_seconds(groups, 1) == 900.0
    assert wall_seconds(groups, 3) == 600.0  # never under the longest run
    other = Planned(Job({"threads": 2}, "h2", Path("a"), Path()), "run", estimate=600.0)  # a, configured otherwise
    with pytest.raises(StfbenchError, match="a: two runs of this command would write it with different "
                                            "configurations \\(threads: absent -> 2\\)"):  # fmt: skip
        first_of_each([*groups, [other]])


def test_run_costs_estimate_from_the_variant_then_the_method_then_guess_and_never_across_schedules(tmp_path):
    from stfbench.records import FORMAT, RunCosts

    def write(variant: str, seed: int, train_s: float, schedule: str = "a") -> None:
        folder = tmp_path / "runs" / "s-to-t" / "cpu" / variant
        folder.mkdir(parents=True, exist_ok=True)
        config = dict.fromkeys(("preset", "backbone", "source", "target", "data"), "x")
        config.update(method=variant.split("[")[0], variant=variant, seed=seed, schedule={"s": schedule})
        record = {"format": FORMAT, "status": "complete", "config": config, "per_scan": [],
                  "timing": {"data_s": 0.0, "train_s": train_s, "eval_s": 0.0}, "training": {},
                  **dict.fromkeys(("config_hash", "metrics", "confusion", "environment"), {})}  # fmt: skip
        (folder / f"seed{seed}.json").write_text(json.dumps(record))

    write("lga", 0, 100.0), write("lga", 1, 300.0), write("lga[k=8]", 0, 50.0), write("dropout", 0, 9.0, "b")
    costs = RunCosts(tmp_path / "runs")
    config = lambda variant, schedule="a": {"method": variant.split("[")[0], "variant": variant,  # noqa: E731
                                            "schedule": {"s": schedule}}  # fmt: skip
    assert costs.estimate(config("lga")) == (200.0, "median of 2 records of this variant", False)
    assert costs.estimate(config("lga[window=512]")) == (100.0, "median of 3 records of lga's variants", False)
    guess = costs.estimate(config("dropout"))  # its only record has another schedule: the others' pace
    assert guess == (100.0, "a guess: median of 3 records of other methods on this schedule", True)
    assert costs.estimate(config("dropout", "c")).seconds is None  # no record of schedule c at all


def test_ctrl_c_with_two_jobs_stops_every_worker_keeps_checkpoints_and_resumes_bit_identically(tmp_path, ci_runs):
    """SIGINT to the process group (a terminal's Ctrl-C) of `run --jobs 2` with a third run queued."""
    import time

    runs, ck = tmp_path / "runs", tmp_path / "ck"
    argv = [sys.executable, "-m", "stfbench", "run", "--method", "source_only", "--seeds", "0", "1", "2",
            "--preset", "ci", "--jobs", "2", "--runs", str(runs), "--checkpoints", str(ck)]  # fmt: skip

    def terminal_like():  # a terminal's foreground job: SIGINT delivered and handled by default, whatever
        signal.signal(signal.SIGINT, signal.SIG_DFL)  # this test process's own state after earlier tests
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})

    mine = (signal.getsignal(signal.SIGINT), signal.pthread_sigmask(signal.SIG_BLOCK, []))
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=terminal_like)  # fmt: skip
    deadline = time.monotonic() + 180
    while len(list(runs.rglob(".seed*.json.lock"))) < 2:  # both workers have started their runs
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.1)
    time.sleep(2.0)  # into training
    sent = time.monotonic()
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    stopped_in = time.monotonic() - sent  # a ci run took 15.6 s alone at 40 steps; loaded: margin
    assert stopped_in < 60 and proc.returncode == 130, (stopped_in, err, "test process SIGINT state", mine)
    assert "Traceback" not in err and "2 running job(s) stopped" in err and "no queued job was started" in err
    assert not list(runs.rglob("seed*.json")) and not list(runs.rglob(".*.lock"))  # no record, no lock left
    assert len(list(ck.glob("*.pt"))) == 2  # the two running jobs kept theirs; the queued one never started
    rerun = subprocess.run(argv, capture_output=True, text=True, timeout=600)
    assert rerun.returncode == 0, rerun.stderr
    records = {r["config"]["seed"]: r for r in (json.loads(p.read_text()) for p in runs.rglob("seed*.json"))}
    assert sorted(records) == [0, 1, 2]
    for seed, reference in ((0, ci_runs[0]), (1, ci_runs[2])):
        assert records[seed]["training"]["resumed_at"] > 0
        assert records[seed]["confusion"] == reference["confusion"]
        assert records[seed]["training"]["curve"] == reference["training"]["curve"]


# --- the protocol guard -----------------------------------------------------------------------------------


def test_target_labels_are_read_only_by_the_final_evaluation(tmp_path, tiny, monkeypatch):
    """Every label file read is traced and matched to the guard that owns it (the target's, the clear
    target's) by the file itself, not by its path's name: none is read before its guard's release."""
    events: list[tuple[str, object]] = []
    guards: list[GuardedTarget] = []
    real_load, real_init, real_release = stfbench.datasets.load_labels, GuardedTarget.__init__, GuardedTarget.release

    def load_labels(path, *a, **kw):
        events.append(("read", Path(path).resolve()))
        return real_load(path, *a, **kw)

    def init(self, dataset, indices):
        real_init(self, dataset, indices)
        guards.append(self)

    def release(self):
        events.append(("release", self))
        return real_release(self)

    monkeypatch.setattr(stfbench.datasets, "load_labels", load_labels)
    monkeypatch.setattr(GuardedTarget, "__init__", init)
    monkeypatch.setattr(GuardedTarget, "release", release)
    only(run(request(tmp_path, preset="tiny")))
    released = {id(g): i for i, (kind, g) in enumerate(events) if kind == "release"}
    assert len(released) == 2  # the target and the clear target, once each
    first: dict[Path, float] = {}  # label file -> when the first guard that owns it was released
    for guard in guards:
        for e in guard._dataset.entries:
            if e.labels is not None:
                path = Path(e.labels).resolve()
                first[path] = min(first.get(path, math.inf), released.get(id(guard), math.inf))
    reads = [(i, path) for i, (kind, path) in enumerate(events) if kind == "read"]
    assert {p for _, p in reads if p in first} and all(i > first[p] for i, p in reads if p in first)
    source_reads = [i for i, p in reads if p not in first]  # training did read labels: the source's
    assert source_reads and min(source_reads) < min(released.values())
    guard = next(g for g in guards if id(g) in released)
    with pytest.raises(ProtocolError, match="released once already"):
        real_release(guard)  # one final evaluation


def test_a_target_that_is_the_sources_training_split_is_refused(tmp_path):
    with pytest.raises(StfbenchError, match="that is the split --source synthetic-stf trains on"):
        run(request(tmp_path, source="synthetic-stf", target="synthetic-stf", split="train"))
    root = tmp_path / "kitti"
    root.mkdir()
    with pytest.raises(StfbenchError, match="trains on"):  # the same tree, however it is spelled
        run(request(tmp_path, source=f"semantickitti:{root}", target=f"semantickitti:{root}/.", split="train"))


# --- failures, records, reuse -----------------------------------------------------------------------------


def test_non_finite_loss_stops_naming_the_step_and_keeps_the_checkpoint(tmp_path, tiny, test_methods):
    results = run(request(tmp_path, methods=["diverges"], preset="tiny"))
    ((job, record, err),) = results
    assert record is None and "loss is not finite at step 4" in str(err) and "after step 3" in str(err)
    state = torch.load(job.checkpoint, weights_only=False)
    assert state["iteration"] == 3


def test_a_failing_run_leaves_other_records_alone(tmp_path, tiny, test_methods, monkeypatch):
    only(run(request(tmp_path, preset="tiny")))
    records = sorted((tmp_path / "runs").rglob("*.json"))
    results = run(request(tmp_path, methods=["source_only", "diverges"], preset="tiny"))
    assert [err is None for _, _, err in results] == [True, False]
    assert sorted((tmp_path / "runs").rglob("*.json")) == records
    # a plug-in's own bug, not an stfbench error, fails its run alone too, named with the line that raised it
    results = run(request(tmp_path, methods=["buggy", "source_only"], preset="tiny", seeds=[1]))
    (_, _, err), (_, record, ok) = results
    assert ok is None and record["status"] == "complete"
    assert str(err).startswith("IndexError: list index out of range (raised at ") and "in augment)" in str(err)

    # from a --jobs worker, which imports the plug-in itself: the same report, the worker's line
    plugin = tmp_path / "buggy_worker.py"
    plugin.write_text("from stfbench.methods import METHODS, Method\n\n\n@METHODS.register\nclass B(Method):\n"
                      "    name = 'buggy_worker'\n\n    def augment(self, scan, rng, source):\n"
                      "        return source[len(source)]\n")  # fmt: skip
    monkeypatch.setenv("STFBENCH_PLUGINS", str(plugin))
    try:
        failed = run(request(tmp_path, methods=["buggy_worker"], seeds=[2, 3], jobs=2))  # ci: workers know it
    finally:
        del METHODS["buggy_worker"]
        registry._loaded.discard(str(plugin))
    expected = f"IndexError: list index out of range (raised at {plugin}:9, in augment)"
    assert [str(err) for _, _, err in failed] == [expected, expected]


def test_records_hold_everything_and_are_reused(tmp_path, tiny):
    seen = []
    job, record = only(run(request(tmp_path, preset="tiny"), report=lambda j, r, e, reused: seen.append(reused)))
    assert job.record == tmp_path / "runs/synthetic-kitti-to-synthetic-stf/tiny/source_only/seed0.json"
    on_disk = json.loads(job.record.read_text())
    assert on_disk["config_hash"] == job.hash and on_disk["status"] == "complete"
    assert set(on_disk["metrics"]) == {"semantickitti", "mmdet3d", "pointdr"}
    assert set(on_disk["confusion"]) <= {"dense_fog", "light_fog", "rain", "snow"}
    assert len(on_disk["per_scan"]) == 4 and on_disk["source_val"]["scans"] == 1
    held_out = on_disk["source_val"]["per_scan"]  # per scan too, so in-domain rows bootstrap over scans
    assert len(held_out) == 1 and dense(held_out[0]["cm"]).matrix.tolist() == on_disk["source_val"]["confusion"]
    assert {"torch", "numpy", "git_commit", "threads"} <= set(on_disk["environment"])
    assert on_disk["config"]["data"]["source"] and on_disk["config"]["data"]["target"]
    # the summed matrices are the per-scan ones added up
    from stfbench.metrics import ConfusionMatrix

    total = ConfusionMatrix.sum(dense(s["cm"]) for s in on_disk["per_scan"])
    assert total.to_list() == np.sum([np.array(m) for m in on_disk["confusion"].values()], axis=0).tolist()
    run(request(tmp_path, preset="tiny"), report=lambda j, r, e, reused: seen.append(reused))
    run(request(tmp_path, preset="tiny", force=True), report=lambda j, r, e, reused: seen.append(reused))
    assert seen == [False, True, False]


def _target_copy(tmp_path: Path) -> Path:
    import shutil

    from stfbench.datasets import SemanticSTF
    from stfbench.engine.data import synthetic_tree

    root, _ = synthetic_tree(SemanticSTF, {"val": 4})
    return Path(shutil.copytree(root, tmp_path / "stf"))


def test_a_target_relabelled_in_place_is_another_configuration_never_reused_or_replaced(tmp_path, tiny):
    target = _target_copy(tmp_path)
    spec = f"semanticstf:{target}"
    job, first = only(run(request(tmp_path, preset="tiny", target=spec)))
    label = sorted((target / "val" / "labels").glob("*.label"))[0]
    words = np.fromfile(label, np.int32)
    (np.where(words == 1, 2, 1)).astype(np.int32).tofile(label)  # same size, other contents
    with pytest.raises(StfbenchError, match="another configuration.*data.target.*--force"):
        run(request(tmp_path, preset="tiny", target=spec))
    assert json.loads(job.record.read_text()) == first  # the finished record is untouched
    _, replaced = only(run(request(tmp_path, preset="tiny", target=spec, force=True)))
    assert replaced["config"]["data"]["target"] != first["config"]["data"]["target"]


def test_another_thread_count_is_refused_where_a_record_exists(tmp_path, tiny):
    only(run(request(tmp_path, preset="tiny")))
    with pytest.raises(StfbenchError, match="threads: 1 -> 2"):
        run(request(tmp_path, preset="tiny", threads=2))


def test_file_digests_are_cached_until_a_file_changes(tmp_path, monkeypatch):
    import stfbench.engine.digests as data

    monkeypatch.setenv("STFBENCH_CACHE", str(tmp_path / "cache"))
    target = _target_copy(tmp_path)
    dataset = stfbench.datasets.SemanticSTF(target, "val")
    reads = []
    real = data._sha256
    monkeypatch.setattr(data, "_sha256", lambda f: reads.append(f.name) or real(f))
    first = data.fingerprint(dataset, range(len(dataset)))
    n_files = len(reads)
    assert n_files == 2 * len(dataset) and data.fingerprint(dataset, range(len(dataset))) == first
    assert len(reads) == n_files  # the second fingerprint read no file
    scan = dataset.entries[0].points
    scan.write_bytes(scan.read_bytes()[::-1])  # same size
    assert data.fingerprint(dataset, range(len(dataset))) != first and len(reads) == n_files + 1


def test_runs_finishing_together_keep_each_others_cached_digests(tmp_path, monkeypatch):
    """Two runs (``--jobs 2``) open the cache, each digests its own files, and both write it back: the
    second to finish adds to what the first wrote instead of replacing it."""
    import stfbench.engine.digests as data

    monkeypatch.setenv("STFBENCH_CACHE", str(tmp_path / "cache"))
    files = [tmp_path / f"scan{k}.bin" for k in range(3)]
    for k, f in enumerate(files):
        f.write_bytes(bytes([k]) * 10)
    with data._DigestCache() as first:
        first.digest(files[0])
    with data._DigestCache() as one, data._DigestCache() as two:  # both read the cache before either writes
        one.digest(files[1])
        two.digest(files[2])
    with data._DigestCache() as later:
        assert set(later.entries) == {str(f.resolve()) for f in files}


@pytest.mark.parametrize("kept", ["[]", '{"%s": 7}', '{"%s": [1, 2]}', "{not json"])
def test_a_damaged_digest_cache_costs_a_rehash_never_a_crash(tmp_path, monkeypatch, kept):
    """digests.json is only a cache: whatever it holds, a file's digest is its SHA-256 and the file is
    written back as an object of good entries."""
    import hashlib

    import stfbench.engine.digests as digests

    monkeypatch.setenv("STFBENCH_CACHE", str(tmp_path / "cache"))
    scan = tmp_path / "scan.bin"
    scan.write_bytes(b"points")
    (tmp_path / "cache").mkdir()
    (tmp_path / "cache" / "digests.json").write_text(kept.replace("%s", str(scan.resolve())))
    with digests._DigestCache() as cache:
        assert cache.digest(scan) == hashlib.sha256(b"points").hexdigest()
    assert json.loads((tmp_path / "cache" / "digests.json").read_text())[str(scan.resolve())][4] == cache.digest(scan)


def test_two_processes_wanting_the_same_synthetic_tree_make_it_once_and_say_so_once(tmp_path, monkeypatch, capsys):
    """The second (a torchrun rank, a command started beside) waits for the first, then finds it made.
    Making it is said on stderr (a log off a terminal, where the bars are hidden, says what takes minutes)."""
    import threading

    from stfbench.engine.data import synthetic_tree

    monkeypatch.setenv("STFBENCH_CACHE", str(tmp_path / "cache"))
    started, release, made = threading.Event(), threading.Event(), []

    class Slow:
        format = "slow"

        @classmethod
        def write_synthetic(cls, out, counts, progress=None):
            made.append(out)
            out.mkdir(parents=True)
            started.set()
            assert release.wait(30)

    got = []
    first = threading.Thread(target=lambda: got.append(synthetic_tree(Slow, {"val": 2})))
    first.start()
    assert started.wait(30)
    second = threading.Thread(target=lambda: got.append(synthetic_tree(Slow, {"val": 2})))
    second.start()
    second.join(0.5)
    assert second.is_alive()  # waiting on the first's lock, not writing the same tree over it
    release.set()
    first.join(30), second.join(30)
    assert len(made) == 1 and len(got) == 2 and got[0] == got[1]
    said = capsys.readouterr().err.splitlines()
    assert said == [
        f"stfbench: generating the synthetic slow twin (val: 2 scans) in {made[0]} (once: later runs reuse it)"
    ]


def test_a_change_to_any_module_the_generator_imports_makes_new_trees_and_others_do_not(tmp_path, monkeypatch):
    """The cache key of a synthetic world (and of a corrupted tree) covers every stfbench module their code
    imports, function-level imports too: before, ``portable.py`` (every sin and cos of the worlds) and
    ``geometry.py`` were left out, so a change to them would have served the old trees."""
    import shutil

    from stfbench.corruptions import code_digest as corruption_digest
    from stfbench.engine import data, digests

    copy = tmp_path / "stfbench"
    shutil.copytree(digests.PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(digests, "PACKAGE", copy)
    monkeypatch.setattr(data, "PACKAGE", copy)
    files = {p.relative_to(copy).as_posix() for p in digests.code_files(["stfbench.corruptions"])}
    assert {"portable.py", "geometry.py", "synth/weather.py", "synth/raycast.py", "formats.py"} <= files
    before = data._generator_digest(), corruption_digest()
    (copy / "cli.py").write_text("# not imported by the generator\n")
    assert (data._generator_digest(), corruption_digest()) == before
    with open(copy / "portable.py", "a") as f:
        f.write("\n# a change to the maths every world uses\n")
    after = data._generator_digest(), corruption_digest()
    assert after[0] != before[0] and after[1] != before[1]


def test_stale_temporaries_of_a_record_are_removed_and_files_follow_the_umask(tmp_path, tiny):
    from stfbench.records import config_hash, record_path

    planned = run(request(tmp_path, preset="tiny"))[0][0]
    planned.record.unlink()
    stale = [
        planned.record.with_name(".seed0.json.abc123.tmp"),
        planned.checkpoint.with_name(f".{planned.checkpoint.name}.x.tmp"),
    ]
    for p in stale:
        p.write_bytes(b"half a file")
    job, _ = only(run(request(tmp_path, preset="tiny")))
    assert job.record == record_path(tmp_path / "runs", job.config) and job.hash == config_hash(job.config)
    assert not any(p.exists() for p in stale)
    umask = os.umask(0)
    os.umask(umask)
    for written in (job.record, job.checkpoint):
        assert written.stat().st_mode & 0o777 == 0o666 & ~umask, written


def test_method_parameters_are_checked(tmp_path):
    with pytest.raises(StfbenchError, match="method source_only: unknown parameter 'p'; valid: \\(none\\)"):
        run(request(tmp_path, sets={"p": "1"}))
    with pytest.raises(StfbenchError, match="unknown method 'dropin'; valid: source_only"):
        run(request(tmp_path, methods=["dropin"]))
    with pytest.raises(StfbenchError, match="unknown preset 'huge'"):
        run(request(tmp_path, preset="huge"))
    with pytest.raises(StfbenchError, match="unknown kind 'kitti'"):
        run(request(tmp_path, source="kitti"))
    with pytest.raises(StfbenchError, match="is not a folder"):
        run(request(tmp_path, target=f"semanticstf:{tmp_path / 'nowhere'}"))


def test_regress_update_refuses_an_unknown_method_and_writes_nothing(capsys, tmp_path):
    assert main(["regress", str(tmp_path / "records"), "--update", "lga", "nosuch"]) == 2
    assert "unknown method 'nosuch'" in capsys.readouterr().err and not (tmp_path / "records").exists()


def test_cli_lists_methods_backbones_and_presets(capsys):
    assert main(["methods"]) == 0 and "source_only" in capsys.readouterr().out
    assert main(["backbones"]) == 0 and "knn_window" in capsys.readouterr().out
    assert main(["presets"]) == 0 and "paper" in capsys.readouterr().out


def test_eval_a_checkpoint_and_export_predictions(tmp_path, tiny, capsys):
    job, record = only(run(request(tmp_path, preset="tiny")))
    out = tmp_path / "pred"
    assert main(["eval", str(job.checkpoint), "--export-predictions", str(out)]) == 0
    text = capsys.readouterr().out
    assert "mIoU" in text and "all" in text
    files = sorted(out.rglob("*.label"))
    assert len(files) == 4 and files[0].parent.name == "predictions"
    ids = np.fromfile(files[0], dtype=np.uint32)
    assert set(np.unique(ids)) <= {0, 10, 11, 15, 18, 20, 30, 31, 32, 40, 44, 48, 49, 50, 51, 70, 71, 72, 80, 81}


def test_eval_reads_any_registered_dataset_and_split_and_exports_what_the_official_evaluator_reads(tmp_path, tiny):
    """SemanticKITTI's val sequence 08 (the in-domain number papers report) is a target like any other. The
    synthetic twin is one world whichever role reads it: its first val scan is the run's held-out scan, so
    eval scores it exactly as the record's in-domain matrix; the exported predictions hold one raw id per
    point, under sequences/08/predictions."""
    from stfbench.datasets import SemanticKITTI
    from stfbench.engine.data import synthetic_tree
    from stfbench.engine.run import evaluate_checkpoint

    job, record = only(run(request(tmp_path, preset="tiny")))
    _, result = evaluate_checkpoint(job.checkpoint, "synthetic-kitti", export=tmp_path / "pred")
    assert set(result.confusion.tags) == {"clear"} and len(result.per_scan) == TINY.target_scans
    first = dense(result.per_scan[0]["cm"]).matrix
    assert first.tolist() == record["source_val"]["confusion"]  # TINY holds out one scan: the same one
    root, _ = synthetic_tree(SemanticKITTI, {"val": TINY.target_scans})
    val = SemanticKITTI(root, "val")
    preds = sorted((tmp_path / "pred" / "sequences" / "08" / "predictions").glob("*.label"))
    assert [p.stem for p in preds] == [e.scan_id.split("/")[1] for e in val.entries]
    assert [np.fromfile(p, np.uint32).size for p in preds] == [len(val[i]) for i in range(len(val))]
    with pytest.raises(StfbenchError, match="--split 'dev': semanticstf has the splits train, val, test"):
        evaluate_checkpoint(job.checkpoint, "synthetic-stf", split="dev")


def test_a_synthetic_target_is_also_scored_on_its_streets_before_the_weather(tmp_path, tiny):
    """The clear target: the STF-like val scans as the sensor saw them before the weather, so the weather's
    own drop is measured (issue #12). Every return the weather left is on a ray of the clear scan (rain
    and snow add ranging noise along the ray, fog changes only intensities)."""
    from stfbench.datasets import SemanticSTF, STFClear
    from stfbench.engine.data import synthetic_tree

    job, record = only(run(request(tmp_path, preset="tiny")))
    clear = record["clear_target"]
    assert clear["scans"] == len(clear["per_scan"]) == TINY.target_scans and 0 <= clear["miou"] <= 1
    assert len(job.config["data"]["target"]) == 32  # the target's and the clear target's fingerprints
    stf = SemanticSTF(synthetic_tree(SemanticSTF, {"val": TINY.target_scans})[0], "val")
    twin = STFClear(synthetic_tree(STFClear, {"val": TINY.target_scans})[0], "val")
    from scipy.spatial import cKDTree

    for j in range(TINY.target_scans):
        weathered, before = stf[j], twin[j]
        kept = weathered.raw_labels != 20  # SemanticSTF's "invalid": what the weather made
        unit = lambda xyz: xyz / np.linalg.norm(xyz, axis=1, keepdims=True)  # noqa: E731
        gap, _ = cKDTree(unit(before.xyz)).query(unit(weathered.xyz[kept]))
        assert gap.max() < 1e-5, (weathered.weather, gap.max())  # the same rays: the same street
        assert weathered.weather is not None and before.weather is None
    _, other = only(run(request(tmp_path / "test", preset="tiny", split="test")))
    assert other["clear_target"] is None  # the clear twin is of the val split only


def test_run_evaluates_another_target_split_in_a_folder_of_its_own(tmp_path, tiny):
    job, record = only(run(request(tmp_path, preset="tiny", split="test")))
    assert (
        record["config"]["target_split"] == "test" and job.record.parts[-4] == "synthetic-kitti-to-synthetic-stf-test"
    )
    assert all(s["id"].startswith("test/") for s in record["per_scan"]) and len(record["per_scan"]) == TINY.target_scans
    default, _ = only(run(request(tmp_path, preset="tiny", split="val")))  # the default split: the usual record
    assert "target_split" not in default.config and default.record.parts[-4] == "synthetic-kitti-to-synthetic-stf"
    with pytest.raises(StfbenchError, match="--split 'dev': semanticstf has the splits train, val, test"):
        run(request(tmp_path, preset="tiny", split="dev"))


def test_each_rank_trains_on_its_share_of_the_scans_a_single_process_trains_on():
    from stfbench.engine.ddp import World
    from stfbench.engine.seeds import Streams
    from stfbench.engine.train import step_scans
    from stfbench.methods import MethodContext, method_params

    rng = np.random.default_rng(0)
    source = [Scan(rng.normal(0, 10, (50, 4)).astype(np.float32), rng.integers(0, 19, 50).astype(np.uint8),
                   scan_id=f"s{k}") for k in range(6)]  # fmt: skip
    preset = replace(presets.get_preset("ci"), batch_size=4)
    streams = Streams(5)
    order = streams.order(len(source), 3 * preset.batch_size)
    method = get_method("polarmix")(method_params("polarmix", {}), MethodContext(3, 4, 8))  # draws a partner
    for it in range(3):
        alone = step_scans(method, source, order, it, preset, streams)
        ranks = [step_scans(method, source, order, it, preset, streams, World(r, 2)) for r in range(2)]
        interleaved = [ranks[k % 2][k // 2] for k in range(4)]
        assert all(np.array_equal(a.points, b.points) and np.array_equal(a.labels, b.labels)
                   for a, b in zip(alone, interleaved, strict=True))  # fmt: skip
        assert not np.array_equal(ranks[0][0].points, ranks[1][0].points)  # not rank 0's draws again


@pytest.mark.parametrize("name", ["lidarweather", "lga"])
def test_a_rank_of_a_data_parallel_run_explores_on_the_single_processs_schedule(tiny, name):
    """Each of two ranks sees half of every batch, so its DQN takes half the samples a step: its epsilon
    must still fall as the single process's does, step for step (not twice as slowly)."""
    config = {"seed": 0, "method": name, "params": {}, "backbone": "rangeunet",
              "backbone_params": {"width": 256, "channels": 4}}  # fmt: skip
    preset = replace(tiny, batch_size=4)
    (_, alone), (_, rank) = (build(config, preset, 8, torch.device("cpu"), ranks) for ranks in (1, 2))
    rng = np.random.default_rng(0)
    for _ in range(preset.total_iterations(8)):
        for dqn, scans in ((alone.dqn, 4), (rank.dqn, 2)):
            for _ in range(scans):
                dqn.explore(5, rng)
        assert rank.dqn.epsilon() == pytest.approx(alone.dqn.epsilon())
    assert alone.dqn.epsilon() < alone.dqn.config.eps_start - 0.1  # it did decay


def test_data_parallel_training_with_two_processes(tmp_path, cache):
    """Two ranks train on the scans one process does: perturbation logs each scan's drop in its
    augmentation, and rank 0's record holds the single process's drops, step by step."""
    env = {**os.environ, "STFBENCH_CACHE": str(cache), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--master-port", "29517",
           "-m", "stfbench", "run", "--method", "perturbation", "--seeds", "0", "--preset", "ci",
           "--runs", str(tmp_path / "runs"), "--checkpoints", str(tmp_path / "ck")]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    (path,) = (tmp_path / "runs").rglob("seed0.json")
    record = json.loads(path.read_text())
    assert record["config"]["world_size"] == 2 and record["status"] == "complete"
    assert len(record["per_scan"]) == 8  # every target scan evaluated once across the two ranks
    assert proc.stdout.count("mIoU (%") == 1 and proc.stdout.count("wrote ") == 1  # rank 0 alone reports
    _, alone = only(run(request(tmp_path / "one", methods=["perturbation"])))
    assert record["training"]["stats"]["drop_share"] == alone["training"]["stats"]["drop_share"]


def test_preset_schedule_is_warmup_then_cosine():
    p = replace(presets.get_preset("ci"), lr=0.1, warmup=0.25)
    lrs = [p.learning_rate(i, 40) for i in range(40)]
    assert lrs[0] == pytest.approx(0.01) and lrs[9] == pytest.approx(0.1)
    assert all(a >= b for a, b in zip(lrs[10:], lrs[11:], strict=False)) and lrs[-1] < 0.01


def test_a_preset_with_a_named_change_is_the_preset_with_that_change_and_a_preset_of_its_own():
    cpu, plain = presets.get_preset("cpu"), presets.get_preset("cpu+plain-ce")  # a study's, also a --preset
    assert (plain.class_weighting, plain.lovasz) == ("none", 0.0) != (cpu.class_weighting, cpu.lovasz)
    same = lambda p: {**p.schedule(), "name": None, "class_weighting": None, "lovasz": None}  # noqa: E731
    assert same(plain) == same(cpu) and plain.name == "cpu+plain-ce"
    with pytest.raises(StfbenchError, match="preset 'cpu\\+nope': unknown change 'nope'.*valid: plain-ce"):
        presets.get_preset("cpu+nope")


def test_parallel_jobs_give_the_same_records_as_serial_runs_in_one_pool_for_every_request(tmp_path, ci_runs):
    """Two requests (a study's rows, or two studies) share one pool: the first request's one run does not
    run alone while the second's wait, and the run both name runs once."""
    import multiprocessing

    seen = []

    def report(job, record, err, reused):
        seen.append((job.config["seed"], reused, len(multiprocessing.active_children())))

    results = run([request(tmp_path, seeds=[0], jobs=2), request(tmp_path, seeds=[0, 1], jobs=2)], report=report)
    assert [(job.config["seed"], err) for job, _, err in results] == [(0, None), (1, None)]
    assert results[0][1]["confusion"] == ci_runs[0]["confusion"]
    assert results[1][1]["confusion"] == ci_runs[2]["confusion"]
    assert sorted(seed for seed, _, _ in seen) == [0, 1] and not any(reused for _, reused, _ in seen)
    assert all(workers >= 1 for _, _, workers in seen)  # both trained in the pool's workers, none in this process


def test_two_requests_that_would_write_one_record_differently_are_refused_before_any_run(tmp_path):
    with pytest.raises(StfbenchError, match="two runs of this command would write it with different "
                                            "configurations \\(threads: 1 -> 2\\); nothing was run"):  # fmt: skip
        run([request(tmp_path, seeds=[1]), request(tmp_path, seeds=[0]), request(tmp_path, seeds=[0], threads=2)])
    assert list(tmp_path.rglob("*.json")) == [] and list(tmp_path.rglob("*.pt")) == []  # not even seed 1 ran


def test_with_jobs_the_reused_runs_are_reported_while_the_workers_train(tmp_path, ci_root, ci_runs):
    """A report can take minutes (``study compare --robustness`` scores a reused run that lacks its
    robustness record): it must not hold back training, so with ``--jobs`` it comes once the pool runs."""
    import multiprocessing
    import shutil

    shutil.copytree(ci_root / "a/runs", tmp_path / "runs")  # seed 0 is done; seed 1 is the one job left
    seen = []

    def report(job, record, err, reused):
        seen.append((job.config["seed"], reused, len(multiprocessing.active_children())))

    results = run(request(tmp_path, seeds=[0, 1], jobs=2), report=report)
    assert [err for _, _, err in results] == [None, None]
    (_, reused, workers), (seed, trained, _) = seen
    assert reused and workers >= 1 and (seed, trained) == (1, False)
    assert results[1][1]["confusion"] == ci_runs[2]["confusion"]


def test_a_target_without_labels_cannot_be_evaluated(tmp_path, tiny):
    from stfbench.datasets import SemanticSTF
    from stfbench.engine.data import open_target, parse_spec, synthetic_tree

    root, _ = synthetic_tree(SemanticSTF, {"val": 4})
    unlabelled = tmp_path / "stf"
    import shutil

    shutil.copytree(root, unlabelled)
    for f in (unlabelled / "val" / "labels").glob("*.label"):
        f.unlink()
    guarded = open_target(parse_spec(f"semanticstf:{unlabelled}", "target"), tiny)
    with pytest.raises(StfbenchError, match="label file is missing|has no labels"):
        guarded.release()[0]


def test_duplicate_method_names_fail_loudly_and_only_methods_register(monkeypatch):
    from stfbench.registry import Registry

    registry = Registry("method", check=stfbench.methods._check)
    registry.register(Recorder)
    assert registry.register(Recorder) is Recorder  # the same class again (a module imported twice) is one entry

    class Impostor(Recorder):
        name = "recorder"

    with pytest.raises(StfbenchError, match="method 'recorder' is registered twice"):
        registry.register(Impostor)
    with pytest.raises(StfbenchError, match="cannot be registered as a method"):
        registry.register(object)
    with pytest.raises(StfbenchError, match="unknown method 'nope'; valid: recorder"):
        registry.get("nope")


# --- the recipe's levers (issue #12) -----------------------------------------------------------------------


def test_onecycle_rises_from_a_25th_to_the_peak_then_falls_to_nearly_zero():
    p = replace(presets.get_preset("ci"), lr=0.01, warmup=0.3, lr_schedule="onecycle")
    lrs = [p.learning_rate(i, 100) for i in range(100)]
    assert lrs[0] == pytest.approx(0.01 / 25) and max(lrs) == pytest.approx(0.01) and lrs.index(max(lrs)) == 30
    assert all(a <= b for a, b in zip(lrs[:30], lrs[1:31], strict=True)) and lrs[-1] < 0.01 / 1000


def test_the_recipe_reaches_every_method_through_the_step(tmp_path, tiny, monkeypatch):
    from stfbench.backbones import Output
    from stfbench.engine.train import make_optimizer
    from stfbench.methods import Step, class_weights

    assert isinstance(make_optimizer(replace(tiny, optimizer="adamw"), [torch.nn.Parameter(torch.ones(1))]),
                      torch.optim.AdamW)  # fmt: skip
    g = torch.Generator().manual_seed(1)
    logits, labels = torch.randn(300, 19, generator=g), torch.randint(0, 19, (300,), generator=g)
    out = Output(logits, None, torch.ones(300, dtype=torch.bool), torch.tensor([0, 300]))
    step = Step(None, [], 0, 1, np.random.default_rng(0), torch.device("cpu"), [], "inverse_sqrt")
    w = class_weights(labels)
    expected = torch.nn.functional.cross_entropy(logits, labels, weight=w)
    assert float(step.cross_entropy(out, labels)) == pytest.approx(float(expected))
    plain = replace(step, class_weighting="none")
    assert float(plain.cross_entropy(out, labels)) == pytest.approx(
        float(torch.nn.functional.cross_entropy(logits, labels))
    )


def test_lovasz_softmax_of_confident_predictions_is_the_mean_jaccard_loss_of_the_present_classes():
    from stfbench.methods import lovasz_softmax

    labels = torch.tensor([0, 0, 0, 1, 1, 2, 2, 2])
    pred = torch.tensor([0, 0, 1, 1, 1, 2, 0, 2])
    logits = 50.0 * torch.nn.functional.one_hot(pred, 19).float()  # probabilities 0 or 1
    iou = [(2 / 4), (2 / 3), (2 / 3)]  # classes 0, 1, 2: |pred & label| / |pred | label|
    assert float(lovasz_softmax(logits, labels)) == pytest.approx(np.mean([1 - v for v in iou]), abs=1e-5)
    assert float(lovasz_softmax(50.0 * torch.nn.functional.one_hot(labels, 19).float(), labels)) < 1e-6
    logits = torch.zeros(8, 19, requires_grad=True)
    lovasz_softmax(logits, labels).backward()
    assert (logits.grad[torch.arange(8), labels] < 0).all()  # it raises each point's true class


def test_the_recipes_lovasz_term_joins_every_base_loss():
    from stfbench.backbones import Output
    from stfbench.methods import Step, lovasz_softmax
    from stfbench.taxonomy import IGNORE

    g = torch.Generator().manual_seed(2)
    logits, labels = torch.randn(300, 19, generator=g), torch.randint(0, 19, (300,), generator=g)
    labels[:10] = IGNORE
    out = Output(logits, None, torch.ones(300, dtype=torch.bool), torch.tensor([0, 300]))
    step = Step(None, [], 0, 1, np.random.default_rng(0), torch.device("cpu"), [], "none", False, 0.5)
    term = 0.5 * lovasz_softmax(logits[10:], labels[10:])
    assert float(step.lovasz_term(out, labels)) == pytest.approx(float(term))
    plain = replace(step, lovasz=0.0)
    assert float(step.cross_entropy(out, labels)) == pytest.approx(float(plain.cross_entropy(out, labels) + term))
    assert plain.lovasz_term(out, labels) == 0.0


def test_bfloat16_autocast_reruns_bit_identically(tmp_path, monkeypatch):
    bf16 = replace(TINY, name="tiny-bf16", autocast=True, class_weighting="inverse_sqrt", optimizer="adamw",
                   lr=0.002, lr_schedule="onecycle")  # fmt: skip
    monkeypatch.setitem(presets.PRESETS, "tiny-bf16", bf16)
    _, first = only(run(request(tmp_path / "a", preset="tiny-bf16")))
    _, second = only(run(request(tmp_path / "b", preset="tiny-bf16")))
    assert first["confusion"] == second["confusion"] and first["training"]["curve"] == second["training"]["curve"]
    assert first["config"]["schedule"]["autocast"] is True
    for change in ({"autocast": False}, {"class_weighting": "none"}, {"lovasz": 1.0}):  # the engine hands all three
        monkeypatch.setitem(presets.PRESETS, "tiny-bf16", replace(bf16, **change))
        _, other = only(run(request(tmp_path / str(change), preset="tiny-bf16")))
        assert other["training"]["curve"] != first["training"]["curve"], change


def test_a_resume_in_the_middle_of_a_curve_chunk_gives_the_same_curve(tmp_path, monkeypatch):
    # curve chunks of 2 steps (100 steps), on the smallest net: 200 steps in all
    long = replace(TINY, name="tiny-long", iterations=100, checkpoint_every=1000, batch_size=1,
                   backbone_params={"width": 64, "channels": 2})  # fmt: skip
    monkeypatch.setitem(presets.PRESETS, "tiny-long", long)
    _, whole = only(run(request(tmp_path / "a", preset="tiny-long")))

    def progress(label, done, total):
        if label.startswith("train") and done == 25:
            signal.raise_signal(signal.SIGINT)

    with pytest.raises(StfbenchError, match="interrupted after step 25"):
        run(request(tmp_path / "b", preset="tiny-long"), progress=progress)
    _, resumed = only(run(request(tmp_path / "b", preset="tiny-long")))
    assert resumed["training"]["resumed_at"] == 25 and resumed["training"]["curve"] == whole["training"]["curve"]
    assert resumed["confusion"] == whole["confusion"]
