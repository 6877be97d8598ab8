"""Prediction cache: one .npz per (model configuration, test set, sample, view set) under
OUT/cache/, written to a temporary name and renamed, so that an interrupted run (Ctrl-C, a crash)
resumes where it stopped and re-reporting never reruns a model.

An entry holds the model's raw output (before upsampling, alignment and clipping), so changing
the alignment or the report reuses it; and the measured runtime and memory of that call, so a
resumed run reports the same numbers as an uninterrupted one. A failed call is cached too, with
its reason. The model configuration key covers the model spec, its arguments and name, the inputs
it is given and the input size: change any of them and a new cache folder is used. Changing the
model's *code* is not detected: pass --rerun (or delete OUT/cache).
"""
from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np

from toolkit.pack import json_digest


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name)[:80]


class PredictionCache:
    def __init__(self, root: str | Path, config: dict, enabled: bool = True):
        self.config = config
        self.key = json_digest(config)[:16]
        self.root = Path(root) / self.key
        self.enabled = enabled
        if enabled:
            self.root.mkdir(parents=True, exist_ok=True)
            cfg = self.root / "config.json"
            if not cfg.exists():
                tmp = cfg.with_suffix(".json.tmp")
                tmp.write_text(json.dumps(config, indent=1, sort_keys=True, default=str))
                os.replace(tmp, cfg)

    def path(self, test_set: str, sample_index: int, sample_name: str, views: list[int]) -> Path:
        return (self.root / _safe(test_set) / f"{sample_index:06d}_{_safe(sample_name)}"
                / ("v" + "-".join(str(v) for v in views) + ".npz"))

    def load(self, path: Path) -> dict | None:
        if not self.enabled or not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                out = {"meta": meta}
                for k in ("depth", "depth_uncertainty"):
                    if k in z.files:
                        out[k] = z[k]
            return out
        except Exception:  # noqa: BLE001 - a damaged entry is recomputed
            return None

    def store(self, path: Path, entry: dict) -> None:
        if not self.enabled:
            return
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {k: entry[k] for k in ("depth", "depth_uncertainty") if entry.get(k) is not None}
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(tmp, meta=np.array(json.dumps(entry["meta"], default=float)), **arrays)
        os.replace(tmp, path)
