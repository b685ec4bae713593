"""A plain (not editable) install holds the whole library: what `pip install .` gives a user."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_the_wheel_holds_every_package_and_the_papers_numbers_and_its_cli_runs_outside_the_clone(tmp_path):
    source = tmp_path / "source"  # a copy: setuptools would reuse a stale build/ folder of the clone
    for part in ("src", "methods"):
        shutil.copytree(REPO / part, source / part, ignore=shutil.ignore_patterns("__pycache__"))
    for part in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / part, source / part)
    build = ["-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(tmp_path), str(source)]
    subprocess.run([sys.executable, *build], check=True, capture_output=True, cwd=tmp_path, timeout=300)
    (wheel,) = tmp_path.glob("stfbench-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    shipped = {Path(n).parent.as_posix() for n in names if n.endswith("/__init__.py")}
    core = REPO / "src/stfbench"
    on_disk = {("stfbench" / p.parent.relative_to(core)).as_posix() for p in core.rglob("__init__.py")}
    assert shipped == on_disk | {"stfbench_methods"}
    papers = sorted(p.name for p in (core / "tables/paper").glob("*.json"))  # the published rows the tables show
    assert len(papers) == 4 and [n for n in names if n.startswith("stfbench/tables/paper/")] == [
        f"stfbench/tables/paper/{n}" for n in papers
    ]

    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)  # a wheel of pure Python is its install tree
    env = {**os.environ, "PYTHONPATH": str(site)}

    def python(*args):
        return subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=tmp_path, env=env,
                              timeout=300)  # fmt: skip

    where = python("-c", "import stfbench, stfbench.engine.run, stfbench.cli; print(stfbench.__file__)")
    assert where.stdout.strip().startswith(str(site)), where.stderr[-2000:]  # the installed copy, not the clone's
    methods = python("-m", "stfbench", "methods")
    assert methods.returncode == 0, methods.stderr[-2000:]
    assert "lga" in methods.stdout and "unimix" in methods.stdout  # the plug-in package came too
