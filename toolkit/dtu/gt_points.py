"""GT depth of DTU keyviews re-derived from the official STL point cloud (`--gt points`).

The cloud (`Points/stl/stl<NNN>_total.ply`, millimetres, the cameras' world frame) goes through
the project's T&T machinery, toolkit.gt_depth: surfels from k-nearest-neighbour geometry,
floating-point filter, Embree ray casting, grazing and discontinuity filters. No crop volume
(DTU gives none).

Only points that some keyview of the scan can see matter, so the cloud is first cut to the union
of the keyviews' view frusta widened by `margin_px` pixels. The margin keeps the neighbours a
visible point's surfel geometry needs (k = 8 neighbours lie within a few point spacings; 32 px
are ~6 mm at 0.6 m), and the cut removes what no ray can reach, which saves time and memory
(bench/dtu_gt.py). It is not bitwise neutral (docs/dtu.md §4).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

CHUNK = 1 << 20


def in_frusta(points: np.ndarray, cameras, size: tuple[int, int], margin_px: float,
              threads: int = 1) -> np.ndarray:
    """Mask of points in front of and projecting within `margin_px` of the image of any of
    `cameras` ((K, world-to-camera pose) pairs); chunks of points on `threads` threads."""
    from toolkit.chunks import for_chunks

    h, w = size
    # all cameras' projection matrices K [R | t] stacked: one matrix product per chunk, and
    # the image bounds tested as  -m z <= u z <= (w - 1 + m) z  (no divisions)
    # (float32: 1e-7 relative is ~1e-3 px, nothing against a margin of pixels; broadcasting
    # is several times faster than a BLAS product with an inner dimension of 3)
    P = np.concatenate([np.asarray(K, np.float64) @ np.asarray(pose, np.float64)[:3]
                        for K, pose in cameras]).astype(np.float32)   # (3C, 4)
    keep = np.zeros(len(points), bool)

    def test_chunk(s: int, e: int) -> None:
        c = np.asarray(points[s:e], np.float32)
        q = c[:, 0:1] * P[:, 0]
        q += c[:, 1:2] * P[:, 1]
        q += c[:, 2:3] * P[:, 2]
        q += P[:, 3]
        x, y, z = q[:, 0::3], q[:, 1::3], q[:, 2::3]                  # (n, C) each
        lo = -margin_px * z
        inside = (z > 1e-9) & (x >= lo) & (y >= lo) & (x <= (w - 1 + margin_px) * z) \
            & (y <= (h - 1 + margin_px) * z)
        keep[s:e] = inside.any(1)

    for_chunks(test_chunk, len(points), CHUNK, threads)
    return keep


def read_cloud_m(path: str | Path) -> np.ndarray:
    """The STL cloud's points in metres (float64)."""
    from toolkit.formats.ply import read_ply_points

    return read_ply_points(path) / 1000.0


def render_keyviews(points_m: np.ndarray, cameras, size, params, margin_px: float = 32.0,
                    threads: int = 1, progress: bool = False):
    """GT depth (H, W) float32 per camera, and statistics of the cloud and the cut."""
    from toolkit.gt_depth import SurfelScene, render_gt_depth

    n_all = len(points_m)
    if margin_px >= 0:
        points_m = points_m[in_frusta(points_m, cameras, size, margin_px, threads)]
    scene = SurfelScene(points_m, params, progress=progress, threads=threads)
    depths = [render_gt_depth(scene, K, pose, size, threads=threads) for K, pose in cameras]
    st = scene.stats
    stats = dict(cloud_points=n_all, in_frusta=len(points_m), surfels=st.kept,
                 floating=st.floating, median_spacing_m=st.median_spacing)
    del scene
    return depths, stats
