"""`toolkit build kitti` end to end on a generated KITTI-layout tree (real calibration values and
real odometry poses for 2011_10_03_drive_0027), plus missing-input handling."""
from __future__ import annotations

import hashlib
import shutil
import subprocess
import sys

import cv2
import h5py
import numpy as np
import pytest

from _kitti_helpers import (DATA, ROOT, make_depth, make_image, make_tree, poses_dir,
                            synthetic_poses)
from toolkit import splits
from toolkit.cli import main
from toolkit.kitti import layout as L
from toolkit.kitti.calib import read_cam2_calibration
from toolkit.kitti.poses import keyview_relative, window_poses
from toolkit.pack import Pack

DRIVES = "2011_09_30_drive_0016,2011_10_03_drive_0027"
NAMES = ["2011_09_30_drive_0016/key11", "2011_09_30_drive_0016_part2/key22",
         "2011_10_03_drive_0027/key181", "2011_10_03_drive_0027_part2/key362"]


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    return make_tree(tmp_path_factory.mktemp("kitti"))


@pytest.fixture
def own_tree(tree, tmp_path):
    """A copy of the tree that a test may damage."""
    return shutil.copytree(tree, tmp_path / "kitti")


def build(raw, out, *extra) -> int:
    return main(["build", "kitti", "--raw", str(raw), "--out", str(out), *extra])


