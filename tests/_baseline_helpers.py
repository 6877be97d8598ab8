"""Synthetic posed RGB-D packs for the baseline's tests, rendered with toolkit.raycast.

Each sample is its own scene: a back wall, a floor and a few boxes, coloured by a solid
(3-D) texture of the hit point, seen by a keyview and source views displaced sideways with small
rotations. Depth is exact (Embree z-depth); every view stores its own depth.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from toolkit.pack import PackWriter
from toolkit.raycast import MeshScene, camera_rays

SIZE = (64, 128)


def _box(lo, hi):
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    v = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                  [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]], dtype=np.float64)
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6], [0, 4, 5], [0, 5, 1],
                  [3, 2, 6], [3, 6, 7], [0, 3, 7], [0, 7, 4], [1, 5, 6], [1, 6, 2]])
    return v, f


def _quad(corners):
    return np.asarray(corners, dtype=np.float64), np.array([[0, 1, 2], [0, 2, 3]])


def random_scene(rng: np.random.Generator):
    """Vertices, faces (key camera frame) and a solid texture function."""
    parts = []
    zb = rng.uniform(5.0, 8.0)
    parts.append(_quad([[-20, -20, zb], [20, -20, zb], [20, 20, zb], [-20, 20, zb]]))
    yf = rng.uniform(0.8, 1.5)                                   # floor below the camera (y down)
    parts.append(_quad([[-20, yf, 0.2], [20, yf, 0.2], [20, yf, zb], [-20, yf, zb]]))
    for _ in range(int(rng.integers(2, 4))):
        c = np.array([rng.uniform(-1.5, 1.5), rng.uniform(-0.6, 0.4), rng.uniform(1.8, 4.0)])
        half = rng.uniform(0.25, 0.6, size=3)
        parts.append(_box(c - half, c + half))
    verts, faces, off = [], [], 0
    for v, f in parts:
        verts.append(v)
        faces.append(f + off)
        off += len(v)
    freqs = rng.normal(0, 1, size=(3, 6, 3)) * rng.uniform(2, 14, size=(3, 6, 1))
    phases = rng.uniform(0, 2 * math.pi, size=(3, 6))

    def texture(p):                                              # (R, 3) -> (R, 3) in 0..1
        arg = np.einsum("rk,cjk->rcj", p, freqs) + phases
        s = np.sin(arg).mean(-1) + 0.5 * np.sign(np.sin(arg[..., 0]))
        return np.clip(0.5 + 0.45 * s, 0, 1)

    return np.concatenate(verts), np.concatenate(faces), texture


def _rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def render(scene: MeshScene, texture, K, pose, size=SIZE):
    origin, dirs = camera_rays(K, pose, size)
    hits = scene.cast(origin, dirs)
    t = np.where(hits.hit, hits.t, 0.0)
    pts = origin[None] + dirs * t[:, None]
    rgb = np.where(hits.hit[:, None], texture(pts), 0.0)
    image = (rgb.reshape(*size, 3) * 255).round().astype(np.uint8)
    depth = t.reshape(size).astype(np.float32)
    return image, depth


def sample_views(rng: np.random.Generator, num_views: int, size=SIZE):
    """K and world-to-camera poses (world = a random rigid frame) for one sample; view 0 = key."""
    h, w = size
    f = rng.uniform(0.9, 1.1) * w
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    world = np.eye(4)
    world[:3, :3] = _rot_y(rng.uniform(-0.5, 0.5))
    world[:3, 3] = rng.uniform(-1, 1, size=3)
    poses = []
    for i in range(num_views):
        rel = np.eye(4)
        if i:
            side = (1 if i % 2 else -1) * ((i + 1) // 2)
            rel[:3, :3] = _rot_y(rng.uniform(-0.03, 0.03))
            rel[:3, 3] = [-0.12 * side + rng.uniform(-0.02, 0.02), rng.uniform(-0.03, 0.03),
                          rng.uniform(-0.05, 0.05)]
        poses.append(rel @ world)                                 # key-relative pose = rel
    return K, poses, world


def make_pack(path: str | Path, num_samples: int, seed: int, split: str = "train",
              num_views: int = 5, size=SIZE) -> Path:
    rng = np.random.default_rng(seed)
    path = Path(path)
    with PackWriter(path, dataset="synthetic", split=split, builder="tests._baseline_helpers",
                    builder_version="1", builder_params={"seed": seed}) as w:
        for s in range(num_samples):
            verts, faces, texture = random_scene(rng)
            K, poses, world = sample_views(rng, num_views, size)
            # the scene is defined in the key camera frame; move it to the world frame
            inv_world = np.linalg.inv(world)
            verts_w = verts @ inv_world[:3, :3].T + inv_world[:3, 3]
            scene = MeshScene(verts_w, faces)
            ids = []
            key_depth = None
            for v, pose in enumerate(poses):
                image, depth = render(scene, texture, K, pose, size)
                vid = f"s{s:03d}_v{v}"
                w.add_view(vid, K=K, pose=pose, image=image, depth=depth, source_id=vid)
                ids.append(vid)
                if v == 0:
                    key_depth = depth
            w.add_sample(f"sample{s:03d}", ids, 0, key_depth)
    return path


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    """Autouse in the modules that import it: one torch thread (restored afterwards) avoids
    OpenMP stalls when the CPU is shared."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
