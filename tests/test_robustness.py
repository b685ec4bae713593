"""Robustness in Robo3D's protocol (issue #16): the corrupted tree from the command line, saved models
evaluated on it with no training, mCE and mRR as their equations say, the table in four formats."""

from __future__ import annotations

import copy
import json
import shutil
from dataclasses import replace

import numpy as np
import pytest
import tiny_preset  # tests/tiny_preset.py

from stfbench import robustness as rb
from stfbench.cli import main
from stfbench.corruptions import CORRUPTIONS, Corruption
from stfbench.engine import presets
from stfbench.errors import StfbenchError
from stfbench.tables import readme

TINY = replace(tiny_preset.TINY, source_val_scans=2)


def _record(clean: float, levels: dict[str, list[float]], scans: int = 2) -> dict:
    """A robustness record whose every part has the given mIoU: on each of ``scans`` scans each of the 19
    classes has IoU ``q``, with ``t`` of its 1000 points right and the rest taken for the next class, so
    ``q = t / (t + 2 (1000 - t))``."""
    from stfbench.metrics import iou_counts

    def part(q: float) -> dict:
        t = round(2000 * q / (1 + q))
        cm = np.diag(np.full(19, t)) + np.roll(np.diag(np.full(19, 1000 - t)), 1, axis=1)  # cm[gt, pred]
        return {"confusion": (scans * cm).tolist(), "scan_counts": [iou_counts(cm).tolist()] * scans}

    sev = ("light", "moderate", "heavy")
    return {"scan_ids": [f"s{j}" for j in range(scans)], "clean": part(clean),
            "levels": {c: dict(zip(sev, map(part, v), strict=True)) for c, v in levels.items()}}  # fmt: skip


def _varied(seed: int, levels: dict[str, int], scans: int = 6, unchanged: bool = False) -> dict:
    """A record whose scans differ from each other: random per-scan matrices (``cm[gt, pred]``), the
    summed matrix their sum; with ``unchanged`` every level holds the clean scans' matrices."""
    from stfbench.metrics import iou_counts

    rng = np.random.default_rng(seed)

    def matrices() -> list[np.ndarray]:
        return [np.diag(rng.integers(50, 500, 19)) + rng.integers(0, 60, (19, 19)) for _ in range(scans)]

    def part(cms: list[np.ndarray]) -> dict:
        return {"confusion": sum(cms).tolist(), "scan_counts": iou_counts(np.stack(cms)).tolist()}

    clean = matrices()
    return {"scan_ids": [f"s{j}" for j in range(scans)], "clean": part(clean), "levels": {
        c: {s: part(clean if unchanged else matrices()) for s in ("light", "moderate", "heavy")[:n]}
        for c, n in levels.items()}}  # fmt: skip


def test_ce_and_rr_are_robo3ds_ratios_and_the_baseline_scores_100():
    base = _record(0.9, {"fog": [0.8, 0.7, 0.6], "snow": [0.9, 0.9, 0.6]})
    model = _record(0.95, {"fog": [0.9, 0.85, 0.8], "snow": [0.9, 0.9, 0.6]})
    assert rb.level_miou(base) == pytest.approx(0.9, abs=1e-3)
    ce = rb.corruption_errors(model, base)
    assert ce["fog"] == pytest.approx((0.1 + 0.15 + 0.2) / (0.2 + 0.3 + 0.4), abs=1e-3) and ce["snow"] == 1.0
    assert rb.mce(model, base) == pytest.approx((ce["fog"] + 1.0) / 2)
    assert rb.mce(base, base) == 1.0  # the baseline against itself: 100 %
    rr = rb.resilience_rates(model)
    assert rr["fog"] == pytest.approx(0.85 / 0.95, abs=1e-3) and rb.mrr(model) == pytest.approx(
        (0.85 / 0.95 + 0.8 / 0.95) / 2, abs=1e-3)  # fmt: skip
    unchanged = _record(0.7, {"fog": [0.7] * 3, "snow": [0.7] * 3})
    assert rb.mrr(unchanged) == 1.0
    # errors not in proportion to the baseline's: CE is a ratio of sums over severities (weather.md 3.3),
    # not the mean of per-severity ratios (1/3 (0.2/0.1 + 0.2/0.3 + 0.2/0.5) = 1.02, against 0.6/0.9 = 0.67)
    uneven = _record(0.95, {"fog": [0.8, 0.8, 0.8]})
    assert rb.corruption_errors(uneven, _record(0.9, {"fog": [0.9, 0.7, 0.5]}))["fog"] == pytest.approx(
        0.6 / 0.9, abs=2e-3)  # fmt: skip


