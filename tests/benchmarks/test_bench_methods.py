"""One training step per method on the same batch (two 120k-point KITTI-like scans, one thread), and
the deployed model's inference time, which must not depend on the method.

The step is measured on two backbones: the study's ``rangeunet`` (64 x 512, with the ``cpu`` preset's
recipe: 16 base channels, weighted cross-entropy + Lovász, float32 as it trains), and
the papers' MinkUNet (0.05 m voxels, half width, on 20k-point subsamples of the same scans, as in the
backbone benchmark: a full-scan MinkUNet step takes 20-40 s on one core and varied by a third between
rounds), where lga's adapter was claimed to be light. Epsilon is set to 0 for both DQN methods, so
every step is greedy: the worst case for ``lga``, whose all-region adapter pass runs only on greedy
steps (a run explores about a fifth of its steps).

Ratios are measured interleaved (each round runs one call of each, the ratio is of the medians),
because this machine's speed drifts between benchmarks by more than the targets' margins. The parts
benchmark says where lga's rangeunet step time goes."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
import torch

from stfbench.engine.presets import get_preset
from stfbench.engine.train import build
from stfbench.methods import METHODS, Step
from stfbench.scan import Scan
from stfbench.synth.worlds import simulate
from stfbench.taxonomy import get_label_map


@pytest.fixture(scope="module")
def batch():
    kitti = get_label_map("semantickitti")
    sweeps = [simulate("semantickitti", 0, k)[0] for k in range(3)]
    return [Scan(s.points, kitti.apply(s.raw), scan_id=f"00/{k:06d}") for k, s in enumerate(sweeps)]


BACKBONES = {"rangeunet": {}, "minkunet": {"voxel": 0.05, "cr": 0.5}}


def _step(name, batch, backbone_name="rangeunet", params=None, same_augmentation=False, preset="ci"):
    """A closure that runs one training step of ``name`` (a fresh augmentation each call, or the first
    one every time with ``same_augmentation``) with ``preset``'s recipe (its backbone parameters, class
    weights, Lovász term and autocast; ``ci``: the backbone of ``BACKBONES``), and the backbone."""
    torch.set_num_threads(1)
    recipe = get_preset(preset)
    config = {"seed": 0, "method": name, "params": params or {}, "backbone": backbone_name,
              "backbone_params": recipe.backbone_params if preset != "ci" else BACKBONES[backbone_name]}  # fmt: skip
    if backbone_name == "minkunet":
        batch = [s.subset(np.random.default_rng(0).choice(len(s), 20_000, replace=False)) for s in batch]
    backbone, method = build(config, recipe, len(batch), torch.device("cpu"))
    if getattr(method, "dqn", None) is not None:  # greedy steps only (see the module docstring)
        method.dqn.config = dataclasses.replace(method.dqn.config, eps_start=0.0, eps_end=0.0)
    backbone.train()
    modules = method.modules()
    params = list(backbone.parameters()) + (list(modules.parameters()) if modules is not None else [])
    opt = torch.optim.SGD(params, lr=0.01)
    it = {"n": 0}

    def one():
        rng = np.random.default_rng(0 if same_augmentation else it["n"])
        scans = [method.augment(s, rng, batch) for s in batch[:2]]
        step = Step(backbone, scans, it["n"], 40, rng, torch.device("cpu"), batch, recipe.class_weighting,
                    recipe.autocast, recipe.lovasz)  # fmt: skip
        loss = sum(method.training_step(step).values())
        opt.zero_grad()
        loss.backward()
        opt.step()
        method.after_step(step, {})
        it["n"] += 1

    return one, backbone


ROUNDS = {"rangeunet": 5, "minkunet": 3}


@pytest.mark.parametrize("backbone_name", list(BACKBONES))
def test_training_step_source_only(benchmark, batch, backbone_name):
    """The backbone's own step (two scans, one branch; rangeunet on the cpu recipe, as the interleaved
    benchmarks): what lidarweather and lga add to it is in their medians."""
    one, _ = _step("source_only", batch, backbone_name, preset="cpu" if backbone_name == "rangeunet" else "ci")
    if not benchmark.disabled:  # a warm-up round; `nox -s tests` runs each benchmark once, untimed
        one()
    benchmark.pedantic(one, rounds=ROUNDS[backbone_name], iterations=1)


def _interleaved(benchmark, calls, rounds):
    """Time the ``calls`` (name -> closure) in turn, once each per round; record their medians and the
    ratio of the slowest other one's to the first one's (``ratio``, ``ratio_to``, ``slowest``)."""
    times: dict[str, list[float]] = {name: [] for name in calls}
    if not benchmark.disabled:  # a warm-up round; `nox -s tests` runs each benchmark once, untimed
        for call in calls.values():
            call()

    def each():
        for name, call in calls.items():
            start = time.perf_counter()
            call()
            times[name].append(time.perf_counter() - start)

    benchmark.pedantic(each, rounds=rounds, iterations=1)
    medians = {name: float(np.median(t)) for name, t in times.items()}
    first, *others = medians
    slowest = max(others, key=medians.__getitem__)
    benchmark.extra_info.update({f"{name}_s": m for name, m in medians.items()})
    benchmark.extra_info.update(ratio_to=first, ratio=medians[slowest] / medians[first])
    if len(others) > 1:
        benchmark.extra_info["slowest"] = slowest


@pytest.mark.parametrize("backbone_name", list(BACKBONES))
def test_lga_step_against_lidarweather_interleaved(benchmark, target, batch, backbone_name):
    """#5's step target, measured in pairs: every round times one lidarweather step and then one lga
    step, so a drift of this machine's speed (10-40 % between benchmarks here) falls on both; the ratio
    is of the two medians. The benchmark's own time is the pair's."""
    preset = "cpu" if backbone_name == "rangeunet" else "ci"  # the study's recipe; MinkUNet as BACKBONES
    target(None, f"one greedy lga step at most 1.15 x one greedy lidarweather (learned) step, {backbone_name} "
           f"({preset} preset), interleaved pairs", ratio=1.15)  # fmt: skip
    steps = {name: _step(name, batch, backbone_name, preset=preset)[0] for name in ("lidarweather", "lga")}
    _interleaved(benchmark, steps, rounds=2 * ROUNDS[backbone_name] if backbone_name == "rangeunet" else 3)


def test_every_methods_step_against_source_only_interleaved(benchmark, target, batch):
    """Issue #15: each method's training step against source_only's, on the committed study's recipe
    (the ``cpu`` preset's backbone, loss and autocast), one call of each per round; a method's ratio is
    what one of its runs costs against a source_only run of the study."""
    target(None, "every method's step on the cpu preset's recipe, interleaved, against source_only's")
    names = ["source_only", *[n for n in METHODS if n != "source_only"]]
    _interleaved(benchmark, {name: _step(name, batch, preset="cpu")[0] for name in names}, rounds=3)
    medians = {n: benchmark.extra_info[f"{n}_s"] for n in names}
    benchmark.extra_info.update({f"{n}_x": round(medians[n] / medians["source_only"], 2) for n in names[1:]})


def _cached_geometry(lga_module):
    real, cache = lga_module.geometry, {}

    def geometry(scan, params):
        key = (scan.xyz.tobytes(), params)
        if key not in cache:
            cache[key] = real(scan, params)
        return cache[key]

    return geometry


def _memoised_choice(lga_class):
    real, memo = lga_class._choose, {}

    def choose(self, voxel_region, rest, inputs, rng, taken, cache):
        key = voxel_region.tobytes()
        if key not in memo:
            memo[key] = real(self, voxel_region, rest, inputs, rng, taken, cache)
        else:
            self.dqn.explore(len(rest), rng)  # the same draw as a real choice
        return memo[key]

    return choose


# Where lga's rangeunet step time goes (#5): both steps see the same augmentation every round, so the
# geometry can be cached and the greedy choice memoised; and what other pooling or window sizes cost.
PARTS = {
    "as is": ({}, False, False),
    "geometry cached": ({}, True, False),
    "geometry cached, choice memoised": ({}, True, True),
    "pool=0.3": ({"pool": 0.3}, False, False),
    "pool=0.4": ({"pool": 0.4}, False, False),
    "window=128": ({"window": 128}, False, False),
}


@pytest.mark.parametrize("part", list(PARTS))
def test_lga_step_parts_interleaved(benchmark, target, batch, monkeypatch, part):
    import stfbench_methods.lga as lga_module

    params, cache_geometry, memoise_choice = PARTS[part]
    target(None, f"lga step against lidarweather, rangeunet (cpu preset), same augmentation every step: {part}")
    if cache_geometry:
        monkeypatch.setattr(lga_module, "geometry", _cached_geometry(lga_module))
    if memoise_choice:
        monkeypatch.setattr(lga_module.LGA, "_choose", _memoised_choice(lga_module.LGA))
    steps = {"lidarweather": _step("lidarweather", batch, same_augmentation=True, preset="cpu")[0],
             "lga": _step("lga", batch, params=params, same_augmentation=True, preset="cpu")[0]}  # fmt: skip
    _interleaved(benchmark, steps, rounds=8)


def test_deployed_inference_is_the_same_for_every_method(benchmark, target, batch):
    """Every method's deployed model predicts one scan in turn, once per round (interleaved, like the
    steps: separate benchmarks of these identical models differed by up to 20 %)."""
    target(None, "inference time of every method's deployed model equal to source_only's (within 10 % timing "
           "noise), interleaved", ratio=1.1)  # fmt: skip
    names = ["source_only", *sorted(set(METHODS) - {"source_only"})]
    models = {name: _step(name, batch)[1].eval() for name in names}
    assert all(len(m.predict(batch[:1])[0]) == len(batch[0]) for m in models.values())
    _interleaved(benchmark, {name: (lambda m=m: m.predict(batch[:1])) for name, m in models.items()}, rounds=10)
