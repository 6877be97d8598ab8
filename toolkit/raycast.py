"""Embree ray casting of triangle meshes (embreex), shared by the renderer and GT-depth builders.

Conventions: poses are world-to-camera 4×4, K in pixels, pixel centres at integer coordinates
(pixel (x, y) looks through u = x, v = y), sizes (H, W). Depth is z-depth in the camera frame,
float32, 0 where the ray hits nothing.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Hits:
    """Result of casting R rays: distance t along the (unnormalised) direction, triangle id
    (-1 = miss) and barycentric (u, v) so that hit = (1-u-v)·v0 + u·v1 + v·v2."""
    t: np.ndarray          # (R,) float32, inf on miss
    triangle: np.ndarray   # (R,) int32
    u: np.ndarray          # (R,) float32
    v: np.ndarray          # (R,) float32

    @property
    def hit(self) -> np.ndarray:
        return self.triangle >= 0


class MeshScene:
    """An Embree scene over one triangle mesh (vertices (N, 3), faces (M, 3))."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self.vertices = np.ascontiguousarray(vertices, dtype=np.float32)
        self.faces = np.ascontiguousarray(faces, dtype=np.int32)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise ValueError(f"vertices must be (N, 3), got {self.vertices.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or len(self.faces) == 0:
            raise ValueError(f"faces must be a non-empty (M, 3) array, got {self.faces.shape}")
        if self.faces.min() < 0 or self.faces.max() >= len(self.vertices):
            raise ValueError("faces index vertices out of range")
        self._scene = rtcore_scene.EmbreeScene()
        TriangleMesh(self._scene, self.vertices, self.faces)

    def commit(self) -> None:
        """Build the BVH now (Embree builds it lazily on the first query); call before
        several threads query the scene at once."""
        if not self._scene.is_committed:
            self._scene.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32), output=1)

    def cast(self, origins: np.ndarray, directions: np.ndarray, chunk: int = 1 << 20,
             *, threads: int = 1) -> Hits:
        """Closest hit per ray. Origins (R, 3) or (3,), directions (R, 3), both world frame.

        `threads` > 1 casts chunks from a thread pool (embreex releases the GIL while Embree
        traverses); leave it at 1 inside worker processes that already fill the cores."""
        directions = np.ascontiguousarray(directions, dtype=np.float32).reshape(-1, 3)
        origins = np.ascontiguousarray(
            np.broadcast_to(np.asarray(origins, dtype=np.float32), directions.shape))
        n = len(directions)
        t = np.empty(n, np.float32)
        tri = np.empty(n, np.int32)
        u = np.empty(n, np.float32)
        v = np.empty(n, np.float32)

        def run(s: int) -> None:
            e = min(n, s + chunk)
            r = self._scene.run(origins[s:e], directions[s:e], output=1)
            t[s:e], tri[s:e], u[s:e], v[s:e] = r["tfar"], r["primID"], r["u"], r["v"]

        if threads > 1 and n > 1:
            self.commit()
            chunk = min(chunk, -(-n // (4 * threads)))
            from concurrent.futures import ThreadPoolExecutor
            with ThreadPoolExecutor(threads) as pool:
                list(pool.map(run, range(0, n, chunk)))
        else:
            for s in range(0, n, chunk):
                run(s)
        t[tri < 0] = np.inf
        return Hits(t=t, triangle=tri, u=u, v=v)


def pixel_grid(size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """x, y pixel-centre coordinates of an (H, W) image, each (H, W) float64."""
    h, w = size
    return np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))


def camera_rays(K: np.ndarray, pose: np.ndarray, size: tuple[int, int],
                offset: tuple[float, float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """World-frame ray origin (3,) and directions (H·W, 3) through every pixel, scaled so that
    the direction's camera-frame z is 1: the hit distance t *is* the z-depth."""
    x, y = pixel_grid(size)
    pix = np.stack([x.ravel() + offset[0], y.ravel() + offset[1], np.ones(x.size)], axis=0)
    d_cam = np.linalg.inv(K) @ pix                              # (3, R), z = 1
    R, t = pose[:3, :3], pose[:3, 3]
    origin = -R.T @ t
    d_world = (R.T @ d_cam).T
    return origin, d_world


def render_depth(scene: MeshScene, K: np.ndarray, pose: np.ndarray,
                 size: tuple[int, int], *, threads: int = 1) -> np.ndarray:
    """z-depth image (H, W) float32, 0 where nothing is hit."""
    origin, dirs = camera_rays(K, pose, size)
    hits = scene.cast(origin, dirs, threads=threads)
    depth = np.where(hits.hit, hits.t, 0).astype(np.float32)
    return depth.reshape(size)
