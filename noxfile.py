"""nox sessions for stfbench. Every session runs in one shared environment (``.nox/shared``) so CPU torch
is installed once, not once per session (``shared/reference/harness.md`` section 5).

    nox -s tests      unit tests, one process per core (benchmarks run once as plain tests, untimed)
    nox -s lint       ruff check and ruff format --check
    nox -s bench      pytest-benchmark timings -> results/bench.json and results/bench.md
    nox -s main       the main job (README): the default comparison on synthetic data, quick preset
    nox -s method -- lga   one method over seeds 0-2 (quick preset; more stfbench run options after it)
    nox -s compare    the cpu study's Table I and per-weather tables (runs what is missing, 5 seeds)
    nox -s ablation   Tables II (W x K) and III (C / L / Drop)
    nox -s synlidar   Table IV: synthetic SynLiDAR-like -> STF-like
    nox -s bridge     a check: UniMix with one weather family held out of its bridge, by weather
    nox -s robustness the compare study's saved models on Robo3D's eight corruptions: mCE, mRR (seeds 0-2)
    nox -s results    the committed tables and README's table blocks made again from the committed records
    nox -s regress    rerun results/regress and fail on any changed metric
    nox -s env        only make the shared environment (results/rerun.sh uses it)

Options after ``--`` go to the ``stfbench`` command of the session, for example
``nox -s compare -- --preset quick --seeds 0 1 2``.

The torch requirement defaults to ``torch==2.13.0``, the CPU build on this project's machines (their pip
configuration offers it); set ``STFBENCH_TORCH`` to install another one: pip's arguments, split as a
shell would (``STFBENCH_TORCH=torch``, or ``"torch==2.13.0+cpu --extra-index-url
https://download.pytorch.org/whl/cpu"`` for the CPU build from PyTorch's index).
"""

from __future__ import annotations

import hashlib
import os
import shlex
import sys
from pathlib import Path

import nox

nox.options.sessions = ["tests", "lint"]
ROOT = Path(__file__).resolve().parent
ENV = ROOT / ".nox" / "shared"
TORCH = os.environ.get("STFBENCH_TORCH", "torch==2.13.0")


def shared_env(session: nox.Session) -> None:
    """Create ``.nox/shared`` once; reinstall only when pyproject.toml or the torch pin changes."""
    python = ENV / "bin" / "python"
    stamp = ENV / ".stfbench-installed"
    want = hashlib.sha256((ROOT / "pyproject.toml").read_bytes() + TORCH.encode()).hexdigest()
    if not python.exists():
        session.run(sys.executable, "-m", "venv", str(ENV), external=True)
    if not stamp.exists() or stamp.read_text() != want:
        session.run(str(python), "-m", "pip", "install", "-q", *shlex.split(TORCH), "-e", f"{ROOT}[test,lint]",
                    external=True)  # fmt: skip
        stamp.write_text(want)


def run(session: nox.Session, tool: str, *args: str) -> None:
    """Run ``tool`` from the shared environment (nox itself resolves commands on its own PATH)."""
    shared_env(session)
    env = {"PATH": f"{ENV / 'bin'}{os.pathsep}{os.environ.get('PATH', '')}", "VIRTUAL_ENV": str(ENV)}
    session.run(str(ENV / "bin" / tool), *args, env=env, external=True)


@nox.session(python=False)
def env(session: nox.Session) -> None:
    """Only make (or bring up to date) ``.nox/shared``: what ``results/rerun.sh`` runs the study with."""
    shared_env(session)


@nox.session(python=False)
def tests(session: nox.Session) -> None:
    """The README's test command. ``-n auto --dist loadscope`` (pytest-xdist): one process per core, each
    module's tests in one process (its module fixtures built once); ``nox -s tests -- -n 0`` runs serially."""
    run(session, "pytest", "--benchmark-disable", "--durations=15", "-n", "auto", "--dist", "loadscope",
        *session.posargs)  # fmt: skip


