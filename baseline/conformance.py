"""Conformance with the reference implementation: the published state-dict layout, formula
weights, and a number-for-number comparison against outputs recorded with the reference code.

The recorded data (tests/data/baseline/) holds the checkpoint's layout (58 tensors, names and
shapes in state_dict() order) and the reference network's inputs and outputs with these
"formula weights": for tensor t (0-based, manifest order) with shape s and n elements,
i = 0..n-1 row-major, computed in float64, stored float32:
    >= 2 dims: sin(0.7 i + 0.3 t) * sqrt(3 / fan_in), fan_in = s[1] * prod(s[2:])
    1 dim:     0.01 * cos(0.5 i + t)
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

DATA_DIR = Path(__file__).resolve().parents[1] / "tests" / "data" / "baseline"
MANIFEST = "robust_mvd_state_dict.json"
REFERENCE_IO = "robust_mvd_reference_io.npz"
ATOL, RTOL = 1e-4, 1e-3


def load_manifest(path: str | Path | None = None) -> dict[str, tuple[int, ...]]:
    """Ordered {name: shape} of the published checkpoint."""
    path = Path(path) if path else DATA_DIR / MANIFEST
    data = json.loads(Path(path).read_text())
    return {k: tuple(v) for k, v in data["tensors"].items()}


def formula_tensor(t: int, shape: tuple[int, ...]) -> torch.Tensor:
    i = np.arange(int(np.prod(shape)), dtype=np.float64)
    if len(shape) >= 2:
        fan_in = shape[1] * int(np.prod(shape[2:]))
        values = np.sin(0.7 * i + 0.3 * t) * np.sqrt(3.0 / fan_in)
    else:
        values = 0.01 * np.cos(0.5 * i + t)
    return torch.from_numpy(values.astype(np.float32).reshape(shape))


def formula_state_dict(manifest: dict[str, tuple[int, ...]] | None = None) -> dict[str, torch.Tensor]:
    manifest = manifest or load_manifest()
    return {name: formula_tensor(t, shape) for t, (name, shape) in enumerate(manifest.items())}


def layout_mismatches(state_dict, manifest=None) -> list[str]:
    """Differences between a state dict and the published layout (names, order, shapes)."""
    manifest = manifest or load_manifest()
    ours = [(k, tuple(v.shape)) for k, v in state_dict.items()]
    theirs = list(manifest.items())
    problems = []
    if [k for k, _ in ours] != [k for k, _ in theirs]:
        missing = sorted(set(manifest) - {k for k, _ in ours})
        extra = sorted({k for k, _ in ours} - set(manifest))
        problems.append(f"names/order differ (missing {missing[:5]}, unexpected {extra[:5]})")
    for k, s in ours:
        if k in manifest and manifest[k] != s:
            problems.append(f"{k}: shape {s}, published {manifest[k]}")
    return problems


def reference_inputs(io: dict) -> tuple[list, list, list, int]:
    """The recorded inputs prepared as the reference does: images/255 - 0.4, relative K."""
    images = torch.from_numpy(io["images"]).float()               # (V, 3, H, W), 0..255
    _, _, h, w = images.shape
    scale = torch.tensor([[w] * 3, [h] * 3, [1.0] * 3])
    K = torch.from_numpy(io["intrinsics"]).float() / scale
    poses = torch.from_numpy(io["poses"]).float()
    v = images.shape[0]
    return ([images[i:i + 1] / 255.0 - 0.4 for i in range(v)], [K[i:i + 1] for i in range(v)],
            [poses[i:i + 1] for i in range(v)], int(io["keyview_idx"]))


def compare(model, data_dir: str | Path | None = None) -> list[dict]:
    """Run `model` (a RobustMVDNet) with formula weights on the recorded inputs; per-output
    max abs error and whether it is within ATOL + RTOL·|ref|."""
    data_dir = Path(data_dir) if data_dir else DATA_DIR
    model.load_state_dict(formula_state_dict(load_manifest(data_dir / MANIFEST)), strict=True)
    model.eval()
    io = dict(np.load(data_dir / REFERENCE_IO))
    images, K, poses, key = reference_inputs(io)
    with torch.no_grad():
        out = model(images, K, poses, key)
    rows = []
    for scale in range(6):
        for name, ours in (("invdepth", out["invdepths"][scale]),
                           ("invdepth_log_b", out["invdepth_log_bs"][scale])):
            ref = io[f"{name}_scale{scale}"]
            got = ours[0, 0].numpy()
            err = np.abs(got - ref)
            ok = bool(got.shape == ref.shape and np.all(err <= ATOL + RTOL * np.abs(ref)))
            rows.append({"output": f"{name}_scale{scale}", "shape": list(ref.shape),
                         "max_abs_err": float(err.max()), "ok": ok})
    return rows
