"""``polarmix``: PolarMix (Xiao et al., NeurIPS 2022): scene-level azimuth swapping and instance-level
rotate-pasting between two source scans.

Paper: (1) cut a sector of the scan along the azimuth and swap it with the same sector of another scan;
(2) crop the points of the instance ("thing") classes of the other scan, rotate copies of them about
the z axis by several angles and paste them into the scan. Released code: not read for this harness.
Decision: the sector is half a turn starting at U(-pi, 0) (the half-scene swap), applied with
probability ``swap_prob``; the pasted classes are the 8 thing classes (car ... motorcyclist); each
pasted instance set is copied at ``copies`` rotations drawn uniformly in equal slices of the circle
(the paper's multiple angles), with probability ``paste_prob``. Labels move with their points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stfbench import augment as A
from stfbench.config import param
from stfbench.methods import Method
from stfbench.taxonomy import THINGS


@dataclass(frozen=True)
class Params:
    swap_prob: float = param(0.5, "probability of the half-scene swap", ge=0, le=1)
    paste_prob: float = param(1.0, "probability of rotate-pasting instances", ge=0, le=1)
    copies: int = param(2, "rotated copies of the other scan's instances", ge=0)


def swap_sector(scan, other, start: float, width: float = np.pi):
    """Points of ``scan`` outside the azimuth sector ``[start, start + width)`` and of ``other`` inside it."""

    def inside(s):
        return np.mod(A.azimuth(s.xyz) - start, 2 * np.pi) < width

    return A.concat(scan.subset(~inside(scan)), other.subset(inside(other)))


def rotate_paste(scan, other, angles, classes=THINGS):
    """``scan`` plus the points of ``classes`` in ``other``, rotated about z by each of ``angles``."""
    things = other.subset(np.isin(other.labels, classes))
    copies = []
    for a in angles:
        c, s = np.cos(a), np.sin(a)
        p = things.points.copy()
        x, y = p[:, 0].copy(), p[:, 1].copy()
        p[:, 0], p[:, 1] = c * x - s * y, s * x + c * y
        copies.append(A.with_points(things, p))
    return A.concat(scan, *copies) if copies else scan


class PolarMix(Method):
    name = "polarmix"
    Params = Params
    summary = "azimuth-sector scene swap and rotate-pasted instances between two source scans"

    def augment(self, scan, rng, source):
        p = self.params
        other = source[int(rng.integers(len(source)))]
        if rng.random() < p.swap_prob:
            scan = swap_sector(scan, other, rng.uniform(-np.pi, 0.0))
        if rng.random() < p.paste_prob and p.copies > 0:
            slices = 2 * np.pi / p.copies
            scan = rotate_paste(scan, other, [rng.uniform(k * slices, (k + 1) * slices) for k in range(p.copies)])
        return scan
