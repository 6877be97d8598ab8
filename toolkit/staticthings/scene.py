"""One StaticThings3D sequence: a random static scene and a smooth 10-frame camera trajectory.

Layout (FlyingThings3D-like): the camera sits inside a large box whose inner walls carry
textures (the background), with a few large background objects near the walls and 8–18
textured objects of random shape, orientation and size floating inside the cameras' view
volume at 1.5–12 m. Frames follow a smooth random path (translation and rotation); the middle
of the path looks along +z from near the world origin.

Everything random is drawn from one numpy Generator, so a sequence depends only on its seed.
"""
from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass, field

import numpy as np

from toolkit.errors import UserError
from toolkit.render import Photometric, Scene, TexturedMesh
from toolkit.staticthings import meshes as meshlib
from toolkit.staticthings import textures as texlib

FT_SIZE = (540, 960)
FT_FOCAL = 1050.0      # FlyingThings3D focal length in pixels at 960×540


@dataclass(frozen=True)
class SceneConfig:
    """What a sequence looks like; stored in the pack's builder_params."""
    size: tuple[int, int] = FT_SIZE
    frames: int = 10
    objects: tuple[int, int] = (8, 18)            # foreground objects, inclusive range
    background_objects: tuple[int, int] = (2, 6)
    object_depth: tuple[float, float] = (1.5, 12.0)   # metres, from the middle camera
    baseline: tuple[float, float] = (0.4, 1.6)   # total camera travel over the sequence, m
    specular_fraction: float = 0.3               # objects with a specular highlight
    photometric: float = 0.0                     # per-frame photometric variation strength
    object_texture_size: int | None = None       # largest; None: 512 at 960 px width
    wall_texture_size: int | None = None         # None: 1024 at 960 px width, scaled

    def texture_sizes(self) -> tuple[int, int]:
        """(largest object, wall) texture side: powers of two that keep about the same texel
        size relative to a pixel at any image size (procedural textures cost time)."""
        scale = self.size[1] / FT_SIZE[1]
        return (self.object_texture_size or pow2(512 * scale),
                self.wall_texture_size or pow2(1024 * scale))

    def intrinsics(self) -> np.ndarray:
        """FlyingThings3D's K (f = 1050 px at 960×540) scaled to `size`."""
        h, w = self.size
        return np.array([[FT_FOCAL * w / FT_SIZE[1], 0, (w - 1) / 2],
                         [0, FT_FOCAL * h / FT_SIZE[0], (h - 1) / 2],
                         [0, 0, 1]])

    def as_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in self.__dict__.items()}


def pow2(x: float, lo: int = 64, hi: int = 2048) -> int:
    """The power of two nearest to x (in log scale), within lo..hi."""
    return int(np.clip(2 ** np.round(np.log2(max(x, 1.0))), lo, hi))


@dataclass
class Sequence:
    scene: Scene
    K: np.ndarray
    poses: list[np.ndarray]                 # world-to-camera 4×4 per frame
    photometric: list[Photometric]
    description: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------------------------
# assets


@functools.lru_cache(maxsize=4)
def input_files(kind: str, folder: str) -> tuple[str, ...]:
    """The mesh or image files (kind "meshes" or "textures") under a folder, sorted; UserError if
    it holds none. Cached: every sequence of a build lists the same folder."""
    files = meshlib.list_mesh_files(folder) if kind == "meshes" else texlib.list_texture_files(folder)
    return tuple(str(p) for p in files)


@functools.lru_cache(maxsize=64)
def _load_shape_cached(path: str):
    try:
        return meshlib.load_shape(path), _sha256(path)
    except ValueError as e:
        return str(e), None


@functools.lru_cache(maxsize=48)
def _load_texture_cached(path: str, max_side: int):
    try:
        return texlib.load_texture(path, max_side), _sha256(path)
    except ValueError as e:
        return str(e), None


def _sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(1 << 20):
            h.update(block)
    return h.hexdigest()


