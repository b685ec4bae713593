"""``lga``: the Light Geometry-Aware Adapter (the reproduced paper, ``shared/seed/``): Selective Jittering,
a training-only adapter that turns local geometry into cues, and region-level DQN point drop.

Paper (Algorithm 1, eqs 1-7), with the decisions where it is silent:

* SJ as LiDARWeather releases it (:func:`stfbench.augment.selective_jitter`).
* Adapter, on the jittered scan, training only. Points are first mean-pooled per ``pool`` metre voxel
  ("voxel-wise mean pooling", giving the base feature ``v_i`` = mean x, y, z, intensity; neighbourhoods
  are searched among the pooled points, which also keeps the search cheap). Neighbours: ``k`` nearest
  within ``window`` azimuth-sorted positions (component L) or the exact global KNN of TripleMixer (L
  off); neighbourhoods cross the 0/360 degree seam (component C) or stop at it (C off; with L off the
  global KNN then keeps same-side neighbours), :func:`stfbench.neighbours.neighbourhoods`. Then the
  window mean ``mu_i``, ``d1 = ||p_i - mu_i||``, ``d2 = mean_k ||p_k - mu_i||``, normalised by the scan's
  90th percentile of d2 and clipped to [0, 5] (the released code's normalisation);
  ``l_ik = phi(p_i + p_k + (p_i - p_k) + mu_i + [d1, d2])``, ``c_ik = softmax_k FC(l_ik)``,
  ``f_i = sum_k c_ik l_ik``, ``g_i = MLP(v_i + f_i) + p_i`` (``+`` concatenates; eqs 1-3).
* Vulnerability ``s_i`` (not published): ``clip((d1n + d2n) / 4, 0, 1)``. Off-centre points (edges,
  corners) and spread, sparse neighbourhoods (thin and far structure) score high; they are what the
  paper calls structurally fragile, and what weather removes first. It is non-learned, so it means the
  same thing from the first step.
* What trains the adapter (not published): the Q-network's TD loss on the current step's transitions,
  back-propagated through the chosen region's descriptor into phi, FC and the MLP, so the cues become
  whatever predicts the value of a drop (every region's cues are computed without gradient to choose
  one, and only on greedy steps: an exploring step never reads them; the chosen region's are recomputed
  with gradient); the Q-network itself learns from its replay memory.
* Regions: ``region``-metre cells; ``F_k`` = mean ``g`` over the region's pooled voxels (one vote per
  voxel, where the paper averages over points), their mean d1n and d2n, ``log1p(points) / 5``; state
  ``[F_k, u_k, u]`` with ``u`` the SJ branch's mean softmax entropy (region and scan). DQN over
  (region, ratio in 0.1, 0.3, 0.5) as :class:`stfbench.pointdrop.RegionDQN` (GA-PointDrop's released
  hyper-parameters; epsilon decay sized to the preset, ``eps_decay``).
  Reward ``L_drop - L_sj - lambda gt_ratio`` with ``gt_ratio`` the region's share of thing points
  (``gt_ratio=released``: every label but car, ignore included, the released code's bug).
* Loss (eqs 4-7): ``L_before + alpha L_after + eta L_ent``; class weights ``w_c = (n_c + 1)^-1/2`` of
  each branch's supervised labels (the paper names ``w_c`` and gives no formula), normalised to mean 1
  over the branch's N supervised points, so that eq 4 is the recipe's weighted base loss exactly and
  lga trains at the same loss scale as every other method (normalised to mean 1 over the classes
  instead, the frequent classes' small weights made eq 4 about 0.11-0.17 of it on the cpu preset's
  scans: a 6-9 times smaller step for lga's cross-entropy); ``L_after`` weights each point of the dropped
  branch by ``(1 + kappa s_i)`` and is divided by the same N, as eq 5 writes it (so kappa scales
  ``L_after``, it does not only move weight between points); ``L_ent`` is the mean softmax entropy of
  both branches. The recipe's Lovász term (:class:`stfbench.methods.Step`) joins ``L_before`` and
  ``L_after`` alike, with and without the drop, so every Table III row carries the same Lovász weight.
  Under the papers' plain cross-entropy (the ``plain_ce`` study) lga keeps its eq. 4 class weights: they
  are part of the method. Defaults alpha 1, eta 0.1, kappa 1 (the paper gives no values, only
  alpha >= 1, eta >= 0). The paper's text and its eq. 7 disagree on ``L_ent``: the text adds it "to
  mitigate network overconfidence", but minimising ``+eta L_ent`` with ``eta >= 0`` *lowers* the
  entropy, sharpening the predictions. lga follows eq. 7 as written (the released code has no entropy
  term at all); ``--set eta=-0.1`` is the text's reading, a confidence penalty, and ``eta=0`` removes it.
* Components (``--set circular=... local=... drop=...``), the seven rows of the paper's Table III:
  with ``drop=false`` there is no DQN and no region drop; the second term is the
  ``(1 + kappa s_i)``-weighted loss of the SJ branch itself, so C and L still act through ``s_i``.
  ``drops`` (not in the paper; default 1, the paper's one region): the DQN picks that many regions per
  scan (distinct regions, explored or greedy), each pick one transition, the scan's loss change their
  shared reward; epsilon's decay counts every pick. One 1 m region is well under 1 % of a scan (the
  records' ``training.stats.drop_share`` says how much), so ``drops`` with larger ``region`` cells is
  the "drop that can matter" variant beside the paper's setting.
  ``window`` and ``k`` give Table II (default 256, 16); ``knn_mapping=released`` reproduces the released
  index bug (neighbours from an unrelated azimuth wedge).

Released code (GA-PointDrop, ``shared/reference/methods.md`` 2b.2): no pooling, chunked windows, L1
d1, no learned cue, plain CE with no class weights, ``(1 + kappa s)`` or entropy term, and the index bug.
The default reproduces the paper; the released behaviour is available where it is a switch
(``knn_mapping``, ``gt_ratio``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from stfbench import augment as A
from stfbench import pointdrop as P
from stfbench.config import param
from stfbench.geometry import group_means, voxel_groups
from stfbench.methods import METHODS, Method, cross_entropy
from stfbench.neighbours import local_statistics, neighbourhoods


@dataclass(frozen=True)
class Params:
    window: int = param(256, "W: azimuth-sorted positions on each side", ge=1)
    k: int = param(16, "K: neighbours", ge=1)
    circular: bool = param(True, "C: neighbourhoods cross the 0/360 seam")
    local: bool = param(True, "L: local-window KNN (false: global KNN)")
    drop: bool = param(True, "region-level DQN point drop")
    knn_mapping: Literal["corrected", "released"] = param("corrected", "window index map")
    pool: float = param(0.2, "voxel size of the mean pooling, m", gt=0)
    region: float = param(1.0, "region cell size, m", gt=0)
    cue_dim: int = param(16, "width of phi and the MLP", ge=1)
    alpha: float = param(1.0, "weight of L_after", ge=0)
    eta: float = param(0.1, "weight of L_ent (eq 7; < 0: the text's confidence penalty, module docstring)")
    kappa: float = param(1.0, "vulnerability reweighting", ge=0)
    intensity_sigma: float = param(1.0, "SJ intensity noise (released: 1.0)", ge=0)
    gt_lambda: float = param(0.5, "penalty on gt_ratio", ge=0)
    gt_ratio: Literal["things", "released"] = param("things", "what gt_ratio counts")
    eps_decay: float = param(0.2, "epsilon decay, share of the run's samples", gt=0, le=1)
    drops: int = param(1, "regions dropped per scan (the paper: one)", ge=1)


class Adapter(nn.Module):
    """Eqs 1-3: ``l_ik = phi(...)``, attention over the k neighbours, ``g_i = MLP(v_i + f_i) + p_i``."""

    def __init__(self, dim: int):
        super().__init__()
        self.phi = nn.Sequential(nn.Linear(14, dim), nn.ReLU())
        self.fc = nn.Linear(dim, 1)
        self.mlp = nn.Sequential(nn.Linear(4 + dim, dim), nn.ReLU())

    def forward(self, rows, p, nbr, mu, d, v):
        """Cues of the pooled points ``rows`` (their neighbours index all of ``p``).

        ``phi``'s linear layer is applied term by term, ``W [p_i, p_k, p_i - p_k, mu_i, d_i] + b =
        (W_1 + W_3) p_i + W_4 mu_i + W_5 d_i + b + (W_2 - W_3) p_k``: the same function, but the
        per-point part is computed once per point instead of once per neighbour.
        """
        q, mu, d, v = p[rows], mu[rows], d[rows], v[rows]
        w, b = self.phi[0].weight, self.phi[0].bias
        per_point = q @ (w[:, 0:3] + w[:, 6:9]).T + mu @ w[:, 9:12].T + d @ w[:, 12:14].T + b
        per_neighbour = (p @ (w[:, 3:6] - w[:, 6:9]).T).index_select(0, nbr[rows].reshape(-1))
        ell = per_neighbour.view(len(rows), nbr.shape[1], -1).add_(per_point[:, None]).relu_()  # (R, K, dim)
        c = torch.softmax(ell @ self.fc.weight[0] + self.fc.bias, dim=1)  # (R, K)
        f = torch.bmm(c[:, None], ell)[:, 0]  # sum_k c_ik l_ik
        return torch.cat([self.mlp(torch.cat([v, f], 1)), q], 1)


@dataclass
class Cues:
    """One scan's geometry, per pooled voxel (``M`` of them), and the map back to points."""

    inverse: np.ndarray  # (N,) voxel of each point
    v: np.ndarray  # (M, 4) base feature: mean x, y, z, intensity
    neighbours: np.ndarray  # (M, k) indices into the voxels
    mu: np.ndarray  # (M, 3) window mean
    d: np.ndarray  # (M, 2) normalised d1, d2
    s: np.ndarray  # (N,) vulnerability per point

    def inputs(self, device) -> tuple[torch.Tensor, ...]:
        """The adapter's ``(p, nbr, mu, d, v)`` after the row index (see :meth:`Adapter.forward`)."""
        t = lambda a: torch.from_numpy(np.ascontiguousarray(a)).to(device)  # noqa: E731
        return t(self.v[:, :3]), t(self.neighbours), t(self.mu), t(self.d), t(self.v)


