"""The recipe measurement: learning curves of source_only, evaluated after training, and the report."""

from __future__ import annotations

import json

import pytest

from stfbench import recipe
from stfbench.engine import presets
from stfbench.errors import StfbenchError


@pytest.fixture
def tiny_base(monkeypatch, tmp_path):
    monkeypatch.setenv("STFBENCH_CACHE", str(tmp_path / "cache"))
    tiny = presets.Preset("recipe", "unit tests", 4, 4, 2, batch_size=2, iterations=4, checkpoint_every=10**9,
                          backbone_params={"width": 256, "channels": 4})  # fmt: skip
    monkeypatch.setattr(recipe, "_base", lambda: tiny)
    return tiny


def test_a_candidate_is_measured_at_every_kept_point_and_not_rerun(tiny_base, tmp_path):
    path = recipe.measure("sgd-weighted", tmp_path / "out", every=2)
    result = json.loads(path.read_text())
    assert [p["iteration"] for p in result["points"]] == [2, 4]
    assert result["points"][0]["train_s"] < result["points"][1]["train_s"]
    assert len(result["points"][1]["in_domain"]["iou"]) == 19 and result["source_val_scans"] == 2
    assert result["config"]["schedule"]["class_weighting"] == "inverse_sqrt"
    assert set(result["points"][1]["target"]["weather"]) <= {"dense_fog", "light_fog", "rain", "snow"}
    odd = recipe.measure("sgd-weighted", tmp_path / "odd", every=3)  # the trained model is always measured
    assert [p["iteration"] for p in json.loads(odd.read_text())["points"]] == [3, 4]
    mtime = path.stat().st_mtime_ns
    assert recipe.measure("sgd-weighted", tmp_path / "out", every=2) == path and path.stat().st_mtime_ns == mtime
    md, png = recipe.report(tmp_path / "out", tmp_path / "recipe.md", tmp_path / "recipe.png")
    text = md.read_text()
    assert "sgd-weighted" in text and "meets #12" in text and png.stat().st_size > 1000


def test_the_criteria_are_issue_12s_in_domain_floors():
    point = {"train_s": 500.0, "in_domain": {"miou": 41.0, "iou": [2.0] * 19}}
    assert recipe.verdict(point) == {"above0": 19, "above1": 19, "meets": True}
    assert not recipe.verdict({**point, "train_s": 601.0})["meets"]
    assert not recipe.verdict({**point, "in_domain": {"miou": 41.0, "iou": [2.0] * 18 + [0.0]}})["meets"]
    assert not recipe.verdict({**point, "in_domain": {"miou": 39.9, "iou": [2.0] * 19}})["meets"]
    assert recipe.verdict({**point, "in_domain": {"miou": 41.0, "iou": [2.0] * 16 + [0.5] * 3}})["meets"] is True


def test_unknown_candidates_and_empty_folders_are_clear_errors(tmp_path):
    with pytest.raises(StfbenchError, match="unknown recipe candidate 'fast'; valid: sgd-ce"):
        recipe.candidate_preset("fast")
    with pytest.raises(StfbenchError, match="no recipe measurements"):
        recipe.load(tmp_path)


def test_every_candidate_is_the_cpu_study_with_its_own_schedule():
    schedules = set()
    for name in recipe.CANDIDATES:
        p = recipe.candidate_preset(name)
        assert p.source_scans == presets.get_preset("cpu").source_scans
        assert p.iterations == recipe.CANDIDATES[name].changes.get("iterations", 2000)
        schedules.add(json.dumps({**p.schedule(), "name": None}, sort_keys=True))
    assert len(schedules) == len(recipe.CANDIDATES)  # no two candidates measure the same thing


def test_the_cpu_preset_is_the_chosen_candidate_in_float32_and_cpu_bf16_is_it_exactly():
    """The study trains what was measured (recipe.CHOSEN), apart from its name and its arithmetic: ``cpu``
    trains in float32 (bf16 is 7x slower than float32 on CPUs without AMX), ``cpu+bf16`` is the measured
    schedule exactly: the one the committed measurements of the chosen candidate recorded, not only the
    one the code derives today (a candidate is the cpu preset with changes, so a change to the preset
    would move both)."""
    from pathlib import Path

    bf16 = {**presets.get_preset("cpu+bf16").schedule(), "name": None}
    assert {**presets.get_preset("cpu").schedule(), "name": None} == {**bf16, "autocast": False}
    assert bf16 == {**recipe.candidate_preset(recipe.CHOSEN).schedule(), "name": None}
    measured = sorted((Path(__file__).resolve().parents[1] / "results/recipe").glob(f"{recipe.CHOSEN}-seed*.json"))
    assert len(measured) >= 2  # the recipe was chosen on two seeds
    for path in measured:
        assert {**json.loads(path.read_text())["config"]["schedule"], "name": None} == bf16, path.name


def test_the_committed_recipe_report_regenerates_from_the_committed_measurements(tmp_path):
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    md, _ = recipe.report(repo / "results" / "recipe", tmp_path / "recipe.md", tmp_path / "recipe.png")
    assert md.read_text() == (repo / "results" / "recipe.md").read_text()
    readme = (repo / "README.md").read_text()
    quoted = readme[readme.index("**The recipe, measured") :].split("\n\n")[0]
    import re

    quoted_miou = re.findall(r"(?<![\d.])(\d+\.\d)(?= / | %)", quoted)  # "37.7 / 35.2 %", "43.5 % and 40.0 %"
    measured = set(re.findall(r"(?<![\d.])\d+\.\d(?!\d)", md.read_text()))  # whole numbers, not substrings
    assert len(quoted_miou) >= 7 and [n for n in quoted_miou if n not in measured] == []
