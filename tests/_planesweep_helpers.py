"""Test scenes for the plane-sweep model: textured boxes and planes at 2-10 m rendered with
toolkit.render, and the real HoloLens fixture frames from ../shared as eval-interface samples."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from toolkit.render import Photometric, Scene, TexturedMesh, render_view

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
HOLOLENS = SHARED / "fixtures" / "hololens"


def noise_texture(rng: np.random.Generator, side: int = 512) -> np.ndarray:
    """Rich multi-scale colour noise (octaves of bicubically upsampled random grids)."""
    acc = np.zeros((side, side, 3), np.float32)
    for cells, weight in ((4, 1.0), (16, 0.8), (64, 0.6), (256, 0.4)):
        grid = rng.random((cells, cells, 3)).astype(np.float32)
        acc += weight * cv2.resize(grid, (side, side), interpolation=cv2.INTER_CUBIC)
    acc -= acc.min()
    acc /= acc.max()
    return (40 + 200 * acc).astype(np.uint8)


def quad(corners: np.ndarray, texture: np.ndarray, repeat: float, name: str) -> TexturedMesh:
    """A planar quad through 4 corners (in order around the edge)."""
    uv = np.array([[0, 0], [repeat, 0], [repeat, repeat], [0, repeat]], np.float64)
    return TexturedMesh(np.asarray(corners, np.float64), np.array([[0, 1, 2], [0, 2, 3]]), uv,
                        texture, name=name)


def box(centre, half, texture: np.ndarray, name: str) -> TexturedMesh:
    """An axis-aligned box, 12 triangles with their own texture coordinates per face."""
    c = np.asarray(centre, np.float64)
    h = np.asarray(half, np.float64)
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float64)
    verts = c + signs * h
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces, uv = [], []
    corner_uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float64)
    for a, b, cc, d in quads:
        faces += [[a, b, cc], [a, cc, d]]
        uv += [corner_uv[[0, 1, 2]], corner_uv[[0, 2, 3]]]
    return TexturedMesh(verts, np.array(faces), np.array(uv), texture, name=name)


def textured_scene(seed: int = 0) -> Scene:
    """Back wall at 10 m, a slanted plane at 5-7 m, boxes at about 2.5 m and 4 m."""
    rng = np.random.default_rng(seed)
    tex = [noise_texture(rng) for _ in range(4)]
    meshes = [
        quad([[-12, -8, 10], [12, -8, 10], [12, 8, 10], [-12, 8, 10]], tex[0], 6, "wall"),
        quad([[-3.5, -2.0, 5.0], [0.5, -2.0, 7.0], [0.5, 1.5, 7.0], [-3.5, 1.5, 5.0]], tex[1], 2,
             "slanted"),
        box([1.6, 0.3, 4.0], [0.8, 0.8, 0.8], tex[2], "box_far"),
        box([-0.6, 0.5, 2.6], [0.35, 0.35, 0.35], tex[3], "box_near"),
    ]
    return Scene(meshes, light_direction=(0.3, -0.6, -1.0), ambient=0.45, diffuse=0.6)


def look_pose(position) -> np.ndarray:
    """World-to-camera pose of a camera at `position` looking along +z (y down)."""
    T = np.eye(4)
    T[:3, 3] = -np.asarray(position, np.float64)
    return T


def rendered_sample(size=(240, 320), num_views: int = 5, baseline: float = 0.8, seed: int = 0,
                    photometric: float = 0.5, supersample: int = 2) -> dict:
    """An eval-interface sample: `num_views` views on a lateral line (total span `baseline`
    metres, keyview in the middle), keyview-relative poses, GT depth of the keyview."""
    h, w = size
    f = 0.9 * w
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]])
    scene = textured_scene(seed)
    rng = np.random.default_rng(seed + 100)
    xs = np.linspace(-baseline / 2, baseline / 2, num_views)
    key = num_views // 2
    images, poses, depth = [], [], None
    for i, x in enumerate(xs):
        pos = (x, 0.05 * np.sin(3.0 * i), 0.03 * i)
        pose = look_pose(pos)
        img, d = render_view(scene, K, pose, size, supersample=supersample,
                             photometric=Photometric.random(rng, photometric))
        images.append(img)
        poses.append(pose)
        if i == key:
            depth = d
    rel = [p @ np.linalg.inv(poses[key]) for p in poses]
    return {"images": images, "intrinsics": [K.copy() for _ in images], "poses": rel,
            "keyview_idx": key, "depth_range": None, "depth": depth}


def hololens_sample(key: int = 20, offsets=(-6, -3, 3, 6)) -> dict:
    """The real HoloLens frames: keyframe `key` with sources at the given frame offsets.
    poses.txt is camera-to-world (inverted here), depth uint16 millimetres."""
    names = sorted(p.name for p in (HOLOLENS / "images").glob("*.png"))
    cam_to_world = np.loadtxt(HOLOLENS / "poses.txt").reshape(-1, 4, 4)
    K = np.loadtxt(HOLOLENS / "K.txt")
    ids = [key] + [key + o for o in offsets]
    world_to_cam = [np.linalg.inv(cam_to_world[i]) for i in ids]
    images = [cv2.cvtColor(cv2.imread(str(HOLOLENS / "images" / names[i])), cv2.COLOR_BGR2RGB)
              for i in ids]
    depth = cv2.imread(str(HOLOLENS / "depth" / names[key]), cv2.IMREAD_UNCHANGED)
    depth = depth.astype(np.float32) / 1000.0
    rel = [p @ np.linalg.inv(world_to_cam[0]) for p in world_to_cam]
    return {"images": images, "intrinsics": [K.copy() for _ in ids], "poses": rel,
            "keyview_idx": 0, "depth_range": None, "depth": depth}


def absrel(pred: np.ndarray, gt: np.ndarray) -> float:
    """Mean |pred - gt| / gt over valid GT pixels, pred upsampled nearest to the GT size."""
    if pred.shape != gt.shape:
        pred = cv2.resize(pred, (gt.shape[1], gt.shape[0]), interpolation=cv2.INTER_NEAREST)
    m = gt > 0
    return float(np.mean(np.abs(pred[m] - gt[m]) / gt[m]))


def upsample(x: np.ndarray, shape) -> np.ndarray:
    return cv2.resize(x, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)
