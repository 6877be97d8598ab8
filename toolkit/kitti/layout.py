"""Where the KITTI downloads live (see docs/kitti.md), with each part's folder configurable.

Three parts, each the folder an official archive was unzipped into:
- raw data: `<date>/<drive>_sync/image_02/data/%010d.png` and `<date>/calib_cam_to_cam.txt`
  (the per-drive *_sync.zip and per-date *_calib.zip archives);
- annotated depth (data_depth_annotated.zip): `{train,val}/<drive>_sync/proj_depth/groundtruth/
  image_02/%010d.png`;
- odometry poses (data_odometry_poses.zip): `XX.txt`.

Files are named in packs (source ids, checksums) by their canonical names `raw_data/...`,
`data_depth_annotated/...` and `poses/XX.txt`, whatever folder the user keeps them in, so the
pack digest does not depend on local paths.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

DEPTH_SUBSETS = ("train", "val")


def drive_date(drive: str) -> str:
    """'2011_09_30_drive_0016' -> '2011_09_30'."""
    return drive[:10]


def image_name(drive: str, frame: int) -> str:
    return f"raw_data/{drive_date(drive)}/{drive}_sync/image_02/data/{frame:010d}.png"


def calib_name(drive: str) -> str:
    return f"raw_data/{drive_date(drive)}/calib_cam_to_cam.txt"


def gt_name(drive: str, frame: int, subset: str) -> str:
    return f"data_depth_annotated/{subset}/{drive}_sync/proj_depth/groundtruth/image_02/{frame:010d}.png"


def poses_name(sequence: str) -> str:
    return f"poses/{sequence}.txt"


def _first_dir(candidates: list[Path], looks_right) -> Path:
    for c in candidates:
        if c.is_dir() and looks_right(c):
            return c
    return candidates[0]


@dataclass(frozen=True)
class KittiLayout:
    raw_data: Path
    depth: Path
    poses: Path

    @classmethod
    def from_root(cls, root: str | Path | None, *, raw_data: str | Path | None = None,
                  depth: str | Path | None = None, poses: str | Path | None = None) -> "KittiLayout":
        """Folders under `root` (ROOT/raw_data, ROOT/data_depth_annotated,
        ROOT/data_odometry_poses/dataset/poses, or a few common variants), unless given."""
        root = Path(root) if root is not None else Path(".")
        if raw_data is None:
            raw_data = _first_dir([root / "raw_data", root],
                                  lambda d: any(p.name[:2] == "20" for p in d.iterdir()))
        if depth is None:
            depth = _first_dir([root / "data_depth_annotated", root / "depth_completion_prediction",
                                root], lambda d: any((d / s).is_dir() for s in DEPTH_SUBSETS))
        if poses is None:
            poses = _first_dir([root / "data_odometry_poses" / "dataset" / "poses",
                                root / "data_odometry_poses" / "poses", root / "dataset" / "poses",
                                root / "poses"], lambda d: True)
        return cls(Path(raw_data), Path(depth), Path(poses))

    # local paths -------------------------------------------------------------------------------
    def drive_dir(self, drive: str) -> Path:
        return self.raw_data / drive_date(drive) / f"{drive}_sync"

    def image(self, drive: str, frame: int) -> Path:
        return self.drive_dir(drive) / "image_02" / "data" / f"{frame:010d}.png"

    def calib(self, drive: str) -> Path:
        return self.raw_data / drive_date(drive) / "calib_cam_to_cam.txt"

    def gt(self, drive: str, frame: int, subset: str) -> Path:
        return (self.depth / subset / f"{drive}_sync" / "proj_depth" / "groundtruth" / "image_02"
                / f"{frame:010d}.png")

    def gt_drive_dir(self, drive: str, subset: str) -> Path:
        return self.depth / subset / f"{drive}_sync"

    def find_gt_subset(self, drive: str) -> str | None:
        """'train' or 'val': the subset whose folder holds this drive's annotated depth."""
        for s in DEPTH_SUBSETS:
            if self.gt_drive_dir(drive, s).is_dir():
                return s
        return None

    def poses_file(self, sequence: str) -> Path:
        return self.poses / f"{sequence}.txt"

    def num_raw_frames(self, drive: str) -> int | None:
        """1 + the highest image_02 frame number on disk (None if the drive folder is missing
        or empty)."""
        d = self.drive_dir(drive) / "image_02" / "data"
        if not d.is_dir():
            return None
        numbers = [int(p.stem) for p in d.iterdir() if p.suffix == ".png" and p.stem.isdigit()]
        return max(numbers) + 1 if numbers else None
