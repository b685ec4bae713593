"""Benchmarks record their target (from the issues) in ``extra_info``; timing never fails a test.

``stfbench bench-report`` turns ``results/bench.json`` into ``results/bench.md``, each figure next to
its target: an absolute time (``target_s``), a ratio to another benchmark of the same run
(``compare_to``, ``target_ratio``), measured side by side, or a ratio the benchmark measured itself
(``ratio``, ``ratio_to``, ``target_ratio``: interleaved rounds of the two).
"""

from __future__ import annotations

import pytest


@pytest.fixture
def target(benchmark):
    """``target(seconds, what, compare_to=None, ratio=None)``: note the target in the JSON report; a
    ``ratio`` without ``compare_to`` is judged against the ``ratio`` the benchmark records itself."""

    def note(seconds: float | None, what: str, compare_to: str | None = None, ratio: float | None = None) -> None:
        if seconds is not None:
            benchmark.extra_info["target_s"] = seconds
        if compare_to is not None:
            benchmark.extra_info["compare_to"] = compare_to
        if ratio is not None:
            benchmark.extra_info["target_ratio"] = ratio
        benchmark.extra_info["target"] = what

    return note
