"""``results/bench.md`` from pytest-benchmark's JSON: every benchmark's time next to its target.

A target is an absolute time (``extra_info["target_s"]``), a ratio to another benchmark of the same
run (``compare_to`` and ``target_ratio``: at most that many times the other's mean), or a ratio the
benchmark measured itself in interleaved rounds (``ratio`` against ``ratio_to``, and ``target_ratio``),
which a drift of the machine's speed between benchmarks cannot bias. All were measured on the same
machine in the same run. The report states the machine and never hides a miss.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .errors import StfbenchError
from .formats import write_bytes_atomic


def load(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as err:
        raise StfbenchError(f"{path}: not a pytest-benchmark JSON file ({err})") from None
    benchmarks = data.get("benchmarks") if isinstance(data, dict) else None
    if not isinstance(benchmarks, list):
        raise StfbenchError(f"{path}: no 'benchmarks' list; write it with pytest --benchmark-json")
    for k, b in enumerate(benchmarks):
        stats = b.get("stats") if isinstance(b, dict) else None
        if not (isinstance(b, dict) and isinstance(b.get("name"), str) and isinstance(stats, dict)
                and all(isinstance(stats.get(key), (int, float)) for key in ("mean", "min"))
                and isinstance(b.get("extra_info", {}), dict)):  # fmt: skip
            raise StfbenchError(f"{path}: benchmark {k} is not a pytest-benchmark entry (a name, and stats with "
                                "a mean and a min)")  # fmt: skip
    return data


def _seconds(s: float) -> str:
    return f"{s * 1e3:.1f} ms" if s < 1 else f"{s:.2f} s"


def rows(data: dict[str, Any]) -> list[tuple[str, str, str, str, str]]:
    """``(benchmark, mean, min, target, verdict)`` per benchmark."""
    by_name = {b["name"]: b for b in data["benchmarks"]}
    out = []
    for b in data["benchmarks"]:
        info, mean = b.get("extra_info", {}), b["stats"]["mean"]
        goal, verdict = info.get("target", ""), ""
        if "target_s" in info:
            verdict = (
                "met" if mean <= info["target_s"] else "NOT met"
            ) + f" ({_seconds(mean)} vs {_seconds(info['target_s'])})"
        elif "ratio" in info:
            verdict = f"{info['ratio']:.2f} x {info.get('ratio_to', '?')}"
            if info.get("target_ratio") is not None:
                verdict = ("met: " if info["ratio"] <= info["target_ratio"] else "NOT met: ") + verdict
        elif "compare_to" in info:
            ref = by_name.get(info["compare_to"])
            if ref is None:
                verdict = f"reference {info['compare_to']} not in this run"
            else:
                ratio = mean / ref["stats"]["mean"]
                verdict = f"{ratio:.2f} x {info['compare_to'].split('[')[-1].rstrip(']')}"
                if info.get("target_ratio") is not None:
                    verdict = ("met: " if ratio <= info["target_ratio"] else "NOT met: ") + verdict
        extra = [f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in info.items()
                 if k not in ("target", "target_s", "compare_to", "target_ratio", "ratio", "ratio_to")]  # fmt: skip
        if extra:
            goal += f" ({', '.join(extra)})" if goal else ", ".join(extra)
        out.append((b["fullname"].split("::")[-1] if "fullname" in b else b["name"], _seconds(mean),
                    _seconds(b["stats"]["min"]), goal, verdict))  # fmt: skip
    return out


def markdown(data: dict[str, Any]) -> str:
    from tabulate import tabulate

    m = data.get("machine_info", {})
    commit = data.get("commit_info", {})
    head = (f"# Benchmarks\n\n{data.get('datetime', '')}; {m.get('cpu', {}).get('brand_raw', m.get('processor', ''))}, "
            f"{m.get('cpu', {}).get('count', '?')} cores, Python {m.get('python_version', '?')}; commit "
            f"{str(commit.get('id', '?'))[:10]}{' (dirty)' if commit.get('dirty') else ''}. One thread per benchmark; "
            "ratios compare benchmarks of this same run, or rounds interleaved within one. "
            "Timing never fails a test.\n\n")  # fmt: skip
    table = tabulate(rows(data), headers=("benchmark", "mean", "min", "target", "verdict"), tablefmt="github")
    return head + table + "\n"


def write(json_path: Path, out: Path) -> Path:
    write_bytes_atomic(Path(out), markdown(load(json_path)).encode())
    return Path(out)
