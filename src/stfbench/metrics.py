"""Confusion matrices over whole splits, and the three IoU protocols published numbers use.

``matrix[g, p]`` counts the points of ground-truth class ``g`` predicted as ``p``, summed over every
scan of a split (never a mean of per-scan IoUs). With ``tp = diag``, ``fp = colsum - tp`` and
``fn = rowsum - tp``, the IoU of a class is ``tp / (tp + fp + fn)``. The protocols differ only for a
class whose IoU is undefined or degenerate (``shared/reference/datasets.md`` section 4):

=================  ========================================  =========================================
protocol           class absent from the ground truth        source
=================  ========================================  =========================================
``semantickitti``  IoU 0 (also when never predicted), always  semantic-kitti-api ``np_ioueval.py``
                   averaged: all 19 classes
``mmdet3d``        excluded when it is also never predicted   mmdet3d ``seg_eval.py`` (``nanmean``)
                   (0/0); absent but predicted scores 0
``pointdr``        overall: IoU 1, averaged; per weather:     PointDR ``evaluate.py`` and
                   excluded (even when falsely predicted)     ``evaluate_by_weather.py``
=================  ========================================  =========================================

PointDR's per-weather script drops every IoU equal to 1, which is meant to drop absent classes; we
drop exactly the absent ones (a class with a genuinely perfect IoU stays in).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from .errors import StfbenchError
from .taxonomy import CLASS_NAMES, NUM_CLASSES, WEATHERS

PROTOCOLS: tuple[str, ...] = ("semantickitti", "mmdet3d", "pointdr")
ALL = "all"  # the tag of the sum over all weathers
CLEAR = "clear"  # the tag of scans without a weather (source domains)


def _array(x) -> np.ndarray:
    if hasattr(x, "detach"):  # a torch tensor, on any device
        x = x.detach().cpu().numpy()
    return np.asarray(x).reshape(-1)


def iou_counts(matrices: np.ndarray) -> np.ndarray:
    """``(..., 3, C)``: per class the true positives, ground-truth and predicted points of a ``(..., C, C)``
    stack of confusion matrices; all an IoU needs, and linear in the matrix (the counts of a sum of
    matrices are the sum of their counts), so a bootstrap can sum these instead of whole matrices."""
    m = np.asarray(matrices)
    return np.stack([np.diagonal(m, axis1=-2, axis2=-1), m.sum(-1), m.sum(-2)], -2)


def class_iou(matrices: np.ndarray, protocol: str = "semantickitti", subset: bool = False) -> np.ndarray:
    """Per-class IoU of a ``(..., C, C)`` stack of confusion matrices under ``protocol`` (the table
    above); NaN where the protocol leaves a class out. ``subset=True`` for a per-weather part of a split."""
    return class_iou_of_counts(iou_counts(matrices), protocol, subset)


def class_iou_of_counts(counts: np.ndarray, protocol: str = "semantickitti", subset: bool = False) -> np.ndarray:
    """:func:`class_iou` from the ``(..., 3, C)`` :func:`iou_counts` of the matrices."""
    if protocol not in PROTOCOLS:
        raise StfbenchError(f"unknown IoU protocol {protocol!r}; valid: {', '.join(PROTOCOLS)}")
    counts = np.asarray(counts)
    tp, gt, pred = counts[..., 0, :], counts[..., 1, :], counts[..., 2, :]
    union = gt + pred - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, tp / np.maximum(union, 1), np.nan)
    if protocol == "semantickitti":
        iou = np.nan_to_num(iou, nan=0.0)
    elif protocol == "pointdr":
        iou = np.where(gt == 0, np.nan if subset else 1.0, iou)
    return iou


def mean_iou(matrices: np.ndarray, protocol: str = "semantickitti", subset: bool = False) -> np.ndarray:
    """mIoU of each matrix of a ``(..., C, C)`` stack (NaN where no class is averaged)."""
    return mean_iou_of_counts(iou_counts(matrices), protocol, subset)


def mean_iou_of_counts(counts: np.ndarray, protocol: str = "semantickitti", subset: bool = False) -> np.ndarray:
    """:func:`mean_iou` from the ``(..., 3, C)`` :func:`iou_counts` of the matrices."""
    iou = class_iou_of_counts(counts, protocol, subset)
    n = (~np.isnan(iou)).sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.nansum(iou, -1) / np.maximum(n, 1), np.nan)


def precision_recall(matrices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per class of a ``(..., C, C)`` stack: precision ``tp / (tp + fp)`` (of the points predicted ``c``,
    the share that are ``c``) and recall ``tp / (tp + fn)`` (of the points that are ``c``, the share
    predicted ``c``); NaN where nothing is predicted, or nothing is, ``c``. An IoU says that a class got
    worse; these say whether from false positives or from misses."""
    return precision_recall_of_counts(iou_counts(matrices))


