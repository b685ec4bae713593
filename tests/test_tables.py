"""Statistics, tables, studies and the regression check: honest numbers, separate published rows."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from tiny_preset import TINY  # tests/tiny_preset.py

from stfbench.cli import main
from stfbench.engine import presets, regress
from stfbench.errors import StfbenchError
from stfbench.methods import METHODS, get_method, method_params, variant_name
from stfbench.metrics import ConfusionMatrix, mean_iou, sparse
from stfbench.records import FORMAT, record_path
from stfbench.stats import Cell, Runs, paired_difference
from stfbench.studies import STUDIES
from stfbench.tables import TABLES, build, paper_notes, readme, render

REPO = Path(__file__).resolve().parents[1]
SCHEDULE = presets.PRESETS["cpu"].schedule()


def cm(correct: int, wrong: int, classes=(0, 8, 9)) -> ConfusionMatrix:
    """Per scan: ``correct`` points right and ``wrong`` points confused, for each class in ``classes``."""
    m = np.zeros((19, 19), np.int64)
    for c in classes:
        m[c, c] = correct
        m[c, (c + 1) % 19] = wrong
    return ConfusionMatrix(19, m)


def record(
    method: str, seed: int, scans: list[ConfusionMatrix], sets=None, schedule=None, weathers=None,
    in_domain: list[ConfusionMatrix] | None = None, clear: list[ConfusionMatrix] | None = None,
    source: str = "synthetic-kitti", preset: str = "cpu",
) -> dict:  # fmt: skip
    """A complete run record; ``in_domain`` and ``clear`` are the held-out source and clear-target scans
    (clear-target scan ``j`` is target scan ``j`` before the weather)."""
    cls = get_method(method)
    params = method_params(method, sets or {})
    weathers = weathers or ["snow", "rain"] * (len(scans) // 2) + ["snow"] * (len(scans) % 2)
    return {
        "format": FORMAT,
        "status": "complete",
        "config_hash": "x",
        "config": {
            "method": method,
            "variant": variant_name(cls, params),
            "seed": seed,
            "preset": preset,
            "source": source,
            "target": "synthetic-stf",
            "schedule": schedule or SCHEDULE,
            "data": {"source": source, "target": "b"},
            "backbone": "rangeunet",
        },  # fmt: skip
        "per_scan": [
            {"id": f"val/synth_0000_{k:05d}", "weather": w, "cm": sparse(c)}
            for k, (c, w) in enumerate(zip(scans, weathers, strict=True))
        ],
        "source_val": None
        if in_domain is None
        else {"per_scan": [{"id": f"08/{k:06d}", "weather": None, "cm": sparse(c)} for k, c in enumerate(in_domain)]},
        "clear_target": None
        if clear is None
        else {"per_scan": [{"id": f"08/{k:06d}", "weather": None, "cm": sparse(c)} for k, c in enumerate(clear)]},
        "metrics": {},  # recomputed from per_scan by the tables; kept for record readers
        "confusion": {},
        "environment": {"stfbench": "0.1.0", "threads": 1, "git_commit": "0" * 40},
        "checkpoint": None,
    }


def write(runs: Path, rec: dict) -> None:
    path = record_path(runs, rec["config"])
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rec))


def runs_of(label, recs) -> Runs:
    return Runs(label, recs[0]["config"]["variant"], {r["config"]["seed"]: r for r in recs})


def test_a_cell_is_the_mean_and_sample_sd_over_seeds():
    recs = [record("source_only", s, [cm(10 + 10 * s, 10)] * 4) for s in range(3)]
    cell = runs_of("a", recs).miou()
    values = [100 * float(mean_iou(cm(10 + 10 * s, 10).matrix * 4)) for s in range(3)]
    assert cell.values == pytest.approx(values) and cell.seeds == (0, 1, 2)
    assert cell.mean == pytest.approx(np.mean(values)) and cell.sd == pytest.approx(np.std(values, ddof=1))
    assert math.isnan(runs_of("b", recs[:1]).miou().sd)  # one seed: no spread, not zero


def test_identical_runs_differ_by_nothing():
    recs = [record("source_only", s, [cm(30, 10), cm(20, 5), cm(10, 1), cm(40, 2)]) for s in range(3)]
    d = paired_difference(runs_of("a", recs), runs_of("b", recs), reps=200)
    assert (d.mean, d.low, d.high, d.p_improvement) == (0.0, 0.0, 0.0, 0.0) and not d.significant


def test_a_method_better_on_every_scan_is_marked_and_a_noisy_one_is_not():
    rng = np.random.default_rng(0)
    base = [record("source_only", s, [cm(int(rng.integers(20, 40)), 10) for _ in range(8)]) for s in range(3)]
    better = [record("lga", r["config"]["seed"], [cm(int(v["cm"][0][2]) + 8, 10) for v in r["per_scan"]]) for r in base]
    noisy = [record("dropout", s, [cm(int(rng.integers(20, 40)), 10) for _ in range(8)]) for s in range(3)]
    up = paired_difference(runs_of("lga", better), runs_of("base", base), reps=500)
    assert up.mean > 0 and up.low > 0 and up.significant and up.p_improvement == 1.0
    flat = paired_difference(runs_of("noise", noisy), runs_of("base", base), reps=500)
    assert flat.low < 0 < flat.high and not flat.significant and 0 < flat.p_improvement < 1


def test_a_gain_on_one_seed_and_a_loss_on_another_is_not_significant_the_seeds_are_resampled():
    """Every scan agrees within a seed, so only drawing the seeds again shows that the two seeds disagree:
    a bootstrap over scans alone would give a zero-width interval and call -X/+X a difference."""
    base = [record("source_only", s, [cm(30, 10)] * 6) for s in range(2)]
    method = [record("lga", s, [cm(40 if s == 0 else 21, 10)] * 6) for s in range(2)]
    d = paired_difference(runs_of("lga", method), runs_of("base", base), reps=500)
    gains = [100 * float(mean_iou(cm(v, 10).matrix) - mean_iou(cm(30, 10).matrix)) for v in (40, 21)]
    assert gains[0] > 0 > gains[1] and d.mean == pytest.approx(np.mean(gains))
    assert d.low == pytest.approx(min(gains)) and d.high == pytest.approx(max(gains))  # the two seeds' own
    assert not d.significant and 0 < d.p_improvement < 1


def test_the_difference_is_recomputed_from_summed_matrices_never_a_mean_of_per_scan_mious():
    scans_a, scans_b = [cm(90, 10), cm(1, 9)], [cm(50, 50), cm(50, 50)]
    a, b = runs_of("a", [record("lga", 0, scans_a)]), runs_of("b", [record("source_only", 0, scans_b)])
    summed = 100 * float(
        mean_iou(sum(scans_a, ConfusionMatrix()).matrix) - mean_iou(sum(scans_b, ConfusionMatrix()).matrix)
    )
    per_scan = 100 * (np.mean([mean_iou(c.matrix) for c in scans_a]) - np.mean([mean_iou(c.matrix) for c in scans_b]))
    d = paired_difference(a, b, reps=50)
    assert d.mean == pytest.approx(summed) and abs(summed - per_scan) > 1
    # and in every draw: with both of a's scans drawn (half the draws) the summed difference is above 0,
    # the mean of per-scan mIoUs below it; a draw of one scan twice is far above or far below
    mixed = [cm(90, 10), cm(1, 80)]
    both = 100 * float(mean_iou(sum(mixed, ConfusionMatrix()).matrix) - mean_iou(cm(50, 50).matrix * 2))
    assert both > 0 > 100 * (np.mean([mean_iou(c.matrix) for c in mixed]) - mean_iou(cm(50, 50).matrix))
    d = paired_difference(runs_of("a", [record("lga", 0, mixed)]), runs_of("b", [record("source_only", 0,
                          [cm(50, 50)] * 2)]), reps=2000)  # fmt: skip
    assert d.p_improvement == pytest.approx(0.75, abs=0.04)  # per-scan means would give 0.25


def test_the_bootstrap_is_reproducible_and_refuses_unpaired_scans():
    base = [record("source_only", s, [cm(20 + s + k, 10) for k in range(6)]) for s in range(3)]
    other = [record("lga", s, [cm(22 + k, 10) for k in range(6)]) for s in range(3)]
    assert paired_difference(runs_of("a", other), runs_of("b", base)) == paired_difference(
        runs_of("a", other), runs_of("b", base)
    )
    moved = [record("lga", 0, [cm(22, 10)] * 5)]
    with pytest.raises(StfbenchError, match="different target scans"):
        paired_difference(runs_of("a", moved), runs_of("b", base))
    with pytest.raises(StfbenchError, match="share no seed"):
        paired_difference(runs_of("a", [record("lga", 9, [cm(1, 1)] * 6)]), runs_of("b", base))


def test_a_bootstrap_draw_with_an_undefined_statistic_counts_in_neither_the_interval_nor_p_improvement():
    from stfbench.metrics import iou_counts
    from stfbench.stats import bootstrap_counts

    rng = np.random.default_rng(1)
    base = np.stack([[cm(int(rng.integers(10, 40)), 10).matrix for _ in range(6)] for _ in range(3)])
    better = base + np.stack([[cm(5, 0).matrix] * 6] * 3)  # better on every scan
    groups = [[iou_counts(better), iou_counts(base)]]

    def undefined_for_some(m):  # the difference, undefined where the baseline's draw is below its median
        d, b = m[0][0] - m[0][1], m[0][1]
        return np.where(b < np.median(b), np.nan, d)

    d = bootstrap_counts(groups, undefined_for_some, "semantickitti", False, 400, 0, (0, 1, 2))
    assert d.p_improvement == 1.0 and 0 < d.low <= d.high  # the defined draws are all improvements
    nothing = bootstrap_counts(groups, lambda m: m[0][0] * np.nan, "semantickitti", False, 50, 0, (0, 1, 2))
    assert math.isnan(nothing.low) and math.isnan(nothing.p_improvement) and not nothing.significant


def _study_runs(tmp_path, study="compare", better=("lga",), seeds=range(3)) -> Path:
    """Records of every row; the methods in ``better`` gain 6, 4, 2 ... correct points per class and scan."""
    runs = tmp_path / "runs"
    for row in STUDIES[study].rows:
        for s in seeds:
            bonus = 6 - 2 * better.index(row.method) if row.method in better and not row.sets else 0
            write(runs, record(row.method, s, [cm(20 + bonus + k + s, 10) for k in range(6)], dict(row.sets)))
    return runs


def test_the_compare_table_keeps_published_rows_in_their_own_labelled_block(tmp_path):
    runs = _study_runs(tmp_path)
    (table,) = build("compare", runs, reps=200)
    assert [line.label for line in table.lines] == [r.label for r in STUDIES["compare"].rows]
    assert all(line.miou.n == 3 for line in table.lines) and table.seeds == (0, 1, 2)
    text = render([table], "markdown")
    measured, published = text.split("Reported by the paper, not measured here")
    assert not [r for r in measured.splitlines() if r.startswith("| Oracle")] and "Ours (lga)" in measured
    assert "Reference rows not run yet: Oracle" in measured and "| Oracle" in published
    lga = next(line for line in table.lines if line.label == "Ours (lga)")
    assert lga.diff.significant and "▲" in next(r for r in measured.splitlines() if r.startswith("| Ours (lga)"))
    assert "PolarMix: the per-class IoUs average 30.07, the paper states 26.6" in published


def test_a_rows_delta_covers_the_seeds_it_shares_with_the_baseline_and_the_table_says_which(tmp_path):
    """A study folder with an extra seed for one row and a row of other seeds only: each Δ pairs the seeds
    both rows have (never one row's seeds against the other's), and a note says which rows' cells and Δ
    cover different seeds; a row with no seed in common gets no Δ, and the table still stands."""
    import shutil

    runs = _study_runs(tmp_path)
    write(runs, record("dropout", 3, [cm(60, 10)] * 6))  # a seed the baseline lacks, far better than the rest
    polarmix = record_path(runs, record("polarmix", 0, [cm(1, 1)])["config"]).parent
    shutil.rmtree(polarmix)
    write(runs, record("polarmix", 5, [cm(30, 10)] * 6))
    (table,) = build("compare", runs, reps=100)
    by = {line.label: line for line in table.lines}
    assert by["Dropout"].miou.seeds == (0, 1, 2, 3) and by["Dropout"].diff.seeds == (0, 1, 2)
    assert by["Dropout"].diff.mean == pytest.approx(0.0)  # seeds 0-2 are Source-only's own scans exactly
    assert by["PolarMix"].diff is None
    text = render([table], "markdown")
    assert (
        "Each Δ pairs a row with Source-only over the seeds both have (Source-only's cells: seeds 0, 1, 2). "
        "Δ over 0, 1, 2, its cells over 0, 1, 2, 3: Dropout; none (no seed in common): PolarMix."
    ) in text


def test_the_papers_ordering_is_checked_across_a_row_not_run_and_names_it(tmp_path):
    import shutil

    runs = _study_runs(tmp_path, better=("lga", "dropout"))  # lga > dropout > source_only, both by margins
    shutil.rmtree(record_path(runs, record("lidarweather", 0, [cm(1, 1)])["config"]).parent)  # not run yet
    (table,) = build("compare", runs, reps=100)
    assert [(hi, lo) for hi, lo, _ in table.ordering] == [("Ours (lga)", "Dropout"), ("Dropout", "Source-only")]
    assert table.unordered == ["LiDARWeather"]
    assert ("The paper's ordering Ours (lga) > Dropout > Source-only; not checked (not run yet, or no seed shared): "
            "LiDARWeather: **reproduces** here") in render([table], "markdown")  # fmt: skip
    shutil.rmtree(record_path(runs, record("dropout", 0, [cm(1, 1)])["config"]).parent)
    write(runs, record("dropout", 5, [cm(30, 10)] * 6))  # a seed no other row has: nothing to pair it with
    (table,) = build("compare", runs, reps=100)
    assert [(hi, lo) for hi, lo, _ in table.ordering] == [("Ours (lga)", "Source-only")]
    assert table.unordered == ["LiDARWeather", "Dropout"]


def test_an_undefined_iou_is_a_dash_in_the_text_and_null_in_strict_json(tmp_path):
    """Under the mmdet3d protocol a class absent from the scans and never predicted has no IoU: the text
    formats show "-" (not "nan") and the JSON holds null (JSON has no NaN; strict parsers refuse it)."""
    (table,) = build("compare", _study_runs(tmp_path), protocol="mmdet3d", reps=50)
    assert not table.lines[0].cells["motorcycle"].defined  # the scans hold classes 0, 8 and 9 only
    row = next(r for r in render([table], "markdown").splitlines() if r.startswith("| Source-only"))
    assert "nan" not in row and row.split("|")[4].strip() == "-"  # | label | car | bicycle | motorcycle
    assert "nan" not in render([table], "latex").lower()

    def refuse(constant):
        raise ValueError(f"not JSON: {constant}")

    data = json.loads(render([table], "json"), parse_constant=refuse)
    assert data["tables"][0]["measured"][0]["cells"]["motorcycle"]["mean"] is None


def test_a_difference_over_one_seed_is_never_marked_its_interval_covers_only_the_scans():
    base = [record("source_only", 0, [cm(30, 10)] * 6)]
    better = [record("lga", 0, [cm(40, 10)] * 6)]
    d = paired_difference(runs_of("lga", better), runs_of("base", base), reps=200)
    assert d.low > 0 and not d.significant
    base.append(record("source_only", 1, [cm(30, 10)] * 6))
    better.append(record("lga", 1, [cm(40, 10)] * 6))
    assert paired_difference(runs_of("lga", better), runs_of("base", base), reps=200).significant


def test_a_table_without_the_papers_file_says_so_instead_of_dropping_its_rows_silently(tmp_path, monkeypatch):
    import importlib

    module = importlib.import_module("stfbench.tables.build")  # the module, not the function it exports
    monkeypatch.setattr(module, "PAPER_DIR", tmp_path / "nowhere")  # a damaged install
    (table,) = build("compare", _study_runs(tmp_path), reps=50)
    text = render([table], "markdown")
    assert table.paper is None and "Reported by the paper" not in text
    assert f"The paper's rows are not shown: {tmp_path / 'nowhere' / 'table1'}.json was not found" in text


def _referenced_runs(tmp_path, target_gain=None, source_gain=None) -> Path:
    """Records of every compare row with in-domain and clear-target scans, and the Oracle's. Each method in
    ``target_gain`` (``source_gain``) gains that many correct points per class on every target
    (in-domain) scan; the clear target of a street is its target scan plus 10 correct points."""
    target_gain, source_gain, runs = target_gain or {}, source_gain or {}, tmp_path / "runs"
    for row in (*STUDIES["compare"].rows, *STUDIES["compare"].references):
        for s in range(3):
            t, g = target_gain.get(row.method, 0) if not row.source else 30, source_gain.get(row.method, 0)
            target = [cm(20 + t + k + s, 10) for k in range(6)]
            in_domain, clear = [cm(40 + g + k, 10) for k in range(4)], [cm(30 + t + k + s, 10) for k in range(6)]
            source = row.source or "synthetic-kitti"
            write(runs, record(row.method, s, target, in_domain=in_domain, clear=clear, source=source))
    return runs


def test_reference_rows_stand_apart_from_the_methods_and_are_never_a_baseline(tmp_path):
    (table,) = build("compare", _referenced_runs(tmp_path), reps=100)
    labels = [line.label for line in table.references]
    assert labels == ["In-domain: Source-only on the held-out source scans (clear)",
                      "Clear target: Source-only on the same STF-like streets before the weather",
                      "Oracle (STF-like train split, labelled)"]  # fmt: skip
    assert all(line.diff is None for line in table.references) and "Oracle" not in [ln.label for ln in table.lines]
    base = next(line for line in table.lines if line.label == "Source-only")
    in_domain, clear, oracle = (line.miou.mean for line in table.references)
    assert in_domain > clear > base.miou.mean and oracle > base.miou.mean
    text = render([table], "markdown")
    main, rest = text.split("Reference rows, not source-only comparisons")
    assert "| Oracle" not in main and "| Oracle" in rest.split("Reported by the paper")[0]
    assert {"reference", "resilience"} <= {row.split(",")[1] for row in render([table], "csv").splitlines()}
    assert [r["label"] for r in json.loads(render([table], "json"))["tables"][0]["reference"]] == labels


def test_the_classes_the_baseline_learned_in_domain_are_counted_seed_by_seed(tmp_path):
    """Issue #12's floor (every class above 0 IoU in-domain, 16 or more above 1 %) is read per seed, under
    the table: seed 1 never predicts class 9 right, seed 2 gets 1 of its 301 points (0.33 % IoU)."""
    runs = tmp_path / "runs"
    in_domain = {0: [cm(40, 10)], 1: [cm(40, 10, (0, 8))], 2: [cm(40, 10, (0, 8)) + cm(1, 300, (9,))]}
    for s, scans in in_domain.items():
        write(runs, record("source_only", s, [cm(20, 10)] * 2, in_domain=scans))
    (table,) = build("compare", runs, reps=20)
    note = "Classes Source-only learned in-domain (of 19; seeds 0, 1, 2): above 0 IoU 3, 2, 3; above 1 % 3, 2, 2."
    assert note in table.notes and note in render([table], "markdown")


def test_resilience_tells_learning_the_source_faster_from_resisting_the_weather(tmp_path):
    runs = _referenced_runs(tmp_path, target_gain={"lga": 6, "dropout": 6}, source_gain={"dropout": 60})
    (table,) = build("compare", runs, reps=300)
    res = {r.label: r for r in table.resilience}
    base, lga, dropout = res["Source-only"], res["Ours (lga)"], res["Dropout"]
    assert base.diff_in_domain is None and base.vs_in_domain.values == pytest.approx(
        np.array(base.target.values) / np.array(base.in_domain.values))  # per seed, not a ratio of means  # fmt: skip
    assert base.vs_clear.values == pytest.approx(np.array(base.target.values) / np.array(base.clear.values))
    # lga gains on the target only: its ratio rises, its interval above zero
    assert lga.diff_in_domain.low > 0 and lga.vs_in_domain.mean > base.vs_in_domain.mean
    # dropout gains as much on the target but far more in-domain: a better source learner, less resilient
    assert dropout.target.mean == pytest.approx(lga.target.mean) and dropout.diff_in_domain.high < 0
    assert dropout.diff_clear.mean == pytest.approx(lga.diff_clear.mean)  # the clear target tells them apart not
    assert "target / in-domain" in render([table], "markdown")


def test_the_clear_target_ratio_draws_each_street_once_for_both_parts():
    """Target scan j is clear-target scan j after the weather: a bootstrap draw of streets counts a street
    in both terms of target / clear target. Two methods the weather costs nothing on any street keep a
    ratio of exactly 1 in every draw, however much the streets differ, so their difference is 0 with no
    spread; drawn apart, the streets' spread would have widened the interval."""
    from stfbench.stats import paired_resilience_difference

    def runs(label, method, correct):
        scans = [cm(c, 10) for c in correct]  # streets from easy to hard
        return runs_of(label, [record(method, s, scans, clear=scans, in_domain=[cm(50, 5)] * 2) for s in range(3)])

    lga, base = runs("lga", "lga", [60, 40, 20, 5, 2, 1]), runs("base", "source_only", [30, 25, 8, 3, 2, 1])
    d = paired_resilience_difference(lga, base, "clear_target", reps=300)
    assert (d.mean, d.low, d.high) == (0.0, 0.0, 0.0)
    in_domain = paired_resilience_difference(lga, base, "in_domain", reps=300)
    assert in_domain.high > in_domain.low  # target and held-out source scans: different scans, drawn apart


