"""Shared helpers for the foundation tests (pack, rgbd, CLI)."""
from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
HOLOLENS = SHARED / "fixtures" / "hololens"
DEMO = ROOT / "toolkit" / "rgbd" / "demo_data"


def textured_image(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Photo-like uint8 RGB: smooth noise plus a few edges."""
    base = rng.random((h // 8 + 1, w // 8 + 1, 3)).astype(np.float32)
    img = cv2.resize(base, (w, h), interpolation=cv2.INTER_CUBIC)
    img[h // 3:, : w // 2] += 0.3
    img += rng.normal(0, 0.02, img.shape).astype(np.float32)
    return np.clip(img * 200, 0, 255).astype(np.uint8)


def random_pose(rng: np.random.Generator) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    T = np.eye(4)
    T[:3, :3] = q
    T[:3, 3] = rng.normal(size=3)
    return T


def write_source_files(folder: Path, rng: np.random.Generator, n: int = 3, size=(48, 64)):
    """PNG and JPEG files on disk (what a dataset ships), alternating formats."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n):
        img = textured_image(rng, *size)
        p = folder / (f"src{i}.png" if i % 2 == 0 else f"src{i}.jpg")
        cv2.imwrite(str(p), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        paths.append(p)
    return paths


def make_pack(path: Path, seed: int = 0, *, n_views: int = 5, n_samples: int = 3,
              size=(48, 64), source_dir: Path | None = None, view_depth: bool = True) -> dict:
    """A small pack with raw and encoded views; returns everything that went in."""
    from toolkit.pack import PackWriter

    rng = np.random.default_rng(seed)
    h, w = size
    src = write_source_files(source_dir or path.parent / f"src{seed}", rng, 2, size)
    truth = {"views": {}, "samples": []}
    with PackWriter(path, dataset="synthetic", split="test", builder="unit-test",
                    builder_version="0", builder_params={"seed": seed},
                    split_digest="abc", source_checksums={"x": "0" * 64}) as wr:
        for v in range(n_views):
            K = np.array([[50.0 + v, 0, w / 2], [0, 51.0, h / 2], [0, 0, 1]])
            pose = random_pose(rng)
            depth = (rng.random(size) * 10).astype(np.float32) if view_depth else None
            if v < len(src):
                wr.add_view(f"v{v}", K=K, pose=pose, encoded=src[v].read_bytes(),
                            source_id=src[v].name, depth=depth)
                img = cv2.cvtColor(cv2.imread(str(src[v])), cv2.COLOR_BGR2RGB)
            else:
                img = textured_image(rng, h, w)
                wr.add_view(f"v{v}", K=K, pose=pose, image=img, source_id=f"gen{v}", depth=depth)
            truth["views"][f"v{v}"] = dict(K=K, pose=pose, image=img, depth=depth)
        for s in range(n_samples):
            ids = [f"v{(s + j) % n_views}" for j in range(3)]
            depth = (rng.random(size) * 5).astype(np.float32)
            depth[rng.random(size) < 0.2] = 0
            dr = (0.5, 6.0) if s % 2 == 0 else None
            extras = {"mask": (depth > 0).astype(np.uint8)}
            wr.add_sample(f"s{s}", ids, 1, depth, depth_range=dr, extras=extras)
            truth["samples"].append(dict(name=f"s{s}", views=ids, keyview_idx=1, depth=depth,
                                         depth_range=dr, extras=extras))
    truth["digest"] = wr.content_digest
    return truth


def copy_demo(dst: Path) -> Path:
    shutil.copytree(DEMO, dst)
    return dst


def run_cli(*args: str, cwd: Path = ROOT, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "toolkit", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


HEAVY_MODULES = {"torch", "pycolmap", "open3d", "pyvista", "trimesh", "embreex", "matplotlib", "dask"}


def heavy_modules_loaded_by(statement: str, heavy: set[str] = HEAVY_MODULES) -> list[str]:
    """Which of `heavy` a fresh interpreter has imported after running `statement`."""
    code = (f"import sys; {statement}; heavy = {sorted(heavy)!r}; "
            "print(sorted(set(heavy) & {m.split('.')[0] for m in sys.modules}))")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    return ast.literal_eval(r.stdout.strip())
