"""Benchmark: Robust MVD Baseline forward pass, our windowed correlation vs the reference's
all-pairs correlation (same network, same random weights and inputs), on CPU, optionally with N
busy processes competing for the cores (--contention N), both networks side by side in one run.

A third run per config, "free", replaces the correlation by zero volumes of the real shapes (no
time, no memory of its own): `bound_with_free_correlation` is the speed and memory ratio that no
correlation can beat, since the rest of the network (encoders, fusion, decoder) is the same in
both modes.

Each (config, mode) runs in its own subprocess so that peak RSS (resource.getrusage ru_maxrss)
belongs to that forward pass alone; `rss_before_mb` is the process's RSS after building the model
and inputs, so `peak_mb - rss_before_mb` is what the forward pass added.

    python bench/baseline.py                       # both configs, JSON on stdout
    python bench/baseline.py --configs 448x640x7 --threads 1 --repeats 2
    python bench/baseline.py --contention 2        # 2 busy processes beside each measurement

Prints one JSON object. The machine may be shared: figures are wall-clock under whatever load
there is, which is why both modes of a config run back to back in the same invocation.
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _child(height: int, width: int, sources: int, mode: str, threads: int, repeats: int) -> dict:
    import resource
    import time

    import torch

    sys.path.insert(0, str(ROOT))
    from baseline.network import RobustMVDNet

    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(0)
    if mode == "free":
        # the bound: the same network with a correlation that costs nothing (zero volumes, all
        # masks 1, the shapes of the real ones): what no correlation can beat
        import baseline.network as network

        def free_correlation(feat_key, K_key, feat_sources, K_sources, poses, mode, chunk):
            n, _, h, w = feat_key.shape
            return ([feat_key.new_zeros((n, 256, h, w)) for _ in feat_sources],
                    [feat_key.new_ones((n, 256, h, w)) for _ in feat_sources])
        network.planesweep_correlation = free_correlation
    model = RobustMVDNet(corr_mode="windowed" if mode == "free" else mode).eval()
    views = sources + 1
    images = [torch.rand(1, 3, height, width) - 0.4 for _ in range(views)]
    K = torch.tensor([[[0.9, 0.0, 0.5], [0.0, 0.9 * width / height, 0.5], [0.0, 0.0, 1.0]]])
    poses = []
    for i in range(views):
        # sources spread left/right of the key, up to 0.35 m, small rotations (like the
        # conformance data)
        side = (i + 1) // 2 * (1 if i % 2 else -1)
        a = 0.01 * side
        T = torch.eye(4).unsqueeze(0)
        T[0, :3, :3] = torch.tensor([[math.cos(a), 0, math.sin(a)], [0, 1, 0],
                                     [-math.sin(a), 0, math.cos(a)]])
        T[0, :3, 3] = torch.tensor([-0.07 * side, 0.01 * side, 0.02 * abs(side)])
        poses.append(T)
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    times = []
    with torch.no_grad():
        for _ in range(repeats):
            t0 = time.perf_counter()
            out = model(images, [K] * views, poses, 0)
            times.append(time.perf_counter() - t0)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    inv = out["invdepth"]
    if mode == "free":
        return {"mode": mode, "forward_s": min(times), "forward_s_all": times,
                "peak_mb": round(peak, 1), "rss_before_mb": round(rss_before, 1),
                "threads": torch.get_num_threads()}
    from baseline.correlation import WORKERS
    chosen = {str(k): round(v * 1e9, 2) for k, v in WORKERS.cost.items()}
    # the correlation step alone (after the peak was read), same geometry, random features
    from baseline.correlation import planesweep_correlation
    feats = [torch.randn(1, 256, height // 8, width // 8) for _ in range(views)]
    corr_times = []
    with torch.no_grad():
        for _ in range(repeats):
            t0 = time.perf_counter()
            planesweep_correlation(feats[0], K, feats[1:], [K] * sources, poses[1:], mode=mode)
            corr_times.append(time.perf_counter() - t0)
    return {"mode": mode, "forward_s": min(times), "forward_s_all": times,
            "correlation_s": min(corr_times),
            "peak_mb": round(peak, 1), "rss_before_mb": round(rss_before, 1),
            "threads": torch.get_num_threads(), "invdepth_checksum": float(inv.double().sum()),
            "windowed_ns_per_sample_by_workers": chosen}


BUSY = "import time\nwhile True:\n    sum(i * i for i in range(10000))"


def start_contention(n: int) -> list:
    """n single-threaded busy processes (pure Python loops) competing for the cores."""
    return [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(n)]


def stop_contention(procs: list) -> None:
    for p in procs:
        p.kill()
    for p in procs:
        p.wait()


def run_config(spec: str, threads: int, repeats: int, timeout: float, contention: int = 0) -> dict:
    import os

    h, w, s = (int(x) for x in spec.lower().split("x"))
    res = {"input_size": [h, w], "source_views": s, "contention_processes": contention}
    for mode in ("windowed", "allpairs", "free"):
        cmd = [sys.executable, __file__, "--child", f"{h}x{w}x{s}", "--mode", mode,
               "--threads", str(threads), "--repeats", str(repeats)]
        busy = start_contention(contention)
        try:
            p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            res[mode] = {"error": f"timed out after {timeout} s"}
            continue
        finally:
            load = os.getloadavg()
            stop_contention(busy)
        if p.returncode != 0:
            res[mode] = {"error": p.stderr.strip().splitlines()[-1:] or ["failed"]}
            continue
        res[mode] = json.loads(p.stdout.strip().splitlines()[-1])
        res[mode]["loadavg_after"] = [round(x, 2) for x in load]
    ours, ref = res.get("windowed", {}), res.get("allpairs", {})
    if "forward_s" in ours and "forward_s" in ref:
        res["speedup"] = round(ref["forward_s"] / ours["forward_s"], 2)
        res["correlation_speedup"] = round(ref["correlation_s"] / ours["correlation_s"], 2)
        res["peak_ratio"] = round(ours["peak_mb"] / ref["peak_mb"], 3)
        res["added_peak_ratio"] = round((ours["peak_mb"] - ours["rss_before_mb"])
                                        / max(1e-6, ref["peak_mb"] - ref["rss_before_mb"]), 3)
        res["same_output"] = math.isclose(ours["invdepth_checksum"], ref["invdepth_checksum"],
                                          rel_tol=1e-4, abs_tol=1e-3)
    free = res.get("free", {})
    if "forward_s" in free and "forward_s" in ref:
        # what a correlation costing no time and no memory would reach against the reference
        res["bound_with_free_correlation"] = {
            "speedup": round(ref["forward_s"] / free["forward_s"], 2),
            "peak_ratio": round(free["peak_mb"] / ref["peak_mb"], 3),
            "added_peak_ratio": round((free["peak_mb"] - free["rss_before_mb"])
                                      / max(1e-6, ref["peak_mb"] - ref["rss_before_mb"]), 3)}
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--configs", nargs="+", default=["448x640x7", "768x1152x10"],
                    help="HxWxS: input height, width and number of source views")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch default)")
    ap.add_argument("--repeats", type=int, default=1, help="forward passes per run (min is reported)")
    ap.add_argument("--timeout", type=float, default=600, help="seconds per subprocess")
    ap.add_argument("--contention", type=int, default=0, metavar="N",
                    help="run N busy single-threaded processes beside each measurement (default 0)")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--mode", default="windowed", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        h, w, s = (int(x) for x in args.child.split("x"))
        print(json.dumps(_child(h, w, s, args.mode, args.threads, args.repeats)))
        return 0
    import os

    load_before = [round(x, 2) for x in os.getloadavg()]
    results = [run_config(c, args.threads, args.repeats, args.timeout, args.contention) for c in args.configs]
    print(json.dumps({"benchmark": "baseline_forward_cpu", "device": "cpu", "cpus": os.cpu_count(),
                      "contention_processes": args.contention, "loadavg_before": load_before,
                      "note": "wall-clock on a possibly shared CPU (see loadavg); random weights",
                      "configs": results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