class Assets:
    """Where shapes and textures come from: built-in procedural ones, or files from folders.
    Unusable files are skipped (another is drawn) and remembered in `skipped` {path: reason};
    `used` maps every file that went into a scene to its SHA-256."""

    MAX_CONSECUTIVE_FAILURES = 25

    def __init__(self, meshes_dir: str | None = None, textures_dir: str | None = None):
        self.meshes_dir = meshes_dir
        self.textures_dir = textures_dir
        self.mesh_files = input_files("meshes", meshes_dir) if meshes_dir else ()
        self.texture_files = input_files("textures", textures_dir) if textures_dir else ()
        self.skipped: dict[str, str] = {}
        self.used: dict[str, str] = {}

    def _from_files(self, rng, files, load, what: str, folder: str):
        tries = min(self.MAX_CONSECUTIVE_FAILURES, 4 * len(files))
        for _ in range(tries):
            path = files[int(rng.integers(len(files)))]
            value, sha = load(path)
            if sha is None:
                self.skipped[path] = value
                continue
            self.used[path] = sha
            return value
        examples = "; ".join(list(self.skipped.values())[:3])
        raise UserError(f"--{what} {folder}: no usable file found in {tries} random tries "
                        f"({examples})")

    def shape(self, rng: np.random.Generator) -> meshlib.Shape:
        if not self.mesh_files:
            return meshlib.procedural_shape(rng)
        return self._from_files(rng, self.mesh_files, _load_shape_cached, "meshes", self.meshes_dir)

    def texture(self, rng: np.random.Generator, size: int, regular: bool = True) -> np.ndarray:
        if not self.texture_files:
            return texlib.procedural_texture(rng, size, regular)
        return self._from_files(rng, self.texture_files,
                                lambda p: _load_texture_cached(p, size), "textures",
                                self.textures_dir)


# ---------------------------------------------------------------------------------------------
# camera


def look_at(centre: np.ndarray, target: np.ndarray, roll: float) -> np.ndarray:
    """World-to-camera pose of a camera at `centre` looking at `target` (OpenCV axes: x right,
    y down, z forward; world +y is "down"), rolled by `roll` radians about its axis."""
    z = target - centre
    z = z / np.linalg.norm(z)
    x = np.cross(np.array([0.0, 1.0, 0.0]), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll), np.sin(roll)
    x, y = c * x + s * y, -s * x + c * y
    R = np.stack([x, y, z])          # rows: camera axes in world coordinates
    pose = np.eye(4)
    pose[:3, :3] = R
    pose[:3, 3] = -R @ centre
    return pose


def trajectory(rng: np.random.Generator, frames: int, baseline: tuple[float, float]) -> list[np.ndarray]:
    """A smooth random path: camera centre p(t) and look-at target q(t) quadratic in t, with a
    slowly changing roll; t = 0 is the middle frame, so the path is centred on the origin."""
    t = np.linspace(-0.5, 0.5, frames)
    d = rng.normal(size=3)
    d[2] *= 0.5                                   # mostly sideways / vertical motion
    vel = d / np.linalg.norm(d) * rng.uniform(*baseline)
    acc = rng.normal(0, 0.3, 3)
    target0 = np.array([rng.normal(0, 0.5), rng.normal(0, 0.3), rng.uniform(4.0, 8.0)])
    target_vel = np.array([rng.normal(0, 1.2), rng.normal(0, 0.6), rng.normal(0, 1.0)])
    roll0, roll_vel = rng.normal(0, np.radians(4)), rng.normal(0, np.radians(4))
    poses = []
    for ti in t:
        p = vel * ti + acc * ti * ti
        q = target0 + target_vel * ti
        poses.append(look_at(p, q, roll0 + roll_vel * ti))
    return poses


# ---------------------------------------------------------------------------------------------
# scene


def _wall_meshes(rng, assets: Assets, cfg: SceneConfig, R: np.ndarray) -> list[TexturedMesh]:
    """The six inner walls of a box around the cameras (rotated by R), one texture each."""
    lo = np.array([-rng.uniform(6, 25), -rng.uniform(4, 14), -rng.uniform(6, 12)])
    hi = np.array([rng.uniform(6, 25), rng.uniform(4, 14), rng.uniform(15, 40)])
    walls = []
    for axis in range(3):
        a1, a2 = [k for k in range(3) if k != axis]
        for bound in (lo, hi):
            corners = np.zeros((4, 3))
            corners[:, axis] = bound[axis]
            corners[:, a1] = [lo[a1], hi[a1], hi[a1], lo[a1]]
            corners[:, a2] = [lo[a2], lo[a2], hi[a2], hi[a2]]
            tex = assets.texture(rng, cfg.texture_sizes()[1], regular=False)
            # metres per texture repeat, from a texel density of 50–170 texels per metre at
            # 960 px width (scaled with the image): large tiles, few visible repeats, which
            # would make feature matching ambiguous
            density = rng.uniform(50, 170) * cfg.size[1] / FT_SIZE[1]
            tile = max(tex.shape[:2]) / density
            uv = np.stack([corners[:, a1], corners[:, a2]], 1) / tile + rng.random(2)
            walls.append(TexturedMesh(corners @ R.T, np.array([[0, 1, 2], [0, 2, 3]]), uv, tex,
                                      name=f"wall{axis}{'+' if bound is hi else '-'}"))
    return walls


