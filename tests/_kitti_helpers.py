"""Generated KITTI-layout trees for the KITTI tests: raw_data/ (image_02 PNGs + calibration),
data_depth_annotated/{train,val}/ (16-bit depth PNGs) and data_odometry_poses/dataset/poses/."""
from __future__ import annotations

import gzip
import shutil
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from toolkit.kitti import layout as L
from toolkit.kitti.depth_png import encode_depth_png
from toolkit.kitti.split import depth_subset_of

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "kitti"
SHARED = ROOT.parent / "shared"
REAL_POSES_00 = DATA / "odometry_poses_00.txt.gz"
SIZES = {"2011_09_30": (370, 1226), "2011_10_03": (376, 1241)}  # S_rect_02 of the fixtures


@lru_cache(maxsize=4)
def _grid(size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    return np.mgrid[0:size[0], 0:size[1]]


def make_image(frame: int, size: tuple[int, int]) -> np.ndarray:
    """A smooth H×W×3 uint8 image that differs per frame (BGR, as cv2 writes it)."""
    yy, xx = _grid(tuple(size))
    img = np.stack([(xx + 3 * frame) % 256, (yy + 5 * frame) % 256,
                    np.full_like(xx, (7 * frame) % 256)], axis=-1)
    return img.astype(np.uint8)


def make_depth(frame: int, size: tuple[int, int]) -> np.ndarray:
    """Sparse depth in metres (multiples of 1/256 m, so the PNG stores it exactly); 0 = invalid."""
    yy, xx = _grid(tuple(size))
    d = 5.0 + frame % 50 + np.round(xx / 10.0) / 256.0
    d[(xx + yy) % 7 != 0] = 0.0
    return d


def synthetic_poses(n: int) -> np.ndarray:
    """(n, 4, 4) cam0-to-world: driving forward 0.8 m per frame with a slow left turn."""
    out = np.zeros((n, 4, 4))
    for i in range(n):
        a = 0.004 * i
        R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        out[i, :3, :3] = R
        out[i, :3, 3] = [2.0 * (1 - np.cos(a)), 0.01 * np.sin(0.3 * i), 0.8 * i]
        out[i, 3, 3] = 1
    return out


def write_poses(path: Path, poses: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(" ".join(f"{v:.9e}" for v in p[:3].reshape(-1)) + "\n" for p in poses))
    return path


def write_calib(root: Path, date: str) -> Path:
    dst = root / "raw_data" / date / "calib_cam_to_cam.txt"
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(DATA / date / "calib_cam_to_cam.txt", dst)
    return dst


def write_frames(root: Path, drive: str, frames, gt_frames=(), size=None) -> None:
    size = size or SIZES[L.drive_date(drive)]
    for f in frames:
        p = root / L.image_name(drive, f)
        p.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(p), make_image(f, size), [cv2.IMWRITE_PNG_COMPRESSION, 1])
    subset = depth_subset_of(drive)
    for f in gt_frames:
        p = root / L.gt_name(drive, f, subset)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(encode_depth_png(make_depth(f, size)))


def poses_dir(root: Path) -> Path:
    return root / "data_odometry_poses" / "dataset" / "poses"


def make_tree(root: Path) -> Path:
    """Two drives, the first two robustmvd samples of each:
    2011_09_30_drive_0016 (keys 11, 22: frames 1-32, synthetic poses 04.txt) and
    2011_10_03_drive_0027 (keys 181, 362: the real calibration values and poses 00.txt)."""
    write_calib(root, "2011_09_30")
    write_calib(root, "2011_10_03")
    write_frames(root, "2011_09_30_drive_0016", range(1, 33), gt_frames=(11, 22))
    write_frames(root, "2011_10_03_drive_0027", list(range(171, 192)) + list(range(352, 373)),
                 gt_frames=(181, 362))
    write_poses(poses_dir(root) / "04.txt", synthetic_poses(271))
    with gzip.open(REAL_POSES_00, "rb") as src, open(poses_dir(root) / "00.txt", "wb") as dst:
        shutil.copyfileobj(src, dst)
    return root
