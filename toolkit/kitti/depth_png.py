"""KITTI annotated depth maps (data_depth_annotated, proj_depth/groundtruth): single-channel
16-bit PNGs, metres = value / 256, 0 = no measurement."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from toolkit.errors import UserError

SCALE = 256.0


def decode_depth_png(data: bytes, name: str = "depth PNG") -> np.ndarray:
    """PNG bytes -> H×W float32 metres (0 = invalid). Refuses anything but 1-channel uint16:
    an 8-bit file (a visualisation, or a wrong conversion) would silently lose the scale."""
    import cv2

    if not bytes(data[:8]).startswith(b"\x89PNG"):
        raise UserError(f"{name}: not a PNG file (KITTI annotated depth is a 16-bit PNG)")
    raw = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise UserError(f"{name}: PNG does not decode (truncated download?)")
    if raw.dtype != np.uint16:
        bits = raw.dtype.itemsize * 8
        raise UserError(f"{name}: {bits}-bit PNG; KITTI annotated depth must be a 16-bit PNG "
                        "(metres = value/256), so this is not a groundtruth depth file")
    if raw.ndim != 2:
        raise UserError(f"{name}: {raw.shape[2]}-channel PNG; KITTI annotated depth has one channel")
    return (raw.astype(np.float32) / np.float32(SCALE)).astype(np.float32)


def read_depth_png(path: str | Path) -> np.ndarray:
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise UserError(f"{path}: annotated depth file not found") from None
    return decode_depth_png(data, str(path))


def encode_depth_png(depth_m: np.ndarray) -> bytes:
    """H×W metres -> 16-bit PNG bytes in the KITTI encoding (values rounded to 1/256 m)."""
    import cv2

    d = np.asarray(depth_m, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"depth must be H×W, got {d.shape}")
    v = np.where(np.isfinite(d) & (d > 0), np.round(d * SCALE), 0)
    if v.max(initial=0) > 65535:
        raise ValueError(f"depth above {65535 / SCALE:.1f} m does not fit the 16-bit encoding")
    ok, buf = cv2.imencode(".png", v.astype(np.uint16))
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.tobytes()