@nox.session(python=False)
def lint(session: nox.Session) -> None:
    run(session, "ruff", "check", ".")
    run(session, "ruff", "format", "--check", ".")


@nox.session(python=False)
def bench(session: nox.Session) -> None:
    (ROOT / "results").mkdir(exist_ok=True)
    run(
        session,
        "pytest",
        "tests/benchmarks",
        "--benchmark-only",
        "--benchmark-json=results/bench.json",
        *session.posargs,
    )
    run(session, "stfbench", "bench-report", "results/bench.json", "--out", "results/bench.md")


@nox.session(python=False)
def main(session: nox.Session) -> None:
    """The default comparison: every registered method, seeds 0-2, quick preset, synthetic KITTI -> STF;
    prints the Table I and per-weather tables and writes them under results/tables/quick.

    ``nox -s main -- --preset ci`` passes options through to ``stfbench study``.
    """
    run(session, "stfbench", "study", "compare", "--seeds", "0", "1", "2", "--preset", "quick", *session.posargs)


@nox.session(python=False)
def method(session: nox.Session) -> None:
    """One registered method over seeds 0-2 on the quick preset (records under results/runs):
    ``nox -s method -- lga [stfbench run options]``. stfbench's registry checks the name; ``nox -s method``
    alone lists the registered methods."""
    if not session.posargs or session.posargs[0].startswith("-"):
        run(session, "stfbench", "methods")
        session.error("name a method: nox -s method -- NAME [stfbench run options]")
    name, *options = session.posargs
    run(session, "stfbench", "run", "--method", name, "--seeds", "0", "1", "2", "--preset", "quick", "--jobs", "2",
        *options)  # fmt: skip


@nox.session(python=False)
def compare(session: nox.Session) -> None:
    """Table I layout and the per-weather table: every method, 5 seeds, cpu preset; tables and figures."""
    run(session, "stfbench", "study", "compare", *session.posargs)


@nox.session(python=False)
def ablation(session: nox.Session) -> None:
    """Tables II (W x K) and III (C / L / Drop) against lidarweather."""
    run(session, "stfbench", "study", "ablation", *session.posargs)


@nox.session(python=False)
def synlidar(session: nox.Session) -> None:
    """Table IV layout: synthetic SynLiDAR-like -> STF-like."""
    run(session, "stfbench", "study", "synlidar", *session.posargs)


@nox.session(python=False)
def bridge(session: nox.Session) -> None:
    """A check, not in the paper: UniMix with each weather family held out of its bridge, by weather."""
    run(session, "stfbench", "study", "bridge", *session.posargs)


@nox.session(python=False)
def robustness(session: nox.Session) -> None:
    """The compare study's saved models (seeds 0-2) evaluated on the held-out KITTI-like scans corrupted in
    Robo3D's eight ways at three severities (no training); the mCE / mRR table and its heat map."""
    run(session, "stfbench", "robustness", *session.posargs)


@nox.session(python=False)
def results(session: nox.Session) -> None:
    """Every committed cpu table and figure, made again from the committed records (runs nothing): the four
    formats in results/tables/cpu, the figures in results/figures/cpu (all but Figure 5's, which needs the
    models) and each table's block in README.md; the robustness table once its records exist."""
    robustness = ["robustness"] * (ROOT / "results" / "robustness").is_dir()
    # the robustness records are the rerun's: until its run records replace results/runs, the runs they
    # scored (each row's STF-like target mIoU) are in results/runs-next
    rerun = ["--runs", "results/runs-next"] * (ROOT / "results" / "runs-next").is_dir()
    for name in ["compare", "weather", "ablation", "synlidar", "bridge", *robustness]:
        runs = rerun if name == "robustness" else []
        run(session, "stfbench", "table", name, *runs, "--out", "results/tables/cpu", "--figures",
            "results/figures/cpu", "--readme", "README.md")  # fmt: skip


@nox.session(python=False)
def regress(session: nox.Session) -> None:
    """Rerun the committed ci-preset records of every method; fails naming the method and metric."""
    run(session, "stfbench", "regress", "results/regress", *session.posargs)
