"""The synthetic worlds are the same bytes on every machine: their elementary functions
(:mod:`stfbench.portable`) use IEEE basic operations only, and no data module calls a numpy loop that
numpy picks by the CPU."""

from __future__ import annotations

import ast
import filecmp
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from stfbench import portable as pm
from stfbench.records import numpy_cpu_targets

SRC = Path(pm.__file__).resolve().parent
#: the modules whose results become files (worlds, corrupted trees) and so digests and record keys
DATA_MODULES = sorted((SRC / "synth").glob("*.py")) + [SRC / "geometry.py", SRC / "corruptions.py"]
#: numpy calls whose loop numpy chooses by CPU (SVML / AVX-512 kernels, BLAS kernels, einsum's SIMD sums)
DISPATCHED = {
    "sin", "cos", "tan", "arcsin", "arccos", "arctan", "arctan2", "hypot", "exp", "exp2", "expm1", "log",
    "log2", "log10", "log1p", "power", "float_power", "sinh", "cosh", "tanh", "cbrt", "einsum", "dot", "matmul",
    "inner", "tensordot", "linalg",
}  # fmt: skip

RNG = np.random.default_rng(7)


def ulps(got, want) -> float:
    got, want = np.asarray(got), np.asarray(want)
    ok = np.isfinite(want) & (want != 0)
    return float(np.max(np.abs(got[ok] - want[ok]) / np.spacing(np.abs(want[ok]))))


N = 30_000


@pytest.mark.parametrize(
    "name, x, exact",
    [
        ("sin", np.concatenate([RNG.uniform(-1, 1, N), RNG.uniform(-1e4, 1e4, N)]), math.sin),
        ("cos", np.concatenate([RNG.uniform(-1, 1, N), RNG.uniform(-1e4, 1e4, N)]), math.cos),
        ("exp", np.concatenate([RNG.uniform(-30, 30, N), RNG.uniform(-740, 705, N)]), math.exp),
        ("log", np.concatenate([RNG.uniform(0.5, 2, N), np.exp(RNG.uniform(-700, 700, N))]), math.log),
        ("arctan", np.concatenate([RNG.uniform(-3, 3, N), RNG.standard_cauchy(N)]), math.atan),
        ("arcsin", RNG.uniform(-1, 1, N), math.asin),
    ],
)
def test_each_function_is_within_5_ulp_of_the_c_librarys(name, x, exact):
    """The C library is within about 1 ulp of the exact value, these within 3.5 (measured with mpmath);
    numpy's own loops are not the reference: SVML's differ from the C library's by up to 4 ulp."""
    assert ulps(getattr(pm, name)(x), np.array([exact(v) for v in x])) <= 5


def test_arctan2_is_right_in_every_quadrant_and_at_signed_zeros():
    y, x = RNG.normal(size=(2, N)) * np.exp(RNG.uniform(-6, 6, (2, N)))
    assert ulps(pm.arctan2(y, x), np.array([math.atan2(a, b) for a, b in zip(y, x, strict=True)])) <= 5
    for yv in (0.0, -0.0, 1.0, -1.0):
        for xv in (0.0, -0.0, 1.0, -1.0):
            got, want = pm.arctan2(yv, xv), float(np.arctan2(yv, xv))
            assert got == want and np.signbit(got) == np.signbit(want), (yv, xv)


def test_power_is_within_its_error_bound_and_exact_for_squares():
    x = np.exp(RNG.uniform(-14, 14, 200_000))  # |p ln x| <= 14: relative error ~ (|p ln x| + 4) ulp
    for p in (0.75, 1 / 3, 0.25, -0.21, -0.87, 2.5):
        assert ulps(pm.power(x, p), x**p) <= 4 + 14 * abs(p) * 2
    assert np.array_equal(pm.power(x, 2.0), x * x)
    assert pm.power(0.0, 0.5) == 0.0
    with pytest.raises(ValueError, match="x >= 0"):
        pm.power(np.array([-1.0]), 0.5)