def geometry(scan, params: Params) -> Cues:
    """Pooling, neighbourhoods, local statistics and vulnerability of one scan (no learned part)."""
    inverse, counts, _ = voxel_groups(scan.xyz, params.pool)
    m = len(counts)
    v = group_means(scan.points, inverse, m).astype(np.float32)
    p = v[:, :3]
    nbr = neighbourhoods(p, min(params.k, m - 1), params.window, params.circular, params.local, params.knn_mapping)
    mu, d1, d2 = local_statistics(p, nbr)
    scale = max(float(np.quantile(d2, 0.9)), 1e-6)
    d = np.clip(np.stack([d1, d2], 1) / scale, 0.0, 5.0).astype(np.float32)
    s = np.clip(d.sum(1) / 4.0, 0.0, 1.0)[inverse].astype(np.float32)
    return Cues(inverse, v, nbr, mu.astype(np.float32), d, s)


def weighted_ce(out, labels, point_weight=None):
    """Eqs 4-5: ``(1 / N) sum_i (1 + kappa s_i) w_{y_i} CE_i`` over the branch's N supervised points
    (``point_weight`` is ``1 + kappa s_i``; None for eq 4), with ``w_c = (n_c + 1)^-1/2`` of the branch's
    supervised labels normalised to mean 1 over those points (``cross_entropy(..., "batch",
    mean="points")``). So eq 4 is exactly the recipe's weighted base loss (torch's weighted mean), and
    kappa scales ``L_after``: with every ``s_i`` = 1 it is ``(1 + kappa)`` times eq 4."""
    return cross_entropy(out, labels, "batch", point_weight, mean="points")