def test_ce_and_rr_without_a_denominator_are_refused_not_nan():
    perfect = _record(1.0, {"fog": [1.0] * 3})
    with pytest.raises(StfbenchError, match="CE of fog: the baseline's mIoU is 1.0000"):
        rb.corruption_errors(_record(0.5, {"fog": [0.4] * 3}), perfect)
    with pytest.raises(StfbenchError, match="clean mIoU is 0.0000, so the resilience rate is undefined"):
        rb.resilience_rates(_record(0.0, {"fog": [0.1] * 3}))


def test_the_intervals_resample_seeds_and_scans_and_say_which_way_is_better():
    base = {k: _record(0.9, {"fog": [0.8, 0.7, 0.6], "snow": [0.8] * 3}) for k in (0, 1)}
    same = {k: _record(0.9, {"fog": [0.8, 0.7, 0.6], "snow": [0.8] * 3}) for k in (0, 1)}
    ce, rr = rb.paired_differences(same, base)  # the baseline against a copy of itself: no difference, ever
    assert (ce.mean, ce.low, ce.high, rr.mean, rr.low, rr.high) == (0.0,) * 6 and ce.seeds == (0, 1)
    better = {k: _record(0.9, {"fog": [0.9, 0.85, 0.8], "snow": [0.9] * 3}) for k in (0, 1)}
    ce, rr = rb.paired_differences(better, base)
    assert ce.mean == pytest.approx(100 * np.mean([rb.mce(better[k], base[k]) for k in (0, 1)]) - 100)
    assert rr.mean == pytest.approx(100 * np.mean([rb.mrr(better[k]) - rb.mrr(base[k]) for k in (0, 1)]))
    assert ce.high < 0 and ce.p_improvement == 1.0 and rr.low > 0 and rr.p_improvement == 1.0  # lower mCE is better
    # scans that differ: a draw that paired the levels, the seeds or the two models apart would show
    base = {k: _varied(k, {"fog": 3, "snow": 3}) for k in (0, 1)}
    ce, rr = rb.paired_differences(copy.deepcopy(base), base)
    assert (ce.mean, ce.low, ce.high, rr.mean, rr.low, rr.high) == (0.0,) * 6
    spread, _ = rb.paired_differences(base, {k: _varied(k + 5, {"fog": 3, "snow": 3}) for k in (0, 1)})
    assert spread.low < spread.mean < spread.high  # other models on scans that differ: the draws spread
    unchanged = {k: _varied(k, {"fog": 3, "snow": 3}, unchanged=True) for k in (0, 1)}  # every level = its clean
    twin = {k: _varied(k + 2, {"fog": 3, "snow": 3}, unchanged=True) for k in (0, 1)}  # scans, scan by scan
    _, rr = rb.paired_differences(unchanged, twin)  # both RR 100 % in every draw that keeps scan j with scan j
    assert (rr.mean, rr.low, rr.high) == (0.0, 0.0, 0.0)
    other = {k: {**_record(0.9, {"fog": [0.8] * 3, "snow": [0.8] * 3}), "scan_ids": ["a", "b"]} for k in (0, 1)}
    with pytest.raises(StfbenchError, match="seed 0: the model and the baseline were evaluated on different scans"):
        rb.paired_differences(other, base)
    with pytest.raises(StfbenchError, match="the model and the baseline were evaluated on different levels"):
        rb.paired_differences({k: _varied(k, {"fog": 3}) for k in (0, 1)}, base)