def test_each_weathers_drop_is_measured_from_the_clear_target_over_the_same_streets(tmp_path):
    from stfbench.stats import weather_drop

    snow, rain = cm(20, 30), cm(40, 10)
    clear = [cm(40, 10)] * 4  # rain took nothing from these streets, snow a lot
    runs = runs_of("a", [record("source_only", s, [snow, rain] * 2, weathers=["snow", "rain"] * 2, clear=clear)
                         for s in range(2)])  # fmt: skip
    rain_drop, rain_interval = weather_drop(runs, "rain", reps=100)
    assert rain_drop.values == (0.0, 0.0) and (rain_interval.low, rain_interval.high) == (0.0, 0.0)
    snow_drop, snow_interval = weather_drop(runs, "snow", reps=100)
    expected = 100 * float(mean_iou(snow.matrix * 2, subset=True) - mean_iou(clear[0].matrix * 2, subset=True))
    assert snow_drop.mean == pytest.approx(expected) and expected < -5 and snow_interval.high < 0
    streets = runs_of("b", [record("source_only", 0, [snow, rain] * 2, weathers=["snow", "rain"] * 2,
                                   clear=[cm(30, 20), cm(40, 10)] * 2)])  # fmt: skip
    assert weather_drop(streets, "rain")[0].values == (0.0,)  # rain's streets 1 and 3, not the first two scans
    no_clear = runs_of("c", [record("source_only", 0, [snow, rain])])
    assert weather_drop(no_clear, "snow") == (Cell((), ()), None)  # a record without a clear target: nothing
    streets = [cm(60, 10), cm(5, 40), cm(30, 20), cm(2, 50)]  # easy and hard streets the rain left as they were
    unharmed = runs_of("d", [record("source_only", s, streets, weathers=["rain"] * 4, clear=streets) for s in range(2)])
    drop, interval = weather_drop(unharmed, "rain", reps=200)  # a drawn street counts in both terms: 0 in every draw
    assert drop.values == (0.0, 0.0) and (interval.low, interval.high) == (0.0, 0.0)


