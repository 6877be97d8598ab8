"""Small synthetic packs for the eval tests: a box in front of a wall and a floor, ray cast with
Embree (toolkit.raycast), so the GT depth is exact. Written with toolkit.pack.PackWriter."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from toolkit.pack import PackWriter
from toolkit.raycast import MeshScene, render_depth


def _quad(c, u, v):
    c, u, v = map(np.asarray, (c, u, v))
    verts = np.array([c - u - v, c + u - v, c + u + v, c - u + v], float)
    return verts, np.array([[0, 1, 2], [0, 2, 3]])


def _box(center, half):
    import trimesh
    b = trimesh.creation.box(extents=2 * np.asarray(half, float))
    return np.asarray(b.vertices) + np.asarray(center, float), np.asarray(b.faces)


def scene() -> MeshScene:
    parts = [_quad([0, 0, 12], [20, 0, 0], [0, 20, 0]),          # wall, 12 m ahead
             _quad([0, 1.5, 6], [20, 0, 0], [0, 0, 8]),           # floor, 1.5 m below
             _box([0.3, 0.2, 5.0], [0.8, 0.8, 0.8])]
    verts, faces, off = [], [], 0
    for v, f in parts:
        verts.append(v)
        faces.append(f + off)
        off += len(v)
    return MeshScene(np.concatenate(verts), np.concatenate(faces))


def make_pack(path: Path, *, dataset: str = "synthetic", n_samples: int = 3, n_views: int = 4,
              keyview_idx: int = 1, size=(48, 64), seed: int = 0, holes: bool = True,
              depth_range=None) -> Path:
    """A pack of n_samples samples, each with n_views views on a line (x spacing 0.2 m)."""
    h, w = size
    K = np.array([[0.9 * w, 0, (w - 1) / 2], [0, 0.9 * w, (h - 1) / 2], [0, 0, 1.0]])
    sc = scene()
    rng = np.random.default_rng(seed)
    with PackWriter(path, dataset=dataset, split="test", builder="tests", builder_version="1") as pw:
        for s in range(n_samples):
            ids = []
            for v in range(n_views):
                pose = np.eye(4)
                pose[:3, 3] = [-(0.2 * v + 0.05 * s), 0.0, 0.0]    # camera at x = 0.2 v
                vid = f"s{s}v{v}"
                img = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
                pw.add_view(vid, K=K, pose=pose, image=img, source_id=vid)
                ids.append(vid)
                if v == keyview_idx:
                    depth = render_depth(sc, K, pose, size)
            if holes:
                depth[:4, :8] = 0                                   # some invalid GT
            pw.add_sample(f"sample{s}", ids, keyview_idx, depth, depth_range=depth_range)
    return path


# ---------------------------------------------------------------------------------------------
# test models (they follow the eval.models interface; loadable as "_eval_helpers:create_...")

SPACING = 0.2


def source_indices(sample: dict) -> list[int]:
    """Sample-view indices of the sources, recovered from the keyview-relative poses (the
    helper packs put view v at x = 0.2 v)."""
    k = sample["keyview_idx"]
    out = []
    for i, T in enumerate(sample["poses"]):
        if i != k:
            out.append(int(round(T[0, 3] / SPACING)) * -1)   # offset relative to the keyview
    return out


class PenaltyModel:
    """GT × (1 + mean penalty of the source views given), penalties by offset from the keyview."""
    name = "penalty"
    inputs = {"images", "intrinsics", "poses"}
    input_size = "native"
    needs_ground_truth = True

    def __init__(self, penalties: dict[int, float]):
        self.penalties = penalties
        self.calls = []

    def __call__(self, sample):
        offs = source_indices(sample)
        self.calls.append(tuple(sorted(offs)))
        p = float(np.mean([self.penalties[o] for o in offs]))
        return {"depth": (sample["gt_depth"] * (1 + p)).astype(np.float32)}


class FailingModel:
    """Fails in a different way per sample name; sample0 works."""
    name = "failing"
    inputs = {"images"}
    input_size = None

    def __call__(self, sample):
        h, w = sample["images"][sample["keyview_idx"]].shape[:2]
        kind = sample["name"]
        if kind == "sample1":
            raise RuntimeError("boom")
        if kind == "sample2":
            return {"depth": np.full((h, w), np.nan, np.float32)}
        if kind == "sample3":
            return {"depth": np.ones((h, 3 * w), np.float32)}
        if kind == "sample4":
            return None
        return {"depth": np.full((h, w), 5.0, np.float32)}


def create_failing():
    return FailingModel()


class RecordingModel:
    """Constant 5 m; records what it was given."""
    name = "recorder"
    input_size = None

    def __init__(self, inputs=("images", "intrinsics", "poses", "depth_range")):
        self.inputs = set(inputs)
        self.seen = []

    def __call__(self, sample):
        self.seen.append(sample)
        h, w = sample["images"][sample["keyview_idx"]].shape[:2]
        return {"depth": np.full((h, w), 5.0, np.float32)}


class _BadSize(RecordingModel):
    input_size = (10,)


def bad_model_factory():
    return _BadSize()
