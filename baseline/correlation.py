"""Plane-sweep correlation of key and source feature maps.

For every key pixel and each of 256 inverse depths d (equally spaced in [0.001, 2.5] 1/m) the key
ray's point at depth 1/d is projected into a source view; the source features are sampled there
bilinearly and correlated with the key feature (dot product / sqrt(C)). Samples behind the source
camera or outside the source image are masked (score 0, mask 0).

Coordinates follow the network's own convention (that of the published checkpoint): intrinsics
are *relative* (fx/W, cx/W, fy/H, cy/H with pixel corners at 0 and W), so pixel centre x of a
w-wide feature map sits at x + 0.5.

Three implementations give the same numbers (correlation is linear in the source feature, so
dot(f_key, bilinear(f_src)) = bilinear(dot(f_key, f_src))):
- `windowed` (default): for a block of key rows, dot products with only the source window that
  the block's valid sweep samples touch (one BLAS matmul), then bilinear sampling of those dot
  products. Memory ~ block·window; time ~ the window's share of all pairs.
- `sampled`: bilinear sampling of source *features* at the sweep locations, a chunk of planes at
  a time (memory ~ C·chunk·H·W). Simple, but PyTorch's CPU grid_sample is slow for 256 channels
  (measured ~6-10x slower than `windowed` on CPU); an option for GPUs.
- `allpairs`: the reference implementation's strategy, kept as a faithful reference for tests and
  benchmarks: an (HW)×(HW) correlation matrix per source view (plus the equally large ones-image
  the reference samples for its mask), then bilinear sampling at the sweep locations.
"""
from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

NUM_PLANES = 256
INVDEPTH_MIN = 1 / 1000
INVDEPTH_MAX = 1 / 0.4
MASK_THRESHOLD = 0.9999  # a bilinear sample counts as inside when all its weight lies inside


def sweep_invdepths(device=None) -> torch.Tensor:
    """The 256 inverse depths (1/m) of the sweep, float32 (computed in float64 like the reference)."""
    ds = INVDEPTH_MIN + np.arange(NUM_PLANES) * (INVDEPTH_MAX - INVDEPTH_MIN) / (NUM_PLANES - 1)
    return torch.from_numpy(ds).float().to(device)


