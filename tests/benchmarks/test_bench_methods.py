"""One training step per method, measured side by side on the same batch (two 64 x 512 KITTI-like
scans, one thread), and the deployed model's inference time, which must not depend on the method."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stfbench.engine.presets import get_preset
from stfbench.engine.train import build
from stfbench.methods import Step, methods
from stfbench.scan import Scan
from stfbench.synth.worlds import simulate
from stfbench.taxonomy import get_label_map


@pytest.fixture(scope="module")
def batch():
    kitti = get_label_map("semantickitti")
    sweeps = [simulate("semantickitti", 0, k)[0] for k in range(3)]
    return [Scan(s.points, kitti.apply(s.raw), scan_id=f"00/{k:06d}") for k, s in enumerate(sweeps)]


def _step(name, batch):
    torch.set_num_threads(1)
    config = {"seed": 0, "method": name, "params": {}, "backbone": "rangeunet", "backbone_params": {}}
    backbone, method = build(config, get_preset("ci"), len(batch), torch.device("cpu"))
    backbone.train()
    modules = method.modules()
    params = list(backbone.parameters()) + (list(modules.parameters()) if modules is not None else [])
    opt = torch.optim.SGD(params, lr=0.01)
    it = {"n": 0}

    def one():
        rng = np.random.default_rng(it["n"])
        scans = [method.augment(s, rng, batch) for s in batch[:2]]
        step = Step(backbone, scans, it["n"], 40, rng, torch.device("cpu"), batch)
        loss = sum(method.training_step(step).values())
        opt.zero_grad()
        loss.backward()
        opt.step()
        method.after_step(step, {})
        it["n"] += 1

    return one, backbone


@pytest.mark.parametrize("name", ["source_only", "lidarweather", "lga"])
def test_training_step_per_method(benchmark, target, batch, name):
    if name == "lga":
        target(None, "one lga step at most 1.15 x one lidarweather (learned) step",
               "test_training_step_per_method[lidarweather]", 1.15)  # fmt: skip
    one, _ = _step(name, batch)
    one()
    benchmark.pedantic(one, rounds=3, iterations=1)


@pytest.mark.parametrize("name", sorted(methods()))
def test_deployed_inference_is_the_same_for_every_method(benchmark, target, batch, name):
    target(None, "inference time of the deployed model equal to source_only's (within 10 % timing noise)",
           "test_deployed_inference_is_the_same_for_every_method[source_only]", 1.1)  # fmt: skip
    _, backbone = _step(name, batch)
    model = backbone.eval()
    preds = benchmark.pedantic(lambda: model.predict(batch[:1]), rounds=3, iterations=1)
    assert len(preds[0]) == len(batch[0])
