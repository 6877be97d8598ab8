"""KITTI split regeneration: the published 93 samples from the Eigen list and the rules (from
the lists alone, and from the annotated depth present on disk); the Eigen dense split."""
from __future__ import annotations

import pytest

from _kitti_helpers import SHARED
from toolkit import splits
from toolkit.kitti import layout as L
from toolkit.kitti.split import EIGEN_LIST, eigen_test_frames, regenerate, samples

FIELDS = ("name", "base", "views", "keyview_idx", "depth")


def published(prefix: str = "") -> list[dict]:
    return [{k: s[k] for k in FIELDS} for s in splits.samples("kitti") if s["name"].startswith(prefix)]


def test_regeneration_from_the_lists_alone_gives_the_93_published_samples():
    ours = regenerate(None)
    assert len(ours) == 93
    assert ours == published()  # same names, order, views (21, key at 10) and depth files


def test_project_eigen_list_is_the_reference_copy():
    ref = SHARED / "reference" / "kitti" / "test_files_eigen.txt"
    if not ref.is_file():
        pytest.skip(f"{ref} not available (../shared is only present in development checkouts)")
    assert EIGEN_LIST.read_bytes() == ref.read_bytes()
    assert len(eigen_test_frames()) == 697


def test_dropped_eigen_frames_are_the_ones_the_rules_exclude():
    kept = {(s["views"][10].split("/")[2][:-5], int(s["views"][10][-14:-4])) for s in published()}
    odo = {"2011_09_30_drive_0016", "2011_09_30_drive_0018", "2011_09_30_drive_0027",
           "2011_10_03_drive_0027"}
    dropped = sorted(f for f in eigen_test_frames() if f[0] in odo and f not in kept)
    # frame 0 (no GT, no frames before), 264 (window ends past odometry frame 270), 275 (no GT,
    # outside odometry), 4535 (window ends past odometry frame 4540)
    assert dropped == [("2011_09_30_drive_0016", 0), ("2011_09_30_drive_0016", 264),
                       ("2011_09_30_drive_0016", 275), ("2011_09_30_drive_0018", 0),
                       ("2011_09_30_drive_0027", 0), ("2011_10_03_drive_0027", 0),
                       ("2011_10_03_drive_0027", 4535)]


def _gt_tree(root, drive: str, frames) -> None:
    subset = "val" if drive == "2011_09_30_drive_0016" else "train"
    for f in frames:
        p = root / L.gt_name(drive, f, subset)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"")  # regeneration only looks at which files exist


def test_regeneration_from_annotated_depth_on_disk(tmp_path):
    # the annotated depth of drive 0016 covers frames 5..273 (279 frames, 5 skipped at each end)
    _gt_tree(tmp_path, "2011_09_30_drive_0016", range(5, 274))
    ours = regenerate(tmp_path)
    assert ours == published("2011_09_30_drive_0016")
    assert len(ours) == 22
    # without the GT of key 33, that sample goes and the later parts are renumbered
    (tmp_path / L.gt_name("2011_09_30_drive_0016", 33, "val")).unlink()
    names = [s["name"] for s in regenerate(tmp_path)]
    assert len(names) == 21 and "2011_09_30_drive_0016_part3/key44" in names
    assert not any(n.endswith("/key33") for n in names)


def test_regeneration_needs_the_depth_folder(tmp_path):
    from toolkit.errors import UserError
    with pytest.raises(UserError, match="annotated depth folder not found"):
        regenerate(tmp_path)


def test_eigen_dense_split():
    dense = samples("eigen_dense")
    assert len(dense) == 652  # the Eigen test frames with annotated depth
    assert len({s.name for s in dense}) == 652
    posed = [s for s in dense if s.sequence is not None]
    assert len(posed) == 95  # the 4 odometry drives' 100 frames minus 4 frame-0s and frame 275
    for s in dense:
        assert s.frames[s.keyview_idx] == s.key_frame
        if s.sequence is None:
            assert len(s.frames) == 1
        else:
            assert s.frames == tuple(range(s.frames[0], s.frames[-1] + 1))
            assert len(s.frames) <= 21
    # every benchmark sample is an eigen_dense sample with the same views
    by_key = {(s.drive, s.key_frame): s for s in dense}
    for s in samples("robustmvd"):
        d = by_key[(s.drive, s.key_frame)]
        assert d.frames == s.frames and d.keyview_idx == s.keyview_idx
    # near the end of the odometry range the window is cut: 0016 frame 264 -> frames 254..270
    s264 = by_key[("2011_09_30_drive_0016", 264)]
    assert s264.frames == tuple(range(254, 271)) and s264.keyview_idx == 10


def test_splits_regen_cli_checks_against_the_frozen_list(tmp_path, capsys):
    from toolkit.cli import main
    assert main(["splits", "regen", "kitti", "--check"]) == 0
    assert "regenerated 93 samples, identical" in capsys.readouterr().out
    # annotated depth of one drive only: the other drives' samples are reported missing
    _gt_tree(tmp_path, "2011_09_30_drive_0016", range(5, 274))
    assert main(["splits", "regen", "kitti", "--raw", str(tmp_path), "--check"]) == 1
    assert "71 frozen sample(s) not regenerated" in capsys.readouterr().out