def _absolute_intrinsics(K_rel: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Relative (N, 3, 3) intrinsics -> pixels of an (height, width) map, corner convention."""
    scale = K_rel.new_tensor([[width], [height], [1.0]])
    return K_rel * scale


class SweepGeometry:
    """Projection of key pixel rays into one source view as a function of inverse depth.

    For key pixel p (homogeneous, corner convention) at inverse depth d, the source-image
    homogeneous point is h(d) = A·p + d·b with A = K_src R K_key^-1 and b = K_src t, where
    [R | t] maps key-camera points to source-camera points. The point lies in front of the source
    camera iff h_z(d) > 0; its source location is (h_x/h_z, h_y/h_z).
    """

    def __init__(self, K_key_rel, K_src_rel, key_to_src, key_size, src_size):
        hk, wk = key_size
        hs, ws = src_size
        self.src_size = (hs, ws)
        dev, dt = K_key_rel.device, K_key_rel.dtype
        Kk = _absolute_intrinsics(K_key_rel, hk, wk)
        Ks = _absolute_intrinsics(K_src_rel, hs, ws)
        R = key_to_src[:, :3, :3].to(dt)
        t = key_to_src[:, :3, 3:4].to(dt)
        A = Ks @ R @ torch.linalg.inv(Kk)                                   # (N, 3, 3)
        self.b = (Ks @ t).reshape(-1, 3, 1, 1)                              # (N, 3, 1, 1)
        y, x = torch.meshgrid(torch.arange(hk, device=dev, dtype=dt) + 0.5,
                              torch.arange(wk, device=dev, dtype=dt) + 0.5, indexing="ij")
        pix = torch.stack([x, y, torch.ones_like(x)], 0).reshape(3, -1)     # (3, HW)
        self.a = (A @ pix).reshape(-1, 3, hk, wk)                           # (N, 3, H, W)

    def locations(self, ds: torch.Tensor):
        """Source pixel locations (corner convention) for inverse depths ds (S,):
        u, v (N, S, H, W) and the in-front-of-source mask (N, S, H, W) bool."""
        d = ds.reshape(1, -1, 1, 1)
        hx = self.a[:, 0:1] + d * self.b[:, 0:1]
        hy = self.a[:, 1:2] + d * self.b[:, 1:2]
        hz = self.a[:, 2:3] + d * self.b[:, 2:3]
        front = hz > 0
        safe = torch.where(front, hz, torch.ones_like(hz))
        return hx / safe, hy / safe, front


def _normalised_grid(u, v, front, src_size):
    """(N, S, H, W) pixel locations -> (N, S·H, W, 2) grid in [-1, 1]; invalid -> far outside."""
    hs, ws = src_size
    gx = 2 * u / ws - 1
    gy = 2 * v / hs - 1
    far = torch.full_like(gx, -4.0)
    gx = torch.where(front, gx, far).clamp(-4.0, 4.0)
    gy = torch.where(front, gy, far).clamp(-4.0, 4.0)
    n, s, h, w = u.shape
    return torch.stack([gx, gy], -1).reshape(n, s * h, w, 2)


def _inside_mask(grid, src_size, n, s, h, w):
    """Sample a ones image with zero padding: 1 where the bilinear footprint lies inside."""
    hs, ws = src_size
    ones = grid.new_ones((n, 1, hs, ws))
    m = F.grid_sample(ones, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return (m.reshape(n, s, h, w) >= MASK_THRESHOLD)


def correlate_sampled(feat_key, feat_src, geom: SweepGeometry, ds, chunk: int = 16):
    """Sampling implementation. Returns corr (N, S, H, W) and mask (N, S, H, W) float."""
    n, c, h, w = feat_key.shape
    norm = 1.0 / math.sqrt(c)
    corrs, masks = [], []
    key = feat_key.unsqueeze(2)                                               # (N, C, 1, H, W)
    for s0 in range(0, ds.numel(), chunk):
        dsc = ds[s0:s0 + chunk]
        s = dsc.numel()
        with torch.no_grad():
            u, v, front = geom.locations(dsc)
            grid = _normalised_grid(u, v, front, geom.src_size)
            mask = (_inside_mask(grid, geom.src_size, n, s, h, w) & front).to(feat_key.dtype)
        sampled = F.grid_sample(feat_src, grid, mode="bilinear", padding_mode="zeros",
                                align_corners=False).reshape(n, c, s, h, w)
        corr = (sampled * key).sum(1) * norm
        corrs.append(corr * mask)
        masks.append(mask)
    return torch.cat(corrs, 1), torch.cat(masks, 1)


def correlate_allpairs(feat_key, feat_src, geom: SweepGeometry, ds):
    """Faithful all-pairs implementation (the reference's memory and time profile): the full
    (HW)×(HW_src) correlation matrix, each key pixel's row sampled at its sweep locations."""
    n, c, h, w = feat_key.shape
    hs, ws = feat_src.shape[-2:]
    s = ds.numel()
    corr_all = torch.matmul(feat_key.reshape(n, c, h * w).transpose(1, 2),
                            feat_src.reshape(n, c, hs * ws)) / math.sqrt(c)  # (N, HW, HsWs)
    corr_all = corr_all.reshape(n * h * w, 1, hs, ws)
    with torch.no_grad():
        u, v, front = geom.locations(ds)
        gx = 2 * u / ws - 1
        gy = 2 * v / hs - 1
        far = torch.full_like(gx, -4.0)
        gx = torch.where(front, gx, far).clamp(-4.0, 4.0)
        gy = torch.where(front, gy, far).clamp(-4.0, 4.0)
        # one grid row of S points per key pixel: (N·H·W, S, 1, 2)
        grid = torch.stack([gx, gy], -1).permute(0, 2, 3, 1, 4).reshape(n * h * w, s, 1, 2)
        ones = corr_all.new_ones(corr_all.shape)                 # as the reference does
        inside = F.grid_sample(ones, grid, mode="bilinear", padding_mode="zeros",
                               align_corners=False) >= MASK_THRESHOLD
        del ones
    corr = F.grid_sample(corr_all, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    corr = corr.reshape(n, h, w, s).permute(0, 3, 1, 2)
    inside = inside.reshape(n, h, w, s).permute(0, 3, 1, 2)
    mask = (inside & front).to(feat_key.dtype)
    return corr * mask, mask


def _inside_weight(p: torch.Tensor, size: int) -> torch.Tensor:
    """Share of a bilinear footprint at pixel coordinate p (centre convention) that lies inside
    [0, size-1]: what sampling a ones image with zero padding returns along one axis."""
    return torch.minimum(p + 1, size - p).clamp_(0, 1)


def correlate_windowed(feat_key, feat_src, geom: SweepGeometry, ds, tile=(16, 32)):
    """Windowed all-pairs implementation. Returns corr and mask, both (N, S, H, W).

    The key map is cut into tiles; per tile, geometry is computed in (rows, cols, S) layout
    (what grid_sample needs: one single-channel 'image' of dot products per key pixel), the
    source window covering the tile's valid bilinear footprints is found, and the tile's dot
    products with that window are one matmul."""
    n, c, h, w = feat_key.shape
    hs, ws = feat_src.shape[-2:]
    s = ds.numel()
    norm = 1.0 / math.sqrt(c)
    big = 1e4
    th, tw = tile
    d = ds.reshape(1, 1, s)
    out, out_mask = [], []
    for bi in range(n):
        fk = feat_key[bi] * norm                                             # (C, H, W)
        fs = feat_src[bi]
        a = geom.a[bi].detach()
        bx, by, bz = (float(x) for x in geom.b[bi].reshape(3))
        rows, row_masks = [], []
        for y0 in range(0, h, th):
            y1 = min(h, y0 + th)
            tiles, tile_masks = [], []
            for x0 in range(0, w, tw):
                x1 = min(w, x0 + tw)
                r, q = y1 - y0, x1 - x0
                p = r * q
                with torch.no_grad():
                    at = a[:, y0:y1, x0:x1].unsqueeze(-1)                    # (3, r, q, 1)
                    hz = at[2] + d * bz                                      # (r, q, S)
                    front = hz > 0
                    inv = hz.clamp_(min=1e-12).reciprocal_()
                    xp = (at[0] + d * bx).mul_(inv).sub_(0.5)                # centre convention
                    yp = (at[1] + d * by).mul_(inv).sub_(0.5)
                    del inv, hz
                    mask = _inside_weight(xp, ws).mul_(_inside_weight(yp, hs)) >= MASK_THRESHOLD
                    mask &= front
                    tile_masks.append(mask)
                    if not bool(mask.any()):
                        tiles.append(feat_key.new_zeros((r, q, s)))
                        continue
                    # masked samples go far outside every window, so they sample zeros
                    xp = torch.where(mask, xp, -big)
                    yp = torch.where(mask, yp, -big)
                    bx0 = max(0, math.floor(float(torch.where(mask, xp, big).amin())))
                    bx1 = min(ws - 1, math.ceil(float(xp.amax()))) + 1
                    by0 = max(0, math.floor(float(torch.where(mask, yp, big).amin())))
                    by1 = min(hs - 1, math.ceil(float(yp.amax()))) + 1
                    bw, bh = bx1 - bx0, by1 - by0
                    # window pixel j has its centre at corner coordinate j + 0.5
                    g = torch.stack([(xp - (bx0 - 0.5)).mul_(2.0 / bw).sub_(1),
                                     (yp - (by0 - 0.5)).mul_(2.0 / bh).sub_(1)], -1).reshape(p, s, 1, 2)
                    del xp, yp
                window = fs[:, by0:by1, bx0:bx1].reshape(c, bh * bw)
                dots = fk[:, y0:y1, x0:x1].reshape(c, p).t() @ window             # (P, bh·bw)
                corr = F.grid_sample(dots.reshape(p, 1, bh, bw), g, mode="bilinear",
                                     padding_mode="zeros", align_corners=False)  # (P, 1, S, 1)
                tiles.append(corr.reshape(r, q, s))
            rows.append(torch.cat(tiles, 1))
            row_masks.append(torch.cat(tile_masks, 1))
        out.append(torch.cat(rows, 0))
        out_mask.append(torch.cat(row_masks, 0))
    corr = torch.stack(out, 0).permute(0, 3, 1, 2).contiguous()
    mask = torch.stack(out_mask, 0).permute(0, 3, 1, 2).to(feat_key.dtype).contiguous()
    return corr, mask


def planesweep_correlation(feat_key, K_key_rel, feat_sources, K_sources_rel, key_to_sources,
                           mode: str = "windowed", chunk: int = 16):
    """Correlation volumes and masks, one (N, 256, H, W) pair per source view."""
    ds = sweep_invdepths(feat_key.device).to(feat_key.dtype)
    corrs, masks = [], []
    for feat_src, K_src, T in zip(feat_sources, K_sources_rel, key_to_sources):
        geom = SweepGeometry(K_key_rel, K_src, T, feat_key.shape[-2:], feat_src.shape[-2:])
        if mode == "windowed":
            corr, mask = correlate_windowed(feat_key, feat_src, geom, ds)
        elif mode == "sampled":
            corr, mask = correlate_sampled(feat_key, feat_src, geom, ds, chunk=chunk)
        elif mode == "allpairs":
            corr, mask = correlate_allpairs(feat_key, feat_src, geom, ds)
        else:
            raise ValueError(f"correlation mode must be 'windowed', 'sampled' or 'allpairs', "
                             f"got {mode!r}")
        corrs.append(corr)
        masks.append(mask)
    return corrs, masks
