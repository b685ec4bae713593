"""``mmd``: MMD feature alignment (from MMD-AAE, Li, Pan, Wang and Kot, CVPR 2018, "Domain Generalization
with Adversarial Feature Learning"), one of the 2-D domain-generalisation baselines the PointDR paper
adapted to single-source 3-D segmentation.

**An approximate re-implementation.** MMD-AAE aligns the latent features of several source domains with
the maximum mean discrepancy ``R_MMD = (1 / K^2) sum_(l, t) MMD^2(H_l, H_t)`` (plus an autoencoder and an
adversarial Laplace prior). With one source there are no domains to align; how PointDR adapted it is not
stated anywhere we could read (its baselines are not in its released code). Our choices:

* The two "domains" are two views of each training scan: the scan itself and PointDR's randomized view
  (:func:`stfbench.augment.pointdr_view`), the augmentation PointDR's own comparison is built on.
* ``H`` are the backbone's last decoder features of ``samples`` labelled, supervised points drawn at random from
  each view of the batch; the kernel is the mixture of Gaussians ``k(x, y) = sum_g exp(-g ||x - y||^2)``,
  ``g`` in 1e-3 .. 1e3 (DomainBed's MMD baseline), and the biased estimator
  ``MMD^2 = mean k(x, x') + mean k(y, y') - 2 mean k(x, y)`` (zero for equal samples).
* No autoencoder and no adversarial prior (DomainBed's MMD baseline keeps only this term).
* Loss ``CE(scan) + CE(view) + weight MMD^2``, weight 1; a step where a view has fewer than two
  labelled supervised points has no MMD term.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from stfbench import augment as A
from stfbench.config import param
from stfbench.methods import METHODS, Method, sample_rows
from stfbench.taxonomy import IGNORE

GAMMAS = (1e-3, 1e-2, 1e-1, 1.0, 1e1, 1e2, 1e3)


@dataclass(frozen=True)
class Params:
    weight: float = param(1.0, "weight of the MMD term", ge=0)
    samples: int = param(512, "points per view the MMD compares", ge=2)


def gaussian_mixture(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """``sum_g exp(-g ||x_i - y_j||^2)`` over :data:`GAMMAS`, ``(len(x), len(y))``."""
    d2 = torch.cdist(x, y).pow(2)
    return sum(torch.exp(-g * d2) for g in GAMMAS)


def mmd2(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """The biased MMD^2 estimate between samples ``x`` and ``y`` (rows)."""
    return gaussian_mixture(x, x).mean() + gaussian_mixture(y, y).mean() - 2 * gaussian_mixture(x, y).mean()


@METHODS.register
class MMD(Method):
    name = "mmd"
    label = "MMD"
    paper_row = "MMD"
    drops_points = True
    Params = Params
    summary = "approximate: MMD between the features of a scan and of its PointDR-randomized view"

    def training_step(self, step):
        views = []
        for s in step.scans:
            view, dropped = A.pointdr_view(s, step.rng)
            views.append(view)
            self.log("drop_share", dropped)
        out_s, out_v = step.forward(), step.forward(views)
        y_s, y_v = step.labels(), step.labels(views)
        n = self.params.samples
        h_s = out_s.features[sample_rows(out_s.features, out_s.train_mask & (y_s != IGNORE), n, step.rng)]
        h_v = out_v.features[sample_rows(out_v.features, out_v.train_mask & (y_v != IGNORE), n, step.rng)]
        # a view with fewer than two labelled supervised points has no sample to compare (the estimate
        # of an empty sample is NaN): the step trains on the cross-entropies alone
        term = mmd2(h_s, h_v) if min(len(h_s), len(h_v)) >= 2 else out_s.features.sum() * 0.0
        return {"ce": step.cross_entropy(out_s, y_s), "ce_view": step.cross_entropy(out_v, y_v),
                "mmd": self.params.weight * term}  # fmt: skip
