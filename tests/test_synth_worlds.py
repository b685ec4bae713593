"""Synthetic trees: real formats that the readers and `data check` accept, deterministic, atomic."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from stfbench.check import check_tree
from stfbench.cli import main
from stfbench.datasets import SemanticKITTI, SemanticSTF, SynLiDAR
from stfbench.errors import StfbenchError
from stfbench.synth.worlds import stf_splits, write_semantickitti, write_semanticstf, write_synlidar
from stfbench.taxonomy import IGNORE, SEMANTICSTF_INVALID, WEATHERS


def digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*"))
            if p.is_file()}  # fmt: skip


@pytest.fixture(scope="module")
def trees(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    write_semantickitti(root / "kitti", 5, seed=1)
    write_synlidar(root / "syn", 3, seed=1)
    write_semanticstf(root / "stf", 8, seed=1)
    return root


def test_kitti_tree_has_train_and_val_sequences(trees):
    train, val = SemanticKITTI(trees / "kitti", "train"), SemanticKITTI(trees / "kitti", "val")
    assert train.ids == ("00/000000", "00/000001", "00/000002", "00/000003") and val.ids == ("08/000000",)
    scan = train[0]
    assert scan.instance is not None and scan.instance.max() > 0  # things carry instance ids
    assert check_tree(trees / "kitti", "semantickitti").ok


def test_synlidar_tree_uses_synlidar_ids(trees):
    ds = SynLiDAR(trees / "syn", intensity="raw")
    assert len(ds) == 3
    raw = np.concatenate([s.raw_labels for s in ds])
    assert {8, 18, 20}.issubset(set(np.unique(raw)))  # road, building, vegetation in SynLiDAR's numbering
    assert check_tree(trees / "syn", "synlidar").ok


def test_stf_tree_has_splits_weather_lists_and_invalid_points(trees):
    assert check_tree(trees / "stf", "semanticstf").ok
    val = SemanticSTF(trees / "stf", "val")
    assert [s.weather for s in val] == list(WEATHERS)  # round-robin
    assert len(SemanticSTF(trees / "stf", "test")) == 2 and len(SemanticSTF(trees / "stf", "train")) == 2
    snow = SemanticSTF(trees / "stf", "val", weather="snow")[0]
    invalid = snow.raw_labels == SEMANTICSTF_INVALID
    assert invalid.sum() > 100 and (snow.labels[invalid] == IGNORE).all()
    assert snow.ring is not None and snow.ring.max() <= 63
    log = (trees / "stf" / "severities.csv").read_text().splitlines()
    assert log[0].startswith("scan,weather,severity") and len(log) == 9


def test_splits_put_half_in_val():
    assert [s for s, _ in stf_splits(5)] == ["val", "val", "val", "test", "train"]
    assert sum(s == "val" for s, _ in stf_splits(250)) == 125


def test_same_arguments_give_byte_identical_files(tmp_path, trees):
    write_semanticstf(tmp_path / "stf", 8, seed=1)
    assert digest(tmp_path / "stf") == digest(trees / "stf")
    write_semanticstf(tmp_path / "other", 8, seed=2)
    assert digest(tmp_path / "other") != digest(trees / "stf")


def test_scan_k_does_not_depend_on_the_number_of_scans(tmp_path, trees):
    write_semantickitti(tmp_path / "k", 2, seed=1)
    for scan in ("00/velodyne/000000.bin", "08/velodyne/000000.bin"):  # train scan 0 and val scan 0
        assert (tmp_path / "k/sequences" / scan).read_bytes() == (trees / "kitti/sequences" / scan).read_bytes()
    assert (tmp_path / "k/sequences/00/velodyne/000000.bin").read_bytes() != (
        tmp_path / "k/sequences/08/velodyne/000000.bin").read_bytes()  # each split its own stream  # fmt: skip


def test_an_interrupted_run_leaves_nothing(tmp_path):
    def interrupt(done, total):
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_semantickitti(tmp_path / "k", 4, progress=interrupt)
    assert list(tmp_path.iterdir()) == []


def test_non_empty_output_is_refused_and_force_replaces_only_a_tree_synth_wrote(tmp_path):
    out = tmp_path / "k"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(StfbenchError, match="not empty.*--force"):
        write_semantickitti(out, 1)
    with pytest.raises(StfbenchError, match="not a tree this command wrote .no .stfbench-synthetic.*even with --force"):
        write_semantickitti(out, 1, force=True)  # someone's folder (or a dataset): never deleted
    assert [p.name for p in out.iterdir()] == ["notes.txt"]
    (out / "notes.txt").unlink()
    write_semantickitti(out, 1)
    first = (out / "sequences/00/velodyne/000000.bin").read_bytes()
    write_semantickitti(out, 1, seed=1, force=True)  # a tree synth wrote: replaced
    assert (out / ".stfbench-synthetic").is_file() and (out / "sequences/00/velodyne/000000.bin").read_bytes() != first
    assert [p.name for p in tmp_path.iterdir()] == ["k"]  # no temporary folders left


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["semanticstf", "OUT", "--scans", "2", "--weathers", "fog"], "unknown weather 'fog'"),
        (["semanticstf", "OUT", "--scans", "2", "--severity", "rain=-1"], "rain severity -1.0"),
        (["semanticstf", "OUT", "--scans", "2", "--severity", "rain"], "expected WEATHER=NUMBER"),
        (["semanticstf", "OUT", "--scans", "2", "--weathers", ","], "--weathers needs at least one"),
    ],
)
def test_cli_bad_input_is_one_line(tmp_path, capsys, argv, message):
    argv = [str(tmp_path / "out") if a == "OUT" else a for a in argv]
    assert main(["synth", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not (tmp_path / "out").exists()


def test_cli_unwritable_output(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["synth", "synlidar", str(blocker / "sub"), "--scans", "1"]) == 2
    assert "cannot write here" in capsys.readouterr().err


def test_cli_writes_a_tree_and_viz_draws_it(tmp_path, capsys):
    assert main(["synth", "semanticstf", str(tmp_path / "stf"), "--scans", "1", "--weathers", "rain"]) == 0
    scan = next((tmp_path / "stf/val/velodyne").glob("*.bin"))
    assert main(["viz", str(scan), "--out", str(tmp_path / "scan.png")]) == 0
    png = (tmp_path / "scan.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    assert main(["viz", str(tmp_path / "missing.bin"), "--out", str(tmp_path / "x.png")]) == 2


def test_preview_draws_the_same_street_in_each_weather(tmp_path):
    assert main(["synth", "preview", str(tmp_path / "p.png"), "--layout", "straight"]) == 0
    assert (tmp_path / "p.png").stat().st_size > 50_000