def mean_entropy(out):
    logits = out.logits[out.train_mask]
    return P.softmax_entropy(logits).mean() if len(logits) else out.logits.sum() * 0.0


@METHODS.register
class LGA(Method):
    name = "lga"
    label = "Ours (lga)"
    paper_row = "Ours"
    drops_points = True
    Params = Params
    summary = "the paper: SJ + light geometry-aware adapter + region-level DQN point drop"

    def __init__(self, params, context):
        super().__init__(params, context)
        self.drops_points = params.drop  # drop=false: no region drop, so no drop share to log
        self.adapter = Adapter(params.cue_dim) if params.drop else None
        state_dim = params.cue_dim + 3 + 2 + 1 + 2
        decay = max(1.0, params.eps_decay * context.iterations * context.batch_size * params.drops)
        config = P.DQNConfig(state_dim=state_dim, eps_decay=decay)
        self.dqn = P.RegionDQN(config, seed=context.seed) if params.drop else None
        self._transitions: list = []

    def modules(self):
        return self.adapter

    def augment(self, scan, rng, source):
        return A.selective_jitter(scan, rng, source, self.params.intensity_sigma)

    def _regions(self, scan, cues: Cues, ent: np.ndarray):
        """Region of each point, region of each voxel, and the non-learned part of every region's state:
        ``[mean d1n, mean d2n, log1p(points) / 5, u_k, u]``."""
        index, counts = P.regions(scan.xyz, self.params.region)
        voxel_region = np.zeros(len(cues.d), np.int64)
        voxel_region[cues.inverse] = index  # a voxel lies in one region (regions are coarser cells)
        r = len(counts)
        d_mean = group_means(cues.d, voxel_region, r)
        u_k = group_means(ent, index, r)[:, 0]
        u = float(ent.mean()) if len(ent) else 0.0
        rest = np.concatenate([d_mean, np.log1p(counts)[:, None] / 5.0, u_k[:, None], np.full((r, 1), u)], 1)
        return index, voxel_region, torch.from_numpy(rest.astype(np.float32))

    def _choose(self, voxel_region, rest, inputs, rng, taken: set[int], cache: dict) -> tuple[int, int]:
        """Epsilon-greedy ``(region, ratio)``, a greedy choice among the regions not ``taken`` yet; every
        region's cues (``F_k`` = mean ``g``, no gradient) are computed only for a greedy choice, the one
        that reads them, and once per scan (``cache``)."""
        explored = self.dqn.explore(len(rest), rng, exclude=taken)
        if explored is not None:
            return explored
        if "states" not in cache:
            with torch.no_grad():
                g = self.adapter(torch.arange(len(voxel_region), device=inputs[0].device), *inputs)
                vr = torch.from_numpy(voxel_region).to(g.device)
                n_vox = torch.bincount(vr, minlength=len(rest)).clamp_min(1)[:, None].float()
                g_mean = torch.zeros(len(rest), g.shape[1], device=g.device).index_add_(0, vr, g) / n_vox
            cache["states"] = torch.cat([g_mean.cpu(), rest], 1)  # the Q-network is on the CPU
        return self.dqn.greedy(cache["states"], exclude=taken)

    def training_step(self, step):
        p = self.params
        out = step.forward()
        labels = step.labels()
        l_before = weighted_ce(out, labels) + step.lovasz_term(out, labels)  # the recipe's term, if any (Step)
        if not p.drop:  # the adapter only reweights the SJ branch by vulnerability
            s = torch.from_numpy(np.concatenate([geometry(sc, p).s for sc in step.scans]))
            l_after = weighted_ce(out, labels, 1.0 + p.kappa * s.to(step.device)) + step.lovasz_term(out, labels)
            return {"before": l_before, "after": p.alpha * l_after, "entropy": p.eta * mean_entropy(out)}

        def choose(b, scan, ent, loss):
            cues = geometry(scan, p)
            inputs = cues.inputs(step.device)
            index, voxel_region, rest = self._regions(scan, cues, ent)
            keep, picks, taken, cache = np.ones(len(scan), bool), [], set(), {}
            for _ in range(p.drops):
                region, ratio = self._choose(voxel_region, rest, inputs, step.rng, taken, cache)
                taken.add(region)
                mine = np.flatnonzero(voxel_region == region)
                if not len(mine):  # its voxels all went to a neighbour (a float32 point on a cell edge)
                    mine = np.unique(cues.inverse[index == region])
                rows = torch.from_numpy(mine).to(step.device)
                g_region = self.adapter(rows, *inputs).mean(0)  # the chosen region's cues, with gradient
                state = torch.cat([g_region, rest[region].to(step.device)])
                keep &= P.drop_region(index, region, self.dqn.config.ratios[ratio], step.rng)
                picks.append((region, state, ratio, P.gt_ratio(scan.labels[index == region], p.gt_ratio)))
            return index, keep, (picks, cues.s[keep])

        branch = P.drop_branch(self, step, out, labels, choose)
        s = torch.from_numpy(np.concatenate([s_kept for _, s_kept in branch.picks])).to(step.device)
        l_after = weighted_ce(branch.out, branch.labels, 1.0 + p.kappa * s)
        l_ent = 0.5 * (mean_entropy(out) + mean_entropy(branch.out))
        self._transitions, td = [], []
        for b, (picks, _) in enumerate(branch.picks):  # one transition per drop; a scan's drops share its reward
            for region, state, ratio, protected in picks:
                nxt = state.detach().clone()
                nxt[-2], nxt[-1] = branch.uncertainty(b, region, (float(nxt[-2]), float(nxt[-1])))
                reward = branch.reward(b, protected, p.gt_lambda)
                with torch.no_grad():
                    target = self.dqn.target(nxt.cpu()[None]).max()
                    target = (reward + self.dqn.config.gamma * target).clamp(-10.0, 10.0)
                # the Q-networks live on the CPU (RegionDQN); .cpu() is differentiable, so the TD loss still
                # reaches the adapter on a GPU, and is the identity on the CPU
                td.append(F.smooth_l1_loss(self.dqn.q(state.cpu()[None])[0, ratio], target))  # trains the adapter
                self._transitions.append((state.detach().cpu().numpy(), ratio, reward, nxt.cpu().numpy()))
        l_after = l_after + step.lovasz_term(branch.out, branch.labels)
        return {"before": l_before, "after": p.alpha * l_after, "entropy": p.eta * l_ent,
                "adapter": torch.stack(td).mean()}  # fmt: skip

    def after_step(self, step, losses):
        if self.dqn is not None:
            self.dqn.observe(self._transitions, step.rng)

    def state(self):
        return {"dqn": None if self.dqn is None else self.dqn.state()}

    def load_state(self, state):
        if self.dqn is not None:
            self.dqn.load_state(state["dqn"])
