"""The committed results are what the committed records give: tables regenerate byte for byte, the
README shows exactly those tables, and the study used one schedule for every run."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from stfbench.methods import METHODS
from stfbench.studies import STUDIES
from stfbench.tables import TABLES, build, readme, render

REPO = Path(__file__).resolve().parents[1]
RUNS = REPO / "results" / "runs"
# the robustness records are the rerun's; until its run records replace results/runs they pair with these
ROBUSTNESS_RUNS = next(p for p in (REPO / "results" / "runs-next", RUNS) if p.is_dir())
TABLES_DIR = REPO / "results" / "tables" / "cpu"


@pytest.fixture(scope="module")
def regenerated():
    return {name: build(name, RUNS, "cpu") for name in TABLES}


@pytest.fixture(scope="module")
def robustness_markdown() -> str | None:
    """The robustness table's Markdown from the committed records (None until they are committed)."""
    if not (REPO / "results" / "robustness").is_dir():
        return None
    from stfbench.tables import robustness

    return robustness.markdown(robustness.build(REPO / "results" / "robustness", "cpu", runs_dir=ROBUSTNESS_RUNS))


@pytest.mark.parametrize("name", list(TABLES))
def test_committed_tables_regenerate_from_the_committed_records(regenerated, name):
    for fmt, ext in (("markdown", "md"), ("latex", "tex"), ("csv", "csv"), ("json", "json")):
        assert (TABLES_DIR / f"{name}.{ext}").read_text() == render(regenerated[name], fmt), f"{name}.{ext}"


def test_the_readme_shows_the_committed_robustness_table_once_its_records_are_committed(robustness_markdown):
    held = readme.block((REPO / "README.md").read_text(), "robustness")
    if robustness_markdown is None:
        assert held.strip() == ""  # nothing measured, nothing shown
        return
    assert held.strip() == robustness_markdown.strip(), "README's robustness table is stale: run `nox -s results`"


@pytest.mark.parametrize("name", list(TABLES))
def test_the_readme_shows_each_committed_table_as_measured(regenerated, name):
    held = readme.block((REPO / "README.md").read_text(), name)
    measured = render(regenerated[name], "markdown", reported=False)
    assert held.strip() == measured.strip(), f"README's {name} table is stale: run `nox -s results`"


def test_the_cpu_study_covers_every_method_with_five_seeds_and_every_ablation_row(regenerated):
    """Every registered method has a Table I row, except those the README names as not yet in the
    committed records (methods registered after the study ran): an honest gap, never a silent one."""
    compare = regenerated["compare"][0]
    readme = (REPO / "README.md").read_text()
    named = re.search(r"Methods added since \(issue #15\) are not in these records: ([^*]+)\*\*", readme)
    pending = [] if named is None else [label.strip() for label in named.group(1).split(",")]
    quoted = re.sub(r"\n> ?", " ", readme)  # the notes are block quotes over several lines
    rows = re.search(r"Rows added since \([^)]*\) are not in these records: ([^*]+)\*\*", quoted)
    pending_rows = [] if rows is None else [label.strip() for label in rows.group(1).split(";")]
    components = [r.label for r in STUDIES["components"].rows if r.label in pending_rows]
    assert compare.missing == pending  # exactly the rows the README says are missing, in table order
    assert {line.variant.split("[")[0] for line in compare.lines} | {METHODS[m].name for m in METHODS
            if METHODS[m].label in pending} == set(METHODS)  # fmt: skip
    assert all(line.miou.seeds == (0, 1, 2, 3, 4) for line in compare.lines)
    for table in regenerated["ablation"] + regenerated["synlidar"] + regenerated["bridge"]:
        rows = STUDIES[table.name].rows  # Table IV's: one per registered method
        missing = [r.label for r in rows if r.label in pending or r.label in pending_rows]
        assert table.missing == missing and all(line.miou.n >= 3 for line in table.lines), table.name
    assert len(regenerated["ablation"][1].lines) == len(STUDIES["components"].rows) - len(components)
    plain = [t for t in regenerated["compare"] if t.name == "plain_ce"]
    assert plain or "Table I rows under the papers' plain cross-entropy" in pending_rows  # run, or said to be missing
    assert all(line.miou.seeds == (0, 1, 2) for line in regenerated["bridge"][0].lines)  # the same seeds each
    for table in regenerated["compare"] + regenerated["ablation"] + regenerated["synlidar"] + regenerated["bridge"]:
        default = set(STUDIES[table.name].seeds)  # what `stfbench study` runs when no --seeds are given
        assert all(default <= set(line.miou.seeds) for line in table.lines), table.name  # so it starts none


def test_every_committed_record_is_complete_and_names_its_commit_and_a_dirty_one_is_said(regenerated):
    """A record made from uncommitted changes (``+dirty``) is not reproducible from the repository: the
    tables over it must say so (their environment note names the commit with ``+dirty``)."""
    records = [json.loads(p.read_text()) for p in RUNS.rglob("seed*.json")]
    assert records and all(r["status"] == "complete" and r["config"]["preset"] == "cpu" for r in records)
    assert all(len(r["environment"]["git_commit"].split("+")[0]) == 40 for r in records)
    dirty = {r["environment"]["git_commit"][:7] for r in records if r["environment"]["git_commit"].endswith("+dirty")}
    notes = " ".join(n for group in regenerated.values() for t in group for n in t.notes)
    assert all(f"{c}+dirty" in notes for c in dirty)


