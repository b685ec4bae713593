"""``rangeunet``: a SalsaNext-style range-view network with horizontal circular padding.

Input: the spherical projection of each scan (``stfbench.geometry.project``, RangeNet++'s conventions:
``yaw = -atan2(y, x)``, nearest point wins a pixel) with six channels: range, x, y, z, intensity
(normalised with RangeNet++'s statistics, ``weather.md`` 4.2) and the validity mask. Every convolution
pads the azimuth axis circularly (PolarSeg's one-line pattern), so the 0/360 degree seam behind the car
is not a border; rows are zero-padded.

Architecture after SalsaNext (Cortinhal et al. 2020): two residual context blocks (SalsaNext: three), four residual
down blocks (3x3 then dilated 3x3, average pooling), a bottleneck, and four up blocks that pixel-shuffle
and concatenate the skip connection; base width ``channels`` (SalsaNext is 32; 8 here by default, so a
training step on a 64 x 512 scan costs about 0.1 s on one core). Dropout (``dropout > 0``) acts on the
decoder and head in training only.

Every point gets a prediction, including points that lost their pixel: by default the pixel's, and
with ``knn=True`` RangeNet++'s KNN post-processing over an S x S window, circular in azimuth:
``dist = |r_neighbour - r_point| (1 - G_sigma)``, the K smallest within ``cutoff`` vote
(``lidar-bonnetal`` ``postproc/KNN.py``; defaults K 5, S 5, sigma 1, cutoff 1 m). One difference from
RangeNet++: ``G_sigma`` here peaks at 1 (:func:`_gaussian`), where RangeNet++'s kernel sums to 1, so
near pixels are favoured more (``1 - G`` runs from 0 to 0.98, not 0.84 to 1) and the cutoff on the
weighted distance reaches further for them (about 2.5 m beside the point, 1.2 m two pixels away).
Measured on the committed cpu study's source_only and dropout seed-0 models over 24 target scans:
30.09 / 22.34 % mIoU with this kernel, 29.93 / 22.30 % with RangeNet++'s, 27.98 / 20.92 % without KNN;
the same rule for every method. Kept (the study's records are made with it).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..errors import StfbenchError
from ..geometry import project
from ..scan import Scan
from ..taxonomy import NUM_CLASSES
from .base import BACKBONES, Backbone, Inputs, Output

#: RangeNet++ input statistics (darknet53.yaml): range, x, y, z, remission
MEAN = np.array([12.12, 10.88, 0.23, -1.04, 0.21], np.float32)
STD = np.array([12.32, 11.47, 6.91, 0.86, 0.16], np.float32)


@dataclass(frozen=True)
class RangeUNetConfig:
    width: int = 512  # image columns: 512, 1024 or 2048
    height: int = 64
    fov_up: float = 3.0  # degrees
    fov_down: float = -25.0
    channels: int = 8  # base width (SalsaNext: 32)
    dropout: float = 0.0  # training-time only
    knn: bool = False  # RangeNet++ KNN post-processing of predicted labels (optional: ~70 ms a scan)
    knn_k: int = 5
    knn_window: int = 5
    knn_sigma: float = 1.0
    knn_cutoff: float = 1.0

    def __post_init__(self) -> None:
        if self.width % 16 or self.height % 16 or self.width < 64:
            raise StfbenchError(f"rangeunet: height and width must be multiples of 16, got {self.height}x{self.width}")
        if self.channels < 2 or self.channels % 2:
            raise StfbenchError(f"rangeunet: channels must be an even number >= 2, got {self.channels}")
        if not 0.0 <= self.dropout < 1.0:
            raise StfbenchError(f"rangeunet: dropout must lie in [0, 1), got {self.dropout}")
        if self.knn_window % 2 == 0:
            raise StfbenchError(f"rangeunet: knn_window must be odd, got {self.knn_window}")


@dataclass
class RangeInputs(Inputs):
    images: torch.Tensor  # (B, 6, H, W)
    batch: torch.Tensor  # (N,) scan index of each point
    row: torch.Tensor  # (N,)
    col: torch.Tensor  # (N,)
    point_range: torch.Tensor  # (N,)
    visible: torch.Tensor  # (N,) bool: the point owns its pixel
    offsets: torch.Tensor  # (B + 1,)


class CircularConv(nn.Module):
    """A conv whose azimuth (last) axis is padded circularly and whose rows are zero-padded."""

    def __init__(self, cin: int, cout: int, kernel: int = 3, dilation: int = 1):
        super().__init__()
        self.pad = dilation * (kernel - 1) // 2
        self.conv = nn.Conv2d(cin, cout, kernel, padding=(self.pad, 0), dilation=dilation, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        p = self.pad
        return self.conv(torch.cat([x[..., -p:], x, x[..., :p]], dim=-1) if p else x)


def _act(c: int) -> nn.Sequential:
    return nn.Sequential(nn.BatchNorm2d(c), nn.LeakyReLU(0.1))


class ContextBlock(nn.Module):
    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.short = nn.Sequential(nn.Conv2d(cin, cout, 1, bias=False), nn.LeakyReLU(0.1))
        self.body = nn.Sequential(
            CircularConv(cout, cout), _act(cout), CircularConv(cout, cout, dilation=2), _act(cout)
        )

    def forward(self, x):
        s = self.short(x)
        return s + self.body(s)


class DownBlock(nn.Module):
    """Residual 3x3 + dilated 3x3; returns the pre-pool features (the skip) and the pooled ones."""

    def __init__(self, cin: int, cout: int, pool: bool = True):
        super().__init__()
        self.short = nn.Conv2d(cin, cout, 1, bias=False)
        self.body = nn.Sequential(CircularConv(cin, cout), _act(cout), CircularConv(cout, cout, dilation=2), _act(cout))
        self.pool = nn.AvgPool2d(2) if pool else nn.Identity()

    def forward(self, x):
        skip = self.short(x) + self.body(x)
        return skip, self.pool(skip)


class UpBlock(nn.Module):
    def __init__(self, cin: int, cskip: int, cout: int, dropout: float):
        super().__init__()
        self.shuffle = nn.PixelShuffle(2)
        self.drop = nn.Dropout2d(dropout)
        self.body = nn.Sequential(
            CircularConv(cin // 4 + cskip, cout), _act(cout), CircularConv(cout, cout, dilation=2), _act(cout)
        )

    def forward(self, x, skip):
        return self.body(self.drop(torch.cat([self.shuffle(x), skip], 1)))


@BACKBONES.register
class RangeUNet(Backbone):
    name = "rangeunet"
    Config = RangeUNetConfig
    description = "SalsaNext-style range-view UNet, circular azimuth padding, RangeNet++ KNN post-processing"

    def __init__(self, config: RangeUNetConfig = RangeUNetConfig()):
        super().__init__(config)
        c = config.channels
        self.stem = nn.Sequential(ContextBlock(6, c), ContextBlock(c, c))
        self.down = nn.ModuleList([DownBlock(c, 2 * c), DownBlock(2 * c, 4 * c), DownBlock(4 * c, 8 * c),
                                   DownBlock(8 * c, 8 * c)])  # fmt: skip
        self.mid = DownBlock(8 * c, 8 * c, pool=False)
        d = config.dropout
        self.up = nn.ModuleList(
            [UpBlock(8 * c, 8 * c, 4 * c, d), UpBlock(4 * c, 8 * c, 4 * c, d), UpBlock(4 * c, 4 * c, 2 * c, d),
             UpBlock(2 * c, 2 * c, c, d)]
        )  # fmt: skip
        self.head_drop = nn.Dropout(config.dropout)
        self.head = nn.Conv2d(c, NUM_CLASSES, 1)
        self._gauss = _gaussian(config.knn_window, config.knn_sigma)
        self.to(memory_format=torch.channels_last)  # ~20 % faster convolutions on CPU

    @property
    def feature_dim(self) -> int:
        return self.config.channels

    @property
    def classifier_weight(self) -> torch.Tensor:
        return self.head.weight[:, :, 0, 0]

    def prepare(self, scans: Sequence[Scan]) -> RangeInputs:
        cfg = self.config
        images = np.zeros((len(scans), 6, cfg.height, cfg.width), np.float32)
        parts = []
        for b, scan in enumerate(scans):
            proj = project(scan.xyz, cfg.height, cfg.width, cfg.fov_up, cfg.fov_down)
            r = proj.range
            feats = (np.concatenate([r[:, None], scan.points], axis=1) - MEAN) / STD
            owned = proj.index >= 0
            images[b, :5][:, owned] = feats[proj.index[owned]].T
            images[b, 5][owned] = 1.0
            parts.append((np.full(len(scan), b), proj.row, proj.col, r, proj.visible))
        cat = [np.concatenate(x) for x in zip(*parts, strict=True)] if parts else [np.zeros(0)] * 5
        sizes = np.array([0] + [len(s) for s in scans])
        return RangeInputs(
            torch.from_numpy(images), torch.from_numpy(cat[0].astype(np.int64)), torch.from_numpy(cat[1]),
            torch.from_numpy(cat[2]), torch.from_numpy(cat[3].astype(np.float32)), torch.from_numpy(cat[4]),
            torch.from_numpy(np.cumsum(sizes)),
        )  # fmt: skip

    def images(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(logits, features)`` images (B, C, H, W) of input images (B, 6, H, W)."""
        x = self.stem(images.contiguous(memory_format=torch.channels_last))
        skips = []
        for block in self.down:
            skip, x = block(x)
            skips.append(skip)
        _, x = self.mid(x)
        if self.perturb_encoder is not None:  # training only (Backbone.perturb_encoder)
            skips, x = [self.perturb_encoder(s) for s in skips], self.perturb_encoder(x)
        for block, skip in zip(self.up, reversed(skips), strict=True):
            x = block(x, skip)
        return self.head(self.head_drop(x)), x

    def forward(self, inputs: RangeInputs, with_features: bool = True) -> Output:  # type: ignore[override]
        logits, x = self.images(inputs.images)
        pixel = (inputs.batch * self.config.height + inputs.row) * self.config.width + inputs.col
        point_logits = logits.permute(0, 2, 3, 1).reshape(-1, NUM_CLASSES)[pixel]
        point_features = x.permute(0, 2, 3, 1).reshape(-1, x.shape[1])[pixel] if with_features else None
        return Output(point_logits, point_features, inputs.visible, inputs.offsets)

    def refine(self, inputs: RangeInputs, labels: torch.Tensor) -> torch.Tensor:
        if not self.config.knn or labels.numel() == 0:
            return labels
        return knn_vote(inputs, labels, self.config, self._gauss.to(labels.device))