def test_a_robustness_gain_on_one_seed_and_a_loss_on_another_is_not_significant():
    """Within a seed every scan agrees; only drawing the seeds again shows that seed 0 is better than the
    baseline and seed 1 worse, so the interval must span both seeds' own differences."""
    base = {k: _record(0.9, {"fog": [0.7] * 3}) for k in (0, 1)}
    model = {0: _record(0.9, {"fog": [0.8] * 3}), 1: _record(0.9, {"fog": [0.6] * 3})}
    ce, rr = rb.paired_differences(model, base)
    per_seed = [100 * rb.mce(model[k], base[k]) - 100 for k in (0, 1)]
    assert per_seed[0] < 0 < per_seed[1]
    assert ce.low == pytest.approx(min(per_seed)) and ce.high == pytest.approx(max(per_seed))
    assert ce.low < 0 < ce.high and rr.low < 0 < rr.high and 0 < ce.p_improvement < 1


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """Three methods, two seeds, trained once on the tiny preset; their robustness on the default tree."""
    mp = pytest.MonkeyPatch()
    root = tmp_path_factory.mktemp("robustness")
    mp.setitem(presets.PRESETS, "tiny", TINY)
    mp.setenv("STFBENCH_CACHE", str(root / "cache"))
    mp.chdir(root)
    methods = ["source_only", "dropout", "perturbation"]
    assert main(["run", "--method", *methods, "--preset", "tiny", "--seeds", "0", "1"]) == 0
    args = ["robustness", "--preset", "tiny", "--seeds", "0", "1"]
    assert main(args) == 0
    yield root, args
    mp.undo()


def test_the_cache_names_the_default_tree_current_until_the_corruption_code_changes(study, monkeypatch):
    """`stfbench cache` matches the corrupted tree to the held-out split of a current KITTI-like twin."""
    from stfbench import cache, corruptions

    root, _ = study
    found = {e.name: e for e in cache.entries()}
    (tree,) = [e for e in found.values() if e.kind == "corrupted tree"]
    assert tree.name.startswith("synthetic-kitti-c-") and tree.state == "current"
    assert {e.state for e in found.values()} == {"current"}  # the twins the runs read, the digests
    monkeypatch.setattr(corruptions, "code_digest", lambda: "mended corruptions")
    assert {e.name: e.state for e in cache.entries()}[tree.name] == "stale"