def quoted_intervals(prose: str) -> list[str]:
    """The differences with intervals that ``prose`` quotes (``+2.39 [+1.21, +3.46]``, a ratio's ``+0.059
    [+0.029, +0.094]``), each on one line however the prose wraps it. A value without a sign next to an
    interval is kept as it is: no table writes one, so it shows as a misquote."""
    number = r"\d+\.\d{1,3}"
    return [" ".join(q.split()) for q in re.findall(rf"[+-]?{number}\s+\[[+-]{number},\s+[+-]{number}\]", prose)]


def test_every_interval_the_readme_quotes_is_in_a_committed_table(regenerated, robustness_markdown):
    """The README's prose quotes differences like ``+2.39 [+1.21, +3.46]`` (or the robustness table's
    ``+8.5 [+6.9, +10.4]``); each must be measured."""
    readme = (REPO / "README.md").read_text()
    quoted = quoted_intervals(readme[readme.index("**What reproduces and what does not") :])
    tables = "".join(render(group, "markdown") for group in regenerated.values()) + (robustness_markdown or "")
    assert quoted and [q for q in quoted if q not in tables] == []


def test_every_interval_the_interim_section_quotes_is_in_the_rerun_records_tables():
    """While the rerun is under way the README reads its records so far (``results/runs-next``, the
    robustness records ``results/robustness``, rescored on main's tree) in its own section: Table I and
    the per-weather table are complete (seeds 0-4; the plain-CE rows 0-2, as their study has), and so is
    Table II (seeds 0-2); each interval quoted there, like ``+5.20 [+4.09, +6.26]``, a ratio's ``+0.074
    [+0.046, +0.100]`` or Table II's ``+3.30 [+1.69, +5.19]``, must be in their tables."""
    readme = (REPO / "README.md").read_text()
    if "### The rerun so far" not in readme:
        pytest.skip("no interim section: the rerun's records have replaced the study's")
    start = readme.index("### The rerun so far")
    quoted = quoted_intervals(readme[start : readme.index("\nThe old protocol's study", start)])
    from stfbench.tables import robustness

    runs = REPO / "results" / "runs-next"
    tables = render(build("compare", runs, "cpu"), "markdown") + render(build("ablation", runs, "cpu"), "markdown")
    tables += robustness.markdown(robustness.build(REPO / "results" / "robustness", "cpu", runs_dir=runs))
    assert quoted and [q for q in quoted if q not in tables] == []


def _benchmarks_section_and_report_rows() -> tuple[str, list[str]]:
    """The README's Benchmarks section, and the table rows of the committed ``results/bench.md``."""
    readme = (REPO / "README.md").read_text()
    section = readme[readme.index("## Benchmarks") : readme.index("## CI regression")]
    rows = [line for line in (REPO / "results" / "bench.md").read_text().splitlines() if line.startswith("| test_")]
    return section, rows


def test_the_readme_quotes_issue_5s_benchmark_figures_from_the_committed_bench_report():
    """The README's Benchmarks section states each of #5's figures (the adapter cues with their recall,
    the lga step on two backbones and in parts, the inference) and #15's (the slowest method's step
    against source_only's); each must be the committed ``results/bench.md``'s (so a new benchmark run
    cannot leave stale prose behind)."""
    section, rows = _benchmarks_section_and_report_rows()
    report = [line for line in rows if any(word in line for word in ("cues", "interleaved", "inference"))]
    assert len(report) == 12  # two cue rows, the step on two backbones, six parts, every method's, the inference
    for line in report:
        ratio = re.search(r"\| (?:(?:NOT )?met: )?(\d+\.\d\d) x [\w]+ +\|$", line).group(1)
        assert f"{ratio} x" in section, line
        recall = re.search(r"recall (\d\.\d+)", line)
        if recall:
            assert f"recall {float(recall.group(1)):.2f}" in section, line


def test_the_readme_names_every_target_the_committed_bench_report_misses():
    section, rows = _benchmarks_section_and_report_rows()
    missed = [line for line in rows if "NOT met" in line]
    words = ["no", "one", "two", "three", "four", "five", "six"]
    assert f"misses {words[len(missed)]} target" in section
    for line in missed:
        absolute = re.search(r"NOT met \((\d+\.\d) ms vs (\d+\.\d) ms\)", line)
        if absolute:  # quoted as "A ms against B ms"
            assert f"{absolute.group(1)} ms against {float(absolute.group(2)):g} ms" in section, line
        else:
            assert "**not met**" in section, line


def test_the_drop_shares_the_readme_quotes_are_the_committed_regression_records():
    readme = (REPO / "README.md").read_text()
    for method in ("perturbation", "pointdr", "lidarweather", "lga"):
        path = REPO / "results" / "regress" / "synthetic-kitti-to-synthetic-stf" / "ci" / method / "seed0.json"
        share = json.loads(path.read_text())["training"]["stats"]["drop_share"]
        assert f"`{method}` {100 * share['mean']:.3g} % (max {100 * share['max']:.3g} %)" in readme, method