@pytest.fixture(scope="module")
def built(tree, tmp_path_factory):
    out = tmp_path_factory.mktemp("packs")
    r = subprocess.run([sys.executable, "-m", "toolkit", "build", "kitti", "--raw", str(tree),
                        "--out", str(out), "--drives", DRIVES, "--samples", "2", "--jobs", "2"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "4 of 93 samples, 74 views" in r.stdout
    assert not (out / ".work").exists()   # the work-unit cache is dropped after success
    return out / "kitti.robustmvd.h5"


def test_cli_builds_a_pack_of_the_published_samples(built, tree):
    assert built.is_file() and not built.with_name(built.name + ".partial").exists()
    with Pack(built) as p:
        assert p.dataset == "kitti" and p.split == "robustmvd"
        assert p.attrs["split_digest"] == splits.digest("kitti")
        assert p.names == NAMES
        assert p.attrs["num_views"] == 74  # 32 + 42 frames: views shared by samples stored once
        frozen = {s["name"]: s for s in splits.samples("kitti")}
        for name in NAMES:
            s = p[name]
            f = frozen[name]
            assert s["keyview_idx"] == 10 and len(s["images"]) == 21
            assert s["source_ids"] == f["views"]
            drive = name.split("/")[0].split("_part")[0]
            frames = [int(v[-14:-4]) for v in f["views"]]
            assert s["extras"]["drive"] == drive.encode()
            assert s["extras"]["frames"].tolist() == frames
            cal = read_cam2_calibration(DATA / L.drive_date(drive) / "calib_cam_to_cam.txt")
            for K in s["intrinsics"]:
                np.testing.assert_array_equal(K, cal.K)
            # images: the generated pixels (cv2 wrote BGR, the pack gives RGB)
            for fr, img in zip(frames[::7], s["images"][::7]):
                np.testing.assert_array_equal(img, make_image(fr, cal.size)[..., ::-1])
            np.testing.assert_array_equal(s["depth"], make_depth(frames[10], cal.size).astype(np.float32))
            if drive == "2011_10_03_drive_0027":
                # real poses: keyview-relative poses equal the published ones made keyview-relative
                theirs = keyview_relative([np.asarray(x) for x in f["poses"]], 10)
                err = max(np.abs(a - b).max() for a, b in zip(s["poses"], theirs))
                assert err < 1e-5, err
            else:
                ours = keyview_relative(window_poses(synthetic_poses(271)[frames],
                                                     cal.T_cam2_from_cam0), 10)
                err = max(np.abs(a - b).max() for a, b in zip(s["poses"], ours))
                assert err < 1e-6, err
        checks = p.attrs["source_checksums"]
    # images are the original PNG bytes, and every input is checksummed under its canonical name
    with h5py.File(built) as f:
        ids = [x.decode() for x in f["views/source_ids"][()]]
        i = ids.index(L.image_name("2011_10_03_drive_0027", 181))
        stored = f["views/images"][f"{i:07d}"][()].tobytes()
    raw = (tree / L.image_name("2011_10_03_drive_0027", 181)).read_bytes()
    assert stored == raw
    assert checks[L.image_name("2011_10_03_drive_0027", 181)] == hashlib.sha256(raw).hexdigest()
    gt = L.gt_name("2011_09_30_drive_0016", 22, "val")
    assert checks[gt] == hashlib.sha256((tree / gt).read_bytes()).hexdigest()
    assert {"poses/00.txt", "poses/04.txt", "raw_data/2011_09_30/calib_cam_to_cam.txt",
            "raw_data/2011_10_03/calib_cam_to_cam.txt"} <= set(checks)
    assert len(checks) == 74 + 4 + 4


def test_same_inputs_same_digest_and_other_folders(built, tree, tmp_path):
    # the parts kept elsewhere and named by options: same content, same digest
    moved = tmp_path / "elsewhere"
    shutil.copytree(tree / "raw_data", moved / "raw")
    shutil.copytree(tree / "data_depth_annotated", moved / "gt")
    shutil.copytree(poses_dir(tree), moved / "poses")
    out = tmp_path / "out"
    assert build(moved, out, "--raw-data", str(moved / "raw"), "--depth-dir", str(moved / "gt"),
                 "--poses-dir", str(moved / "poses"), "--drives", DRIVES, "--samples", "2") == 0
    with Pack(built) as a, Pack(out / "kitti.robustmvd.h5") as b:
        assert a.content_digest == b.content_digest


def test_missing_files_are_named_with_the_samples_affected(own_tree, tmp_path, capsys):
    (own_tree / L.image_name("2011_09_30_drive_0016", 15)).unlink()  # in key11's and key22's windows
    (own_tree / L.gt_name("2011_10_03_drive_0027", 181, "train")).unlink()
    assert build(own_tree, tmp_path, "--drives", DRIVES, "--samples", "2") == 1
    err = capsys.readouterr().err
    assert "3 of 4 samples cannot be built" in err
    assert f"{own_tree / L.image_name('2011_09_30_drive_0016', 15)} (needed by 2 samples)" in err
    assert f"{own_tree / L.gt_name('2011_10_03_drive_0027', 181, 'train')} (needed by 1 sample)" in err
    assert "--allow-missing" in err
    assert not list(tmp_path.glob("*.h5*"))

    # --allow-missing builds the rest and records what was left out
    assert build(own_tree, tmp_path, "--drives", DRIVES, "--samples", "2", "--allow-missing") == 0
    with Pack(tmp_path / "kitti.robustmvd.h5") as p:
        assert p.names == ["2011_10_03_drive_0027_part2/key362"]
        omitted = p.attrs["builder_params"]["omitted"]
    assert omitted == [
        {"sample": "2011_09_30_drive_0016/key11", "missing": [L.image_name("2011_09_30_drive_0016", 15)]},
        {"sample": "2011_09_30_drive_0016_part2/key22", "missing": [L.image_name("2011_09_30_drive_0016", 15)]},
        {"sample": "2011_10_03_drive_0027/key181", "missing": [L.gt_name("2011_10_03_drive_0027", 181, "train")]},
    ]


def test_missing_drive_counts_all_its_samples(tree, tmp_path, capsys):
    assert build(tree, tmp_path, "--drives", "2011_09_30_drive_0018") == 1
    err = capsys.readouterr().err
    assert "24 of 24 samples cannot be built" in err
    drive_dir = tree / "raw_data" / "2011_09_30" / "2011_09_30_drive_0018_sync"
    assert f"{drive_dir} (folder) (needed by 24 samples)" in err
    assert f"{poses_dir(tree) / '05.txt'} (needed by 24 samples)" in err
    # and with nothing left to build, --allow-missing still fails clearly
    assert build(tree, tmp_path, "--drives", "2011_09_30_drive_0018", "--allow-missing") == 1
    assert "nothing to build" in capsys.readouterr().err


def test_bad_inputs_give_one_clear_line(own_tree, tmp_path, capsys):
    gt = own_tree / L.gt_name("2011_09_30_drive_0016", 11, "val")
    cv2.imwrite(str(gt), np.zeros((370, 1226), np.uint8))
    assert build(own_tree, tmp_path, "--drives", "2011_09_30_drive_0016", "--samples", "1") == 1
    assert f"{gt}: 8-bit PNG" in capsys.readouterr().err
    assert build(own_tree, tmp_path, "--drives", "2011_09_26_drive_0002") == 1
    assert "not in the robustmvd split" in capsys.readouterr().err
    (poses_dir(own_tree) / "04.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n")
    cv2.imwrite(str(gt), np.zeros((370, 1226), np.uint16))
    assert build(own_tree, tmp_path, "--drives", "2011_09_30_drive_0016", "--samples", "1") == 1
    assert "04.txt: 1 poses, expected 271" in capsys.readouterr().err
    assert not list(tmp_path.glob("*.h5*"))


def test_eigen_dense_build(tree, tmp_path):
    # the posed frames of 2011_10_03_drive_0027 that our tree holds: keys 181 and 362
    assert build(tree, tmp_path, "--split", "eigen_dense", "--drives", "2011_10_03_drive_0027",
                 "--samples", "2", "--allow-missing") == 0
    with Pack(tmp_path / "kitti.eigen_dense.h5") as p:
        assert p.split == "eigen_dense"
        assert p.names == ["2011_10_03_drive_0027/key181", "2011_10_03_drive_0027/key362"]
        assert p.attrs["builder_params"]["omitted"] == []
        assert len(p[0]["images"]) == 21 and p[0]["keyview_idx"] == 10