def test_robustness_evaluates_the_saved_models_and_writes_the_table_and_heat_map(study, capsys):
    root, args = study
    records = sorted((root / "results/robustness/synthetic-kitti-c/tiny").rglob("seed*.json"))
    assert [p.relative_to(root / "results/robustness/synthetic-kitti-c/tiny").as_posix() for p in records] == [
        "dropout/seed0.json", "dropout/seed1.json", "perturbation/seed0.json", "perturbation/seed1.json",
        "source_only/seed0.json", "source_only/seed1.json"]  # fmt: skip
    rec = rb.read_robustness(records[4])
    run = json.loads((root / "results/runs/synthetic-kitti-to-synthetic-stf/tiny/source_only/seed0.json").read_text())
    assert rec["run_hash"] == run["config_hash"] and set(rec["levels"]) == set(CORRUPTIONS)
    assert rec["clean"]["confusion"] == run["source_val"]["confusion"]  # the clean scans are the in-domain ones
    assert all(rec["levels"][c][s]["scans"] == 2 for c in CORRUPTIONS for s in ("light", "moderate", "heavy"))
    assert rec["scan_ids"] == [r["id"] for r in run["source_val"]["per_scan"]]
    for part in [rec["clean"], *(v for c in CORRUPTIONS for v in rec["levels"][c].values())]:  # each scan's counts
        summed = np.asarray(part["scan_counts"]).sum(0)  # add up to the level's matrix: tp, ground truth, predicted
        cm = np.asarray(part["confusion"])
        assert (summed == [np.diag(cm), cm.sum(1), cm.sum(0)]).all()
    for ext in ("md", "tex", "csv", "json"):
        assert (root / f"results/tables/tiny/robustness.{ext}").stat().st_size > 0
    assert (root / "results/figures/tiny/robustness.png").stat().st_size > 0
    table = json.loads((root / "results/tables/tiny/robustness.json").read_text())
    (base,) = [r for r in table["rows"] if r["method"] == "Source-only"]
    assert base["mce"]["per_seed"] == [100.0, 100.0] and base["mce_diff"] is None
    run1 = json.loads((root / "results/runs/synthetic-kitti-to-synthetic-stf/tiny/source_only/seed1.json").read_text())
    assert base["stf_target_miou"]["per_seed"] == [
        pytest.approx(100 * r["metrics"]["semantickitti"]["all"]["miou"]) for r in (run, run1)]  # fmt: skip
    assert "Agreement with the STF-like table (3 methods, the same seeds): Spearman's rho" in (
        root / "results/tables/tiny/robustness.md").read_text()  # fmt: skip
    capsys.readouterr()
    assert main(args) == 0  # nothing is evaluated twice
    assert "6 evaluated before, 0 to evaluate" in capsys.readouterr().out
    assert main([*args, "--baseline", "dropout", "--no-figures", "--tables", "by-dropout"]) == 0
    assert json.loads((root / "by-dropout/robustness.json").read_text())["baseline"] == "Dropout"
    assert main(["table", "robustness", "--preset", "tiny", "--format", "csv"]) == 0
    assert "robustness,summary,Dropout,dropout,mce" in capsys.readouterr().out
    doc = root / "README.md"  # the README's copy is the table's Markdown, between its markers
    doc.write_text(f"prose\n{readme.begin('robustness')}\n{readme.end('robustness')}\nmore\n")
    assert main(["table", "robustness", "--preset", "tiny", "--readme", str(doc)]) == 0
    held = readme.block(doc.read_text(), "robustness")
    assert held.strip() == (root / "results/tables/tiny/robustness.md").read_text().strip()


def test_a_rows_target_miou_comes_only_from_the_runs_its_robustness_records_scored(study, tmp_path):
    from stfbench.tables import robustness as table

    root, _ = study
    runs = tmp_path / "runs"
    shutil.copytree(root / "results/runs", runs)
    other = runs / "synthetic-kitti-to-synthetic-stf/tiny/dropout/seed0.json"  # as if rerun with other settings
    other.write_text(json.dumps({**json.loads(other.read_text()), "config_hash": "another"}))
    t = table.build(root / "results/robustness", "tiny", "synthetic-kitti-c", runs_dir=runs)
    target = {ln.label: ln.target.n for ln in t.lines}
    assert target == {"Source-only": 2, "Dropout": 0, "Perturbation": 2}
    assert f"No target mIoU for Dropout: the run records under {runs} are not the runs" in " ".join(t.notes)


def test_the_baseline_of_ce_is_a_named_row_source_only_by_default(tmp_path):
    from stfbench.records import write_record
    from stfbench.tables import robustness as table

    folder = tmp_path / "t" / "p"
    for seed in (0, 1):
        write_record(folder / "source_only" / f"seed{seed}.json", _fake(seed, "source_only", 0.9, [0.6] * 3))
        write_record(folder / "dropout" / f"seed{seed}.json", _fake(seed, "dropout", 0.9, [0.8] * 3))
    by_default, by_dropout = table.build(tmp_path, "p", "t"), table.build(tmp_path, "p", "t", baseline="dropout")
    ce = {t.baseline: {ln.label: ln.mce.mean for ln in t.lines} for t in (by_default, by_dropout)}
    assert ce["Source-only"] == pytest.approx({"Source-only": 100.0, "Dropout": 50.0}, abs=0.5)
    assert ce["Dropout"] == pytest.approx({"Source-only": 200.0, "Dropout": 100.0}, abs=1)
    with pytest.raises(StfbenchError, match="--baseline hail: not a row of the compare study .its methods: source_o"):
        table.build(tmp_path, "p", "t", baseline="hail")