def test_the_weather_table_shows_each_weathers_drop(tmp_path):
    (table,) = build("weather", _referenced_runs(tmp_path), reps=100)
    assert [line.label for line in table.drops] == [line.label for line in table.lines]
    assert all(line.cells[w].mean < 0 for line in table.drops for w in ("snow", "rain", "all"))  # clear: +10
    assert not any(line.cells["dense_fog"].n for line in table.drops)  # no dense-fog scan: no number
    assert [line.label for line in table.references] == ["Oracle (STF-like train split, labelled)"]
    assert "drop from the clear target" in render([table], "markdown")
    drop = json.loads(render([table], "json"))["tables"][0]["weather_drops"][0]["intervals"]["snow"]
    assert drop["ci95"][1] < 0 and "p_improvement" not in drop  # a change the weather makes, not a method's gain


def _plain_ce_runs(runs: Path, snow_gain: dict[str, int]) -> Path:
    """Records of the plain-CE companion of Table I (its own preset folder, ``cpu+plain-ce``): each method in
    ``snow_gain`` gains that many correct points per class on the snow scans."""
    plain, weathers = presets.get_preset("cpu+plain-ce"), ["snow", "rain"] * 3
    for row in STUDIES["plain_ce"].rows:
        for s in range(3):
            scans = [cm(20 + s + (snow_gain.get(row.method, 0) if w == "snow" else 0), 10) for w in weathers]
            write(runs, record(row.method, s, scans, weathers=weathers, schedule=plain.schedule(), preset=plain.name))
    return runs


