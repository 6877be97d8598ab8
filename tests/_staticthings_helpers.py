"""Shared helpers of the StaticThings3D tests (no fixtures: plain functions)."""
from __future__ import annotations

import io
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import numpy as np

from toolkit.cli import main


def toolkit(*argv: str) -> tuple[int, str, str]:
    """Run the `toolkit` CLI in-process -> (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        rc = main([str(a) for a in argv])
    return rc, out.getvalue(), err.getvalue()


def build(out: Path, *extra: str, split: str = "test", sequences: int = 2,
          size: str = "90x160") -> Path:
    rc, stdout, stderr = toolkit("build", "staticthings", "--split", split, "--sequences",
                                 str(sequences), "--size", size, "--out", out, *extra)
    assert rc == 0, stderr
    return Path(out) / f"staticthings.{split}.h5"


def warp_into_key(image_j, depth_key, K_key, K_j, pose_j_from_key, depth_j, shift=(0.0, 0.0)):
    """Sample image j at the projections of the keyview's pixels (bilinear) using the
    keyview's depth; also returns the mask of pixels that land inside j and are not occluded
    there (the projected depth agrees with view j's own depth within 1 %). `shift` (px) moves
    the sampling positions, to show that the correct warp is the best one."""
    import cv2

    h, w = depth_key.shape
    x, y = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pix = np.stack([x.ravel(), y.ravel(), np.ones(x.size)])
    pts = (np.linalg.inv(K_key) @ pix) * depth_key.ravel()
    pts_j = pose_j_from_key[:3, :3] @ pts + pose_j_from_key[:3, 3:4]
    proj = K_j @ pts_j
    z = proj[2]
    u, v = proj[0] / z + shift[0], proj[1] / z + shift[1]
    mx = u.reshape(h, w).astype(np.float32)
    my = v.reshape(h, w).astype(np.float32)
    warped = cv2.remap(image_j, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    dj = cv2.remap(depth_j, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT)
    inside = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1) & (z > 0)
    visible = inside.reshape(h, w) & (np.abs(dj - z.reshape(h, w)) < 0.01 * z.reshape(h, w))
    return warped, visible


def depth_edges(depth, rel=0.02, grow=2):
    """Pixels within `grow` px of a depth discontinuity (relative jump > rel)."""
    import cv2

    gx = np.abs(np.diff(depth, axis=1, prepend=depth[:, :1])) > rel * depth
    gy = np.abs(np.diff(depth, axis=0, prepend=depth[:1])) > rel * depth
    e = (gx | gy).astype(np.uint8)
    return cv2.dilate(e, np.ones((2 * grow + 1, 2 * grow + 1), np.uint8)) > 0
