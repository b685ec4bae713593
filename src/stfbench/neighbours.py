"""Neighbourhoods for the geometry-aware adapter: local-window KNN over azimuth, and the exact global KNN.

Local-window KNN (GA-PointDrop; ``shared/reference/methods.md`` 2b, 6.1): sort the points by azimuth;
the candidates of the query at sorted position ``j`` are the points within ``window`` sorted positions
of it (the paper's per-query window; the released code lets a whole chunk of 2048 queries share one
candidate span); the ``k`` nearest in 3-D (excluding the point itself) are its neighbours, nearest first.

With ``circular`` (component C) the sorted list is padded circularly, so the 0/360 degree seam is not
a border; without it the windows stop at the ends of the list. ``mapping="released"`` reproduces the
index bug of the released code: a candidate's sorted index is taken as ``clamp(s + c)`` instead of
``(s + c - pad) mod N``, which shifts every neighbourhood by ``window`` positions (methods.md measured
0.3 % overlap with the true neighbours; 0.8 % on our KITTI-like scans).

The search is a small compiled kernel (numba), because the selection is what costs: numpy's
``argpartition`` over the ``2 window + 1`` candidates of every query took 0.19 s of a 120k-point scan's
0.4 s, slower than building and querying a kd-tree. Per query the kernel computes the squared distances
of its band (vectorised) and bounds the k-th distance: first by the k-th smallest minimum of the blocks
of 16 candidates ``T`` (k distinct candidates lie at or below it), then by bisecting ``[0, T]`` while a
half still holds k candidates and more than 20 lie under the bound (at most 10 halvings). The candidates
under the bound (about 20) are placed by counting their ranks, branch-free; where more than 64 remain,
by an insertion sort. Measured on a 22.8k-point pooled scan: the distances are 4 ms of it, the
selection 15 ms (it was 25 ms with the first bound and an insertion sort alone; one measurement). The
result is exact for the window, sorted by distance (ties: the earlier sorted position first) and
independent of how the work is split.

Exact global KNN (TripleMixer's geometry mixer, used when the local window is off: component L off):
``scipy.spatial.cKDTree``.
"""

from __future__ import annotations

import numba
import numpy as np

from .errors import StfbenchError

_BLOCK = 16  # candidates per block of the first bound
_TIGHT = 20  # the bound is bisected while more candidates than this lie under it ...
_BISECTIONS = 10  # ... at most this many times
_RANKED = 64  # up to this many survivors are placed by rank counting, more by insertion