def test_the_plain_cross_entropy_table_judges_the_papers_ordering_of_the_rows_it_has(tmp_path):
    runs = _plain_ce_runs(_study_runs(tmp_path), {"lga": 8, "lidarweather": 4})
    _, plain = build("compare", runs, reps=200)
    assert [(hi, lo) for hi, lo, _ in plain.ordering] == [
        ("Ours (lga)", "LiDARWeather"),
        ("LiDARWeather", "Source-only"),
    ]
    assert plain.unordered == [] and all(d.low > 0 for _, _, d in plain.ordering)  # Dropout is not one of its rows


def test_the_weather_table_shows_the_plain_cross_entropy_rows_by_weather_once_they_are_run(tmp_path):
    """The plain-CE companion of Table I gets its own weather table and figure beside Table I's; before its
    runs exist the weather table is Table I's alone."""
    runs = _study_runs(tmp_path)
    assert [t.name for t in build("weather", runs, reps=50)] == ["weather"]
    table, companion = build("weather", _plain_ce_runs(runs, {"lidarweather": 8}), reps=200)
    assert (table.name, companion.name) == ("weather", "weather_plain_ce") and table.preset == "cpu"
    assert [line.label for line in companion.lines] == [r.label for r in STUDIES["plain_ce"].rows]
    assert companion.preset == "cpu+plain-ce" and companion.title.endswith("plain cross-entropy")
    lidarweather = next(line for line in companion.lines if line.label == "LiDARWeather").marks
    assert lidarweather["snow"].low > 0 and lidarweather["rain"].mean == 0  # its gain, where it is, vs Source-only
    figures = tmp_path / "figures"
    assert main(["table", "weather", "--runs", str(runs), "--figures", str(figures)]) == 0
    assert {p.name for p in figures.glob("*.png")} == {"weather_miou.png", "weather_plain_ce_miou.png"}


def test_the_bridge_check_shows_where_unimixs_gain_needs_a_weather_in_its_bridge(tmp_path):
    """Every row averages the study's three seeds, although Source-only and UniMix have five (Table I's);
    the row without snow in its bridge falls against UniMix on the snow scans alone."""
    runs = tmp_path / "runs"
    weathers = ["snow", "rain"] * 4
    for row in STUDIES["bridge"].rows:
        for s in range(5 if not row.sets else 3):
            gain = {"source_only": {"snow": 0, "rain": 0}}.get(row.method, {"snow": 8, "rain": 8})
            if row.sets.get("without") == "snow":
                gain["snow"] = 0
            scans = [cm(20 + gain[w] + k + s, 10) for k, w in enumerate(weathers)]
            write(runs, record(row.method, s, scans, dict(row.sets), weathers=weathers))
    (table,) = build("bridge", runs, reps=300)
    assert table.baseline == "UniMix" and all(line.miou.seeds == (0, 1, 2) for line in table.lines)
    by = {line.label: line for line in table.lines}
    no_snow = by["UniMix (bridge without snow)"].marks
    assert no_snow["snow"].high < 0 and no_snow["rain"].mean == 0  # the gain it needs snow for, and no other
    assert by["UniMix (bridge without rain)"].marks["rain"].mean == 0
    assert by["Source-only"].marks["snow"].high < 0 and by["Source-only"].marks["rain"].high < 0
    assert "Δ mIoU vs UniMix" in render([table], "markdown")


