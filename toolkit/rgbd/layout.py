"""Find the frames of a posed RGB-D folder and read their poses and intrinsics.

Two layouts are accepted (see docs/packs.md, "rgbd builder"):

- ScanNet-export-like: ``color/`` (or ``images/``) with ``<i>.jpg|png``, ``depth/<i>.png``,
  ``pose/<i>.txt`` (4x4 camera-to-world per frame), and intrinsics in ``K.txt``,
  ``intrinsic.txt`` or ``intrinsic/intrinsic_color.txt`` (3x3, or ScanNet's 4x4 whose top-left
  3x3 is K).
- One-file variant (the hololens fixture): ``images/*.png``, ``depth/*.png``, ``poses.txt``
  with one flattened 4x4 camera-to-world matrix per line in sorted file order, ``K.txt`` (3x3).

Depth files are matched to images by file stem: ``.png`` (uint16, divided by the depth scale),
``.npy`` (float metres, or uint16 divided by the depth scale) or ``.pfm`` (float metres).
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolkit.errors import UserError

IMAGE_DIRS = ("color", "images", "rgb")
IMAGE_EXTS = (".jpg", ".jpeg", ".png")
DEPTH_EXTS = (".png", ".npy", ".pfm")
K_FILES = ("K.txt", "intrinsic.txt", "intrinsics.txt", "intrinsic/intrinsic_color.txt")


@dataclass(frozen=True)
class Frame:
    index: int          # position in the sorted sequence
    stem: str           # file stem, used as view id
    image: Path
    depth: Path
    cam_to_world: np.ndarray   # 4x4; may be non-finite (ScanNet marks lost tracking with -inf)
    pose_source: str    # "poses.txt:LINE" or "pose/<i>.txt", for messages


@dataclass(frozen=True)
class Sequence:
    root: Path
    frames: list[Frame]
    K: np.ndarray
    K_file: Path
    pose_files: list[Path]   # raw files holding poses (one, or one per frame)


def _natural_key(p: Path):
    """Sort 2.jpg before 10.jpg (ScanNet exports) and 00003.png lexically (same thing)."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.stem)] + [p.suffix]


def _read_matrix(path: Path, what: str) -> np.ndarray:
    try:
        rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
        m = np.array([[float(x) for x in r] for r in rows], dtype=np.float64)
    except (ValueError, OSError) as e:
        raise UserError(f"{path}: cannot read the {what} as a matrix of numbers: {e}") from None
    if m.ndim != 2:
        raise UserError(f"{path}: {what} rows have different lengths; expected a matrix")
    return m


def read_intrinsics(path: Path) -> np.ndarray:
    m = _read_matrix(path, "intrinsics")
    if m.shape == (4, 4):
        m = m[:3, :3]   # ScanNet's intrinsic_color.txt
    if m.shape != (3, 3):
        raise UserError(f"{path}: intrinsics must be a 3x3 matrix (or ScanNet's 4x4), "
                        f"got shape {m.shape[0]}x{m.shape[1]}")
    if not np.isfinite(m).all() or m[0, 0] <= 0 or m[1, 1] <= 0 or m[2, 2] != 1 or m[2, 0] or m[2, 1]:
        raise UserError(f"{path}: not a pinhole intrinsics matrix [[fx,s,cx],[0,fy,cy],[0,0,1]]")
    return m


def _check_pose(m: np.ndarray, where: str) -> np.ndarray:
    if m.shape != (4, 4):
        raise UserError(f"{where}: a pose must be a 4x4 matrix, got {m.size} values")
    if np.isfinite(m).all():
        if not np.allclose(m[3], [0, 0, 0, 1], atol=1e-6):
            raise UserError(f"{where}: last pose row must be 0 0 0 1, got {m[3].tolist()}")
        R = m[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-3) or np.linalg.det(R) < 0:
            raise UserError(f"{where}: the pose's 3x3 block is not a rotation")
    return m


