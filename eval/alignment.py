"""Aligning a prediction to the GT before scoring (applied before clipping, as the reference does).

- none: the prediction as it is (absolute scale).
- median: pred · median(gt) / median(pred) over pixels with valid GT (and a prediction, for
  sparse models). If the ratio is undefined the prediction is left as it is and the scale is
  reported as NaN.
- lsq: least-squares scale s and shift t in inverse depth, minimising
  Σ (s / pred + t - 1 / gt)² over the same pixels; depth = 1 / (s / pred + t). Aligned inverse
  depths at or below 1/100 m⁻¹ (including negative ones, which a shift can produce) become
  100 m, the far clipping bound.
"""
from __future__ import annotations

import numpy as np

ALIGNMENTS = ("none", "median", "lsq")
FAR = 100.0


def align(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray, method: str
          ) -> tuple[np.ndarray, dict]:
    """Returns (aligned prediction float32, info with 'scale' and, for lsq, 'shift')."""
    if method == "none":
        return pred, {}
    p = pred[mask].astype(np.float64)
    g = gt[mask].astype(np.float64)
    if method == "median":
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.median(g) / np.median(p) if g.size else np.nan
        if not np.isfinite(ratio) or ratio <= 0:
            return pred, {"scale": float("nan")}
        return (pred * ratio).astype(np.float32), {"scale": float(ratio)}
    if method == "lsq":
        keep = p > 0
        inv_p, inv_g = 1.0 / p[keep], 1.0 / g[keep]
        if inv_p.size < 2 or np.ptp(inv_p) == 0:
            return pred, {"scale": float("nan"), "shift": float("nan")}
        A = np.stack([inv_p, np.ones_like(inv_p)], axis=1)
        (s, t), *_ = np.linalg.lstsq(A, inv_g, rcond=None)
        with np.errstate(divide="ignore"):
            inv = np.where(pred > 0, s / np.where(pred > 0, pred, 1) + t, 0.0)
            out = np.where(inv > 1.0 / FAR, 1.0 / np.maximum(inv, 1.0 / FAR), FAR)
        out = np.where(pred != 0, out, 0.0).astype(np.float32)
        return out, {"scale": float(s), "shift": float(t)}
    raise ValueError(f"unknown alignment {method!r}; expected one of {ALIGNMENTS}")
