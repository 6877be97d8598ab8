"""Depth metrics of the Robust Multi-view Depth Benchmark, on one sample.

Everything here works on the prediction *after* upsampling to the GT resolution, alignment and
clipping (see eval/runner.py). Pixels count when the GT is valid (> 0) and, for sparse
predictions, when the prediction is present (!= 0). As in the reference implementation:

- absrel = mean(|pred - gt| / gt) · 100 over the counted pixels;
- inliers103 = share of counted pixels with max(pred/gt, gt/pred) < 1.03, · 100; a prediction
  of 0 (only possible for dense models that were not clipped) is an outlier;
- density = share of *all* GT-resolution pixels with a prediction, · 100.

A sample with no counted pixel has NaN metrics (the runner records it as failed).
"""
from __future__ import annotations

import numpy as np

INLIER_THRESHOLD = 1.03


def eval_mask(gt: np.ndarray, pred: np.ndarray, sparse: bool) -> np.ndarray:
    """Pixels that are scored: valid GT, and for sparse predictions a present prediction."""
    mask = gt > 0
    if sparse:
        mask &= pred != 0
    return mask


def pointwise_absrel(gt: np.ndarray, pred: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """|pred - gt| / gt where mask, 0 elsewhere (float32, GT resolution)."""
    out = np.zeros(gt.shape, np.float32)
    g = gt[mask]
    out[mask] = np.abs(pred[mask] - g) / g
    return out


def absrel(gt: np.ndarray, pred: np.ndarray, mask: np.ndarray) -> float:
    """Mean absolute relative error in %, over `mask` (NaN if empty)."""
    g = gt[mask]
    if g.size == 0:
        return float("nan")
    return float(np.mean(np.abs(pred[mask] - g) / g, dtype=np.float64) * 100.0)


def inlier_ratio(gt: np.ndarray, pred: np.ndarray, mask: np.ndarray,
                 threshold: float = INLIER_THRESHOLD) -> float:
    """Share (%) of `mask` pixels with max(pred/gt, gt/pred) < threshold (NaN if empty)."""
    g = gt[mask]
    if g.size == 0:
        return float("nan")
    p = pred[mask]
    with np.errstate(divide="ignore", invalid="ignore"):
        inlier = (p > 0) & (p / g < threshold) & (g / p < threshold)
    return float(np.count_nonzero(inlier) / g.size * 100.0)


def depth_metrics(gt: np.ndarray, pred: np.ndarray, sparse: bool = False,
                  mask: np.ndarray | None = None) -> dict:
    """absrel (%), inliers103 (%), density (%) of one prediction at GT resolution
    (`mask`: eval_mask(gt, pred, sparse) when the caller has it already)."""
    if mask is None:
        mask = eval_mask(gt, pred, sparse)
    density = float(np.count_nonzero(pred) / pred.size * 100.0) if sparse else 100.0
    return {"absrel": absrel(gt, pred, mask),
            "inliers103": inlier_ratio(gt, pred, mask),
            "density": density}
