"""Benchmark of the eval harness; prints one JSON object.

1. Sparsification curves (oracle + prediction) and AUSE for one sample at 640×480 and 1962×1092:
   the vectorised eval.sparsification.sparsification against the direct per-pixel procedure
   (eval.sparsification.reference_sparsification_curve, the reference's algorithm) in the same run,
   and the largest difference between their curves. With --ref-steps K < 100 the per-pixel
   procedure runs only its first K of 100 steps and its time is extrapolated ×100/K (its cost is
   linear in the pixels removed); the JSON says so, and the values are then not compared.
2. Harness overhead per model call: a ScanNet-like pack (480×640, 8 views per sample, resized to
   448×640) evaluated with a model that returns a precomputed depth map, so nearly all of the time
   is the harness (reading and resizing inputs, caching, upsampling, alignment, metrics, AUSE).

    .venv/bin/python bench/eval_metrics.py [--ref-steps 100] [--samples 3]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from eval import metrics as M  # noqa: E402
from eval.sparsification import reference_sparsification_curve, sparsification  # noqa: E402


def _data(shape, seed=0):
    rng = np.random.default_rng(seed)
    gt = rng.uniform(0.5, 50, shape).astype(np.float32)
    gt[rng.random(shape) < 0.1] = 0                        # 10% invalid GT
    pred = (gt * np.exp(0.1 * rng.standard_normal(shape))).astype(np.float32) + 0.01
    unc = (np.abs(pred - gt) * rng.uniform(0.3, 3, shape)).astype(np.float32)
    return gt, pred, unc


def bench_sparsification(shape, ref_steps: int, repeats: int = 7) -> dict:
    gt, pred, unc = _data(shape)
    mask = M.eval_mask(gt, pred, sparse=False)
    fast_times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fast = sparsification(gt, pred, unc, mask)
        fast_times.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    err_map = M.pointwise_absrel(gt, pred, mask)
    steps = None if ref_steps >= 100 else ref_steps
    ref_oracle = reference_sparsification_curve(gt, pred, err_map, mask, max_steps=steps)
    ref_pred = reference_sparsification_curve(gt, pred, unc, mask, max_steps=steps)
    ref_time = time.perf_counter() - t0
    out = {"size_hw": list(shape), "scored_pixels": int(mask.sum()),
           "vectorised_s": min(fast_times), "per_pixel_s": ref_time * (100 / ref_steps if steps else 1),
           "per_pixel_extrapolated_from_steps": steps}
    out["speedup"] = out["per_pixel_s"] / out["vectorised_s"]
    if steps is None:
        out["max_abs_curve_difference"] = float(max(np.abs(fast["oracle"] - ref_oracle).max(),
                                                    np.abs(fast["pred"] - ref_pred).max()))
        out["ause"] = fast["ause"]
        out["ause_per_pixel"] = float(np.sum(ref_pred - ref_oracle) / 100)
    return out


class _Precomputed:
    """A 'model' that costs nothing: one depth map at the input size."""
    name = "precomputed"
    inputs = {"images", "intrinsics", "poses"}
    input_size = None

    def __init__(self):
        self._depth = None
        self.model_time = 0.0

    def __call__(self, sample):
        t0 = time.perf_counter()
        h, w = sample["images"][sample["keyview_idx"]].shape[:2]
        if self._depth is None or self._depth.shape != (h, w):
            rng = np.random.default_rng(0)
            self._depth = rng.uniform(1, 8, (h, w)).astype(np.float32)
            self._unc = rng.random((h, w)).astype(np.float32)
        out = {"depth": self._depth, "depth_uncertainty": self._unc}
        self.model_time += time.perf_counter() - t0
        return out


def bench_overhead(samples: int) -> dict:
    from eval.runner import Options, evaluate
    from toolkit.pack import Pack, PackWriter

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "scannet.bench.h5"
        rng = np.random.default_rng(0)
        h, w = 480, 640
        K = np.array([[577.0, 0, 319.5], [0, 577.0, 239.5], [0, 0, 1]])
        with PackWriter(path, dataset="scannet", split="bench", builder="bench", builder_version="1") as pw:
            for s in range(samples):
                ids = []
                for v in range(8):
                    pose = np.eye(4)
                    pose[0, 3] = -0.1 * v
                    vid = f"{s}-{v}"
                    pw.add_view(vid, K=K, pose=pose, image=rng.integers(0, 255, (h, w, 3), dtype=np.uint8))
                    ids.append(vid)
                pw.add_sample(f"s{s}", ids, 3, rng.uniform(0.5, 8, (h, w)).astype(np.float32))
        # warm-up (imports, first allocations) on its own output folder
        evaluate([Pack(path)], _Precomputed(), Options(qualitatives=0, burn_in=0, samples=1), Path(d) / "warm",
                 {"spec": "bench"}, progress=False)
        model = _Precomputed()
        out = Path(d) / "out"
        t0 = time.perf_counter()
        res = evaluate([Pack(path)], model, Options(qualitatives=0, burn_in=0), out, {"spec": "bench"},
                       progress=False)
        first = time.perf_counter() - t0
        calls = sum(len(r["pair_absrel"]) + len(r["curve"]) - 1 for r in res["test_sets"][0]["samples"])
        t0 = time.perf_counter()
        evaluate([Pack(path)], _Precomputed(), Options(qualitatives=0, burn_in=0), out, {"spec": "bench"},
                 progress=False)
        cached = time.perf_counter() - t0
    return {"pack": "480x640 GT, 8 views/sample, input 448x640, quasi-optimal",
            "samples": samples, "model_calls": calls,
            "harness_overhead_per_call_s": (first - model.model_time) / calls,
            "rerun_from_cache_per_view_set_s": cached / calls}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ref-steps", type=int, default=100,
                    help="steps of the per-pixel procedure to run (100 = all; fewer: extrapolate)")
    ap.add_argument("--samples", type=int, default=3, help="samples in the overhead pack")
    args = ap.parse_args()
    result = {
        "benchmark": "eval_metrics",
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, shared with other jobs (figures under load)",
        "sparsification": [bench_sparsification((480, 640), args.ref_steps),
                           bench_sparsification((1092, 1962), args.ref_steps)],
        "overhead": bench_overhead(args.samples),
    }
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