def test_an_unchanged_tree_has_an_mrr_of_100_and_another_tree_never_reuses_its_records(study, monkeypatch, capsys):
    root, _ = study
    unchanged = Corruption("unchanged", lambda scan, value, rng: scan, dict.fromkeys(("light", "heavy"), 0))
    monkeypatch.setitem(CORRUPTIONS, "unchanged", unchanged)
    tree = root / "unchanged-tree"
    assert main(["corrupt", str(tree), "--preset", "tiny", "--corruptions", "unchanged",
                 "--severities", "light", "heavy"]) == 0  # fmt: skip
    args = ["robustness", "--tree", str(tree), "--preset", "tiny", "--seeds", "0", "--no-figures", "--tables", "t"]
    assert main(args) == 0
    table = json.loads((root / "t/robustness.json").read_text())
    assert table["tree"]["name"] == "unchanged-tree"  # its records have their own folder
    assert {r["method"]: r["mrr"]["per_seed"] for r in table["rows"]} == dict.fromkeys(
        ("Source-only", "Dropout", "Perturbation"), [100.0])  # fmt: skip
    other = root / "other" / "unchanged-tree"  # the same name, other scans: its records would be another tree's
    assert main(["corrupt", str(other), "--preset", "tiny", "--scans", "1", "--corruptions", "unchanged",
                 "--severities", "light"]) == 0  # fmt: skip
    capsys.readouterr()
    assert main([*args[:2], str(other), *args[3:]]) == 2
    assert "robustness records of another run or tree exist" in capsys.readouterr().err


def test_after_one_corruption_changes_force_evaluates_that_one_and_copies_the_rest(study, monkeypatch, capsys):
    """A mended corruption makes another tree (another digest); with --force the same run's record on the
    old tree lends the levels whose files are the same bytes, also where the old record predates level
    digests (read from its tree's folder), and the result equals a full evaluation of the new tree."""
    root, _ = study
    mended = Corruption("mended", lambda scan, value, rng: scan, dict.fromkeys(("light", "heavy"), 0))
    monkeypatch.setitem(CORRUPTIONS, "mended", mended)
    trees = {k: root / k / "lvl" for k in ("old", "new")}  # one tree name, two folders (two cache keys)
    make = ["--preset", "tiny", "--corruptions", "mended,motion_blur", "--severities", "light", "heavy"]
    assert main(["corrupt", str(trees["old"]), *make]) == 0
    score = ["robustness", "--preset", "tiny", "--seeds", "0", "--no-figures", "--tables", "t", "--tree"]
    assert main([*score, str(trees["old"]), "--out", "lent"]) == 0
    records = sorted((root / "lent/lvl/tiny").rglob("seed0.json"))
    before = {p: json.loads(p.read_text()) for p in records}
    for p, rec in before.items():  # as a record made before records kept each level's digest
        p.write_text(json.dumps({**rec, "tree": {k: v for k, v in rec["tree"].items() if k != "levels"}}))
    half = Corruption("mended", lambda scan, value, rng: scan.subset(np.arange(0, len(scan), 2)), mended.levels)
    monkeypatch.setitem(CORRUPTIONS, "mended", half)
    assert main(["corrupt", str(trees["new"]), *make]) == 0
    capsys.readouterr()
    assert main([*score, str(trees["new"]), "--out", "lent"]) == 2  # never replaced without --force
    assert main([*score, str(trees["new"]), "--out", "lent", "--force"]) == 0
    assert "the levels whose files are unchanged copied from its record on tree" in capsys.readouterr().out
    assert main([*score, str(trees["new"]), "--out", "full"]) == 0
    for p in records:
        lent, full = json.loads(p.read_text()), json.loads((root / "full" / p.relative_to(root / "lent")).read_text())
        assert lent["copied"]["levels"] == ["clean", "motion_blur/heavy", "motion_blur/light"]
        assert lent["copied"]["from_tree"] == before[p]["tree"]["digest"] != lent["tree"]["digest"]
        assert "copied" not in full and lent["tree"]["levels"] == full["tree"]["levels"]
        assert (lent["clean"], lent["levels"]) == (full["clean"], full["levels"])  # as if evaluated in full
        assert lent["levels"]["mended"] != before[p]["levels"]["mended"]  # the mended levels were evaluated