def precision_recall_of_counts(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`precision_recall` from the ``(..., 3, C)`` :func:`iou_counts` of the matrices."""
    tp, truth, predicted = np.moveaxis(np.asarray(counts, np.float64), -2, 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(predicted > 0, tp / predicted, np.nan), np.where(truth > 0, tp / truth, np.nan)


@dataclass(frozen=True)
class IoUReport:
    """Per-class IoU and their mean under one protocol; ``averaged`` says which classes entered it."""

    protocol: str
    iou: np.ndarray  # (C,) float64; NaN where the protocol leaves a class out
    averaged: np.ndarray  # (C,) bool
    miou: float
    accuracy: float

    @property
    def averaged_classes(self) -> tuple[str, ...]:
        return tuple(n for n, a in zip(CLASS_NAMES, self.averaged, strict=True) if a)

    def as_dict(self) -> dict:
        """JSON-ready: IoUs as floats (``None`` for a class left out) and the averaged class names."""
        return {
            "protocol": self.protocol,
            "miou": self.miou,
            "accuracy": self.accuracy,
            "iou": {n: (None if np.isnan(v) else float(v)) for n, v in zip(CLASS_NAMES, self.iou, strict=True)},
            "averaged_classes": list(self.averaged_classes),
        }


class ConfusionMatrix:
    """An int64 ``C x C`` confusion matrix, rows = ground truth, columns = prediction.

    Ground-truth ids outside ``0..C-1`` (``IGNORE = 255``) are skipped; a prediction outside ``0..C-1``
    on a counted point is an error. One :func:`numpy.bincount` per update; matrices from different
    processes or scans add up with ``+``.
    """

    def __init__(self, num_classes: int = NUM_CLASSES, matrix: np.ndarray | None = None):
        self.num_classes = num_classes
        if matrix is None:
            matrix = np.zeros((num_classes, num_classes), dtype=np.int64)
        matrix = np.asarray(matrix)
        if matrix.shape != (num_classes, num_classes) or matrix.dtype.kind not in "iu" or (matrix < 0).any():
            raise StfbenchError(f"a confusion matrix must be a non-negative integer {num_classes}x{num_classes} array")
        self.matrix = matrix.astype(np.int64)

    def update(self, pred, target) -> ConfusionMatrix:
        """Add the points of one scan or batch; returns ``self``."""
        pred, target = _array(pred), _array(target)
        if pred.shape != target.shape:
            raise StfbenchError(f"{pred.size} predictions for {target.size} labels")
        c = self.num_classes
        keep = target < c
        if target.dtype.kind == "i":
            keep &= target >= 0
        t, p = target[keep].astype(np.int64), pred[keep].astype(np.int64)
        if p.size and (p.min() < 0 or p.max() >= c):
            raise StfbenchError(f"predictions must be class ids 0..{c - 1}, got {p.min()}..{p.max()}")
        self.matrix += np.bincount(t * c + p, minlength=c * c).reshape(c, c)
        return self

    def __add__(self, other: ConfusionMatrix) -> ConfusionMatrix:
        if other.num_classes != self.num_classes:
            raise StfbenchError("cannot add confusion matrices of different sizes")
        return ConfusionMatrix(self.num_classes, self.matrix + other.matrix)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ConfusionMatrix) and np.array_equal(self.matrix, other.matrix)

    __hash__ = None  # type: ignore[assignment]

    @classmethod
    def sum(cls, matrices: Iterable[ConfusionMatrix], num_classes: int = NUM_CLASSES) -> ConfusionMatrix:
        total = cls(num_classes)
        for m in matrices:
            total = total + m
        return total

    @property
    def tp(self) -> np.ndarray:
        return np.diag(self.matrix).copy()

    @property
    def gt_count(self) -> np.ndarray:
        return self.matrix.sum(axis=1)

    @property
    def pred_count(self) -> np.ndarray:
        return self.matrix.sum(axis=0)

    @property
    def total(self) -> int:
        return int(self.matrix.sum())

    def score(self, protocol: str = "semantickitti", subset: bool = False) -> IoUReport:
        """Per-class IoU and mIoU under ``protocol``; ``subset=True`` for a per-weather part of a split."""
        iou = class_iou(self.matrix, protocol, subset)
        averaged = ~np.isnan(iou)
        miou = float(iou[averaged].mean()) if averaged.any() else float("nan")
        accuracy = float(self.tp.sum() / self.total) if self.total else float("nan")
        return IoUReport(protocol, iou, averaged, miou, accuracy)

    def to_list(self) -> list[list[int]]:
        return self.matrix.tolist()

    @classmethod
    def from_list(cls, rows: list[list[int]]) -> ConfusionMatrix:
        m = np.asarray(rows, dtype=np.int64)
        return cls(len(m), m)


class WeatherConfusion:
    """One confusion matrix per weather tag (``None`` counts as ``clear``), and their sum ``all``."""

    def __init__(self, num_classes: int = NUM_CLASSES, matrices: Mapping[str, ConfusionMatrix] | None = None):
        self.num_classes = num_classes
        self.by_weather: dict[str, ConfusionMatrix] = dict(matrices or {})

    def update(self, pred, target, weather: str | None) -> WeatherConfusion:
        tag = weather or CLEAR
        if tag == ALL:
            raise StfbenchError(f"{ALL!r} is reserved for the sum over weathers")
        self.by_weather.setdefault(tag, ConfusionMatrix(self.num_classes)).update(pred, target)
        return self

    def __add__(self, other: WeatherConfusion) -> WeatherConfusion:
        tags = set(self.by_weather) | set(other.by_weather)
        zero = ConfusionMatrix(self.num_classes)
        return WeatherConfusion(
            self.num_classes, {t: self.by_weather.get(t, zero) + other.by_weather.get(t, zero) for t in tags}
        )

    @property
    def tags(self) -> tuple[str, ...]:
        """Weathers present, in the paper's order (dense fog, light fog, rain, snow), then the rest."""
        known = [w for w in WEATHERS if w in self.by_weather]
        return tuple(known + sorted(set(self.by_weather) - set(known)))

    @property
    def all(self) -> ConfusionMatrix:
        return ConfusionMatrix.sum(self.by_weather.values(), self.num_classes)

    def scores(self, protocol: str = "semantickitti") -> dict[str, IoUReport]:
        """``{weather: report}`` for each weather (scored as a subset) and ``all`` (the whole split)."""
        out = {t: self.by_weather[t].score(protocol, subset=True) for t in self.tags}
        out[ALL] = self.all.score(protocol, subset=False)
        return out

    def to_dict(self) -> dict[str, list[list[int]]]:
        return {t: self.by_weather[t].to_list() for t in self.tags}

    @classmethod
    def from_dict(cls, d: Mapping[str, list[list[int]]]) -> WeatherConfusion:
        mats = {t: ConfusionMatrix.from_list(rows) for t, rows in d.items()}
        n = next(iter(mats.values())).num_classes if mats else NUM_CLASSES
        return cls(n, mats)


def sparse(cm: ConfusionMatrix) -> list[list[int]]:
    """The non-zero cells of a confusion matrix as ``[row, column, count]`` (how records keep per-scan
    matrices)."""
    r, c = np.nonzero(cm.matrix)
    return [[int(i), int(j), int(cm.matrix[i, j])] for i, j in zip(r, c, strict=True)]


def dense(entries: list[list[int]], n: int = NUM_CLASSES) -> ConfusionMatrix:
    """The confusion matrix of :func:`sparse` cells."""
    m = np.zeros((n, n), np.int64)
    for i, j, v in entries:
        m[i, j] = v
    return ConfusionMatrix(n, m)
