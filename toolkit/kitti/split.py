"""The KITTI test splits, derived from the Eigen test list and facts about the downloads.

robustmvd (the benchmark's 93 samples): the Eigen test frames of the four drives with odometry
ground truth, keeping a frame when it has annotated depth and its 21-frame window (10 frames
either side, key at index 10) lies inside the drive's odometry range. Without the downloads the
depth availability follows from the rule that the annotated depth skips the first and last 5
frames of a drive (frame counts in data/odometry_drives.json); with them, from the files present.
Samples are ordered by drive, then frame, and named `<drive>/key<f>` for a drive's first sample
and `<drive>_part<n>/key<f>` for its n-th, as in the published list.

eigen_dense: every Eigen test frame with annotated depth (652 with the full download), named
`<drive>/key<f>`. Where odometry covers the drive, the sample has the frames within 10 either
side that lie inside the odometry range (key at its place; near the range's ends the window is
shorter); elsewhere it is a single view with an identity pose (no multi-view geometry known).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from toolkit.errors import UserError
from toolkit.kitti import layout as L

DATA = Path(__file__).parent / "data"
EIGEN_LIST = DATA / "test_files_eigen.txt"
SPLITS = ("robustmvd", "eigen_dense")
HALF_WINDOW = 10


@lru_cache(maxsize=None)
def drive_table() -> dict:
    return json.loads((DATA / "odometry_drives.json").read_text())


def sequence_of(drive: str) -> tuple[str, int, int] | None:
    """(odometry sequence, first frame, last frame) of a raw drive, or None."""
    for seq, e in drive_table()["sequences"].items():
        if e["drive"] == drive:
            return seq, e["first"], e["last"]
    return None


def depth_subset_of(drive: str) -> str:
    return "val" if drive in drive_table()["depth_val_drives"] else "train"


@lru_cache(maxsize=None)
def eigen_test_frames() -> tuple[tuple[str, int], ...]:
    """(drive, frame) of every line of the Eigen test list, in list order."""
    out = []
    for n, line in enumerate(EIGEN_LIST.read_text().splitlines(), 1):
        if not line.strip():
            continue
        parts = line.split()[0].split("/")
        # <date>/<drive>_sync/image_02/data/<frame>.png
        if len(parts) != 5 or not parts[1].endswith("_sync") or parts[2] != "image_02":
            raise ValueError(f"{EIGEN_LIST}: line {n}: unexpected entry {line!r}")
        out.append((parts[1][:-len("_sync")], int(parts[4].split(".")[0])))
    return tuple(out)


@dataclass(frozen=True)
class KittiSample:
    name: str
    drive: str
    frames: tuple[int, ...]     # raw frame numbers of the views, in order
    keyview_idx: int
    depth_subset: str           # "train" | "val": where the key's annotated depth lives
    sequence: str | None        # odometry sequence giving the poses; None = single view, no poses

    @property
    def key_frame(self) -> int:
        return self.frames[self.keyview_idx]

    def to_split_dict(self) -> dict:
        """The published list's fields (toolkit.splits.samples('kitti') format)."""
        return {
            "name": self.name,
            "base": "",
            "views": [L.image_name(self.drive, f) for f in self.frames],
            "keyview_idx": self.keyview_idx,
            "depth": (f"depth_completion_prediction/{self.depth_subset}/{self.drive}_sync/"
                      f"proj_depth/groundtruth/image_02/{self.key_frame:010d}.png"),
        }


class _Availability:
    """Which frames have annotated depth: by the 5-frame rule from the drive's frame count
    (table, else raw images on disk), or, with `on_disk`, by the files present."""

    def __init__(self, layout: L.KittiLayout | None, on_disk: bool):
        self.layout = layout
        self.on_disk = on_disk and layout is not None
        self.margin = int(drive_table()["gt_margin"])

    def frame_count(self, drive: str) -> int | None:
        n = drive_table()["raw_frame_counts"].get(drive)
        if n is None and self.layout is not None:
            n = self.layout.num_raw_frames(drive)
        return n

    def subset(self, drive: str) -> str:
        if self.layout is not None:
            found = self.layout.find_gt_subset(drive)
            if found:
                return found
        return depth_subset_of(drive)

    def has_gt(self, drive: str, frame: int) -> bool:
        if self.on_disk:
            return self.layout.gt(drive, frame, self.subset(drive)).is_file()
        n = self.frame_count(drive)
        if n is None:  # unknown drive length: only the start rule can be applied
            return frame >= self.margin
        return self.margin <= frame <= n - 1 - self.margin