def _gaussian(size: int, sigma: float) -> torch.Tensor:
    ax = torch.arange(size, dtype=torch.float32) - (size - 1) / 2
    g = torch.exp(-(ax[:, None] ** 2 + ax[None, :] ** 2) / (2 * sigma**2))
    return (g / g.max()).reshape(-1)


def knn_vote(inputs: RangeInputs, labels: torch.Tensor, cfg: RangeUNetConfig, gauss: torch.Tensor) -> torch.Tensor:
    """RangeNet++ KNN post-processing of per-point labels, circular in azimuth (see module docstring).

    The range and label images are padded by half a window: circularly in azimuth, with empty rows
    above and below, so every window is one fixed set of offsets from the point's padded pixel.
    """
    b, h, w = len(inputs.offsets) - 1, cfg.height, cfg.width
    half = cfg.knn_window // 2
    dev = labels.device
    rng_img = torch.full((b, h, w), float("inf"), device=dev)
    lab_img = torch.zeros((b, h, w), dtype=torch.long, device=dev)
    vis = inputs.visible
    rng_img[inputs.batch[vis], inputs.row[vis], inputs.col[vis]] = inputs.point_range[vis]
    lab_img[inputs.batch[vis], inputs.row[vis], inputs.col[vis]] = labels[vis]

    def pad(img: torch.Tensor, fill) -> torch.Tensor:
        img = torch.cat([img[..., w - half :], img, img[..., :half]], dim=-1)
        return F.pad(img, (0, 0, half, half), value=fill).reshape(-1)

    rng_pad, lab_pad = pad(rng_img, float("inf")), pad(lab_img, 0)
    hp, wp = h + 2 * half, w + 2 * half
    dr, dc = torch.meshgrid(torch.arange(-half, half + 1), torch.arange(-half, half + 1), indexing="ij")
    offsets = (dr * wp + dc).reshape(-1).to(dev)
    centre = len(offsets) // 2
    flat = ((inputs.batch * hp + inputs.row + half) * wp + inputs.col + half)[:, None] + offsets[None]
    dist = rng_pad[flat]
    dist[:, centre] = inputs.point_range  # the point itself stands in its own window
    dist.sub_(inputs.point_range[:, None]).abs_().mul_(1.0 - gauss[None] + 1e-6)
    near, pos = dist.topk(min(cfg.knn_k, dist.shape[1]), dim=1, largest=False)
    votes = torch.where(pos == centre, labels[:, None], lab_pad[torch.gather(flat, 1, pos)])
    weight = (near <= cfg.knn_cutoff).float()
    hist = torch.zeros((len(labels), NUM_CLASSES), device=dev).scatter_add_(1, votes, weight)
    return torch.where(hist.sum(1) > 0, hist.argmax(1), labels)