def azimuth_order(xyz: np.ndarray) -> np.ndarray:
    return np.argsort(np.arctan2(xyz[:, 1], xyz[:, 0]), kind="stable")


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _insert(best, arg, filled, k, d, m):  # pragma: no cover - compiled
    """Insert candidate ``m`` at distance ``d`` into the sorted ``best[:filled]`` (capacity ``k``)."""
    if filled < k:
        i = filled
        filled += 1
    elif d < best[k - 1]:
        i = k - 1
    else:
        return filled
    while i > 0 and best[i - 1] > d:
        best[i] = best[i - 1]
        arg[i] = arg[i - 1]
        i -= 1
    best[i] = d
    arg[i] = m
    return filled


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _rank(values, count, a):  # pragma: no cover - compiled
    """Rank of ``values[a]`` among ``values[:count]``, ties broken by position (branch-free)."""
    va, r = values[a], 0
    for b in range(count):
        vb = values[b]
        r += (vb < va) | ((vb == va) & (b < a))
    return r


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _count_at_most(values, t):  # pragma: no cover - compiled
    c = 0
    for m in range(len(values)):
        c += values[m] <= t
    return c


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _band_knn(x, y, z, order, k, lo, hi, circular, released_pad):  # pragma: no cover - compiled
    """``(n, k)`` neighbours (original indices, nearest first) of every point among the sorted offsets
    ``lo..hi`` of it. ``x, y, z``: the azimuth-sorted coordinates, padded so that row ``r`` holds sorted
    position ``r + lo``; ``order``: the original index of each sorted position; ``released_pad >= 0``
    maps candidates the released way (see :func:`window_knn`).
    """
    n = len(order)
    width = hi - lo + 1
    blocks = (width + _BLOCK - 1) // _BLOCK
    inf = np.float32(np.inf)
    dist = np.full(blocks * _BLOCK, inf, np.float32)
    mins = np.empty(blocks, np.float32)
    survivors = np.empty(blocks * _BLOCK, np.int64)
    kept = np.empty(blocks * _BLOCK, np.float32)
    best, arg = np.empty(k, np.float32), np.empty(k, np.int64)
    offsets = np.empty(k, np.int64)
    out = np.empty((n, k), np.int64)
    for j in range(n):
        qx, qy, qz = x[j - lo], y[j - lo], z[j - lo]
        for m in range(width):  # candidate m is position j + lo + m, padded row j + m
            dx, dy, dz = x[j + m] - qx, y[j + m] - qy, z[j + m] - qz
            dist[m] = dx * dx + dy * dy + dz * dz
        dist[-lo] = inf  # the query itself
        if not circular:  # no candidates across the ends of the sorted list
            for m in range(0, max(0, -lo - j)):
                dist[m] = inf
            for m in range(max(0, n - j - lo), width):
                dist[m] = inf
        # the bound t: k candidates lie at or below it, so the k nearest do too
        for b in range(blocks):
            v = dist[b * _BLOCK]
            for m in range(b * _BLOCK + 1, (b + 1) * _BLOCK):
                v = min(v, dist[m])
            mins[b] = v
        t = inf
        for b in range(blocks if blocks >= k else 0):  # the k-th smallest block minimum
            if _rank(mins, blocks, b) == k - 1:
                t = mins[b]
                break
        if t < inf:  # bisect [0, t] while it keeps k candidates and holds many more
            under, low = _count_at_most(dist, t), np.float32(0.0)
            for _ in range(_BISECTIONS):
                if under <= _TIGHT:
                    break
                mid = np.float32(0.5) * (low + t)
                c = _count_at_most(dist, mid)
                if c >= k:
                    t, under = mid, c
                else:
                    low = mid
        count = 0
        for b in range(blocks):
            if mins[b] <= t:
                for m in range(b * _BLOCK, (b + 1) * _BLOCK):
                    survivors[count], kept[count] = m, dist[m]
                    count += dist[m] <= t
        if count <= _RANKED:
            for a in range(count):
                r = _rank(kept, count, a)
                if r < k:
                    offsets[r] = survivors[a]
        else:
            filled = 0
            for c in range(count):
                filled = _insert(best, arg, filled, k, kept[c], survivors[c])
            offsets[:] = arg
        for i in range(k):
            position = j + lo + offsets[i]
            if released_pad >= 0:
                position = min(max(position + released_pad, 0), n - 1)
            else:
                position = (position + n) % n
            out[order[j], i] = order[position]
    return out


