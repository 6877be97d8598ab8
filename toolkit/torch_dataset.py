"""A `torch.utils.data.Dataset` over a pack, for training (the only module importing torch).

Each item is a dict of tensors in the project conventions, with torch's channel-first layout:

- ``images``: (V, 3, H, W) uint8 RGB (a list of (3, H, W) when the views differ in size)
- ``intrinsics``: (V, 3, 3) float32, pixels of the stored image
- ``poses``: (V, 4, 4) float32, keyview-relative world-to-camera (keyview = identity)
- ``keyview_idx``: int64 scalar
- ``depth``: (1, H, W) float32 keyview GT depth, 0 = invalid
- ``depth_range``: (2,) float32; (0.1, 100) when the sample has none (``has_depth_range`` False)
- ``view_depths``: (V, 1, H, W) float32 per-view GT depth, only when the pack stores it
  (0 for views without one)
- ``name``: the sample name (str)

Fork-safe: the Pack's HDF5 handle is opened lazily per process, so DataLoader workers (fork or
spawn) each read through their own handle.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch.utils.data import Dataset

from toolkit.pack import Pack

UNKNOWN_DEPTH_RANGE = (0.1, 100.0)


def _stack_or_list(arrays: list[np.ndarray]):
    tensors = [torch.from_numpy(np.ascontiguousarray(a)) for a in arrays]
    if all(t.shape == tensors[0].shape for t in tensors):
        return torch.stack(tensors)
    return tensors


class PackDataset(Dataset):
    def __init__(self, pack: str | Path | Pack, *, view_depths: bool | None = None,
                 transform: Callable[[dict], dict] | None = None):
        """`view_depths`: None = include them when the pack has them."""
        self.pack = pack if isinstance(pack, Pack) else Pack(pack)
        has = self.pack.has_view_depth()
        self.view_depths = has if view_depths is None else bool(view_depths)
        if self.view_depths and not has:
            raise ValueError(f"{self.pack.path}: the pack stores no per-view depth")
        self.transform = transform

    def __len__(self) -> int:
        return len(self.pack)

    def __getitem__(self, i: int) -> dict:
        s = self.pack.sample(int(i), view_depths=self.view_depths)
        dr = s["depth_range"]
        item = {
            "name": s["name"],
            "images": _stack_or_list([im.transpose(2, 0, 1) for im in s["images"]]),
            "intrinsics": torch.from_numpy(np.stack(s["intrinsics"]).astype(np.float32)),
            "poses": torch.from_numpy(np.stack(s["poses"]).astype(np.float32)),
            "keyview_idx": torch.tensor(s["keyview_idx"], dtype=torch.int64),
            "depth": torch.from_numpy(s["depth"][None].astype(np.float32)),
            "depth_range": torch.tensor(dr if dr is not None else UNKNOWN_DEPTH_RANGE,
                                        dtype=torch.float32),
            "has_depth_range": torch.tensor(dr is not None),
        }
        if self.view_depths:
            depths = []
            for d, im in zip(s["view_depths"], s["images"]):
                depths.append((d if d is not None else np.zeros(im.shape[:2], np.float32))[None])
            item["view_depths"] = _stack_or_list(depths)
        return self.transform(item) if self.transform else item
