"""results/rerun.sh, the committed study's driver: valid bash, every command one the CLI accepts, and every
study of stfbench.studies run by it (a study added later would otherwise be left out of the rerun)."""

from __future__ import annotations

import os
import re
import shlex
import signal
import subprocess
from pathlib import Path

from stfbench.cli import build_parser
from stfbench.studies import STUDIES, needed

SCRIPT = Path(__file__).resolve().parents[1] / "results" / "rerun.sh"
#: what the script's ``stfbench`` function adds to each command
ADDED = ["--preset", "cpu", "--runs", "runs", "--tables", "tables", "--no-figures"]


def commands() -> list[list[str]]:
    found = []
    for line in SCRIPT.read_text().splitlines():
        m = re.match(r"\s+stfbench (study|robustness)\b(.*)", line)
        if m:
            words = shlex.split(f"{m.group(1)} {m.group(2)}", comments=True)
            found.append([w.replace("$ROB", "rob") for w in words])
    return found


def test_the_rerun_script_is_valid_bash():
    subprocess.run(["bash", "-n", str(SCRIPT)], check=True)


def test_each_of_its_commands_is_one_the_cli_accepts():
    cmds = commands()
    assert len(cmds) >= 5
    for words in cmds:
        args = build_parser().parse_args([*words, *ADDED])  # argparse exits on anything it refuses
        assert args.preset == "cpu"


def test_it_runs_every_study_and_scores_table_i_as_it_goes():
    cmds = commands()
    names = [w[1] for w in cmds if w[0] == "study"]
    assert {s.name for n in names for s in needed([n])[0]} == set(STUDIES)
    assert "--robustness" in cmds[0] and cmds[0][1] == "compare"  # seeds 0-2 first, scored as they end
    assert cmds[-1][0] == "robustness"  # the table, and anything a stop left unscored


FAKE_PYTHON = """#!/usr/bin/env bash
# stands in for the study's python: logs each stfbench command; stops or fails where the test asks
[ "$1" = "-c" ] && { echo X86_TEST; exit 0; }
echo "$*" >> "$CALLS"
if [ -n "$INTERRUPT_AT" ] && [[ "$*" == *"$INTERRUPT_AT"* ]]; then kill -INT "$PPID"; exit 130; fi
if [ -n "$FAIL_AT" ] && [[ "$*" == *"$FAIL_AT"* ]]; then exit 1; fi
exit 0
"""


def drive(tmp_path: Path, **env: str) -> tuple[int, list[str], str]:
    """Run a copy of the script in a one-commit repository with a stand-in python: its exit status, the
    stfbench commands it ran, and its log."""
    repo = tmp_path / "repo"
    (repo / "results").mkdir(parents=True)
    (repo / "results" / "rerun.sh").write_text(SCRIPT.read_text())
    git = ["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t"]
    for args in (["init", "-q"], ["add", "."], ["commit", "-q", "-m", "one"]):
        subprocess.run([*git, *args], check=True)
    fake = tmp_path / "python"
    fake.write_text(FAKE_PYTHON)
    fake.chmod(0o755)
    calls, work = tmp_path / "calls.txt", tmp_path / "work"
    env = {**os.environ, "STFBENCH_RERUN_PYTHON": str(fake), "CALLS": str(calls), "INTERRUPT_AT": "",
           "FAIL_AT": "", **env}  # fmt: skip
    # SIGINT at its default, as from a terminal: a shell started with it ignored (a background job of a
    # non-interactive shell, as a CI runner may start the tests) cannot trap it
    done = subprocess.run(["bash", str(repo / "results" / "rerun.sh"), "HEAD", str(work)], env=env, timeout=60,
                          preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    ran = [line.split(" --preset")[0] for line in calls.read_text().splitlines()] if calls.exists() else []
    return done.returncode, ran, (work / "log.txt").read_text()


def test_a_failing_step_is_logged_and_the_others_still_run(tmp_path):
    code, ran, log = drive(tmp_path, FAIL_AT="study ablation")
    assert code == 1 and len(ran) == len(commands())  # every step ran
    assert "STUDY INCOMPLETE: study ablation failed" in log and "STUDY COMPLETE" not in log


def test_an_interrupt_stops_the_driver_after_the_step_in_progress(tmp_path):
    code, ran, log = drive(tmp_path, INTERRUPT_AT="--seeds 0 1 2")
    assert code == 130 and len(ran) == 1 and ran[0].startswith("-m stfbench study compare --seeds 0 1 2 ")
    assert log.rstrip().endswith("STUDY STOPPED: interrupted; the same command resumes")


def test_a_whole_run_says_it_is_complete(tmp_path):
    code, ran, log = drive(tmp_path)
    assert code == 0 and len(ran) == len(commands()) and log.rstrip().endswith("STUDY COMPLETE")