def read_pose_lines(path: Path) -> list[np.ndarray]:
    out = []
    for n, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        where = f"{path}:{n}"
        try:
            vals = np.array([float(x) for x in line.replace(",", " ").split()], dtype=np.float64)
        except ValueError:
            raise UserError(f"{where}: malformed pose line (expected 16 numbers): {line[:60]!r}") from None
        if vals.size != 16:
            raise UserError(f"{where}: malformed pose line: {vals.size} numbers, expected 16 "
                            "(a flattened 4x4 camera-to-world matrix)")
        out.append(_check_pose(vals.reshape(4, 4), where))
    return out


def _find_k(root: Path) -> Path:
    for name in K_FILES:
        if (root / name).is_file():
            return root / name
    raise UserError(f"{root}: no intrinsics file (looked for {', '.join(K_FILES)})")


def _find_depth(depth_dir: Path, stem: str) -> Path | None:
    for ext in DEPTH_EXTS:
        p = depth_dir / f"{stem}{ext}"
        if p.is_file():
            return p
    return None


def scan(root: str | Path) -> Sequence:
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"{root}: --raw is not a folder")
    image_dir = next((root / d for d in IMAGE_DIRS if (root / d).is_dir()), None)
    if image_dir is None:
        raise UserError(f"{root}: no image folder (expected one of {', '.join(IMAGE_DIRS)}/)")
    images = sorted((p for p in image_dir.iterdir() if p.suffix.lower() in IMAGE_EXTS),
                    key=_natural_key)
    if not images:
        raise UserError(f"{image_dir}: no .jpg/.png images")
    depth_dir = root / "depth"
    if not depth_dir.is_dir():
        raise UserError(f"{root}: no depth/ folder")
    depths = []
    for img in images:
        d = _find_depth(depth_dir, img.stem)
        if d is None:
            raise UserError(f"{depth_dir / (img.stem + '.png')}: missing depth for frame {img.name} "
                            f"(expected depth/{img.stem} with one of {', '.join(DEPTH_EXTS)})")
        depths.append(d)

    if (root / "poses.txt").is_file():
        pose_file = root / "poses.txt"
        poses = read_pose_lines(pose_file)
        if len(poses) != len(images):
            raise UserError(f"{pose_file}: {len(poses)} pose lines but {len(images)} images in "
                            f"{image_dir.name}/ (one line per image, in sorted file order)")
        sources = [f"{pose_file.name}:{i + 1}" for i in range(len(images))]
        pose_files = [pose_file]
    elif (root / "pose").is_dir():
        poses, sources, pose_files = [], [], []
        for img in images:
            p = root / "pose" / f"{img.stem}.txt"
            if not p.is_file():
                raise UserError(f"{p}: missing pose for frame {img.name}")
            poses.append(_check_pose(_read_matrix(p, "pose"), str(p)))
            sources.append(f"pose/{p.name}")
            pose_files.append(p)
    else:
        raise UserError(f"{root}: no poses (expected poses.txt or a pose/ folder)")

    k_file = _find_k(root)
    frames = [Frame(i, img.stem, img, d, pose, src)
              for i, (img, d, pose, src) in enumerate(zip(images, depths, poses, sources))]
    return Sequence(root, frames, read_intrinsics(k_file), k_file, pose_files)


def read_depth(path: Path, depth_scale: float) -> np.ndarray:
    """Depth file -> float32 metres, 0 = invalid (also for NaN, inf, negative values)."""
    import cv2

    if path.suffix == ".npy":
        try:
            d = np.load(path)
        except (OSError, ValueError) as e:
            raise UserError(f"{path}: unreadable .npy depth: {e}") from None
    else:
        d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if d is None:
            raise UserError(f"{path}: unreadable depth image")
    if d.ndim != 2:
        raise UserError(f"{path}: depth must be a single-channel image, got shape {d.shape}")
    if d.dtype == np.uint16:
        out = d.astype(np.float32) / np.float32(depth_scale)
    elif np.issubdtype(d.dtype, np.floating):
        out = d.astype(np.float32)
        out[~np.isfinite(out) | (out < 0)] = 0
    else:
        raise UserError(f"{path}: depth must be uint16 (scaled by --depth-scale) or float metres, "
                        f"got {d.dtype}")
    return out