def window_knn(
    xyz: np.ndarray, k: int = 16, window: int = 256, circular: bool = True, mapping: str = "corrected"
) -> np.ndarray:
    """``(N, k)`` indices of each point's neighbours within ``window`` azimuth-sorted positions of it,
    nearest first. See the module docstring for ``circular`` and ``mapping``. Where the window covers
    the whole scan, every other point is a candidate exactly once."""
    if mapping not in ("corrected", "released"):
        raise StfbenchError(f"knn mapping {mapping!r}: expected corrected or released")
    xyz = np.asarray(xyz, np.float32)
    n = len(xyz)
    if n <= k or 2 * window < k:
        raise StfbenchError(f"window KNN needs more than k = {k} points and a window of at least k / 2, got {n}")
    if not circular and window < k:
        raise StfbenchError(f"window KNN without circular padding needs window >= k = {k}, got window {window}")
    pad = min(window, n - 1)
    if circular and mapping == "corrected":  # a window wider than the scan must not see a point twice
        lo, hi = -min(window, (n - 1) // 2), min(window, n - 1 - (n - 1) // 2)
    else:
        lo, hi = -pad, pad
    order = azimuth_order(xyz)
    s = xyz[order]
    padded = np.concatenate([s[n + lo :], s, s[:hi]])  # row r holds sorted position r + lo
    x, y, z = (np.ascontiguousarray(padded[:, i]) for i in range(3))
    # the released code's mapping: shifted by the padding, no wrap
    return _band_knn(x, y, z, order, k, lo, hi, circular, pad if mapping == "released" else -1)


def global_knn(xyz: np.ndarray, k: int = 16) -> np.ndarray:
    """Exact ``(N, k)`` nearest neighbours (excluding the point itself) with a kd-tree."""
    from scipy.spatial import cKDTree

    tree = cKDTree(np.asarray(xyz, np.float64))
    _, idx = tree.query(xyz, k=k + 1, workers=1)
    return idx[:, 1:]


def recall(approx: np.ndarray, exact: np.ndarray) -> float:
    """Share of the exact neighbours the approximate ones contain."""
    hits = (approx[:, :, None] == exact[:, None, :]).any(1).sum()
    return float(hits / exact.size)


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _statistics(xyz, neighbours):  # pragma: no cover - compiled
    n, k = neighbours.shape
    mu = np.empty((n, 3), np.float32)
    d1 = np.empty(n, np.float32)
    d2 = np.empty(n, np.float32)
    for i in range(n):
        sx = sy = sz = 0.0  # float64 sums
        for m in range(k):
            q = neighbours[i, m]
            sx += xyz[q, 0]
            sy += xyz[q, 1]
            sz += xyz[q, 2]
        mx, my, mz = sx / k, sy / k, sz / k
        mu[i, 0], mu[i, 1], mu[i, 2] = mx, my, mz
        d1[i] = np.sqrt((xyz[i, 0] - mx) ** 2 + (xyz[i, 1] - my) ** 2 + (xyz[i, 2] - mz) ** 2)
        spread = 0.0
        for m in range(k):
            q = neighbours[i, m]
            spread += np.sqrt((xyz[q, 0] - mx) ** 2 + (xyz[q, 1] - my) ** 2 + (xyz[q, 2] - mz) ** 2)
        d2[i] = spread / k
    return mu, d1, d2


def local_statistics(xyz: np.ndarray, neighbours: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Window mean ``mu_i``, off-centre ``d1_i = ||p_i - mu_i||`` and spread ``d2_i = mean_k ||p_k - mu_i||``
    (float32 results, float64 sums). Compiled: on a 120k-point scan it took 0.013 s against 0.10 s for
    the numpy gather it replaced (one measurement)."""
    return _statistics(np.ascontiguousarray(xyz, np.float32), np.ascontiguousarray(neighbours, np.int64))


def seam_cut_global_knn(xyz: np.ndarray, k: int = 16) -> np.ndarray:
    """Exact KNN where no neighbourhood crosses the 0/360 degree seam (the half-plane y = 0, x < 0):
    the global KNN with component C off. Points short of ``k`` same-side neighbours keep the nearest
    others."""
    from scipy.spatial import cKDTree

    xyz = np.asarray(xyz, np.float64)
    extra = min(len(xyz) - 1, 4 * k)
    _, idx = cKDTree(xyz).query(xyz, k=extra + 1, workers=1)
    idx = idx[:, 1:]
    behind = xyz[:, 0] < 0
    side = np.sign(xyz[:, 1])
    crosses = behind[:, None] & behind[idx] & (side[:, None] != side[idx])
    order = np.argsort(crosses, axis=1, kind="stable")  # same-side neighbours first, by distance
    return np.take_along_axis(idx, order, axis=1)[:, :k]


def neighbourhoods(
    xyz: np.ndarray, k: int, window: int, circular: bool, local: bool, mapping: str = "corrected"
) -> np.ndarray:
    """The adapter's neighbours: local window (L) or global, crossing the seam (C) or not."""
    if local:
        return window_knn(xyz, k, window, circular=circular, mapping=mapping)
    return global_knn(xyz, k) if circular else seam_cut_global_knn(xyz, k)