def test_special_values_and_scalars():
    assert pm.exp(0.0) == 1.0 and pm.log(1.0) == 0.0 and pm.sin(0.0) == 0.0 and pm.cos(0.0) == 1.0
    assert pm.exp(np.inf) == np.inf and pm.exp(-np.inf) == 0.0 and pm.log(0.0) == -np.inf
    assert np.isnan(pm.log(-1.0)) and np.isnan(pm.exp(np.nan)) and np.isnan(pm.sin(np.inf))
    assert pm.arcsin(1.0) == np.pi / 2 and pm.arcsin(-1.0) == -np.pi / 2 and np.isnan(pm.arcsin(1.5))
    assert isinstance(pm.sin(0.5), float) and pm.sin(np.array([0.5])).shape == (1,)
    x = RNG.uniform(-40, 40, 1000)
    s, c = pm.sincos(x)
    assert np.array_equal(s, pm.sin(x)) and np.array_equal(c, pm.cos(x))  # one reduction, the same bits
    assert pm.sincos(0.5) == (pm.sin(0.5), pm.cos(0.5))
    assert pm.hypot(3.0, 4.0) == 5.0
    with pytest.raises(ValueError, match="the reduction loses accuracy"):
        pm.sin(np.array([0.5, 1e9]))  # beyond 2**20 pi/2: refused, not silently wrong
    xyz = RNG.normal(size=(100, 4)).astype(np.float32)
    assert np.allclose(pm.norm3(xyz), np.linalg.norm(xyz[:, :3], axis=1), rtol=1e-6)


def dispatched_calls(path: Path) -> list[str]:
    """``np.<name>`` calls and ``@`` products in one module whose loop numpy chooses by CPU."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "np":
            if node.attr in DISPATCHED:
                found.append(f"{path.name}:{node.lineno} np.{node.attr}")
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.MatMult):
            found.append(f"{path.name}:{node.lineno} @")
    return found


def test_the_data_modules_call_no_cpu_dispatched_numpy_function():
    assert len(DATA_MODULES) > 5
    assert [c for p in DATA_MODULES for c in dispatched_calls(p)] == []


def test_the_guard_sees_a_dispatched_call(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import numpy as np\nr = np.sqrt(np.einsum('ij,ij->i', a, a))\nb = q @ p\n")
    assert sorted(dispatched_calls(bad)) == ["bad.py:2 np.einsum", "bad.py:3 @"]


def _dispatch_features() -> list[str]:
    targets = numpy_cpu_targets()
    return targets[1] if targets else []


@pytest.mark.skipif(not _dispatch_features(), reason="numpy dispatches to nothing beyond its baseline on this CPU")
@pytest.mark.parametrize("domain", ["semanticstf", "semantickitti"])
def test_a_world_is_the_same_bytes_whatever_simd_numpy_uses(tmp_path, domain):
    """numpy's best loops for this CPU against its baseline loops (``NPY_DISABLE_CPU_FEATURES``): the
    generator written with numpy's transcendental functions failed this on an AVX2 machine (fog and
    intensity went through float32 SIMD loops), and across AVX-512 and AVX2 machines every world differed."""
    trees = []
    for name, disabled in (("best", None), ("baseline", " ".join(_dispatch_features()))):
        env = {k: v for k, v in os.environ.items() if k != "NPY_DISABLE_CPU_FEATURES"}
        if disabled:
            env["NPY_DISABLE_CPU_FEATURES"] = disabled
        out = tmp_path / name
        cmd = [sys.executable, "-m", "stfbench", "synth", domain, str(out), "--scans", "3", "--seed", "5"]
        subprocess.run(cmd, env=env, check=True, capture_output=True)
        trees.append(out)
    files = sorted(p.relative_to(trees[0]) for p in trees[0].rglob("*") if p.is_file())
    assert len(files) >= 6 and files == sorted(p.relative_to(trees[1]) for p in trees[1].rglob("*") if p.is_file())
    assert [f for f in files if not filecmp.cmp(trees[0] / f, trees[1] / f, shallow=False)] == []