def robustmvd_samples(layout: L.KittiLayout | None = None, *, gt_on_disk: bool = False
                      ) -> list[KittiSample]:
    avail = _Availability(layout, gt_on_disk)
    by_drive: dict[str, set[int]] = {}
    for drive, frame in eigen_test_frames():
        if sequence_of(drive) is not None:
            by_drive.setdefault(drive, set()).add(frame)
    out = []
    for drive in sorted(by_drive):
        seq, first, last = sequence_of(drive)
        kept = [f for f in sorted(by_drive[drive])
                if first <= f - HALF_WINDOW and f + HALF_WINDOW <= last and avail.has_gt(drive, f)]
        subset = avail.subset(drive)
        for i, f in enumerate(kept):
            name = f"{drive}/key{f}" if i == 0 else f"{drive}_part{i + 1}/key{f}"
            out.append(KittiSample(name, drive, tuple(range(f - HALF_WINDOW, f + HALF_WINDOW + 1)),
                                   HALF_WINDOW, subset, seq))
    return out


def eigen_dense_samples(layout: L.KittiLayout | None = None, *, gt_on_disk: bool = False
                        ) -> list[KittiSample]:
    avail = _Availability(layout, gt_on_disk)
    out = []
    for drive, f in sorted(set(eigen_test_frames())):
        if not avail.has_gt(drive, f):
            continue
        odo = sequence_of(drive)
        if odo is None:
            out.append(KittiSample(f"{drive}/key{f}", drive, (f,), 0, avail.subset(drive), None))
            continue
        seq, first, last = odo
        n = avail.frame_count(drive)
        lo = max(f - HALF_WINDOW, first)
        hi = min(f + HALF_WINDOW, last, n - 1 if n is not None else last)
        if not lo <= f <= hi:  # an Eigen frame outside the odometry range: no poses
            out.append(KittiSample(f"{drive}/key{f}", drive, (f,), 0, avail.subset(drive), None))
            continue
        out.append(KittiSample(f"{drive}/key{f}", drive, tuple(range(lo, hi + 1)), f - lo,
                               avail.subset(drive), seq))
    return out


def samples(split: str, layout: L.KittiLayout | None = None, *, gt_on_disk: bool = False
            ) -> list[KittiSample]:
    if split == "robustmvd":
        return robustmvd_samples(layout, gt_on_disk=gt_on_disk)
    if split == "eigen_dense":
        return eigen_dense_samples(layout, gt_on_disk=gt_on_disk)
    raise UserError(f"unknown KITTI split {split!r}; known: {', '.join(SPLITS)}")


def regenerate(raw_dir: Path | None, split: str = "robustmvd") -> list[dict]:
    """The split's sample list in the published format (name, base, views, keyview_idx,
    depth). raw_dir None: from the project's lists alone; otherwise the annotated depth present
    under raw_dir (see KittiLayout.from_root) decides which key frames have ground truth."""
    if raw_dir is None:
        chosen = samples(split)
    else:
        raw_dir = Path(raw_dir)
        if not raw_dir.is_dir():
            raise UserError(f"{raw_dir}: KITTI folder not found")
        lay = L.KittiLayout.from_root(raw_dir)
        if not lay.depth.is_dir():
            raise UserError(f"{lay.depth}: annotated depth folder not found (unzip "
                            "data_depth_annotated.zip there; see docs/kitti.md)")
        chosen = samples(split, lay, gt_on_disk=True)
    return [s.to_split_dict() for s in chosen]
