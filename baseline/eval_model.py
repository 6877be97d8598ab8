"""The Robust MVD Baseline as an eval model (registry name "baseline").

    python -m eval run packs/ --model baseline --weights robustmvd_600k.pt
    RMVD_BASELINE_WEIGHTS=robustmvd_600k.pt python -m eval run packs/ --model baseline
    python -m eval run packs/ --model baseline --random-weights      # smoke tests only

Input preparation as the reference does it: each view resized to the keyview size rounded up to
a multiple of 64, images/255 - 0.4, intrinsics relative to the image size. Our intrinsics put
pixel centres at integer coordinates; the network's put pixel corners at 0 and W, so
cx_rel = (cx + 0.5) / W (the same for every resize, which is why K is taken before resizing).
Output at half the network's input size, as the reference's output adapter: depth =
1/(invdepth + 1e-9) and uncertainty = exp(log b)/(invdepth + 1e-9). Where the ReLU gives inverse
depth 0 that is a depth of 1e9 m, which the harness clips to 100 m (and ranks as most uncertain),
exactly as the reference's evaluation does; the model is dense, so a 0 there would be scored as
0.1 m instead.
"""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from toolkit.errors import UserError

WEIGHTS_ENV = "RMVD_BASELINE_WEIGHTS"


def relative_intrinsics(K: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Pixel intrinsics (centres at integer coordinates) of an image of `size` -> the network's
    relative intrinsics (corners at 0 and 1)."""
    h, w = size
    K = np.asarray(K, dtype=np.float64)
    rel = np.array([[K[0, 0] / w, K[0, 1] / w, (K[0, 2] + 0.5) / w],
                    [0.0, K[1, 1] / h, (K[1, 2] + 0.5) / h],
                    [0.0, 0.0, 1.0]])
    return rel.astype(np.float32)


def network_size(size: tuple[int, int]) -> tuple[int, int]:
    return tuple(int(math.ceil(s / 64.0) * 64) for s in size)


def prepare_image(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """H×W×3 uint8 -> 3×h×w float32 (resized, /255 - 0.4)."""
    import cv2

    h, w = size
    if image.shape[:2] != (h, w):
        shrink = h * w < image.shape[0] * image.shape[1]
        image = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    return (image.astype(np.float32) / 255.0 - 0.4).transpose(2, 0, 1)


def load_weights(net, path: str | Path) -> None:
    """Strictly load a plain state dict (the published checkpoint) or one of our training
    checkpoints ({"model": state_dict, ...})."""
    import torch

    from .conformance import layout_mismatches

    path = Path(path)
    if not path.is_file():
        raise UserError(f"baseline weights {path}: no such file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - report any unreadable file as one line
        raise UserError(f"baseline weights {path}: not a readable torch file ({type(e).__name__}: {e})") from None
    if isinstance(state, dict) and "model" in state and isinstance(state["model"], dict):
        state = state["model"]
    if not isinstance(state, dict):
        raise UserError(f"baseline weights {path}: expected a state dict, got {type(state).__name__}")
    problems = layout_mismatches(state)
    if problems:
        raise UserError(f"baseline weights {path}: not the Robust MVD Baseline layout: "
                        + "; ".join(problems[:3]))
    net.load_state_dict(state, strict=True)


class BaselineModel:
    name = "baseline"
    inputs = {"images", "intrinsics", "poses"}
    input_size = None          # the harness's default size per test set; we round up to 64

    def __init__(self, net, device: str = "cpu"):
        self.net = net
        self.device = device

    def __call__(self, sample: dict) -> dict:
        import torch

        if sample.get("poses") is None or sample.get("intrinsics") is None:
            raise UserError("the baseline network needs poses and intrinsics "
                            "(use a setting that provides them, e.g. --setting absolute)")
        images = sample["images"]
        key = int(sample["keyview_idx"])
        size = network_size(images[key].shape[:2])
        dev = self.device
        ims = [torch.from_numpy(prepare_image(im, size))[None].to(dev) for im in images]
        Ks = [torch.from_numpy(relative_intrinsics(K, im.shape[:2]))[None].to(dev)
              for K, im in zip(sample["intrinsics"], images)]
        poses = [torch.from_numpy(np.asarray(T, dtype=np.float32))[None].to(dev) for T in sample["poses"]]
        with torch.no_grad():
            out = self.net(ims, Ks, poses, key)
        inv = out["invdepth"][0, 0].float().cpu().numpy()
        log_b = out["invdepth_log_b"][0, 0].float().cpu().numpy()
        return predictions_from_invdepth(inv, log_b)


INVDEPTH_EPS = 1e-9      # the reference's 1/(invdepth + 1e-9)


def predictions_from_invdepth(inv: np.ndarray, log_b: np.ndarray) -> dict:
    denom = inv.astype(np.float64) + INVDEPTH_EPS
    with np.errstate(over="ignore"):
        # an uncertainty beyond float32 becomes inf; the harness then drops it with a note
        unc = (np.exp(log_b.astype(np.float64)) / denom).astype(np.float32)
    return {"depth": (1.0 / denom).astype(np.float32), "depth_uncertainty": unc}


def _flag(value) -> bool:
    if isinstance(value, str):
        return value.strip().lower() in ("1", "true", "yes", "on")
    return bool(value)


def create(weights=None, random_weights=False, device="cpu", corr_mode="windowed", seed=0, **kw):
    """Factory for the eval harness. Weights from `weights` (a path) or ${RMVD_BASELINE_WEIGHTS};
    without either it refuses, unless random_weights=True (smoke tests)."""
    import torch

    from .network import RobustMVDNet

    if kw:
        raise UserError(f"baseline: unknown model argument(s) {sorted(kw)}; accepted: weights, "
                        "random_weights, device, corr_mode, seed")
    weights = weights or os.environ.get(WEIGHTS_ENV) or None
    random_weights = _flag(random_weights)
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise UserError(f"baseline: device {device!r} requested but CUDA is not available")
    torch.manual_seed(int(seed))
    net = RobustMVDNet(corr_mode=corr_mode)
    if weights:
        load_weights(net, weights)
    elif not random_weights:
        raise UserError("baseline: no weights given. Pass --weights PATH (e.g. the published "
                        f"robustmvd_600k.pt or a checkpoint from `python -m baseline train`) or set "
                        f"{WEIGHTS_ENV}; use --random-weights only for smoke tests")
    net.eval().to(device)
    model = BaselineModel(net, device)
    if random_weights and not weights:
        model.name = "baseline-random"
    return model
