"""`stfbench cache`: what the cache holds, which trees this version opens, and a prune that removes only
stale, idle, unlocked entries (src/stfbench/cache.py)."""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path

import pytest

from stfbench import cache
from stfbench.cli import main
from stfbench.datasets import SemanticKITTI
from stfbench.engine import data
from stfbench.errors import StfbenchError
from stfbench.paths import cache_lock, release_reading

COUNTS = {"train": 1, "val": 1}
LATER = 100 * 3600.0  # seconds: every entry idle for 100 hours


@pytest.fixture
def root(tmp_path, monkeypatch) -> Path:
    monkeypatch.setenv("STFBENCH_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def _twin_of_another_version(monkeypatch) -> Path:
    """A twin written by code whose generator digest differs (as an older stfbench's does)."""
    with monkeypatch.context() as mp:
        mp.setattr(data, "_generator_digest", lambda: "another version's generators")
        stale, _ = data.synthetic_tree(SemanticKITTI, COUNTS)
    release_reading(stale.name)  # the run that wrote it has ended
    return stale


def _states() -> dict[str, str]:
    return {e.name: e.state + (", in use" if e.in_use else "") for e in cache.entries()}


def test_a_twin_this_version_opens_is_current_and_one_another_version_wrote_is_stale(root, monkeypatch):
    current, key = data.synthetic_tree(SemanticKITTI, COUNTS)
    stale = _twin_of_another_version(monkeypatch)
    assert stale != current and current.name == f"semantickitti-{key}"
    found = {e.name: e for e in cache.entries()}
    assert found[current.name].state == "current" and found[stale.name].state == "stale"
    assert found[current.name].kind == "semantickitti twin"
    assert found[current.name].paths == (current,) and found[current.name].in_use  # this process reads it
    assert found[stale.name].size == sum(p.stat().st_size for p in stale.rglob("*") if p.is_file())


def test_prune_removes_stale_and_leftover_entries_idle_long_enough_and_keeps_the_rest(root, monkeypatch):
    current, _ = data.synthetic_tree(SemanticKITTI, COUNTS)
    stale = _twin_of_another_version(monkeypatch)
    partial = root / ".semantickitti-0123456789abcdef.k3x_9q.partial"  # an interrupted write of a third tree
    (partial / "sequences").mkdir(parents=True)
    (partial / "sequences" / "half.bin").write_bytes(b"\0" * 64)
    (root / "notes.txt").write_text("mine")  # not stfbench's: never touched
    pruned = cache.prune(now=time.time() + LATER)
    assert sorted(e.name for e in pruned.removed) == sorted([stale.name, "semantickitti-0123456789abcdef"])
    assert not stale.exists() and not partial.exists()
    assert (root / f".{stale.name}.lock").exists()  # a waiter on it must never hold a file gone from sight
    assert (root / "notes.txt").read_text() == "mine"
    assert _states() == {current.name: "current, in use", "notes.txt": "not stfbench's"}
    assert len(SemanticKITTI.open(data.synthetic_tree(SemanticKITTI, COUNTS)[0], "val")) == 1  # still reads


def test_prune_keeps_a_stale_tree_used_within_the_idle_hours(root, monkeypatch):
    stale = _twin_of_another_version(monkeypatch)
    pruned = cache.prune()  # just written: used 0 hours ago, under the default 48
    assert not pruned.removed and stale.is_dir()
    ((entry, why),) = pruned.kept
    assert entry.name == stale.name and "--idle 48" in why
    assert [e.name for e in cache.prune(idle_hours=0).removed] == [stale.name]


def test_an_entry_whose_lock_is_held_is_in_use_and_never_pruned(root, monkeypatch):
    stale = _twin_of_another_version(monkeypatch)
    with cache_lock(stale.name):  # another process writing it, as far as the cache can tell
        assert _states()[stale.name] == "stale, in use"
        pruned = cache.prune(now=time.time() + LATER)
    assert not pruned.removed and "in use" in pruned.kept[0][1]
    assert stale.is_dir() and _states()[stale.name] == "stale"


def test_opening_a_twin_stamps_its_last_use(root):
    tree, _ = data.synthetic_tree(SemanticKITTI, COUNTS)
    old = time.time() - LATER
    for path in [tree, *tree.rglob("*"), root / f".{tree.name}.lock"]:
        os.utime(path, (old, old))
    (entry,) = [e for e in cache.entries() if e.name == tree.name]
    assert entry.idle_hours(time.time()) == pytest.approx(100, abs=0.1)
    data.synthetic_tree(SemanticKITTI, COUNTS)  # a run opens it
    (entry,) = [e for e in cache.entries() if e.name == tree.name]
    assert entry.idle_hours(time.time()) < 0.1


def test_prune_drops_the_digests_of_files_that_are_gone_and_keeps_the_others(root, tmp_path):
    kept, gone = tmp_path / "kept.bin", tmp_path / "gone.bin"
    kept.write_bytes(b"x")
    root.mkdir()
    (root / "digests.json").write_text(json.dumps({str(kept): [1, 2, 3, 4, "a"], str(gone): [1, 2, 3, 4, "b"]}))
    (entry,) = cache.entries()
    assert entry.note == "2 files, 1 of them gone"
    assert cache.prune().digests_dropped == 1
    assert json.loads((root / "digests.json").read_text()) == {str(kept): [1, 2, 3, 4, "a"]}


def test_a_lock_unlinked_by_its_holder_is_taken_again_from_a_fresh_file(root):
    """A process that waited on a lock file someone unlinked must not go on holding a lock nobody else
    can see (prune keeps lock files; a person or another tool may not)."""
    root.mkdir()
    lock, inside = root / ".t.lock", threading.Event()
    held_by_waiter: list[bool] = []

    def waiter():
        inside.set()
        with cache_lock("t"):
            held_by_waiter.append(lock.exists() and cache._held(lock))

    with cache_lock("t"):
        t = threading.Thread(target=waiter)
        t.start()
        inside.wait(10)
        time.sleep(0.3)  # let the waiter block on the file that is about to go
        lock.unlink()
    t.join(10)
    assert held_by_waiter == [True]


def test_the_cache_command_lists_the_entries_and_refuses_negative_idle_hours(root, monkeypatch, capsys):
    _twin_of_another_version(monkeypatch)
    assert main(["cache"]) == 0
    out = capsys.readouterr().out
    assert "semantickitti twin" in out and "stale" in out
    assert "1 stale or incomplete entries not in use hold" in out and "0 of them (0 B) idle for 48 h or more" in out
    assert main(["cache", "--idle", "0"]) == 0  # the listing counts what --prune --idle 0 would remove
    assert "1 of them" in capsys.readouterr().out
    for bad in ("-1", "nan", "inf"):  # nan: no entry would ever be too recent
        with pytest.raises(SystemExit) as refused:
            main(["cache", "--prune", "--idle", bad])
        assert refused.value.code == 2 and f"--idle: {bad} is not a finite number of hours" in capsys.readouterr().err
    with pytest.raises(StfbenchError, match="--idle nan: hours must be 0 or more"):
        cache.prune(idle_hours=float("nan"))


def test_an_empty_cache_says_so(root, capsys):
    assert main(["cache"]) == 0
    assert capsys.readouterr().out.strip() == f"cache {root}: empty"


def test_a_tree_a_run_has_open_is_in_use_until_the_run_ends(root, monkeypatch):
    with monkeypatch.context() as mp:
        mp.setattr(data, "_generator_digest", lambda: "another version's generators")
        stale, _ = data.synthetic_tree(SemanticKITTI, COUNTS)  # this process reads it from here on
    assert _states()[stale.name] == "stale, in use"
    assert not cache.prune(idle_hours=0).removed and stale.is_dir()
    release_reading()  # the run ends
    assert [e.name for e in cache.prune(idle_hours=0).removed] == [stale.name]


def test_prune_judges_an_entry_again_under_its_lock(root, monkeypatch):
    """A current tree without its completion mark is incomplete; a run that remakes it between the
    listing and the removal must keep it."""
    tree, _ = data.synthetic_tree(SemanticKITTI, COUNTS)
    release_reading()
    (tree / ".complete").unlink()
    listed = cache.entries()
    assert {e.name: e.state for e in listed}[tree.name] == "incomplete"
    data.synthetic_tree(SemanticKITTI, COUNTS)  # a run remakes it
    release_reading()
    calls = iter([listed])
    monkeypatch.setattr(cache, "entries", lambda holding=None, real=cache.entries: next(calls, None) or real(holding))
    pruned = cache.prune(now=time.time() + LATER)
    assert not pruned.removed and pruned.kept[0][1] == "remade or replaced meanwhile"
    assert (tree / ".complete").is_file()


def test_names_the_cache_does_not_write_are_never_removed(root, monkeypatch):
    _twin_of_another_version(monkeypatch)
    theirs = [root / ".bash_history.old", root / ".notes.lock", root / ".report.v2.tmp", root / "notes.txt"]
    for path in theirs:
        path.write_text("mine")
    (root / ".photos.2024.old").mkdir()
    unmarked = root / "semantickitti-0123456789abcdef"  # named like a twin, but not written by stfbench
    (unmarked / "sequences").mkdir(parents=True)
    found = {e.name: e.state for e in cache.entries()}
    assert found[unmarked.name] == found["notes.txt"] == found["bash_history"] == "not stfbench's"
    assert len(cache.prune(now=time.time() + LATER).removed) == 1  # the stale twin alone
    assert all(p.read_text() == "mine" for p in theirs) and (root / ".photos.2024.old").is_dir() and unmarked.is_dir()


def test_making_a_tree_never_waits_for_a_process_that_reads_another_copy(root):
    """A run reads a twin (and holds its readers' lock); someone deletes the folder by hand; the next run
    makes it again at once instead of waiting for the first run to end."""
    import shutil

    tree, _ = data.synthetic_tree(SemanticKITTI, COUNTS)  # held for reading from here on
    shutil.rmtree(tree)
    again = threading.Thread(target=data.synthetic_tree, args=(SemanticKITTI, COUNTS))
    again.start()
    again.join(60)
    assert not again.is_alive() and (tree / ".complete").is_file()
    assert _states()[tree.name] == "current, in use"
