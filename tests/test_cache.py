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
from stfbench.paths import cache_lock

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
    return stale


def _states(root: Path) -> dict[str, str]:
    return {e.name: e.state for e in cache.entries(root)}


def test_a_twin_this_version_opens_is_current_and_one_another_version_wrote_is_stale(root, monkeypatch):
    current, key = data.synthetic_tree(SemanticKITTI, COUNTS)
    stale = _twin_of_another_version(monkeypatch)
    assert stale != current and current.name == f"semantickitti-{key}"
    found = {e.name: e for e in cache.entries(root)}
    assert found[current.name].state == "current" and found[stale.name].state == "stale"
    assert found[current.name].kind == "semantickitti twin"
    assert root / f".{current.name}.lock" in found[current.name].paths  # a tree's lock goes with it
    assert found[stale.name].size == sum(p.stat().st_size for p in stale.rglob("*") if p.is_file())


def test_prune_removes_stale_and_leftover_entries_idle_long_enough_and_keeps_the_rest(root, monkeypatch):
    current, _ = data.synthetic_tree(SemanticKITTI, COUNTS)
    stale = _twin_of_another_version(monkeypatch)
    partial = root / ".semantickitti-0123456789abcdef.k3x_9q.partial"  # an interrupted write of a third tree
    (partial / "sequences").mkdir(parents=True)
    (partial / "sequences" / "half.bin").write_bytes(b"\0" * 64)
    (root / "notes.txt").write_text("mine")  # not stfbench's: never touched
    pruned = cache.prune(root, now=time.time() + LATER)
    assert sorted(e.name for e in pruned.removed) == sorted([stale.name, "semantickitti-0123456789abcdef"])
    assert not stale.exists() and not partial.exists() and not (root / f".{stale.name}.lock").exists()
    assert (root / "notes.txt").read_text() == "mine"
    assert _states(root) == {current.name: "current", "digests.json": "current", "notes.txt": "not stfbench's"}
    assert len(SemanticKITTI.open(data.synthetic_tree(SemanticKITTI, COUNTS)[0], "val")) == 1  # still reads


def test_prune_keeps_a_stale_tree_used_within_the_idle_hours(root, monkeypatch):
    stale = _twin_of_another_version(monkeypatch)
    pruned = cache.prune(root)  # just written: used 0 hours ago, under the default 48
    assert not pruned.removed and stale.is_dir()
    ((entry, why),) = pruned.kept
    assert entry.name == stale.name and "--idle 48" in why
    assert [e.name for e in cache.prune(root, idle_hours=0).removed] == [stale.name]


def test_an_entry_whose_lock_is_held_is_in_use_and_never_pruned(root, monkeypatch):
    stale = _twin_of_another_version(monkeypatch)
    with cache_lock(stale.name):  # another process writing it, as far as the cache can tell
        assert _states(root)[stale.name] == "in use"
        assert not cache.prune(root, now=time.time() + LATER).removed
    assert stale.is_dir() and _states(root)[stale.name] == "stale"


def test_opening_a_twin_stamps_its_last_use(root):
    tree, _ = data.synthetic_tree(SemanticKITTI, COUNTS)
    old = time.time() - LATER
    for path in [tree, *tree.rglob("*"), root / f".{tree.name}.lock"]:
        os.utime(path, (old, old))
    (entry,) = [e for e in cache.entries(root) if e.name == tree.name]
    assert entry.idle_hours(time.time()) == pytest.approx(100, abs=0.1)
    data.synthetic_tree(SemanticKITTI, COUNTS)  # a run opens it
    (entry,) = [e for e in cache.entries(root) if e.name == tree.name]
    assert entry.idle_hours(time.time()) < 0.1


def test_prune_drops_the_digests_of_files_that_are_gone_and_keeps_the_others(root, tmp_path):
    kept, gone = tmp_path / "kept.bin", tmp_path / "gone.bin"
    kept.write_bytes(b"x")
    root.mkdir()
    (root / "digests.json").write_text(json.dumps({str(kept): [1, 2, 3, 4, "a"], str(gone): [1, 2, 3, 4, "b"]}))
    (entry,) = cache.entries(root)
    assert entry.note == "2 files, 1 of them gone"
    assert cache.prune(root).digests_dropped == 1
    assert json.loads((root / "digests.json").read_text()) == {str(kept): [1, 2, 3, 4, "a"]}


def test_a_lock_unlinked_by_its_holder_is_taken_again_from_a_fresh_file(root):
    """`cache --prune` unlinks a stale tree's lock as it lets go; a process that waited on the old file
    must not go on holding a lock nobody else can see."""
    root.mkdir()
    lock, inside = root / ".t.lock", threading.Event()
    held_by_waiter: list[bool] = []

    def waiter():
        with cache_lock("t"):
            held_by_waiter.append(lock.exists() and cache._held(lock))

    with cache_lock("t"):
        t = threading.Thread(target=waiter)
        t.start()
        inside.wait(0.3)  # let the waiter block on the file that is about to go
        lock.unlink()
    t.join(10)
    assert held_by_waiter == [True]


def test_the_cache_command_lists_the_entries_and_refuses_negative_idle_hours(root, monkeypatch, capsys):
    _twin_of_another_version(monkeypatch)
    assert main(["cache"]) == 0
    out = capsys.readouterr().out
    assert "semantickitti twin" in out and "stale" in out and "stfbench cache --prune" in out
    assert main(["cache", "--prune", "--idle", "-1"]) == 2
    assert "--idle -1: hours must be 0 or more" in capsys.readouterr().err


def test_an_empty_cache_says_so(root, capsys):
    assert main(["cache"]) == 0
    assert capsys.readouterr().out.strip() == f"cache {root}: empty"
