"""Caches where the home folder cannot be written: every command still works."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from stfbench import paths

UNWRITABLE = Path("/dev/null/home")  # a path below a file: no process, root included, can create it


def test_an_unwritable_home_moves_the_caches_to_a_temporary_folder(monkeypatch):
    monkeypatch.setenv("HOME", str(UNWRITABLE))
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.delenv("STFBENCH_CACHE", raising=False)
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    home = paths.cache_home()
    assert not str(home).startswith(str(UNWRITABLE)) and paths._writable(home)
    assert paths.cache_root() == home / "stfbench"
    numba_dir = paths.numba_cache_dir(UNWRITABLE / "site-packages" / "stfbench")  # a read-only install
    assert numba_dir is not None and paths._writable(Path(numba_dir))


def test_numba_keeps_its_own_cache_where_it_can_write(monkeypatch, tmp_path):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    assert paths.numba_cache_dir(tmp_path) is None  # beside the source
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert paths.numba_cache_dir(UNWRITABLE) is None  # numba's user cache
    monkeypatch.setenv("NUMBA_CACHE_DIR", "/somewhere")
    assert paths.numba_cache_dir(UNWRITABLE) is None  # the user's choice is kept


def test_commands_run_where_home_cannot_be_written():
    env = {k: v for k, v in os.environ.items() if k not in ("XDG_CACHE_HOME", "STFBENCH_CACHE", "NUMBA_CACHE_DIR")}
    env.update(HOME=str(UNWRITABLE), MPLCONFIGDIR=str(UNWRITABLE / "mpl"))
    for args in (["--help"], ["methods"], ["presets"]):
        proc = subprocess.run([sys.executable, "-m", "stfbench", *args], capture_output=True, text=True, env=env)
        assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
