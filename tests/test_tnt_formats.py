"""T&T metadata parsing, alignment and source-view scoring, on the real Barn files
(tests/data/tnt/Barn, copied from ../shared/reference/tnt/Barn) and small synthetic inputs."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from toolkit import splits, views
from toolkit.errors import UserError
from toolkit.tnt import align, formats

BARN = Path(__file__).resolve().parent / "data" / "tnt" / "Barn"


def _random_similarity(rng, scale):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    S = np.eye(4)
    S[:3, :3] = scale * q
    S[:3, 3] = rng.normal(0, 5, 3)
    return S


def test_barn_files_parse():
    log = formats.read_log(BARN / "Barn_COLMAP_SfM.log")
    assert len(log) == 410
    for m in log[:5]:
        assert np.allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-6)
    trans = formats.read_trans(BARN / "Barn_trans.txt")
    assert 4.0 < align.similarity_scale(trans) < 4.3
    crop = formats.read_crop(BARN / "Barn.json")
    assert crop.axis == 2 and crop.polygon.shape == (20, 2)
    assert crop.axis_min == pytest.approx(-34.4304) and crop.axis_max == pytest.approx(-2.5134)


def test_crop_matches_open3d():
    import open3d as o3d

    crop = formats.read_crop(BARN / "Barn.json")
    rng = np.random.default_rng(0)
    pts = rng.uniform([-20, -8, -40], [6, 10, 0], (5000, 3))
    vol = o3d.visualization.read_selection_polygon_volume(str(BARN / "Barn.json"))
    kept = np.asarray(vol.crop_point_cloud(
        o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))).points)
    ours = pts[crop.contains(pts)]
    assert 250 < len(ours) < 4750
    assert len(ours) == len(kept)
    assert np.allclose(np.sort(ours, axis=0), np.sort(kept, axis=0))


def test_log_roundtrip_and_bad_files(tmp_path):
    log = formats.read_log(BARN / "Barn_COLMAP_SfM.log")
    formats.write_log(tmp_path / "a.log", log[:7])
    back = formats.read_log(tmp_path / "a.log")
    assert np.allclose(np.array(back), np.array(log[:7]))
    lines = (tmp_path / "a.log").read_text().splitlines()
    (tmp_path / "b.log").write_text("\n".join(lines[:-1]))
    with pytest.raises(UserError, match="b.log: expected blocks of 5"):
        formats.read_log(tmp_path / "b.log")
    (tmp_path / "t.txt").write_text("1 0 0\n0 1 0\n")
    with pytest.raises(UserError, match="t.txt"):
        formats.read_trans(tmp_path / "t.txt")
    d = json.loads((BARN / "Barn.json").read_text())
    d["orthogonal_axis"] = "W"
    (tmp_path / "c.json").write_text(json.dumps(d))
    with pytest.raises(UserError, match="orthogonal_axis"):
        formats.read_crop(tmp_path / "c.json")


def test_barn_alignment_recovers_published_poses():
    """Our 'reconstruction' = the reference trajectory in a random similarity frame with noise
    and a few wrong cameras; aligning it by camera centres recovers the published poses."""
    rng = np.random.default_rng(3)
    log = formats.read_log(BARN / "Barn_COLMAP_SfM.log")
    trans = formats.read_trans(BARN / "Barn_trans.txt")
    Q = _random_similarity(rng, 0.37)
    ours = []
    for m in log:
        c2w = align.normalise_cam_to_world(Q @ m)
        c2w[:3, 3] += rng.normal(0, 0.002 * 0.37, 3)        # ~2 mm noise in GT metres / 4
        axis = rng.normal(size=3)
        ang = np.radians(0.02) * rng.normal()
        K = np.cross(np.eye(3), axis / np.linalg.norm(axis))
        R = np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * K @ K
        c2w[:3, :3] = R @ c2w[:3, :3]
        ours.append(np.linalg.inv(c2w))
    for i in (5, 99, 301):                                     # wrong registrations
        ours[i][:3, 3] += rng.normal(0, 3, 3)
    ref = align.reference_cameras(log, trans)
    src = np.array([-p[:3, :3].T @ p[:3, 3] for p in ours])
    dst = np.array([r[:3, 3] for r in ref])
    ext = np.linalg.norm(dst.max(0) - dst.min(0))
    res = align.ransac_similarity(src, dst, 0.01 * ext, seed=0)
    assert res.inliers.sum() == len(log) - 3 and not res.inliers[[5, 99, 301]].any()
    checked = 0
    for s in splits.samples("tnt"):
        if s["base"] != "Barn":
            continue
        i = int(Path(s["views"][0]).stem)
        pose = align.apply_similarity(res.similarity, ours[i])
        c, r = align.pose_errors(pose, np.asarray(s["poses"][0]))
        assert c <= 0.05 and r <= 0.2, (s["name"], c, r)
        checked += 1
    assert checked == 18


def test_umeyama_exact():
    rng = np.random.default_rng(1)
    S = _random_similarity(rng, 2.5)
    x = rng.normal(size=(20, 3))
    assert np.allclose(align.umeyama(x, align.transform_points(S, x)), S)


def test_colmap_input_scores():
    # two cameras 5 degrees apart at a point score 1 per shared point; 30 degrees much less
    p = np.zeros((1, 3))
    def cam(deg):
        return 10 * np.array([np.sin(np.radians(deg)), 0, np.cos(np.radians(deg))])
    centres = np.array([cam(0), cam(5), cam(30), cam(-1)])
    tracks = [np.array([0, 1, 2, 3])]
    s = views.pair_scores(centres, p, tracks)
    assert s[0, 1] == pytest.approx(1.0)
    assert s[0, 2] == pytest.approx(np.exp(-(25 ** 2) / 200), rel=1e-6)
    assert s[0, 3] == pytest.approx(np.exp(-(4 ** 2) / 2), rel=1e-6)
    assert np.allclose(s, s.T)
    assert views.top_sources(s, 0, 2) == [1, 2]


def test_unregistered_frozen_images_are_named():
    from toolkit.tnt.build import check_registered, frozen_samples

    samples = frozen_samples("Barn")
    assert len(samples) == 18 and samples[0]["views"][0] == "000061.jpg"
    needed = sorted({n for s in samples for n in s["views"]})
    check_registered("Barn", needed, needed)
    with pytest.raises(UserError, match=r"Barn: 1 images of the frozen split were not "
                                        r"registered .*e\.g\. 000061\.jpg"):
        check_registered("Barn", [n for n in needed if n != "000061.jpg"], needed)
    with pytest.raises(UserError, match="registered only 2 images"):
        check_registered("Synth", ["000001.jpg", "000002.jpg"], None)


@pytest.mark.parametrize("args, message", [
    (["--scenes", "Unknown"], "no ICP voxel size τ known for this scene; pass --tau"),
    (["--scenes", "Barn", "Barn"], "a scene is named twice"),
    (["--keyview-stride", "0"], "--keyview-stride 0: must be >= 1"),
    (["--tau", "0"], "--tau 0.0: must be > 0"),
    (["--gt-knn", "2"], "--gt-knn 2: must be >= 3"),
    (["--gt-max-incidence-deg", "95"], "--gt-max-incidence-deg 95.0: must be > 0 and <= 90"),
    (["--scheduler", "tcp://x:8786"], "--scheduler: the tnt builder runs on one machine"),
])
def test_bad_options_fail_before_any_work(tmp_path, capsys, args, message):
    """Out-of-range options are refused with one line naming the option before a scene is
    read (a reconstruction can take hours)."""
    from toolkit.cli import main

    (tmp_path / "raw").mkdir()
    rc = main(["build", "tnt", "--raw", str(tmp_path / "raw"), "--out", str(tmp_path / "out"),
               *args])
    err = capsys.readouterr().err
    assert rc == 1 and err.startswith("error: ") and message in err.splitlines()[0], err
    assert "FAILED" not in err and not (tmp_path / "out").exists()
