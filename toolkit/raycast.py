"""Embree ray casting of triangle meshes (embreex; Open3D's Embree for large triangle soups),
shared by the renderer and GT-depth builders.

Conventions: poses are world-to-camera 4×4, K in pixels, pixel centres at integer coordinates
(pixel (x, y) looks through u = x, v = y), sizes (H, W). Depth is z-depth in the camera frame,
float32, 0 where the ray hits nothing.
"""
from __future__ import annotations

from dataclasses import dataclass

from functools import lru_cache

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


# Triangles per Embree scene of a TriangleSoupScene. Open3D builds a scene's BVH on one thread
# and superlinearly: 23.6M surfel triangles take ~37 s as one scene, far less as three (see
# bench/dtu_gt.py); each extra scene costs ~25 % more casting time. The split depends only on
# the triangle count, so results never depend on the machine.
PART_TRIANGLES = 1 << 23


class TriangleSoupScene:
    """An Embree scene over independent triangles (N, 3, 3), through Open3D's RaycastingScene
    (Open3D ships Embree): for tens of millions of triangles its setup takes seconds, where
    embreex (MeshScene) copies vertex by vertex at about 1.3 s per million triangles; casting
    runs at the same speed. Same cast() interface and Hits as MeshScene.

    More than `part_triangles` triangles are split into consecutive parts of equal size, one
    Open3D scene each; a ray's hit is the nearest over the parts (an exact tie in t goes to the
    lower triangle id), which is the single scene's nearest hit (a single scene breaks such
    ties in traversal order)."""

    def __init__(self, triangles: np.ndarray, part_triangles: int = PART_TRIANGLES):
        import open3d as o3d

        triangles = np.ascontiguousarray(triangles, dtype=np.float32)
        if triangles.ndim != 3 or triangles.shape[1:] != (3, 3) or len(triangles) == 0:
            raise ValueError(f"triangles must be a non-empty (N, 3, 3) array, got "
                             f"{triangles.shape}")
        if len(triangles) >= 2 ** 31:
            raise ValueError(f"{len(triangles)} triangles: more than int32 triangle ids allow")
        self._o3d = o3d
        n = len(triangles)
        # each part's vertex ids are uint32
        part_triangles = min(max(1, int(part_triangles)), (2 ** 32 - 1) // 3)
        parts = max(1, -(-n // part_triangles))
        self._parts = []                        # (first triangle id, Open3D scene)
        for i in range(parts):
            s, e = i * n // parts, (i + 1) * n // parts
            scene = o3d.t.geometry.RaycastingScene()
            faces = np.arange(3 * (e - s), dtype=np.uint32).reshape(-1, 3)
            scene.add_triangles(o3d.core.Tensor.from_numpy(triangles[s:e].reshape(-1, 3)),
                                o3d.core.Tensor.from_numpy(faces))
            self._parts.append((s, scene))
        self._committed = False

    @property
    def parts(self) -> int:
        return len(self._parts)

    def commit(self) -> None:
        """Build the BVHs now (Open3D builds them on the first query)."""
        if not self._committed:
            self.cast(np.zeros(3, np.float32), np.ones((1, 3), np.float32))

    def cast(self, origins: np.ndarray, directions: np.ndarray, *, threads: int = 1) -> Hits:
        """Closest hit per ray. Origins (R, 3) or (3,), directions (R, 3), both world frame;
        `threads` casting threads (0 = all cores)."""
        directions = np.asarray(directions, dtype=np.float32).reshape(-1, 3)
        rays = np.empty((len(directions), 6), np.float32)
        rays[:, :3] = origins
        rays[:, 3:] = directions
        rays = self._o3d.core.Tensor.from_numpy(rays)
        best = None
        for first, scene in self._parts:
            r = scene.cast_rays(rays, nthreads=threads)
            uv = r["primitive_uvs"].numpy()
            # misses carry Open3D's invalid id 2^32 - 1, which reads as -1 in int32
            tri = r["primitive_ids"].numpy().view(np.int32)
            hits = Hits(t=r["t_hit"].numpy(), triangle=np.where(tri >= 0, tri + first, -1).astype(np.int32),
                        u=uv[:, 0], v=uv[:, 1])
            if best is None:
                best = hits
                continue
            nearer = hits.t < best.t
            best = Hits(t=np.where(nearer, hits.t, best.t), triangle=np.where(nearer, hits.triangle, best.triangle),
                        u=np.where(nearer, hits.u, best.u), v=np.where(nearer, hits.v, best.v))
        self._committed = True
        return best


TILE = 16   # pixels per tile side for tile-order casting


@lru_cache(maxsize=4)
def _pixel_grid(size: tuple[int, int], order: str) -> tuple[np.ndarray, np.ndarray]:
    """(flat row-major pixel index per ray, homogeneous pixel coordinates (R, 1, 3) float32)
    for casting in `order` ("rows" or "tiles"); cached, read-only."""
    h, w = size
    y, x = np.divmod(np.arange(h * w, dtype=np.int64), w)
    if order == "tiles":
        tiles_x = -(-w // TILE)
        key = ((y // TILE) * tiles_x + x // TILE) * (TILE * TILE) + (y % TILE) * TILE + x % TILE
        index = np.argsort(key, kind="stable")
    elif order == "rows":
        index = np.arange(h * w, dtype=np.int64)
    else:
        raise ValueError(f"order must be 'rows' or 'tiles', got {order!r}")
    pix = np.ones((h * w, 1, 3), np.float32)
    pix[:, 0, 0] = x[index]
    pix[:, 0, 1] = y[index]
    index.flags.writeable = False
    pix.flags.writeable = False
    return index, pix


def tile_order(size: tuple[int, int]) -> np.ndarray:
    """Flat (row-major) indices of an (H, W) image's pixels tile by tile (TILE × TILE pixels,
    row-major inside and across tiles). Rays cast in this order hit nearby parts of the scene
    one after another, so Embree's traversal stays in cache: about 10-20 % faster than row
    order on scenes of millions of triangles. Read-only (shared between calls)."""
    return _pixel_grid(tuple(size), "tiles")[0]


def camera_directions(K: np.ndarray, pose: np.ndarray, size: tuple[int, int],
                      order: str = "rows") -> np.ndarray:
    """World-frame ray directions (R, 3) float32 with camera-frame z = 1 (t is the z-depth),
    one per pixel in `order`: "rows" (row-major) or "tiles" (the order of tile_order)."""
    import cv2

    R = np.asarray(pose, np.float64)[:3, :3]
    # d_world = R^T K^-1 (x, y, 1): one 3x3 transform of the cached pixel grid
    m = (R.T @ np.linalg.inv(np.asarray(K, np.float64))).astype(np.float32)
    return cv2.transform(_pixel_grid(tuple(size), order)[1], m).reshape(-1, 3)


def render_depth(scene: MeshScene, K: np.ndarray, pose: np.ndarray,
                 size: tuple[int, int], *, threads: int = 1) -> np.ndarray:
    """z-depth image (H, W) float32, 0 where nothing is hit."""
    origin, dirs = camera_rays(K, pose, size)
    hits = scene.cast(origin, dirs, threads=threads)
    depth = np.where(hits.hit, hits.t, 0).astype(np.float32)
    return depth.reshape(size)
