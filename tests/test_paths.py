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


def test_the_cache_lock_makes_processes_take_turns(tmp_path):
    """Two processes that hold the same cache lock write their begin and end marks one after the other,
    never interleaved; the second waits (it is not refused) and its turn starts after the first's ends."""
    script = (  # both wait until both are ready, so that they ask for the lock together
        "import sys, time\n"
        "from pathlib import Path\n"
        "from stfbench import paths\n"
        "log = Path(sys.argv[1])\n"
        "(log.parent / f'ready-{sys.argv[2]}').touch()\n"
        "deadline = time.monotonic() + 60\n"
        "while len(list(log.parent.glob('ready-*'))) < 2 and time.monotonic() < deadline: time.sleep(0.01)\n"
        "with paths.cache_lock('turns'):\n"
        "    with open(sys.argv[1], 'a') as log:\n"
        "        log.write(f'begin {sys.argv[2]}\\n'); log.flush(); time.sleep(0.5)\n"
        "        log.write(f'end {sys.argv[2]}\\n')\n"
    )
    env = {**os.environ, "STFBENCH_CACHE": str(tmp_path / "cache")}
    log = tmp_path / "log.txt"
    procs = [subprocess.Popen([sys.executable, "-c", script, str(log), name], env=env) for name in ("a", "b")]
    try:
        assert [p.wait(timeout=120) for p in procs] == [0, 0]
    finally:
        for p in procs:
            p.kill()  # a no-op for a process that has ended
    lines = log.read_text().split()
    first, second = lines[1], lines[5]
    assert lines == ["begin", first, "end", first, "begin", second, "end", second] and {first, second} == {"a", "b"}
