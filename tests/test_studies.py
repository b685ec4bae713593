"""Every row of every study trains: its method with its parameters, from its own source, under its
study's schedule. A row that cannot (a method that assumes the KITTI-like sensor, a parameter a backbone
refuses) would otherwise be found hours into the committed study, when its turn comes."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import pytest

from stfbench.cli import main
from stfbench.engine import presets
from stfbench.engine.run import run
from stfbench.studies import STUDIES, requests
from stfbench.synth.worlds import write_semantickitti, write_semanticstf

SMOKE = presets.Preset("smoke", "every study row, two steps", 4, 1, 1, batch_size=2, iterations=2,
                       checkpoint_every=2, backbone_params={"width": 64, "channels": 2})  # fmt: skip


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """``(study, source, variant) -> error or None`` for every run of every study, seed 0."""
    root = tmp_path_factory.mktemp("studies")
    out = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("STFBENCH_CACHE", str(root / "cache"))
        mp.setitem(presets.PRESETS, "smoke", SMOKE)
        for study in STUDIES.values():
            for request in requests(study, "smoke", [0], runs_dir=root / "runs", checkpoints=root / "ck"):
                for job, _, err in run(request):
                    out[study.name, job.config["source"], job.config["variant"]] = err
    return out


@pytest.mark.parametrize("name", list(STUDIES))
def test_every_row_of_every_study_trains_from_its_own_source(trained, name):
    study = STUDIES[name]
    mine = {(source, variant): err for (s, source, variant), err in trained.items() if s == name}
    assert len(mine) == len(study.rows) + len(study.references)  # one run per row: none missing, none twice
    assert {source for source, _ in mine} == {r.source or study.source for r in (*study.rows, *study.references)}
    failed = {key: str(err) for key, err in mine.items() if err is not None}
    assert not failed


def test_a_real_dataset_stands_in_for_its_synthetic_twin_wherever_a_study_reads_it():
    compare = STUDIES["compare"].on(["semantickitti", "semanticstf"])
    assert (compare.source, compare.target) == ("semantickitti", "semanticstf")
    assert compare.title == "SemanticKITTI -> SemanticSTF (Table I layout)"
    (oracle,) = compare.references  # trained on SemanticSTF's labelled train split, and labelled so
    assert (oracle.source, oracle.label) == ("semanticstf", "Oracle (SemanticSTF train split, labelled)")
    target_only = STUDIES["synlidar"].on(["semanticstf"])  # a study reads no dataset it is not given
    assert (target_only.source, target_only.target) == ("synthetic-synlidar", "semanticstf")
    assert target_only.title == "Synthetic SynLiDAR-like -> SemanticSTF (Table IV layout)"
    assert STUDIES["compare"].on([]) == STUDIES["compare"]
    paths = {"semantickitti": "/k", "semanticstf": "/s"}
    (request, trained_on_target) = requests(STUDIES["compare"], "cpu", [0], paths)
    assert (request.source, request.target) == ("semantickitti:/k", "semanticstf:/s")
    assert (trained_on_target.source, trained_on_target.target) == ("semanticstf:/s", "semanticstf:/s")
    assert [m for m, _ in trained_on_target.variants] == ["source_only"]


def test_a_study_on_real_datasets_writes_their_records_and_tables_apart(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("STFBENCH_CACHE", str(tmp_path / "cache"))
    real = replace(SMOKE, name="real", iterations=8)  # models that score above 0; own name: smoke+plain-ce is
    monkeypatch.setitem(presets.PRESETS, "real", real)  # registered on first use, with the other SMOKE's steps
    plain = replace(real, name="real+plain-ce", **presets.CHANGES["plain-ce"])
    monkeypatch.setitem(presets.PRESETS, plain.name, plain)
    monkeypatch.chdir(tmp_path)
    kitti = write_semantickitti(tmp_path / "kitti", 5, 0, splits={"train": 4, "val": 1})
    stf = write_semanticstf(tmp_path / "stf", 5, 0, splits={"train": 4, "val": 1, "test": 0})
    data = ["--data", f"semantickitti:{kitti}", "--data", f"semanticstf:{stf}"]
    study = ["study", "compare", "--preset", "real", "--seeds", "0", "--jobs", "1", "--runs", "runs", "--no-figures",
             "--checkpoints", "models"]  # fmt: skip
    assert main([*study, *data]) == 0
    out = capsys.readouterr().out
    assert "study compare: SemanticKITTI -> SemanticSTF (Table I layout)" in out
    assert "Measured here: semantickitti -> semanticstf" in out
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == [
        "semantickitti-to-semanticstf", "semanticstf-to-semanticstf"]  # the Oracle's  # fmt: skip
    record = json.loads(next((tmp_path / "runs/semantickitti-to-semanticstf/real/lga").glob("seed0.json")).read_text())
    assert (record["config"]["source"], record["config"]["target"]) == ("semantickitti", "semanticstf")
    assert record["clear_target"] is None  # a real target has no clear twin
    assert Path(record["checkpoint"]).parent == Path("models") and (tmp_path / record["checkpoint"]).is_file()
    assert not (tmp_path / ".stfbench").exists()  # --checkpoints: none in the default folder
    assert not list((tmp_path / "cache").glob("semantic*"))  # no synthetic twin was generated
    assert (tmp_path / "results/tables/real-semantickitti-semanticstf/compare.md").is_file()
    assert not (tmp_path / "results/tables/real").exists()  # the synthetic study's tables are not touched
    assert main(["table", "compare", "--preset", "real", "--runs", "runs", "--data", "semantickitti",
                 "--data", "semanticstf"]) == 0  # records are found by kind: the path is not needed  # fmt: skip
    assert "| Ours (lga)" in capsys.readouterr().out
    assert main(["table", "compare", "--preset", "real", "--runs", "runs"]) == 2  # the synthetic study has none
    capsys.readouterr()
    assert main(["corrupt", str(kitti), "kitti-c", "--corruptions", "fog,beam_missing", "--severities", "heavy"]) == 0
    for method in ("source_only", "lga"):  # two rows (eight steps leave some models predicting no class right)
        shutil.copytree(tmp_path / f"runs/semantickitti-to-semanticstf/real/{method}",
                        tmp_path / f"two/semantickitti-to-semanticstf/real/{method}")  # fmt: skip
    robustness = ["robustness", "--tree", "kitti-c", "--preset", "real", "--seeds", "0", "--runs", "two",
                  "--out", "rob", "--no-figures", "--data", "semantickitti", "--data", "semanticstf",
                  "--checkpoints", "models"]  # fmt: skip
    assert main(robustness) == 0  # the real-data runs' models (the study's --checkpoints), on the corrupted source
    out = capsys.readouterr().out
    assert "SemanticKITTI -> SemanticSTF models on kitti-c" in out and "| SemanticSTF target" in out
    scored = sorted(p.parent.name for p in (tmp_path / "rob/kitti-c/real").glob("*/seed0.json"))
    assert scored == ["lga", "source_only"]
    assert (tmp_path / "results/tables/real-semantickitti-semanticstf/robustness.md").is_file()
    confusion = ["confusion", "compare", "--class", "road", "--preset", "real", "--runs", "runs",
                 "--data", "semantickitti", "--data", "semanticstf"]  # fmt: skip
    assert main(confusion) == 0 and "Ours (lga)" in capsys.readouterr().out


def test_a_studys_device_threads_and_jobs_reach_every_run_and_cuda_runs_one_at_a_time(monkeypatch):
    import stfbench.engine.run as engine
    import stfbench.engine.train as train

    asked = []
    monkeypatch.setattr(train, "check_device", lambda device, option="--device": device)  # no GPU here
    monkeypatch.setattr(engine, "preview", lambda request, *_: asked.append(request) or [])
    assert main(["study", "bridge", "--preset", "cpu", "--device", "cuda:1", "--threads", "3", "--dry-run"]) == 0
    assert asked and {(r.device, r.threads, r.jobs) for r in asked} == {("cuda:1", 3, 1)}  # one GPU: one run
    asked.clear()
    assert main(["study", "bridge", "--preset", "cpu", "--device", "cuda", "--jobs", "2", "--dry-run"]) == 0
    assert {(r.device, r.threads, r.jobs) for r in asked} == {("cuda", 1, 2)}
    asked.clear()
    assert main(["study", "bridge", "--preset", "cpu", "--dry-run"]) == 0
    assert {(r.device, r.threads, r.jobs) for r in asked} == {("cpu", 1, 2)}  # two CPU runs at a time
