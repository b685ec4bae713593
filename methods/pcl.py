"""``pcl``: proxy-based contrastive learning (Yao, Bai, Zhang et al., CVPR 2022, "PCL: Proxy-based
Contrastive Learning for Domain Generalization"), one of the 2-D domain-generalisation baselines the
PointDR paper adapted to single-source 3-D segmentation.

From the paper and its released code (``yaoxufeng/PCL-Proxy-based-Contrastive-Learning-for-Domain-
Generalization``, ``domainbed/losses.py``; read, not copied): the proxies are the classifier's weights
through a learnable linear map, ``w~_c = A W_c``; the samples' projections ``r = P f`` (a linear layer);
both L2-normalised; each sample's positive is its class's proxy, its negatives the *other-class samples*
of the batch; with scale ``s`` = 12,
``L_PCL = -log( e^(s r_i . w~_y) / (e^(s r_i . w~_y) + sum_(j: y_j != y_i) e^(s r_i . r_j)) )``,
similarities below 1e-6 left out of the negatives, weight 1 beside the cross-entropy.

**An approximate re-implementation** of PointDR's adaptation, which is not published: the samples are
``samples`` supervised labelled points drawn at random from the batch, each one an anchor against its
class's proxy and the drawn points of other classes (the ``N x N`` similarities of a whole batch would
not fit; the contrastive term's gradient reaches the drawn points, the cross-entropy every point); the
classifier is the backbone's own (:attr:`stfbench.backbones.Backbone.classifier_weight`), so the proxies
move with it; one view, the training scan (a single source has no second domain; the base augmentation
varies it).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from stfbench.config import param
from stfbench.methods import METHODS, Method, sample_rows
from stfbench.taxonomy import IGNORE


@dataclass(frozen=True)
class Params:
    weight: float = param(1.0, "weight of L_PCL", ge=0)
    scale: float = param(12.0, "scale s (1 / temperature)", gt=0)
    samples: int = param(1024, "points of the batch the loss compares", ge=2)


def proxy_contrastive(r: torch.Tensor, proxies: torch.Tensor, y: torch.Tensor, scale: float) -> torch.Tensor:
    """``L_PCL`` of normalised projections ``r`` (N, d) with labels ``y`` against normalised ``proxies``
    (C, d): positive = own proxy, negatives = the other-class samples with similarity >= 1e-6."""
    pos = scale * (r * proxies[y]).sum(1)
    sim = r @ r.T
    negative = (y[:, None] != y[None, :]) & (sim >= 1e-6)
    neg = torch.where(negative, scale * sim, torch.full_like(sim, float("-inf")))
    logits = torch.cat([pos[:, None], neg], 1)
    return -(pos - torch.logsumexp(logits, 1)).mean()


class _Heads(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.project = nn.Linear(dim, dim)  # r = P f
        self.proxy = nn.Linear(dim, dim, bias=False)  # w~ = A W


@METHODS.register
class PCL(Method):
    name = "pcl"
    label = "PCL"
    paper_row = "PCL"
    Params = Params
    summary = "approximate: proxy-based contrastive loss, the classifier's weights as proxies"

    def __init__(self, params, context):
        super().__init__(params, context)
        self.heads = _Heads(context.feature_dim)

    def modules(self):
        return self.heads

    def training_step(self, step):
        out = step.forward()
        y = step.labels()
        rows = sample_rows(out.features, out.train_mask & (y != IGNORE), self.params.samples, step.rng)
        losses = {"ce": step.cross_entropy(out, y)}
        if len(rows) < 2:
            losses["pcl"] = out.logits.sum() * 0.0
            return losses
        r = F.normalize(self.heads.project(out.features[rows]), dim=1)
        proxies = F.normalize(self.heads.proxy(step.backbone.classifier_weight), dim=1)
        losses["pcl"] = self.params.weight * proxy_contrastive(r, proxies, y[rows], self.params.scale)
        return losses
