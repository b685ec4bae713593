"""``dglss``: single-domain generalisation for LiDAR segmentation (Kim, Kang, Kim and Lee, CVPR 2023):
an augmented sparser view of each scan, and two consistencies between the views.

From the paper and its released code (``gzgzys9887/DGLSS``: ``datasets/augmentor.py``,
``utils/losses.py``, ``configs/config_kitti.yaml``; read, not copied):

* **Sparser view**: every scan's points are binned into 64 rings by pitch; ``K ~ U{0.3 * 64 .. 0.7 * 64}``
  rings (19 to 44) are kept, chosen uniformly without replacement, and the points of the others dropped;
  one augmented copy per scan, every time. Both views share the scan-level transform (here the
  engine's base augmentation, applied before the view is made). Rings here are the rows of a 64-row
  range image over the HDL-64's field of view (+3 to -25 degrees; the released code uses +3.2 to -23.6):
  elevation bins, not lasers (the HDL-64's lasers are not evenly spaced: on a synthetic ``hdl64e`` scan
  48 bins hold one laser, 8 hold two and 8 none), as in the release.
* **SIFC** (sparsity-invariant feature consistency, weight ``sifc_weight``, released 1): for points the
  sparse view keeps, ``|f_orig - f_aug|``; for the points it dropped, a target from the ``k`` = 3
  nearest kept points, weights ``1 / (d + 1e-7)``, zeroed where the original features of the point and
  the neighbour have cosine below 0.707 (the affinity gate), L1-normalised, ``t = sum w f_aug`` without
  gradient, compared as ``|f_orig - t|`` (rows with no weight left are skipped); the mean absolute error
  over both sets.
* **SCC** (semantic correlation consistency, weight ``scc_weight``, released 10): a projection head
  ``Linear(F, F) - ReLU - Linear(F, 64)``; per scan of both views, class prototypes (mean projection of
  each ground-truth class, L2-normalised, zero when absent) and their correlation ``C_b = P_b P_b^T``;
  the loss is the mean ``|C_b - C_b'|`` over every pair of scans ``b < b'`` of the batch (both views) and
  the entries that are non-zero in both.
* Loss ``CE(orig) + CE(aug) + sifc_weight SIFC + scc_weight SCC``.

Where this differs from the release: the cross-entropy is the engine's base loss of each view, summed
(the release takes one mean over the two views' points together, about half the sum, so SIFC and SCC
weigh relatively twice as much there); SCC is the mean of each pair's mean, where the release pools the
entries of every pair into one mean; SIFC compares the backbone's last decoder features of each point
(stfbench's backbones expose no bottleneck; the release compares the stride-16 encoder voxels, matched
by coordinates), and neighbours are searched in metres among the sparse view's points; the classes are
the 19 of the protocol (the release trains on 10 common classes, with Adam for 100k steps): the schedule
is the preset's, as for every method.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from scipy.spatial import cKDTree
from torch import nn

from stfbench.config import param
from stfbench.errors import StfbenchError
from stfbench.geometry import beam_rows
from stfbench.methods import METHODS, Method
from stfbench.scan import Scan
from stfbench.taxonomy import IGNORE, NUM_CLASSES


@dataclass(frozen=True)
class Params:
    keep_low: float = param(0.3, "least share of the 64 rings kept", gt=0, le=1)
    keep_high: float = param(0.7, "largest share of the 64 rings kept", gt=0, le=1)
    sifc_weight: float = param(1.0, "weight of SIFC", ge=0)
    scc_weight: float = param(10.0, "weight of SCC", ge=0)
    k: int = param(3, "SIFC: neighbours of a dropped point", ge=1)
    affinity: float = param(0.707, "SIFC: least cosine of a neighbour's original features", ge=-1, le=1)
    dim: int = param(64, "SCC: projection size", ge=1)

    def __post_init__(self) -> None:
        if self.keep_low > self.keep_high:
            raise StfbenchError(f"method dglss: keep_low {self.keep_low} is above keep_high {self.keep_high}")
        if int(self.keep_low * 64) < 1:
            raise StfbenchError(f"method dglss: keep_low {self.keep_low} keeps no ring of 64 (at least 1/64)")


def sparser_view(scan: Scan, rng: np.random.Generator, low: float, high: float, rows: int = 64) -> np.ndarray:
    """Indices of the points on ``K ~ U{floor(low rows) .. floor(high rows)}`` rings kept at random."""
    ring = beam_rows(scan.xyz, rows)
    k = int(rng.integers(int(low * rows), max(int(low * rows), int(high * rows)) + 1))
    kept = rng.choice(rows, size=min(k, rows), replace=False)
    return np.flatnonzero(np.isin(ring, kept))


def sifc(f_orig: torch.Tensor, f_aug: torch.Tensor, xyz: np.ndarray, keep: np.ndarray, k: int, affinity: float):
    """SIFC of one scan: ``f_orig`` (N, F) for its points ``xyz``, ``f_aug`` (len(keep), F) for the points
    ``keep`` of the sparse view (module docstring)."""
    kept = torch.from_numpy(keep).to(f_orig.device)
    direct = (f_orig[kept] - f_aug).abs()
    dropped = np.setdiff1d(np.arange(len(xyz)), keep)
    if not len(dropped) or not len(keep):
        return direct.mean() if len(keep) else f_orig.sum() * 0.0
    k = min(k, len(keep))
    dist, nbr = cKDTree(xyz[keep]).query(xyz[dropped], k=k)
    dist, nbr = np.asarray(dist).reshape(len(dropped), k), np.asarray(nbr).reshape(len(dropped), k)
    drop_t = torch.from_numpy(dropped).to(f_orig.device)
    nbr_t = torch.from_numpy(nbr).to(f_orig.device)
    w = 1.0 / (torch.from_numpy(dist).to(f_orig) + 1e-7)
    with torch.no_grad():
        unit = F.normalize(f_orig, dim=1)
        cos = (unit[drop_t][:, None, :] * unit[kept[nbr_t]]).sum(-1)  # original features of point and neighbour
        w = torch.where(cos < affinity, torch.zeros_like(w), w)
        total = w.sum(1, keepdim=True)
        live = total[:, 0] > 0
        target = ((w / total.clamp_min(1e-12))[:, :, None] * f_aug.detach()[nbr_t]).sum(1)
    inferred = (f_orig[drop_t][live] - target[live]).abs()
    return torch.cat([direct, inferred]).mean()


def class_correlation(z: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """``P P^T`` of one scan's L2-normalised class prototypes (zero rows for absent classes)."""
    counts = torch.bincount(labels, minlength=NUM_CLASSES)
    sums = torch.zeros(NUM_CLASSES, z.shape[1], dtype=z.dtype, device=z.device).index_add_(0, labels, z)
    protos = F.normalize(sums / counts.clamp_min(1)[:, None].to(z.dtype), dim=1)
    return protos @ protos.T