def test_a_record_of_the_older_format_is_evaluated_again_unless_it_is_another_runs(study, capsys):
    root, args = study
    path = root / "results/robustness/synthetic-kitti-c/tiny/dropout/seed1.json"
    kept = json.loads(path.read_text())
    older = {k: v for k, v in kept.items() if k != "scan_ids"} | {"format": "stfbench-robustness/1"}
    capsys.readouterr()
    for other in ({"run_hash": "another-run"}, {"tree": {**older["tree"], "digest": "another-tree"}}):
        path.write_text(json.dumps({**older, **other}))
        assert main(args) == 2  # never replaced without --force, whatever its format
        assert "robustness records of another run or tree exist where these would" in capsys.readouterr().err
    path.write_text(json.dumps(older))  # the same run's, without per-scan counts: evaluated again
    assert main(args) == 0
    assert "5 evaluated before, 1 to evaluate" in capsys.readouterr().out
    again = json.loads(path.read_text())  # the same record, but for its own clock and environment
    assert again == {**kept, "seconds": again["seconds"], "environment": again["environment"]}


def test_a_second_scorer_skips_what_another_holds_or_finished_and_clears_stale_writes(study, monkeypatch, capsys):
    from stfbench.records import RecordLock
    from stfbench.studies import STUDIES
    from stfbench.tables import load_runs

    root, _ = study
    monkeypatch.chdir(root)
    runs, _, _ = load_runs(STUDIES["compare"], root / "results/runs", "tiny")
    chosen = [(r.label, rec) for r in runs for rec in r.records.values()]
    tree = rb.default_tree("tiny")
    digest = rb.tree_digest(tree)
    _, done = rb.plan(chosen, tree, digest, root / "results/robustness", root / ".stfbench/checkpoints")
    jobs = rb.plan(chosen, tree, digest, root / "results/robustness", root / ".stfbench/checkpoints", force=True)[0]
    evaluated = []
    monkeypatch.setattr(rb, "evaluate_run", lambda job, *a, **kw: evaluated.append(job.record))
    stale = jobs[1].record.with_name(f".{jobs[1].record.name}.x1y2.tmp")
    stale.write_text("half a record")
    with RecordLock(jobs[0].record):  # another process is scoring the first
        rb.run_all([jobs[0], *(replace(j, force=False) for j in jobs[1:])], tree, digest)
    assert evaluated == [] and len(done) == len(jobs)  # the others were finished: nothing scored twice
    assert "skipped: " in capsys.readouterr().err and not stale.exists()
    rb.run_all(jobs[:1], tree, digest)  # --force, lock free: evaluated again
    assert evaluated == [jobs[0].record]


def _fake(seed: int, variant: str, clean: float, fog: list[float]) -> dict:
    return {"format": rb.FORMAT, "status": "complete", "run_hash": f"{variant}{seed}",
            "config": {"seed": seed, "variant": variant, "preset": "p"}, "tree": {"digest": "d", "scans": ["a"]},
            **_record(clean, {"fog": fog})}  # fmt: skip


