"""Two independent implementations of the plane-sweep cost volume of baseline.planesweep, with
the same contract as its _cost_volume: (cost (P, H, W) torch float32, fraction of planes on
which some source sees each pixel (H, W)).

- cost_volume_torch: all views and a chunk of planes at once in torch (projected coordinates
  of every key pixel, F.grid_sample, running-sum window means).
- cost_volume_remap: the straightforward loop, one plane and one view at a time, coordinate
  maps computed in numpy and cv2.remap, serial.
Both return the unfiltered volume (`_cost_volume(..., filtered=False)`); guided_filter_torch is
the torch form of the guided cost filter.

They check the geometry and ZNCC of the OpenCV homography implementation (tests) and are the
references the benchmark measures it against (bench/planesweep.py)."""
from __future__ import annotations

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from baseline.planesweep import _UNSEEN, PlaneSweepConfig, _project, _Views, best_k


def _window_sums(x: torch.Tensor, r: int) -> torch.Tensor:
    """Sums over [i - r, i + r] along the last dim (zero outside), by a running sum."""
    n = x.shape[-1]
    c = F.pad(x, (r + 1, r)).cumsum(-1)
    return c[..., 2 * r + 1:] - c[..., :n]


def _box(x: torch.Tensor, r: int) -> torch.Tensor:
    """Mean over the (2r+1)² window clipped to the image, for x (..., H, W); running sums are
    much faster than avg_pool2d on CPU and cost the same for any window."""
    if r <= 0:
        return x
    h, w = x.shape[-2:]
    cw = (torch.arange(w) + r + 1).clamp(max=w) - (torch.arange(w) - r).clamp(min=0)
    ch = (torch.arange(h) + r + 1).clamp(max=h) - (torch.arange(h) - r).clamp(min=0)
    y = _window_sums(_window_sums(x, r).transpose(-1, -2), r).transpose(-1, -2)
    return y * (1.0 / (ch[:, None] * cw[None, :]).to(x.dtype))


def _aggregate(cost: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """cost (S, ..., H, W) with _UNSEEN marks -> mean of the k best seen views, seen count > 0."""
    best = torch.topk(cost, k, dim=0, largest=False, sorted=False).values
    seen = best < _UNSEEN
    total = best.masked_fill(~seen, 0).sum(dim=0)
    count = seen.sum(dim=0)
    return torch.where(count > 0, total / count.clamp_min(1), torch.ones_like(total)), count > 0


def guided_filter_torch(cost: torch.Tensor, guide: torch.Tensor, r: int,
                        eps: float) -> torch.Tensor:
    """He et al.'s guided filter of every cost slice (D, H, W) with a grey guide (H, W)."""
    if r <= 0:
        return cost
    I = guide[None]
    mean_I = _box(I, r)
    var_I = _box(I * I, r) - mean_I * mean_I
    mean_p = _box(cost, r)
    a = (_box(I * cost, r) - mean_I * mean_p) / (var_I + eps)
    b = mean_p - a * mean_I
    return _box(a, r) * I + _box(b, r)


def cost_volume_torch(v: _Views, rho: torch.Tensor, cfg: PlaneSweepConfig,
                      chunk_elems: int = 1_000_000):
    h, w = v.size
    S = v.sources.shape[0]
    r = cfg.window // 2
    k = best_k(S, cfg.top_k)
    key = v.key[None]
    mk = _box(key, r)
    vk = (_box(key * key, r) - mk * mk).clamp_min(0) + cfg.zncc_eps
    chunk = max(1, chunk_elems // (S * h * w))
    out = []
    seen_frac = torch.zeros(h, w)
    for s in range(0, len(rho), chunk):
        rc = rho[s:s + chunk]
        P = len(rc)
        u, vv, front = _project(v, rc)
        inside = front & (u >= 0) & (u <= w - 1) & (vv >= 0) & (vv <= h - 1)
        grid = torch.stack([u.mul_(2.0 / (w - 1)).sub_(1), vv.mul_(2.0 / (h - 1)).sub_(1)], dim=-1)
        warped = F.grid_sample(v.sources, grid.view(S, P * h, w, 2), mode="bilinear",
                               padding_mode="border", align_corners=True)
        warped = warped.view(S * P, h, w)
        stats = _box(torch.stack([warped, warped * warped, warped * key]), r)
        ms, vs, cov = stats[0], stats[1], stats[2]
        vs.sub_(ms * ms).clamp_min_(0).add_(cfg.zncc_eps)
        cov.sub_(ms * mk)
        cost = cov.div_(vs.mul_(vk).sqrt_()).neg_().add_(1.0).view(S, P, h, w)
        cost.masked_fill_(~inside.view(S, P, h, w), _UNSEEN)
        agg, seen = _aggregate(cost, k)
        out.append(agg)
        seen_frac += seen.sum(dim=0)
    return torch.cat(out, dim=0), seen_frac / len(rho)


def cost_volume_remap(v: _Views, rho: torch.Tensor, cfg: PlaneSweepConfig):
    h, w = v.size
    S = v.sources.shape[0]
    r = cfg.window // 2
    side = 2 * r + 1
    k = best_k(S, cfg.top_k)

    def mean(x):
        return cv2.blur(x, (side, side), borderType=cv2.BORDER_CONSTANT) / frac

    # cv2.blur with a zero border divides by the full window; frac rescales to the clipped one
    frac = cv2.blur(np.ones((h, w), np.float32), (side, side), borderType=cv2.BORDER_CONSTANT)
    key = v.key.numpy()
    mk = mean(key)
    vk = np.maximum(mean(key * key) - mk * mk, 0) + cfg.zncc_eps
    x, y = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pix = np.stack([x.ravel(), y.ravel(), np.ones(h * w)])
    out = np.empty((len(rho), h, w), np.float32)
    seen_frac = np.zeros((h, w), np.float32)
    for p, r_p in enumerate(rho.tolist()):
        costs = np.empty((S, h, w), np.float32)
        for s in range(S):
            H = v.H0[s].copy()
            H[:, 2] += r_p * v.b[s].numpy().astype(np.float64)
            q = H @ pix
            z = q[2]
            zs = np.maximum(z, 1e-6)
            mx = (q[0] / zs).astype(np.float32).reshape(h, w)
            my = (q[1] / zs).astype(np.float32).reshape(h, w)
            inside = ((z.reshape(h, w) > 1e-6) & (mx >= 0) & (mx <= w - 1)
                      & (my >= 0) & (my <= h - 1))
            warped = cv2.remap(v.sources[s, 0].numpy(), mx, my, cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REPLICATE)
            ms = mean(warped)
            vs = np.maximum(mean(warped * warped) - ms * ms, 0) + cfg.zncc_eps
            cov = mean(warped * key) - ms * mk
            c = 1.0 - cov / np.sqrt(vs * vk)
            c[~inside] = _UNSEEN
            costs[s] = c
        agg, seen = _aggregate(torch.from_numpy(costs), k)
        out[p] = agg.numpy()
        seen_frac += seen.numpy()
    return torch.from_numpy(out), torch.from_numpy(seen_frac / len(rho))