def test_the_papers_ordering_is_judged_by_adjacent_paired_differences(tmp_path):
    from stfbench.tables import ordering_text, ordering_verdict

    (reproduced,) = build("compare", _study_runs(tmp_path / "a", better=("lga", "lidarweather", "dropout")), reps=200)
    assert [(hi, lo) for hi, lo, _ in reproduced.ordering] == [
        ("Ours (lga)", "LiDARWeather"), ("LiDARWeather", "Dropout"), ("Dropout", "Source-only")]  # fmt: skip
    assert ordering_verdict(reproduced) == "reproduces"
    assert "Ours (lga) > LiDARWeather > Dropout > Source-only: **reproduces**" in ordering_text(reproduced)
    (reversed_,) = build("compare", _study_runs(tmp_path / "b", better=("dropout", "lidarweather")), reps=200)
    assert ordering_verdict(reversed_) == "does not reproduce"
    (flat,) = build("compare", _study_runs(tmp_path / "c", better=("lga",)), reps=200)
    flat.ordering[1:] = [(hi, lo, replace(d, mean=0.1, low=-0.5)) for hi, lo, d in flat.ordering[1:]]
    assert ordering_verdict(flat) == "same order, not resolved"


def test_paper_notes_flag_only_rows_that_do_not_average_to_their_miou():
    paper = json.loads((REPO / "src/stfbench/tables/paper/table1.json").read_text())
    flagged = {n.split(":")[0] for n in paper_notes(paper)}
    assert "Ours" not in flagged and "PolarMix" in flagged and "Source-only" in flagged
    assert (
        paper_notes(json.loads((REPO / "src/stfbench/tables/paper/table2.json").read_text())) == []
    )  # six classes only
    t4 = json.loads((REPO / "src/stfbench/tables/paper/table4.json").read_text())
    assert (len(paper_notes(paper)), len(paper_notes(t4))) == (9, 5)  # as the README says


def test_the_published_tables_hold_what_the_paper_prints():
    t1 = json.loads((REPO / "src/stfbench/tables/paper/table1.json").read_text())
    ours = next(r for r in t1["rows"] if r["label"] == "Ours")
    assert ours["miou"] == 39.2 and ours["iou"]["car"] == 85.0 and ours["iou"]["traffic-sign"] == 40.7
    t3 = json.loads((REPO / "src/stfbench/tables/paper/table3.json").read_text())
    assert [r["label"] for r in t3["rows"]] == [r.label for r in STUDIES["components"].rows if r.paper]
    t4 = json.loads((REPO / "src/stfbench/tables/paper/table4.json").read_text())
    assert next(r for r in t4["rows"] if r["label"] == "UniMix")["miou"] == 23.4


def test_latex_bolds_the_best_and_underlines_the_second(tmp_path):
    runs = _study_runs(tmp_path)
    tex = render(build("compare", runs, reps=50), "latex")
    lga = next(r for r in tex.splitlines() if r.startswith("Ours (lga)"))
    assert r"\textbf{" in lga.split("&")[-2] and r"\toprule" in tex and r"\bottomrule" in tex
    assert r"\underline{" in next(r for r in tex.splitlines() if r.startswith("Source-only")).split("&")[-2]


def test_csv_and_json_keep_every_seed(tmp_path):
    runs = _study_runs(tmp_path)
    tables = build("weather", runs, reps=50)
    rows = [r.split(",") for r in render(tables, "csv").splitlines()]
    lga_all = next(r for r in rows if r[2] == "Ours (lga)" and r[4] == "all")
    assert len(lga_all[8].split(";")) == 3 and lga_all[9] == "0;1;2" and float(lga_all[10]) > 0
    data = json.loads(render(tables, "json"))
    cell = data["tables"][0]["measured"][0]["cells"]["snow"]
    assert cell["n"] == 3 and len(cell["values"]) == 3 and data["tables"][0]["reported_by_paper"] is None


def test_a_table_over_records_of_different_schedules_is_refused(tmp_path):
    runs = _study_runs(tmp_path, seeds=[0])
    odd = dict(SCHEDULE, iterations=7)
    write(runs, record("dropout", 1, [cm(20, 10)] * 6, schedule=odd))
    with pytest.raises(StfbenchError, match="dropout seed 1"):
        build("compare", runs)


def test_rows_not_run_yet_are_listed_not_invented(tmp_path):
    runs = tmp_path / "runs"
    for s in range(2):
        write(runs, record("source_only", s, [cm(20, 10)] * 4))
    (table,) = build("compare", runs, reps=20)
    assert [line.label for line in table.lines] == ["Source-only"] and "Ours (lga)" in table.missing
    assert "Not run yet: Dropout" in render([table], "markdown")
    (table,) = build("bridge", runs, reps=20)  # its baseline (UniMix) not run yet: no row is called the baseline
    assert "UniMix" in table.missing and "baseline" not in render([table], "markdown").split("\n", 3)[-1]


def test_records_of_different_environments_are_stated_under_the_table(tmp_path):
    runs = tmp_path / "runs"
    for s in range(3):
        rec = record("source_only", s, [cm(20, 10)] * 4)
        rec["environment"] = {**rec["environment"], "threads": 2 if s == 2 else 1, "git_commit": f"{s % 2}" * 40,
                              "cpu_capability": "AVX512" if s else "AVX2",
                              "numpy_simd": "X86_V2+X86_V3+X86_V4" if s else "X86_V2+X86_V3"}  # fmt: skip
        write(runs, rec)
    (table,) = build("compare", runs, reps=20)
    (note,) = [n for n in table.notes if n.startswith("Records made in different environments")]
    assert "git_commit 0000000 (2 runs), 1111111 (1 runs)" in note and "threads 1 (2 runs), 2 (1 runs)" in note
    assert "cpu_capability AVX2 (1 runs), AVX512 (2 runs)" in note  # a study that moved between machines
    assert "numpy_simd X86_V2+X86_V3 (1 runs), X86_V2+X86_V3+X86_V4 (2 runs)" in note
    assert "stfbench" not in note  # the same everywhere: not mentioned
    for fmt in ("markdown", "latex", "json"):
        assert "Records made in different environments" in render([table], fmt)


def test_the_cost_of_a_tables_runs_is_stated_under_it_resumed_runs_at_their_own_rate(tmp_path):
    runs = tmp_path / "runs"
    for seed, (train_s, resumed_at) in enumerate([(600.0, None), (60.0, 900), (900.0, None)]):
        rec = record("source_only", seed, [cm(20, 10)])
        rec["timing"] = {"data_s": 1.0, "train_s": train_s, "eval_s": 29.0}
        rec["training"] = {"iterations": 1000, "resumed_at": resumed_at}
        write(runs, rec)
    write(runs, record("source_only", 3, [cm(20, 10)]))  # a record that says nothing of its time
    for seed, timing in ((4, {"train_s": 5.0, "data_s": None}), (5, {"train_s": "5"}), (6, {"train_s": True})):
        write(runs, {**record("source_only", seed, [cm(20, 10)]), "timing": timing})  # nor these, readably
    (table,) = build("compare", runs, reps=10)
    # 630 s, 30 + 60 * 1000 / 100 = 630 s, 930 s: 2190 s in all, median 10.5 min, longest 15.5 min
    assert ("Cost by the records' clocks: 3 runs, 0.6 h in all (one CPU thread each; median 10.5 min a run, "
            "longest 15.5); 1 resumed from a checkpoint that kept no time, counted at their own rate over the whole "
            "schedule; 4 whose records cannot say are left out.") in table.notes  # fmt: skip
    for seed, (train_s, cpu) in ((0, (600.0, 300.0)), (2, (900.0, 900.0))):  # newer records keep CPU seconds too
        rec = record("source_only", seed, [cm(20, 10)])
        rec["timing"] = {"data_s": 1.0, "train_s": train_s, "eval_s": 29.0, "train_cpu_s": cpu}
        rec["training"] = {"iterations": 1000, "resumed_at": None}
        write(runs, rec)
    (table,) = build("compare", runs, reps=10)
    # (300 + 900) / (600 + 900): seed 0 shared its core half the time, seed 2 had it: 80 % of one
    (cost,) = [n for n in table.notes if n.startswith("Cost by")]
    assert cost.endswith("; training had 80 % of a core (CPU over wall seconds of the 2 runs that recorded it).")
    rec["config"]["threads"] = 2  # two threads can spend twice their wall seconds: no share is said
    write(runs, rec)
    (table,) = build("compare", runs, reps=10)
    assert not any("of a core" in n for n in table.notes)