def _place(rng, shape: meshlib.Shape, centre: np.ndarray, scale: float, R: np.ndarray,
           tex: np.ndarray, specular: float, name: str) -> TexturedMesh:
    v = (shape.vertices * scale) @ R.T + centre
    # texture repeats scale with the object so that texel size stays in a sensible range
    tiles = max(1.0, min(4.0, scale * 1.5))
    return TexturedMesh(v, shape.faces, shape.uv * tiles, tex, smooth=shape.smooth,
                        specular=specular, shininess=float(rng.uniform(8, 64)), name=name)


def sample_sequence(rng: np.random.Generator, cfg: SceneConfig, assets: Assets) -> Sequence:
    K = cfg.intrinsics()
    h, w = cfg.size
    poses = trajectory(rng, cfg.frames, cfg.baseline)
    centres = np.array([-p[:3, :3].T @ p[:3, 3] for p in poses])
    mid = poses[cfg.frames // 2]
    mid_inv = np.linalg.inv(mid)
    Kinv = np.linalg.inv(K)
    tan_half = 0.5 * w / K[0, 0]

    box_R = _small_rotation(rng, 10)
    meshes = _wall_meshes(rng, assets, cfg, box_R)

    def sample_pose_in_view(depth_range):
        px = np.array([rng.uniform(-0.1, 1.1) * w, rng.uniform(-0.1, 1.1) * h, 1.0])
        z = float(np.exp(rng.uniform(*np.log(depth_range))))
        return (mid_inv @ np.append(z * (Kinv @ px), 1.0))[:3], z

    def clear_of_cameras(centre, radius):
        return bool(np.all(np.linalg.norm(centres - centre, axis=1) > radius + 0.3))

    n_bg = int(rng.integers(cfg.background_objects[0], cfg.background_objects[1] + 1))
    n_fg = int(rng.integers(cfg.objects[0], cfg.objects[1] + 1))
    placed = {True: 0, False: 0}
    for k in range(n_bg + n_fg):
        background = k < n_bg
        shape = assets.shape(rng)
        for _ in range(20):
            if background:
                centre, z = sample_pose_in_view((12.0, 25.0))
                scale = z * tan_half * rng.uniform(0.15, 0.4)
            else:
                centre, z = sample_pose_in_view(cfg.object_depth)
                scale = z * tan_half * rng.uniform(0.08, 0.35)
            if z - scale > 0.5 and clear_of_cameras(centre, scale):
                break
        else:
            continue
        # texture side ~ twice the object's radius on screen (no bigger than needed: time)
        radius_px = K[0, 0] * scale / z
        tex = assets.texture(rng, min(cfg.texture_sizes()[0], pow2(2.0 * radius_px)))
        specular = float(rng.uniform(0.1, 0.5)) if rng.random() < cfg.specular_fraction else 0.0
        meshes.append(_place(rng, shape, centre, scale, meshlib.random_rotation(rng), tex,
                             specular, f"{'bg' if background else 'obj'}{k}:{shape.name}"))
        placed[background] += 1

    # light from the cameras' side (two-sided shading lights whatever faces the camera)
    light = -mid[2, :3] + rng.normal(0, 0.4, 3)
    scene = Scene(meshes, light_direction=tuple(light / np.linalg.norm(light)),
                  ambient=float(rng.uniform(0.3, 0.5)), diffuse=float(rng.uniform(0.6, 0.9)))
    photometric = [Photometric.random(rng, cfg.photometric) for _ in range(cfg.frames)]
    return Sequence(scene, K, poses, photometric,
                    description={"objects": placed[False], "background_objects": placed[True],
                                 "triangles": int(sum(len(m.faces) for m in meshes))})


def _small_rotation(rng, max_deg: float) -> np.ndarray:
    """A rotation by up to `max_deg` degrees about a random axis."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    a = np.radians(rng.uniform(-max_deg, max_deg))
    Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * Kx + (1 - np.cos(a)) * Kx @ Kx
