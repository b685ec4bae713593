"""The benchmark summary puts each figure next to its target and never hides a miss."""

from __future__ import annotations

import json

from stfbench.benchreport import markdown, rows
from stfbench.cli import main


def bench(name, mean, **info):
    return {"name": name, "fullname": f"tests/benchmarks/x.py::{name}", "stats": {"mean": mean, "min": mean * 0.9},
            "extra_info": info}  # fmt: skip


DATA = {"benchmarks": [
    bench("read", 0.004, target_s=0.005, target="read <= 5 ms"),
    bench("slow", 0.009, target_s=0.005, target="read <= 5 ms"),
    bench("step[lidarweather]", 0.60),
    bench("step[lga]", 0.90, compare_to="step[lidarweather]", target_ratio=1.15, target="lga <= 1.15 x"),
    bench("cues", 0.10, compare_to="kd", target_ratio=1.0, target="no slower", recall=0.75),
    bench("kd", 0.20),
    bench("pair[rangeunet]", 1.5, ratio=1.2, ratio_to="lidarweather", target_ratio=1.15, target="lga <= 1.15 x",
          lga_s=0.8),
    bench("pair[minkunet]", 12.0, ratio=1.05, ratio_to="lidarweather", target_ratio=1.15, target="lga <= 1.15 x"),
], "machine_info": {"cpu": {"brand_raw": "test cpu", "count": 2}, "python_version": "3.11"}}  # fmt: skip


def test_each_benchmark_is_judged_against_its_target():
    verdicts = {r[0]: r[4] for r in rows(DATA)}
    assert verdicts["read"].startswith("met") and verdicts["slow"].startswith("NOT met")
    assert verdicts["step[lga]"] == "NOT met: 1.50 x lidarweather"
    assert verdicts["cues"] == "met: 0.50 x kd"
    assert "recall 0.75" in next(r[3] for r in rows(DATA) if r[0] == "cues")
    # a ratio the benchmark measured itself (interleaved rounds) is judged as it stands, not against a mean
    assert verdicts["pair[rangeunet]"] == "NOT met: 1.20 x lidarweather"
    assert verdicts["pair[minkunet]"] == "met: 1.05 x lidarweather"
    pair = next(r[3] for r in rows(DATA) if r[0] == "pair[rangeunet]")
    assert "lga_s 0.8" in pair and "ratio_to" not in pair  # the verdict says it
    assert "test cpu, 2 cores" in markdown(DATA)


def test_bench_report_cli_writes_markdown_and_refuses_other_json(tmp_path, capsys):
    good, bad = tmp_path / "bench.json", tmp_path / "other.json"
    good.write_text(json.dumps(DATA))
    bad.write_text(json.dumps({"x": 1}))
    assert main(["bench-report", str(good), "--out", str(tmp_path / "bench.md")]) == 0
    assert "NOT met: 1.50 x lidarweather" in (tmp_path / "bench.md").read_text()
    assert main(["bench-report", str(bad), "--out", str(tmp_path / "b.md")]) == 2
    assert "no 'benchmarks' list" in capsys.readouterr().err


def test_a_missing_file_is_named(tmp_path, capsys):
    assert main(["bench-report", str(tmp_path / "nothing.json")]) == 2
    assert "nothing.json" in capsys.readouterr().err