def test_a_damaged_robustness_record_is_one_line_naming_the_file_and_what_is_wrong(tmp_path):
    from stfbench.records import write_record

    good = _fake(0, "dropout", 0.9, [0.8] * 3)
    damages = {
        "scan_ids (a list)": {**good, "scan_ids": 7},
        "clean (confusion, scan_counts of every scan)": {**good, "clean": [1, 2]},
        "levels (corruption -> severity -> confusion, scan_counts of every scan)": {
            **good, "levels": {"fog": {"light": {**good["levels"]["fog"]["light"], "scan_counts": [[0]]}}}},
        "tree.digest": {**good, "tree": {}},
    }  # fmt: skip
    write_record(tmp_path / "good.json", good)
    assert rb.read_robustness(tmp_path / "good.json") == good
    for k, (what, record) in enumerate(damages.items()):
        path = tmp_path / f"bad{k}.json"
        write_record(path, record)
        with pytest.raises(StfbenchError) as err:
            rb.read_robustness(path)
        assert str(err.value) == f"{path}: a damaged robustness record (missing or malformed: {what})"


def test_ce_pairs_each_seed_with_the_baselines_run_of_that_seed_and_names_unpaired_seeds(tmp_path):
    from stfbench.records import write_record
    from stfbench.tables import robustness as table

    folder = tmp_path / "t" / "p"
    for seed, (base, mine) in enumerate([([0.8] * 3, [0.9] * 3), ([0.6] * 3, [0.8] * 3)]):
        write_record(folder / "source_only" / f"seed{seed}.json", _fake(seed, "source_only", 0.9, base))
        write_record(folder / "dropout" / f"seed{seed}.json", _fake(seed, "dropout", 0.9, mine))
    write_record(folder / "dropout" / "seed2.json", _fake(2, "dropout", 0.9, [0.5] * 3))  # no baseline run
    t = table.build(tmp_path, "p", "t")
    (drop,) = [ln for ln in t.lines if ln.label == "Dropout"]
    assert drop.ce["fog"].values == pytest.approx((50.0, 50.0), abs=1)  # seed by seed; crossed: 25 and 100
    assert drop.mrr.seeds == drop.mce.seeds == (0, 1) and drop.clean.seeds == (0, 1)
    assert t.notes == ["Dropout: seed(s) 2 left out (Source-only has no record of them)."]
    assert table.build(tmp_path, "p", "t", seeds=[1]).seeds == (1,)
    with pytest.raises(StfbenchError, match="no robustness records of the baseline Source-only under .* for seeds 5"):
        table.build(tmp_path, "p", "t", seeds=[5])


def test_missing_checkpoints_or_runs_are_one_line_naming_what_to_do(study, capsys, monkeypatch):
    root, _ = study
    monkeypatch.setenv("STFBENCH_CACHE", str(root / "fresh-cache"))
    assert main(["robustness", "--preset", "tiny", "--seeds", "0", "--out", "elsewhere", "--checkpoints", "none"]) == 2
    err = capsys.readouterr().err
    assert "checkpoint none/" in err and "is not here" in err and "give --checkpoints" in err
    assert not (root / "fresh-cache").exists()  # said before any tree was written
    assert main(["robustness", "--preset", "tiny", "--seeds", "7"]) == 2
    assert "no tiny record of the baseline Source-only (seeds 7)" in capsys.readouterr().err
    assert main(["corrupt", str(root / "c"), "--preset", "tiny", "--corruptions", "hail"]) == 2
    assert "unknown corruption 'hail'; valid: fog, wet_ground" in capsys.readouterr().err
    assert main(["corrupt", str(root / "a"), str(root / "b"), str(root / "c")]) == 2
    assert "corrupt takes [ROOT] OUT, got 3 paths" in capsys.readouterr().err
    assert main(["corrupt", str(root / "nowhere"), str(root / "c")]) == 2
    assert "no such dataset folder" in capsys.readouterr().err
    assert main(["corrupt", str(root / "results"), str(root), "--force"]) == 2  # OUT holding the dataset
    assert "holds the dataset ROOT" in capsys.readouterr().err and (root / "results").is_dir()
    assert main(["corrupt", str(root / "results"), "--preset", "tiny", "--force"]) == 2  # not a corrupted tree
    assert "is not a tree this command wrote (no corruptions.json); refusing to replace it" in capsys.readouterr().err


