"""Benchmark of the classical plane-sweep model (baseline/planesweep.py); prints one JSON object.

Per benchmark size (448×640 with 7 source views, 768×1152 with 10, as in issue 5) a textured
scene is rendered (toolkit.render) and the model is timed per sample, with the depth range
given and unknown (coarse-to-fine). References measured in the same run, same working
resolution and same pipeline, only the cost volume swapped:
  - remap: the straightforward loop, per plane and view numpy coordinate maps + cv2.remap
  - torch: all views and chunks of planes at once with torch grid_sample
Ratios are reference time / our time (> 1 = ours faster). Times are wall-clock seconds, the
best of --repeats runs, with the process CPU time of that run alongside; the CPU may be shared,
so absolute figures vary with load.

    python bench/planesweep.py [--repeats 2] [--max-pixels 200000] [--sizes 448x640:7,768x1152:10]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

import baseline.planesweep as ps  # noqa: E402
from baseline.planesweep_reference import (cost_volume_remap, cost_volume_torch,  # noqa: E402
                                           guided_filter_torch)
from tests._planesweep_helpers import absrel, rendered_sample  # noqa: E402


def _with_filter(ref):
    """A reference cost volume followed by the same guided filter (torch form)."""
    def cost_volume(v, rho, cfg, filtered=True):
        cost, seen = ref(v, rho, cfg)
        if filtered:
            cost = guided_filter_torch(cost, v.key, cfg.filter_radius, cfg.filter_eps)
        return cost, seen
    return cost_volume


def _time(fn, repeats: int) -> tuple[float, dict]:
    """Best wall-clock time of `repeats` runs (and the last output); CPU time of that run is
    recorded in _time.cpu (less sensitive to other jobs on a shared machine)."""
    best, out = float("inf"), None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        wall = time.perf_counter() - t
        if wall < best:
            best, _time.cpu = wall, time.process_time() - c
    return best, out


def run_size(size, sources: int, cfg: ps.PlaneSweepConfig, repeats: int) -> dict:
    sample = rendered_sample(size=size, num_views=sources + 1, baseline=0.1 * sources,
                             seed=3, photometric=0.3, supersample=1)
    gt = sample["depth"]
    rng = (float(gt[gt > 0].min()), float(gt.max()))
    args = (sample["images"], sample["intrinsics"], sample["poses"], sample["keyview_idx"])

    def ours(depth_range=rng):
        return ps.estimate_depth(*args, depth_range, cfg)

    t_ours, out = _time(ours, repeats)
    cpu_ours = _time.cpu
    t_unknown, out_unknown = _time(lambda: ours(None), repeats)
    result = {"size": list(size), "source_views": sources,
              "working_size": list(out["info"]["size"]), "num_planes": out["info"]["num_planes"],
              "num_planes_unknown_range": out_unknown["info"]["num_planes"],
              "planesweep_s": round(t_ours, 3), "planesweep_cpu_s": round(cpu_ours, 3),
              "planesweep_unknown_range_s": round(t_unknown, 3),
              "absrel": round(absrel(out["depth"], gt), 4),
              "absrel_unknown_range": round(absrel(out_unknown["depth"], gt), 4)}
    original = ps._cost_volume
    try:
        for name, ref in (("remap", cost_volume_remap), ("torch", cost_volume_torch)):
            ps._cost_volume = _with_filter(ref)
            t_ref, out_ref = _time(ours, repeats)
            result[f"reference_{name}_s"] = round(t_ref, 3)
            result[f"reference_{name}_cpu_s"] = round(_time.cpu, 3)
            result[f"speedup_vs_{name}"] = round(t_ref / t_ours, 2)
            result[f"reference_{name}_absrel"] = round(absrel(out_ref["depth"], gt), 4)
    finally:
        ps._cost_volume = original
    return result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2, help="runs per measurement (best is kept)")
    ap.add_argument("--max-pixels", type=int, default=ps.PlaneSweepConfig.max_pixels,
                    help="working-resolution cap of the model (H*W)")
    ap.add_argument("--num-planes", type=int, default=ps.PlaneSweepConfig.num_planes)
    ap.add_argument("--sizes", default="448x640:7,768x1152:10",
                    help="comma-separated HxW:SOURCES entries")
    a = ap.parse_args()
    cfg = ps.PlaneSweepConfig(max_pixels=a.max_pixels, num_planes=a.num_planes)
    results = []
    for entry in a.sizes.split(","):
        dims, n = entry.split(":")
        h, w = (int(x) for x in dims.lower().split("x"))
        results.append(run_size((h, w), int(n), cfg, a.repeats))
    print(json.dumps({
        "benchmark": "planesweep",
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                    "torch_threads": torch.get_num_threads(),
                    "load_avg_1min": round(os.getloadavg()[0], 2)},
        "note": "wall-clock s per sample (best of repeats) at the model's working resolution; "
                "references use the same pipeline with the cost volume swapped; "
                "speedup = reference / ours; the CPU may be shared with other jobs",
        "max_pixels": a.max_pixels, "repeats": a.repeats, "results": results}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
