"""``lidarweather``: LiDARWeather (Park et al., ECCV 2024): Selective Jittering and Learnable Point Drop.

Paper: Selective Jittering (SJ) jitters points in random depth or angle ranges to mimic geometric
perturbation; Learnable Point Drop (LPD) is a DQN agent that learns which erasures hurt the network
most, with a state built from loss and uncertainty statistics and the increase of the segmentation
loss as reward; the network trains on the SJ branch and the dropped branch jointly.

Released code (``shared/reference/methods.md`` 1-2, 6.3-6.4): SJ as in
:func:`stfbench.augment.selective_jitter` (intensity noise sigma 1.0, as released, a parameter here);
LPD's per-point softmax policy cannot learn (its outputs are ~1/N), so the released LPD amounts to
"with probability epsilon(t) = 0.05 + 0.85 exp(-t / 1000) drop each point with probability 0.5";
loss ``L_sj + L_drop``.

Variants (``--set lpd=...``):

* ``released``: exactly that; the decay of 1000 samples is 1.4 % of the released run's samples, so it is
  scaled to ``released_decay`` (default 0.014) of this preset's samples.
* ``learned`` (default, the paper's intent): a region-level DQN (:mod:`stfbench.pointdrop`): regions are
  ``region``-metre cells, the state of a region is ``[log1p(points) / 5, its mean entropy, the scan's
  mean entropy, the scan's SJ loss]`` (loss and uncertainty statistics, no geometry cues), actions are
  drop ratios ``(0.1, 0.3, 0.5)``, reward ``L_drop - L_sj - lambda * gt_ratio``. ``gt_ratio=things``
  (default) counts the region's thing-class points, the paper's intent of sparing rare objects;
  ``gt_ratio=released`` counts what GA-PointDrop's code counts, every label but car, ignore included (a
  bug: it rewards dropping car-dominated regions). Epsilon is ``0.05 + 0.85 exp(-t / T)``, ``t`` counting
  samples, with the time constant ``T`` = ``eps_decay`` of the preset's samples (default 0.2: epsilon
  is 0.36 after a fifth of the run and 0.06 at its end). The released ``T`` of 3000 samples is about
  4 % of the released run's samples: that share would end exploration after a few dozen scans here (80
  of the cpu preset's 2000), and 3000 samples as such would leave epsilon at 0.49 when the cpu run ends.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from stfbench import augment as A
from stfbench import pointdrop as P
from stfbench.config import param
from stfbench.geometry import group_means
from stfbench.methods import METHODS, Method


@dataclass(frozen=True)
class Params:
    lpd: Literal["learned", "released"] = param("learned", "point-drop variant")
    intensity_sigma: float = param(1.0, "SJ intensity noise (released: 1.0)", ge=0)
    drop_weight: float = param(1.0, "weight of the dropped branch's loss", ge=0)
    released_ratio: float = param(0.5, "lpd=released: share of points dropped", ge=0, le=1)
    released_decay: float = param(0.014, "lpd=released: epsilon decay, share of samples", gt=0, le=1)
    eps_decay: float = param(0.2, "lpd=learned: epsilon decay, share of samples", gt=0, le=1)
    region: float = param(1.0, "lpd=learned: region cell size, m", gt=0)
    gt_lambda: float = param(0.5, "lpd=learned: penalty on gt_ratio", ge=0)
    gt_ratio: Literal["things", "released"] = param("things", "what gt_ratio counts")


@METHODS.register
class LiDARWeather(Method):
    name = "lidarweather"
    label = "LiDARWeather"
    paper_row = "LiDARWeather"
    drops_points = True
    Params = Params
    summary = "Selective Jittering + Learnable Point Drop (learned region DQN or the released random drop)"

    def __init__(self, params, context):
        super().__init__(params, context)
        self.total_samples = context.iterations * context.batch_size
        self.samples = 0  # lpd=released: epsilon's clock
        decay = max(1.0, params.eps_decay * self.total_samples)
        learned = params.lpd == "learned"
        self.dqn = P.RegionDQN(P.DQNConfig(state_dim=4, eps_decay=decay), seed=context.seed) if learned else None
        self._transitions: list = []

    def augment(self, scan, rng, source):
        return A.selective_jitter(scan, rng, source, self.params.intensity_sigma)

    # --- released ---
    def _released_drop(self, scans, rng):
        out = []
        for scan in scans:
            decay = max(1.0, self.params.released_decay * self.total_samples)
            eps = 0.05 + 0.85 * np.exp(-self.samples / decay)
            self.samples += 1
            keep = (
                rng.random(len(scan)) >= self.params.released_ratio if rng.random() < eps else np.ones(len(scan), bool)
            )
            self.log("drop_share", 1.0 - keep.mean() if len(keep) else 0.0)
            out.append(scan.subset(keep))
        return out

    # --- learned ---
    def _states(self, scan, ent: np.ndarray, loss: float):
        index, counts = P.regions(scan.xyz, self.params.region)
        u_k = group_means(ent, index, len(counts))[:, 0]
        u = float(ent.mean()) if len(ent) else 0.0
        states = np.stack([np.log1p(counts) / 5.0, u_k, np.full(len(counts), u), np.full(len(counts), loss)], 1)
        return index, states

    def training_step(self, step):
        out = step.forward()
        labels = step.labels()
        l_sj = step.cross_entropy(out, labels)
        if self.params.lpd == "released":
            dropped = self._released_drop(step.scans, step.rng)
            out_d = step.forward(dropped)
            return {"sj": l_sj, "drop": self.params.drop_weight * step.cross_entropy(out_d, step.labels(dropped))}

        def choose(b, scan, ent, loss):
            index, states = self._states(scan, ent, loss)
            region, ratio, _ = self.dqn.act(states, step.rng)
            keep = P.drop_region(index, region, self.dqn.config.ratios[ratio], step.rng)
            protected = P.gt_ratio(scan.labels[index == region], self.params.gt_ratio)
            return index, keep, (region, states[region], ratio, protected)

        branch = P.drop_branch(self, step, out, labels, choose)
        self._transitions = []
        for b, (region, state, ratio, protected) in enumerate(branch.picks):
            nxt = state.copy()
            nxt[1], nxt[2] = branch.uncertainty(b, region, (state[1], state[2]))
            nxt[3] = float(branch.after[b])
            self._transitions.append((state, ratio, branch.reward(b, protected, self.params.gt_lambda), nxt))
        return {"sj": l_sj, "drop": self.params.drop_weight * step.cross_entropy(branch.out, branch.labels)}

    def after_step(self, step, losses):
        if self.dqn is not None:
            self.dqn.observe(self._transitions, step.rng)

    def state(self):
        return {"samples": self.samples, "dqn": None if self.dqn is None else self.dqn.state()}

    def load_state(self, state):
        self.samples = state["samples"]
        if self.dqn is not None:
            self.dqn.load_state(state["dqn"])