def test_corrupt_writes_a_real_semantickitti_val_split_level_by_level(kitti_tiny, tmp_path, capsys):
    from stfbench.corruptions import open_tree
    from stfbench.datasets import SemanticKITTI

    root = tmp_path / "kitti"
    (root / "sequences").mkdir(parents=True)
    (root / "sequences" / "08").symlink_to(kitti_tiny / "sequences" / "00")  # the real sample as the val split
    out = tmp_path / "kitti-c"
    assert main(["corrupt", str(root), str(out), "--corruptions", "motion_blur", "--severities", "light"]) == 0
    assert "wrote 1 scans x 1 corruptions x 1 severities" in capsys.readouterr().out
    tree = open_tree(out)
    assert tree.manifest["source"] == f"semantickitti:{root}" and rb.tree_name(tree) == "kitti-c"
    real, clean, blurred = SemanticKITTI(root, "val")[0], tree.open()[0], tree.open("motion_blur", "light")[0]
    assert np.array_equal(clean.points, real.points) and np.array_equal(clean.raw_labels, real.raw_labels)
    assert len(blurred) == len(real) and np.array_equal(blurred.labels, real.labels)
    assert 0 < np.abs(blurred.points[:, :3] - real.points[:, :3]).max() < 1.0  # sigma 0.2 m: shift + jitter


def test_the_scorer_of_a_study_scores_a_table_i_run_once_and_says_when_its_checkpoint_is_gone(study, monkeypatch):
    root, _ = study
    runs = root / "results/runs/synthetic-kitti-to-synthetic-stf/tiny"
    run0 = json.loads((runs / "dropout/seed0.json").read_text())
    run1 = json.loads((runs / "dropout/seed1.json").read_text())
    score = rb.Scorer("tiny", (0,), root / "scored", root / ".stfbench/checkpoints")
    assert score(run1) is None  # seed 1 is not a scored seed
    said = score(run0)
    assert said.line.startswith("robustness: wrote ") and not said.failed and score(run0) is None  # scored once
    made = rb.read_robustness(root / "scored/synthetic-kitti-c/tiny/dropout/seed0.json")
    standing = rb.read_robustness(root / "results/robustness/synthetic-kitti-c/tiny/dropout/seed0.json")
    assert made["levels"] == standing["levels"]  # as `stfbench robustness` scores it
    gone = rb.Scorer("tiny", (1,), root / "scored", root / "none")
    said = gone(run1)
    assert said.failed and said.line.startswith("robustness: Dropout seed 1 not scored") and "is not here" in said.line
    assert not (root / "scored/synthetic-kitti-c/tiny/dropout/seed1.json").exists()
    other = copy.deepcopy(run0)
    other["config"]["variant"] = "dropout[p=0.5]"  # an ablation's variant is not a Table I row
    assert score(other) is None

    def damaged(*args, **kwargs):
        raise RuntimeError("PytorchStreamReader failed reading zip archive")

    monkeypatch.setattr(rb, "run_all", damaged)  # any failure is one line: the study it serves goes on
    again = rb.Scorer("tiny", (1,), root / "scored", root / ".stfbench/checkpoints")
    assert again(run1) == rb.Said(
        "robustness: Dropout seed 1 not scored: RuntimeError: PytorchStreamReader failed reading zip archive", True
    )
