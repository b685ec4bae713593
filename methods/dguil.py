"""``dguil``: domain-generalisation-aware uncertainty introspective learning (He, Jiao, Li et al., ACM MM
2024, "Domain Generalization-Aware Uncertainty Introspective Learning for 3D Point Clouds
Segmentation"): potential uncertainty modelling of the encoder's features and momentum introspective
learning against an EMA teacher.

From its released code (``ChicalH/DGUIL``, built on PointDR's; read, not copied; the paper's equations
were not available to us):

* **PUM**, every training forward: each encoder output the decoder reads (the skip connections and the
  bottleneck: :attr:`stfbench.backbones.Backbone.perturb_encoder`, after the whole encoder has run, so it
  does not compound inside the encoder) is re-styled: per channel, ``mu = mean_N F`` and
  ``sigma = sqrt(var_N F + 1e-5)`` over its N points (voxels; pixels of a range image); their spreads
  over the channels ``S_mu = sqrt(var_C mu + 1e-5)`` and ``S_sigma`` likewise (scalars);
  ``mu^ = mu + e1 S_mu``, ``sigma^ = sigma + e2 S_sigma`` with ``e1, e2`` drawn per point and channel from
  N(0, 1) truncated to +-2; ``F' = sigma^ (F - mu) / (sigma + 1e-5) + mu^``.
* **MIL**: an EMA teacher of the backbone (``theta_t <- 0.999 theta_t + 0.001 theta_s`` after every step,
  buffers copied) sees the same batch without gradient, in training mode with PUM active, as the release
  runs it; with ``u_i = var_c z^s_ic`` the variance of the student's logits over the classes,
  ``L_UI = mean_(i, c) [exp(-u_i) |z^s_ic - z^t_ic| + u_i]`` over the labelled supervised points (our
  choice: the release averages over every voxel, unlabelled ones too).
* Loss ``CE + lambda L_UI``, lambda 3e-4 (``configs/kitti2stf/minkunet/DGUIL.yaml``).

The release selects its checkpoint by the SemanticSTF test mIoU, i.e. on the target; stfbench never
selects on the target (the last iteration is evaluated, as for every method). The teacher and PUM are
training-only: the deployed backbone has ``perturb_encoder`` None and is the student.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch

from stfbench.config import param
from stfbench.methods import METHODS, Method
from stfbench.taxonomy import IGNORE


@dataclass(frozen=True)
class Params:
    weight: float = param(3e-4, "lambda, weight of L_UI", ge=0)
    momentum: float = param(0.999, "EMA teacher momentum", ge=0, le=1)


def truncated_normal(shape, generator: torch.Generator, device, bound: float = 2.0) -> torch.Tensor:
    """N(0, 1) truncated to ``[-bound, bound]`` by rejection: draws outside are drawn again (4.6 % of them
    for bound 2). The same distribution as ``torch.nn.init.trunc_normal_``, whose inverse-CDF sampling
    cost this method most of its step on the CPU (0.26 s for 2M values against 0.01 s)."""
    z = torch.randn(shape, generator=generator, device=device).reshape(-1)
    redraw = torch.nonzero(z.abs() > bound).squeeze(1)
    while len(redraw):  # only the redrawn values are looked at again
        z[redraw] = torch.randn(len(redraw), generator=generator, device=device)
        redraw = redraw[z[redraw].abs() > bound]
    return z.reshape(shape)


def potential_uncertainty(features: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """PUM (module docstring) of ``(N, C)`` features, or of ``(B, C, H, W)`` images (statistics over every
    pixel of the batch)."""
    x = features.movedim(1, -1).reshape(-1, features.shape[1]) if features.dim() == 4 else features
    mu = x.mean(0)
    sigma = (x.var(0, unbiased=False) + 1e-5).sqrt()
    s_mu = (mu.var(unbiased=False) + 1e-5).sqrt()
    s_sigma = (sigma.var(unbiased=False) + 1e-5).sqrt()
    eps = truncated_normal((2, *x.shape), generator, x.device).to(x.dtype)
    out = (sigma + eps[1] * s_sigma) * (x - mu) / (sigma + 1e-5) + (mu + eps[0] * s_mu)
    if features.dim() == 4:
        b, c, h, w = features.shape
        out = out.reshape(b, h, w, c).movedim(-1, 1).contiguous(memory_format=torch.channels_last)
    return out


def introspective(student: torch.Tensor, teacher: torch.Tensor) -> torch.Tensor:
    """``L_UI = mean_(i, c) [exp(-u_i) |z^s_ic - z^t_ic| + u_i]`` with ``u_i = var_c z^s_ic``."""
    u = student.var(1, unbiased=False)
    return (torch.exp(-u)[:, None] * (student - teacher).abs() + u[:, None]).mean()


@METHODS.register
class DGUIL(Method):
    name = "dguil"
    label = "DGUIL"
    paper_row = "DGUIL"
    Params = Params
    summary = "feature-statistics perturbation of the encoder (PUM) + uncertainty-weighted EMA-teacher loss"

    def __init__(self, params, context):
        super().__init__(params, context)
        self.teacher = None  # the EMA copy of the backbone, made at the first step
        self._pending: dict | None = None  # a checkpoint's teacher, loaded into the copy when it exists

    def _pum(self, step):
        g = torch.Generator(device=step.device).manual_seed(int(step.rng.integers(2**62)))
        return lambda f: potential_uncertainty(f, g)

    def training_step(self, step):
        if self.teacher is None:
            self.teacher = copy.deepcopy(step.backbone).requires_grad_(False)
            if self._pending is not None:
                self.teacher.load_state_dict(self._pending)
        pum = self._pum(step)
        step.backbone.perturb_encoder = self.teacher.perturb_encoder = pum
        try:
            out = step.forward()
            with torch.no_grad():
                out_t = step.forward(backbone=self.teacher)  # same batch, training mode, PUM active (release)
        finally:
            step.backbone.perturb_encoder = self.teacher.perturb_encoder = None
        y = step.labels()
        m = out.train_mask & (y != IGNORE)
        ui = introspective(out.logits[m], out_t.logits[m]) if m.any() else out.logits.sum() * 0.0
        return {"ce": step.cross_entropy(out, y), "ui": self.params.weight * ui}

    def after_step(self, step, losses):
        m = self.params.momentum
        with torch.no_grad():
            student = step.backbone.state_dict()
            params = {name for name, _ in self.teacher.named_parameters()}
            for name, t in self.teacher.state_dict().items():
                if name in params:
                    t.mul_(m).add_(student[name], alpha=1 - m)
                else:
                    t.copy_(student[name])  # buffers (batch-norm statistics, counters) are copied

    def state(self):
        return {"teacher": None if self.teacher is None else self.teacher.state_dict()}

    def load_state(self, state):
        if state.get("teacher") is not None:
            self._pending = state["teacher"]
            if self.teacher is not None:
                self.teacher.load_state_dict(self._pending)
