"""Renderer speed on a StaticThings3D scene at 960×540: frames/s (with and without
supersampling) and rays/s, against plain Embree casting of the same rays in the same run, and
Open3D's RaycastingScene (also Embree) on the same triangles. Prints one JSON object.

    python bench/render.py [--repeats N] [--size HxW]

The machine is shared while developing: figures vary with load (reported as load_avg_1min).
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


CPU_TIMES: dict = {}


def median_time(fn, repeats: int, name: str = "") -> float:
    """Median wall time of fn(); also records the median CPU time of this process under
    `name` (for single-threaded work on a loaded machine, CPU time ≈ the unloaded wall time)."""
    fn()                                    # warm (BVH build, caches)
    times, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn()
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    if name:
        CPU_TIMES[name] = float(np.median(cpu))
    return float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--size", default="540x960")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    h, w = (int(x) for x in args.size.split("x"))

    import open3d as o3d

    from toolkit.render import render_view, view_rays
    from toolkit.staticthings.scene import Assets, SceneConfig, sample_sequence

    cores = os.cpu_count() or 1
    cfg = SceneConfig(size=(h, w))
    t, c = time.perf_counter(), time.process_time()
    seq = sample_sequence(np.random.default_rng([args.seed, 1, 0]), cfg, Assets())
    compiled = seq.scene.compiled()
    t_setup, c_setup = time.perf_counter() - t, time.process_time() - c
    K, pose = seq.K, seq.poses[3]
    origin, dirs = view_rays(K, pose, (h, w))
    n_rays = h * w

    out: dict = {"size": [h, w], "cores": cores, "load_avg_1min_start": round(os.getloadavg()[0], 2),
                 "triangles": compiled.num_faces, "meshes": len(seq.scene.meshes),
                 "scene_setup_s": round(t_setup, 3), "cpu_time_scene_setup_s": round(c_setup, 3)}

    # plain Embree casting (embreex), same rays, 1 thread and all cores
    for threads in sorted({1, cores}):
        dt = median_time(lambda: compiled.embree.cast(origin, dirs, threads=threads), args.repeats,
                       f"cast{threads}")
        out[f"embree_cast_rays_per_s_threads{threads}"] = round(n_rays / dt)
        out[f"embree_cast_frame_s_threads{threads}"] = round(dt, 4)

    # Open3D RaycastingScene on the same triangles (its own Embree, TBB threads)
    o3d_scene = o3d.t.geometry.RaycastingScene()
    o3d_scene.add_triangles(o3d.core.Tensor(compiled.embree.vertices),
                            o3d.core.Tensor(compiled.embree.faces.astype(np.uint32)))
    rays = o3d.core.Tensor(np.hstack([np.broadcast_to(origin.astype(np.float32), dirs.shape),
                                      dirs]).astype(np.float32))
    for threads in sorted({1, cores}):
        dt = median_time(lambda: o3d_scene.cast_rays(rays, nthreads=threads), args.repeats)
        out[f"open3d_cast_rays_per_s_threads{threads}"] = round(n_rays / dt)
    # both return the same hits
    ref = compiled.embree.cast(origin, dirs)
    o3d_t = o3d_scene.cast_rays(rays)["t_hit"].numpy()
    both = np.isfinite(ref.t) & np.isfinite(o3d_t)
    out["open3d_vs_embreex_max_rel_depth_diff"] = float(np.max(np.abs(o3d_t[both] - ref.t[both])
                                                                / ref.t[both]))

    # full renderer: cast + texture + shading (+ depth), supersampling 1 and 2
    for k in (1, 2):
        for threads in sorted({1, cores}):
            dt = median_time(lambda: render_view(seq.scene, K, pose, (h, w), supersample=k,
                                               threads=threads),
                           max(2, args.repeats // (k * k)), f"render_ss{k}_{threads}")
            cast_dt = n_rays / out[f"embree_cast_rays_per_s_threads{threads}"]
            out[f"render_fps_ss{k}_threads{threads}"] = round(1 / dt, 3)
            out[f"render_rays_per_s_ss{k}_threads{threads}"] = round(k * k * n_rays / dt)
            # share of the frame time that is ray casting (k² casts, +1 for even k)
            casts = k * k + (1 if k % 2 == 0 else 0)
            out[f"render_cast_share_ss{k}_threads{threads}"] = round(casts * cast_dt / dt, 3)

    # single-threaded figures from CPU time: what an unloaded core would do
    out["cpu_time_embree_cast_rays_per_s_threads1"] = round(n_rays / CPU_TIMES["cast1"])
    for k in (1, 2):
        out[f"cpu_time_render_fps_ss{k}_threads1"] = round(1 / CPU_TIMES[f"render_ss{k}_1"], 3)

    # what a sequence costs in a build worker (1 thread, 10 frames, no supersampling)
    seq_s = t_setup + 10 / out["render_fps_ss1_threads1"]
    seq_cpu = c_setup + 10 / out["cpu_time_render_fps_ss1_threads1"]
    out["sequence_s_1thread"] = round(seq_s, 2)
    out["cpu_time_sequence_s"] = round(seq_cpu, 2)
    out["estimate_test_pack_s_jobs2_cpu_time"] = round(60 * seq_cpu / 2, 1)
    out["estimate_train_split_h_jobs2_cpu_time"] = round(2250 * seq_cpu / 2 / 3600, 2)
    out["target_fps_ss1"] = 3.0
    out["meets_target_fps_ss1_wall_clock"] = out[f"render_fps_ss1_threads{cores}"] >= 3.0
    out["meets_target_fps_ss1_cpu_time"] = out["cpu_time_render_fps_ss1_threads1"] >= 3.0
    # the choice, from the figures above: how much would Open3D's casting save per frame?
    share = out[f"render_cast_share_ss1_threads{cores}"]
    speedup = (out[f"open3d_cast_rays_per_s_threads{cores}"]
               / out[f"embree_cast_rays_per_s_threads{cores}"])
    saving = share * (1 - 1 / speedup)
    out["open3d_over_embreex_cast_speed"] = round(speedup, 3)
    out["frame_time_saved_with_open3d"] = round(saving, 3)
    out["chosen"] = "embreex"
    out["why"] = (f"casting is {share:.0%} of a rendered frame and Open3D casts {speedup:.2f}x "
                  f"as fast here, so switching would change the frame time by {-saving:+.0%}; "
                  "embreex hands "
                  "triangle ids and barycentrics straight to numpy from toolkit.raycast's "
                  "float32 rays (no (N, 6) tensor copy) and has no TBB pool competing with "
                  "--jobs worker processes")
    out["load_avg_1min_end"] = round(os.getloadavg()[0], 2)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
