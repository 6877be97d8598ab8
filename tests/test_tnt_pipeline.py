"""End to end: a synthetic T&T-style scene through `toolkit build tnt` (pycolmap, alignment,
surfel GT depth), checked against the exact scene; plus bad-input cases of the builder."""
from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _tnt_helpers import make_scene, sample_scan, write_raw_scene  # noqa: E402

from toolkit.cli import main  # noqa: E402
from toolkit.pack import Pack  # noqa: E402
from toolkit.raycast import MeshScene, camera_rays, render_depth  # noqa: E402
from toolkit.tnt import align  # noqa: E402

NUM_VIEWS = 12
SIZE = (360, 640)
NUM_POINTS = 1_000_000


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    root = tmp_path_factory.mktemp("tnt")
    scene = make_scene(num_views=NUM_VIEWS, size=SIZE, seed=0)
    points = sample_scan(scene, NUM_POINTS, seed=0)
    write_raw_scene(root / "raw", "Synth", scene, points, seed=1)
    return root, scene


def _build(root: Path, *extra: str, scenes=("Synth",)) -> int:
    return main(["build", "tnt", "--raw", str(root / "raw"), "--out", str(root / "packs"),
                 "--scenes", *scenes, "--keyview-stride", "3", "--tau", "0.01",
                 "--camera-model", "SIMPLE_PINHOLE", "--jobs", "1", *extra])  # 1 thread: COLMAP mapping is deterministic


@pytest.fixture(scope="module")
def built(synth):
    root, scene = synth
    assert _build(root) == 0
    return root, scene, root / "packs" / "tnt.regen.h5"


def test_poses_recovered(built):
    root, scene, path = built
    with Pack(path) as pack:
        ids, poses = list(pack.view_ids), [np.asarray(p) for p in pack.view_pose]
    assert len(ids) == NUM_VIEWS
    centre_err, rot_err = [], []
    for vid, pose in zip(ids, poses):
        i = int(Path(vid).stem)                     # split index = image number - 1
        c, r = align.pose_errors(pose, scene.poses[i])
        centre_err.append(c)
        rot_err.append(r)
    assert max(centre_err) <= 0.002 * scene.extent, centre_err
    # at 640x360 the SfM itself leaves 0.1-0.4° on the least constrained (end-of-arc)
    # cameras, whatever the alignment: the median meets 0.1°, the worst stays within 0.5°
    # (see docs/tnt.md, "Verification")
    assert np.median(rot_err) <= 0.1, rot_err
    assert max(rot_err) <= 0.5, rot_err


def test_gt_depth_matches_mesh(built):
    root, scene, path = built
    mesh = MeshScene(scene.vertices, scene.faces)
    n_gt = n_good = n_see = n_cov = n_vis = 0
    with Pack(path) as pack:
        assert len(pack) >= 3
        for i in range(len(pack)):
            s = pack.sample(i, images=False)
            K, gt = s["intrinsics"][s["keyview_idx"]], s["depth"]
            pose = s["world_to_key"]
            exact = render_depth(mesh, K, pose, gt.shape)
            origin, dirs = camera_rays(K, pose, gt.shape)
            inside = scene.crop.contains(origin + exact.reshape(-1, 1) * dirs).reshape(gt.shape)
            vis = (exact > 0) & inside
            valid = gt > 0
            rel = np.abs(gt - exact) / np.maximum(exact, 1e-9)
            n_gt += valid.sum()
            n_good += (valid & (exact > 0) & (rel <= 0.01)).sum()
            n_see += (valid & ((exact == 0) | (gt > 1.01 * exact))).sum()
            n_cov += (valid & vis).sum()
            n_vis += vis.sum()
    assert n_gt > 0
    assert n_good / n_gt >= 0.99, n_good / n_gt
    assert n_see / n_gt <= 0.001, n_see / n_gt
    assert n_cov / n_vis >= 0.90, n_cov / n_vis


def test_rebuild_from_cache_same_digest(built):
    root, scene, path = built
    first = Pack(path).content_digest
    path.unlink()
    assert _build(root) == 0
    assert Pack(path).content_digest == first


def _copy_scene(src: Path, dst: Path, name: str, stages=()) -> Path:
    """Copy the raw Synth scene as `name`, with the given cached stages of its build."""
    d = dst / "raw" / name
    shutil.copytree(src / "raw" / "Synth", d)
    for f in list(d.iterdir()):
        if f.name.startswith("Synth"):
            f.rename(d / f.name.replace("Synth", name))
    work_src = src / "packs" / ".work" / "tnt" / "Synth"
    work = dst / "packs" / ".work" / "tnt" / name
    work.mkdir(parents=True, exist_ok=True)
    for stage in stages:
        for f in work_src.glob(stage):
            (shutil.copytree if f.is_dir() else shutil.copy)(f, work / f.relative_to(work_src))
    return d


def test_missing_and_extra_images(synth, tmp_path, capsys):
    root, _ = synth
    d = _copy_scene(root, tmp_path, "Bad")
    (d / "000004.jpg").unlink()
    assert _build(tmp_path, scenes=("Bad",)) == 1
    err = capsys.readouterr().err
    assert "1 missing (e.g. 000004.jpg)" in err and "Bad_COLMAP_SfM.log" in err
    shutil.copy(d / "000001.jpg", d / "000004.jpg")
    shutil.copy(d / "000001.jpg", d / f"{NUM_VIEWS + 1:06d}.jpg")
    assert _build(tmp_path, scenes=("Bad",)) == 1
    assert f"1 extra (e.g. {NUM_VIEWS + 1:06d}.jpg)" in capsys.readouterr().err


def test_failed_scene_keeps_finished_ones(built, tmp_path, capsys):
    """A scene whose images cannot be reconstructed fails with a clear message; the good
    scene's stages are cached and the rerun resumes them."""
    root, _, _ = built
    _copy_scene(root, tmp_path, "Good", stages=("sfm", "align.json", "gt_*"))
    bad = _copy_scene(root, tmp_path, "Blank")
    import cv2
    for f in bad.glob("*.jpg"):
        cv2.imwrite(str(f), np.full((SIZE[0], SIZE[1], 3), 128, np.uint8))
    assert _build(tmp_path, scenes=("Good", "Blank")) == 1
    err = capsys.readouterr().err
    assert "Blank" in err and "reconstruction failed" in err
    work = tmp_path / "packs" / ".work" / "tnt"
    assert (work / "Good" / "align.json").is_file()
    assert len(list((work / "Good").glob("gt_*/*.pkl"))) >= 3
    assert not (tmp_path / "packs" / "tnt.regen.h5").exists()
    # the good scene alone now builds from its cache
    assert _build(tmp_path, scenes=("Good",)) == 0
    assert "sfm: extracting" not in capsys.readouterr().err


def test_cloud_outside_crop(built, tmp_path, capsys):
    root, _, _ = built
    d = _copy_scene(root, tmp_path, "Off", stages=("sfm",))
    crop = json.loads((d / "Off.json").read_text())
    crop["axis_min"], crop["axis_max"] = 100.0, 101.0
    (d / "Off.json").write_text(json.dumps(crop))
    assert _build(tmp_path, scenes=("Off",)) == 1
    assert "no GT point lies inside the crop" in capsys.readouterr().err
