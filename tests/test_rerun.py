"""results/rerun.sh, the committed study's driver: valid bash, every command one the CLI accepts, and every
study of stfbench.studies run by it (a study added later would otherwise be left out of the rerun)."""

from __future__ import annotations

import re
import shlex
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