def scc(correlations: list[torch.Tensor]) -> torch.Tensor:
    """Mean ``|C_b - C_b'|`` over every pair ``b < b'`` and the entries non-zero in both."""
    terms = []
    for i in range(len(correlations)):
        for j in range(i + 1, len(correlations)):
            a, b = correlations[i], correlations[j]
            both = (a != 0) & (b != 0)
            if both.any():
                terms.append((a[both] - b[both]).abs().mean())
    return torch.stack(terms).mean() if terms else correlations[0].sum() * 0.0


@METHODS.register
class DGLSS(Method):
    name = "dglss"
    label = "DGLSS"
    paper_row = "DGLSS"
    drops_points = True
    Params = Params
    summary = "sparser ring-dropped view; sparsity-invariant feature and semantic correlation consistency"

    def __init__(self, params, context):
        super().__init__(params, context)
        f = context.feature_dim
        self.head = nn.Sequential(nn.Linear(f, f), nn.ReLU(), nn.Linear(f, params.dim))

    def modules(self):
        return self.head

    def training_step(self, step):
        p = self.params
        keeps = [sparser_view(s, step.rng, p.keep_low, p.keep_high) for s in step.scans]
        for s, keep in zip(step.scans, keeps, strict=True):
            self.log("drop_share", 1.0 - len(keep) / len(s) if len(s) else 0.0)
        sparse = [s.subset(keep) for s, keep in zip(step.scans, keeps, strict=True)]
        out_o, out_a = step.forward(), step.forward(sparse)
        y_o, y_a = step.labels(), step.labels(sparse)
        losses = {"ce": step.cross_entropy(out_o, y_o), "ce_sparse": step.cross_entropy(out_a, y_a)}
        consistency, correlations = [], []
        for out, y in ((out_o, y_o), (out_a, y_a)):
            for b in range(len(step.scans)):
                lo, hi = int(out.offsets[b]), int(out.offsets[b + 1])
                m = out.train_mask[lo:hi] & (y[lo:hi] != IGNORE)
                if m.any():
                    correlations.append(class_correlation(self.head(out.features[lo:hi][m]), y[lo:hi][m]))
        for b, (scan, keep) in enumerate(zip(step.scans, keeps, strict=True)):
            fo = out_o.features[int(out_o.offsets[b]) : int(out_o.offsets[b + 1])]
            fa = out_a.features[int(out_a.offsets[b]) : int(out_a.offsets[b + 1])]
            consistency.append(sifc(fo, fa, scan.xyz, keep, p.k, p.affinity))
        losses["sifc"] = p.sifc_weight * torch.stack(consistency).mean()
        losses["scc"] = p.scc_weight * (scc(correlations) if correlations else out_o.logits.sum() * 0.0)
        return losses