def test_table_cli_errors_name_the_folder(tmp_path, capsys):
    assert main(["table", "compare", "--runs", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert "no complete records for study compare" in err and str(tmp_path / "none") in err


def test_the_readme_gets_the_measured_table_between_its_markers_and_nothing_else_changes(tmp_path, capsys):
    runs, path = _study_runs(tmp_path), tmp_path / "README.md"
    before, after = "# Results\n\nprose before\n\n", "\nprose after, quoting +1.00 [+0.50, +1.50]\n"
    path.write_text(before + readme.begin("compare") + "\nstale table\n" + readme.end("compare") + "\n" + after)
    argv = ["table", "compare", "--runs", str(runs), "--preset", "cpu", "--readme", str(path)]
    assert main(argv) == 0 and f"wrote {path}" in capsys.readouterr().out
    text = path.read_text()
    assert text.startswith(before + readme.begin("compare") + "\n")
    assert text.endswith(readme.end("compare") + "\n" + after)
    held = readme.block(text, "compare")
    assert held.strip() == render(build("compare", runs), "markdown", reported=False).strip()
    assert "stale table" not in text and "| Ours (lga)" in held and "Reported by the paper" not in held
    assert main(argv) == 0 and path.read_text() == text and "unchanged" in capsys.readouterr().out
    figures = tmp_path / "figures"
    assert main(["table", "weather", "--runs", str(runs), "--figures", str(figures)]) == 0  # as `study` draws them
    assert (figures / "weather_miou.png").read_bytes()[:4] == b"\x89PNG" and "| method" not in capsys.readouterr().out


def test_a_readme_block_is_found_only_on_its_own_lines_and_keeps_the_files_line_endings():
    b, e = readme.begin("weather"), readme.end("weather")
    crlf = f"a\r\n{b}\r\nold\r\n{e}  \r\nz\r\n"
    assert readme.replace(crlf, "weather", "| t |\n| 1 |\n") == f"a\r\n{b}\r\n\r\n| t |\r\n| 1 |\r\n\r\n{e}  \r\nz\r\n"
    with pytest.raises(StfbenchError, match="found 0 and 1"):  # a marker quoted inside prose is not a marker
        readme.block(f"see {b} here\n{e}\n", "weather")
    with pytest.raises(StfbenchError, match="the end line comes first"):
        readme.block(f"{e}\n{b}\n", "weather")
    assert readme.block(f"{b}\n{e}\n", "weather") == ""  # an empty block is a block


def test_every_study_row_is_a_distinct_run_and_compare_covers_every_method():
    for study in STUDIES.values():
        variants = [variant_name(get_method(r.method), method_params(r.method, dict(r.sets))) for r in study.rows]
        assert len(set(variants)) == len(variants), study.name
        assert study.baseline in [r.label for r in study.rows]
    assert {r.method for r in STUDIES["compare"].rows} == set(METHODS)
    assert sum(r.method == "lga" and r.paper is not None for r in STUDIES["components"].rows) == 7
    assert set(TABLES) == {"compare", "weather", "ablation", "synlidar", "bridge"}


def test_the_noxfile_method_session_runs_the_named_method_and_asks_stfbench_for_the_list(monkeypatch, tmp_path):
    """The noxfile never lists methods itself: ``nox -s method -- NAME`` passes NAME to ``stfbench run``
    (whose registry checks it) and ``nox -s method`` alone prints ``stfbench methods``."""
    import runpy
    import sys
    import types

    fake = types.ModuleType("nox")
    fake.options = types.SimpleNamespace()
    fake.session = lambda *a, **k: lambda fn: fn
    fake.Session = object
    monkeypatch.setitem(sys.modules, "nox", fake)
    scope = runpy.run_path(str(REPO / "noxfile.py"))
    calls = []
    monkeypatch.setitem(scope["method"].__globals__, "run", lambda session, *args: calls.append(args))

    class Session:
        def __init__(self, posargs):
            self.posargs = posargs

        def error(self, message):
            raise SystemExit(message)

    scope["method"](Session(["lga", "--threads", "2"]))
    assert calls == [("stfbench", "run", "--method", "lga", "--seeds", "0", "1", "2", "--preset", "quick",
                      "--jobs", "2", "--threads", "2")]  # fmt: skip
    calls.clear()
    with pytest.raises(SystemExit, match="name a method"):
        scope["method"](Session([]))
    assert calls == [("stfbench", "methods")]
    calls.clear()
    scope["robustness"](Session(["--preset", "quick"]))  # issue #16's session: evaluation and table, no training
    assert calls == [("stfbench", "robustness", "--preset", "quick")]
    table = ("--out", "results/tables/cpu", "--figures", "results/figures/cpu", "--readme", "README.md")
    for robustness in (False, True):  # `nox -s results`: every committed table, robustness once it has records
        calls.clear()
        root = tmp_path / str(robustness)
        (root / "results" / ("robustness" if robustness else "runs")).mkdir(parents=True)
        monkeypatch.setitem(scope["results"].__globals__, "ROOT", root)
        scope["results"](Session([]))
        names = ["compare", "weather", "ablation", "synlidar", "bridge"] + ["robustness"] * robustness
        assert calls == [("stfbench", "table", name, *table) for name in names]


def test_regress_reproduces_exactly_and_names_the_method_and_metric_that_moved(tmp_path, monkeypatch):
    monkeypatch.setitem(presets.PRESETS, "tiny", TINY)
    monkeypatch.setenv("STFBENCH_CACHE", str(tmp_path / "cache"))
    monkeypatch.chdir(tmp_path)
    records = tmp_path / "regress"
    (path,) = regress.update(records, preset="tiny", names=["source_only"])
    outcomes = regress.check(records)
    mine = [o for o in outcomes if o.variant == "source_only"]
    assert len(mine) == 1 and mine[0].ok and mine[0].exact
    missing = {o.variant for o in outcomes if not o.ok}
    assert missing == set(METHODS) - {"source_only"}  # every registered method must have a record
    rec = json.loads(path.read_text())
    rec["metrics"]["semantickitti"]["all"]["miou"] += 0.001
    path.write_text(json.dumps(rec))
    (moved,) = [o for o in regress.check(records) if o.variant == "source_only"]
    assert any(p.startswith("semantickitti all mIoU") for p in moved.problems)


def test_regress_compare_allows_a_tolerance_only_off_platform():
    old = {"config_hash": "h", "metrics": {"semantickitti": {"all": {"miou": 0.100, "iou": {"car": 0.1}}}},
           "confusion": {}, "per_scan": [], "source_val": None, "training": {"curve": []}}  # fmt: skip
    new = json.loads(json.dumps(old))
    new["metrics"]["semantickitti"]["all"]["miou"] = 0.105
    assert regress.compare(old, new, exact=False) == []
    assert regress.compare(old, new, exact=True) == ["semantickitti all mIoU 10.0000 -> 10.5000"]
    new["metrics"]["semantickitti"]["all"]["miou"] = 0.2
    assert regress.compare(old, new, exact=False)


def test_the_committed_regression_records_cover_every_method():
    found = {json.loads(p.read_text())["config"]["method"] for p in (REPO / "results/regress").rglob("seed*.json")}
    assert found == set(METHODS)


def test_study_runs_what_is_missing_then_writes_tables_and_figures(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(presets.PRESETS, "tiny", TINY)
    monkeypatch.setenv("STFBENCH_CACHE", str(tmp_path / "cache"))
    monkeypatch.chdir(tmp_path)
    args = ["study", "compare", "--preset", "tiny", "--seeds", "0", "--jobs", "1", "--runs", "runs",
            "--checkpoints", "ck"]  # fmt: skip
    assert main([*args, "--robustness", "rob"]) == 0  # each Table I run scored on the corruptions as it ends
    out = capsys.readouterr().out
    scored = sorted(p.parent.name for p in (tmp_path / "rob/synthetic-kitti-c/tiny").glob("*/seed0.json"))
    assert scored == sorted(METHODS) and out.count("robustness: wrote ") == len(METHODS)  # not the Oracle, plain CE
    table_only = ["robustness", "--preset", "tiny", "--seeds", "0", "--runs", "runs", "--out", "rob", "--no-figures",
                  "--checkpoints", "ck"]  # fmt: skip
    assert main(table_only) == 0
    assert f"{len(METHODS)} evaluated before, 0 to evaluate" in capsys.readouterr().out
    assert "| Ours (lga)" in out and "mIoU by weather" in out and "Reported by the paper" not in out
    for ext in ("md", "tex", "csv", "json"):
        assert (tmp_path / f"results/tables/tiny/compare.{ext}").stat().st_size > 0
        assert (tmp_path / f"results/tables/tiny/weather.{ext}").stat().st_size > 0
    assert (tmp_path / "results/figures/tiny/compare_classes.png").stat().st_size > 0
    assert "Reported by the paper" in (tmp_path / "results/tables/tiny/compare.md").read_text()
    oracle = tmp_path / "runs/synthetic-stf-to-synthetic-stf/tiny/source_only"  # the reference row's runs
    assert sorted(p.name for p in oracle.glob("seed*.json")) == ["seed0.json"]
    assert (tmp_path / "runs/synthetic-kitti-to-synthetic-stf/tiny+plain-ce/lga/seed0.json").is_file()
    assert (
        "Table I rows under the papers' plain cross-entropy"
        in (tmp_path / "results/tables/tiny/compare.md").read_text()
    )
    assert main([*args, "--robustness", "rob"]) == 0  # the second time every record is reused, none scored again
    runs = sum(len(STUDIES[s].rows) + len(STUDIES[s].references) for s in ("compare", "plain_ce"))
    out = capsys.readouterr().out
    assert out.count("reused ") == runs and "robustness: " not in out
    assert main(["study", "ablation", "--preset", "tiny", "--runs", "runs", "--robustness", "rob"]) == 2
    assert "--robustness scores Table I's runs: study ablation has none" in capsys.readouterr().err


def test_a_shift_passes_over_a_class_that_a_protocol_leaves_out_of_some_seed():
    """Under mmdet3d a class neither true nor predicted in a seed has no IoU there: its change over the
    seeds is undefined, so it is never the class a shift names, however far it moved in the other seed."""
    from stfbench.tables.build import shifts

    def scan(bicycles_found=0, bicycles_missed=0, cars_as_road=0) -> ConfusionMatrix:
        m = np.zeros((19, 19), np.int64)
        m[0, 0], m[0, 8], m[8, 8] = 20 - cars_as_road, cars_as_road, 200
        m[1, 1], m[1, 8] = bicycles_found, bicycles_missed
        return ConfusionMatrix(19, m)

    base = runs_of("Source-only", [record("source_only", s, [scan(bicycles_found=30)] * 4) for s in range(2)])
    missed = [scan(bicycles_missed=30, cars_as_road=5), scan(cars_as_road=5)]  # seed 1's scans hold no bicycle
    other = runs_of("Dropout", [record("dropout", s, [missed[s]] * 4) for s in range(2)])
    (x,) = shifts([base, other], base, "mmdet3d")  # bicycle: 100 -> 0 in seed 0, no IoU in seed 1
    assert x.cls == "car" and x.row["iou"].mean - x.base["iou"].mean == pytest.approx(-25)  # car: 100 -> 75
    (y,) = shifts([base, other], base, "semantickitti")  # there the absent class scores 0: bicycle moved most
    assert y.cls == "bicycle" and y.row["iou"].values == (0, 0)


def test_the_analysis_layer_imports_without_torch():
    """Tables, statistics, records and studies are read on machines without the training stack."""
    import subprocess
    import sys

    code = (
        "import sys, stfbench.tables, stfbench.tables.robustness, stfbench.stats, stfbench.records, stfbench.studies\n"
        "print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_a_shift_names_the_class_that_moved_most_and_whether_false_positives_or_misses_moved_it(tmp_path):
    from stfbench.tables.build import shifts

    def scan(car_hits=20, road_as_car=10, car_as_road=0) -> ConfusionMatrix:
        m = np.zeros((19, 19), np.int64)
        m[0, 0], m[8, 0], m[0, 8], m[8, 8], m[9, 9] = car_hits, road_as_car, car_as_road, 200, 50
        return ConfusionMatrix(19, m)

    made = {"source_only": {}, "polarmix": {"road_as_car": 70}, "dropout": {"car_hits": 8, "car_as_road": 12}}
    recs = {m: [record(m, s, [scan(**kw)] * 4) for s in range(2)] for m, kw in made.items()}
    labels = {"source_only": "Source-only", "polarmix": "PolarMix", "dropout": "Dropout"}
    base, pasted, missed = (runs_of(labels[m], recs[m]) for m in made)
    got = {x.label: x for x in shifts([base, pasted, missed], base, "semantickitti")}
    assert set(got) == {"PolarMix", "Dropout"} and {x.cls for x in got.values()} == {"car"}  # road moved less
    fp, fn = got["PolarMix"], got["Dropout"]  # road labelled car: false positives; cars labelled road: misses
    assert (fp.row["iou"].mean, fp.base["iou"].mean) == pytest.approx((100 * 20 / 90, 100 * 20 / 30))
    assert fp.row["recall"].mean == fp.base["recall"].mean == 100
    assert fp.row["precision"].mean == pytest.approx(100 * 20 / 90)
    assert (fp.row["labelled"].mean, fp.base["labelled"].mean) == pytest.approx((90 / 20, 30 / 20))
    assert (fn.row["recall"].mean, fn.row["precision"].mean) == pytest.approx((100 * 8 / 20, 100 * 8 / 18))
    assert fn.row["iou"].seeds == (0, 1) and shifts([base], base, "semantickitti") == []  # none for the baseline
    for rec in (r for rs in recs.values() for r in rs):
        write(tmp_path / "runs", rec)
    (table,) = build("compare", tmp_path / "runs", reps=50)
    block = render([table], "markdown").split("Where each row's target IoU moved most")[1]
    row = next(r for r in block.splitlines() if r.startswith("| PolarMix"))
    assert [c.strip() for c in row.split("|")[1:-1]] == [
        "PolarMix", "car", "22.2 (66.7)", "-44.4", "22.2 (66.7)", "100.0 (100.0)", "4.50 (1.50)"]  # fmt: skip
    assert [x["class"] for x in json.loads(render([table], "json"))["tables"][0]["shifts"]] == ["car", "car"]


def test_the_point_drop_block_shows_the_share_each_dropping_rows_records_logged(tmp_path):
    """Issue #12 item 6: what a drop removed is read from the ``drop_share`` each record logged per step."""
    from stfbench.records import step_statistics

    shares = {0: [0.0, 0.02, 0.04, 0.0], 1: [0.01, 0.01, 0.03, 0.03]}  # per step, of the scan's points
    for seed, values in shares.items():
        write(tmp_path / "runs", record("source_only", seed, [cm(20, 10)] * 4))
        dropping = record("lidarweather", seed, [cm(20, 10)] * 4)
        dropping["training"] = {"stats": step_statistics({"drop_share": values})}
        write(tmp_path / "runs", dropping)
    (table,) = build("compare", tmp_path / "runs", reps=50)
    (drop,) = table.point_drops  # source_only drops nothing and logs nothing: not listed
    assert drop.label == "LiDARWeather" and drop.cells["mean"].seeds == (0, 1)
    assert drop.cells["mean"].values == pytest.approx((1.5, 2.0)) and drop.cells["p50"].values == pytest.approx((1, 2))
    assert drop.cells["p90"].values == pytest.approx((3.4, 3.0)) and drop.cells["max"].values == pytest.approx((4, 3))
    assert drop.cells["none"].values == pytest.approx((50, 0))  # seed 0 dropped nothing at two of four steps
    block = render([table], "markdown").split("Point drop:")[1]
    row = next(r for r in block.splitlines() if r.startswith("| LiDARWeather"))
    assert [c.strip() for c in row.split("|")[1:-1]] == [
        "LiDARWeather", "1.75 ± 0.35", "1.50 ± 0.71", "3.20 ± 0.28", "3.50 ± 0.71", "25.0 ± 35.4"]  # fmt: skip
    csv_rows = [r.split(",") for r in render([table], "csv").splitlines() if ",point_drop," in r]
    assert [r[4] for r in csv_rows] == [f"drop_share:{k}" for k in ("mean", "p50", "p90", "max", "none")]
    as_json = json.loads(render([table], "json"))["tables"][0]["point_drops"][0]["percent"]
    assert as_json["max"]["values"] == pytest.approx([4, 3]) and as_json["max"]["seeds"] == [0, 1]
    assert "Point drop" in render([table], "latex")


def test_confusion_shows_where_a_class_points_went_row_by_row(tmp_path, capsys):
    from stfbench.tables import confusion

    def scan(road_as_terrain: int) -> ConfusionMatrix:  # 100 road points: some read as terrain, 10 as car
        m = np.zeros((19, 19), np.int64)
        m[8, 8], m[8, 16], m[8, 0] = 90 - road_as_terrain, road_as_terrain, 10
        m[16, 16], m[16, 8], m[0, 0] = 50, 25, 40  # terrain read as road: only the labelled view sees it
        return ConfusionMatrix(19, m)

    runs = tmp_path / "runs"
    for s in range(2):
        write(runs, record("source_only", s, [scan(0), scan(0)]))  # snow, rain
        write(runs, record("lga", s, [scan(30 + 10 * s), scan(0)]))
    t = confusion.build("compare", runs, "cpu", "road", weather="snow", top=1)
    assert t.columns == ("road", "terrain", "other classes")  # terrain, 40 % in a row, outranks car's 10 %
    rows = {label: (cells, n) for label, cells, n in t.rows}
    lga, points = rows["Ours (lga)"]
    assert lga["road"].values == pytest.approx((60, 50)) and lga["terrain"].values == pytest.approx((30, 40))
    assert lga["other classes"].values == pytest.approx((10, 10)) and points.values == (100, 100)
    assert rows["Source-only"][0]["terrain"].values == (0, 0)
    labelled = confusion.build("compare", runs, "cpu", "road", weather="snow", by="labelled", top=1)
    lga = {label: cells for label, cells, _ in labelled.rows}["Ours (lga)"]
    assert labelled.columns[:2] == ("road", "terrain") and lga["road"].values == pytest.approx((600 / 8.5, 500 / 7.5))
    row = next(r for r in confusion.markdown(t).splitlines() if r.startswith("| Ours (lga)"))
    assert [c.strip() for c in row.split("|")[1:-1]] == ["Ours (lga)", "55.0 ± 7.1", "35.0 ± 7.1", "10.0 ± 0.0", "100"]
    assert json.loads(confusion.as_json(t))["rows"][1]["percent"]["terrain"]["values"] == pytest.approx([30, 40])
    assert main(["confusion", "compare", "--class", "road", "--weather", "hail", "--runs", str(runs)]) == 2
    assert "--weather 'hail': expected one of dense_fog" in capsys.readouterr().err
    assert main(["confusion", "compare", "--class", "road", "--part", "in_domain", "--runs", str(runs)]) == 2
    assert f"Source-only: its records under {runs} have no in_domain scans\n" in capsys.readouterr().err


def test_the_loss_terms_block_gives_each_terms_share_of_the_summed_loss(tmp_path):
    """A regulariser that is a fraction of a percent of the loss is shown as such, from the curves."""
    curves = {0: [(3.0, 1.0), (1.0, 1.0)], 1: [(2.0, 0.0), (1.0, 1.0)]}  # per chunk: (ce, ui)
    for seed, chunks in curves.items():
        write(tmp_path / "runs", record("source_only", seed, [cm(20, 10)] * 4))
        rec = record("dguil", seed, [cm(20, 10)] * 4)
        rec["training"] = {"curve": [{"iteration": 20 * (k + 1), "ce": ce, "ui": ui, "loss": ce + ui}
                                     for k, (ce, ui) in enumerate(chunks)]}  # fmt: skip
        write(tmp_path / "runs", rec)
    (table,) = build("compare", tmp_path / "runs", reps=50)
    terms = {x.term: x for x in table.loss_terms}  # source_only minimises one loss: not listed
    assert set(terms) == {"ce", "ui"} and {x.label for x in table.loss_terms} == {"DGUIL"}
    assert terms["ui"].run.values == pytest.approx((100 * 1 / 3, 100 * 0.5 / 2)) and terms["ui"].run.seeds == (0, 1)
    assert terms["ui"].largest.values == pytest.approx((50, 50))  # each seed's second chunk
    assert terms["ce"].largest.values == pytest.approx((75, 100))
    block = render([table], "markdown").split("Loss terms:")[1]
    row = next(r for r in block.splitlines() if r.startswith("| DGUIL") and "| ui " in r)
    assert [c.strip() for c in row.split("|")[1:-1]] == ["DGUIL", "ui", "29.2 ± 5.9", "50.0 ± 0.0"]
    as_json = json.loads(render([table], "json"))["tables"][0]["loss_terms"]
    assert [x["term"] for x in as_json] == ["ce", "ui"]
    assert as_json[1]["largest_chunk"]["values"] == pytest.approx([50, 50])
    assert sum(",loss_term," in r for r in render([table], "csv").splitlines()) == 4
