"""`toolkit build rgbd` on real posed RGB-D frames (the embedded demo data and the hololens fixture)."""
from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from _foundation_helpers import DEMO, HOLOLENS, copy_demo

from toolkit.cli import main
from toolkit.errors import UserError
from toolkit.pack import Pack, file_sha256
from toolkit.rgbd.layout import scan


def build(raw: Path, out: Path, *extra: str, name: str = "holo") -> Path:
    assert main(["build", "rgbd", "--raw", str(raw), "--name", name, "--out", str(out), *extra]) == 0
    return out / f"{name}.test.h5"


def reprojection_errors(sample: dict, src_idx: int) -> np.ndarray:
    """Relative depth error of the keyview GT depth warped into a source view vs. its GT depth."""
    kv = sample["keyview_idx"]
    depth, K = sample["depth"], sample["intrinsics"][kv]
    v, u = np.nonzero(depth > 0)
    pts = np.linalg.inv(K) @ np.stack([u, v, np.ones_like(u)]).astype(np.float64) * depth[v, u]
    T = sample["poses"][src_idx]   # keyview camera -> source camera
    q = T[:3, :3] @ pts + T[:3, 3:4]
    Ks = sample["intrinsics"][src_idx]
    z = q[2]
    pix = (Ks @ q)[:2] / z
    us, vs = np.round(pix).astype(int)
    src_depth = sample["view_depths"][src_idx]
    h, w = src_depth.shape
    inside = (z > 0) & (us >= 0) & (us < w) & (vs >= 0) & (vs < h)
    d_src = src_depth[vs[inside], us[inside]]
    ok = d_src > 0
    return np.abs(z[inside][ok] - d_src[ok]) / d_src[ok]


@pytest.fixture(scope="module")
def demo_pack(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("demo")
    return build(DEMO, out, "--offsets", "-4,-2,2,4", "--keyframe-step", "2", "--view-depths")


def test_demo_pack_content(demo_pack):
    with Pack(demo_pack) as pack:
        # keyframes 0, 2, ..., 10 of 12 frames; only 4 and 6 have all views at -4..+4
        assert pack.names == ["holo-00007", "holo-00009"]
        assert pack.dataset == "holo" and pack.split == "test"
        assert pack.attrs["builder_params"]["offsets"] == [-4, -2, 2, 4]
        s = pack.sample(0, view_depths=True)
        assert s["view_ids"] == ["00003", "00005", "00007", "00009", "00011"]
        assert s["keyview_idx"] == 2
        # images are the source PNG bytes: decoded pixels equal OpenCV's for the file
        assert set(pack.view_formats) == {"png"}
        for vid, img in zip(s["view_ids"], s["images"]):
            ref = cv2.cvtColor(cv2.imread(str(DEMO / "images" / f"{vid}.png")), cv2.COLOR_BGR2RGB)
            assert np.array_equal(img, ref)
        # depth: uint16 mm -> float32 m, 0 stays invalid
        raw = cv2.imread(str(DEMO / "depth" / "00007.png"), cv2.IMREAD_UNCHANGED)
        assert s["depth"].dtype == np.float32
        np.testing.assert_array_equal(s["depth"], raw.astype(np.float32) / np.float32(1000))
        assert (s["depth"] == 0).sum() == (raw == 0).sum() > 0
        # world-to-camera = inverse of the camera-to-world line of poses.txt
        lines = (DEMO / "poses.txt").read_text().splitlines()
        c2w_key = np.array(lines[4].split(), float).reshape(4, 4)
        np.testing.assert_allclose(s["world_to_key"], np.linalg.inv(c2w_key), atol=1e-12)
        K = np.loadtxt(DEMO / "K.txt")
        assert all(np.array_equal(k, K) for k in s["intrinsics"])
        # every raw file used is checksummed
        sums = pack.attrs["source_checksums"]
        assert sums["K.txt"] == file_sha256(DEMO / "K.txt")
        assert sums["poses.txt"] == file_sha256(DEMO / "poses.txt")
        assert sums["images/00011.png"] == file_sha256(DEMO / "images" / "00011.png")
        assert sums["depth/00003.png"] == file_sha256(DEMO / "depth" / "00003.png")
        assert len(sums) == 2 + 2 * 6


def test_demo_reprojection_is_consistent(demo_pack):
    with Pack(demo_pack) as pack:
        for i in range(len(pack)):
            s = pack.sample(i, view_depths=True)
            for j in range(len(s["view_ids"])):
                if j != s["keyview_idx"]:
                    err = reprojection_errors(s, j)
                    assert err.size > 10000 and np.median(err) < 0.01, (s["name"], j)


def test_fixture_reprojection_is_consistent(tmp_path):
    if not HOLOLENS.is_dir():
        pytest.skip(f"real fixture not present: {HOLOLENS}")
    path = build(HOLOLENS, tmp_path, "--view-depths")   # default offsets ±3,6,9, step 10
    with Pack(path) as pack:
        assert pack.names == ["holo-00013", "holo-00023", "holo-00033"]
        s = pack.sample(1, view_depths=True)
        errs = [np.median(reprojection_errors(s, j)) for j in range(7) if j != s["keyview_idx"]]
        assert max(errs) < 0.01, errs
        # a wrong pose convention (camera-to-world used as world-to-camera) is far off
        s_bad = dict(s, poses=[np.linalg.inv(T) for T in s["poses"]])
        assert np.median(reprojection_errors(s_bad, 6)) > 0.02


def test_build_is_deterministic_and_parallel_safe(tmp_path):
    a = build(DEMO, tmp_path / "a", "--offsets=-2,2", "--keyframe-step", "3")
    b = build(DEMO, tmp_path / "b", "--offsets=-2,2", "--keyframe-step", "3", "--jobs", "2")
    with Pack(a) as pa, Pack(b) as pb:
        assert len(pa) == 3   # keyframes 3, 6, 9 (0 has no -2)
        assert pa.content_digest == pb.content_digest
    assert not (tmp_path / "a" / ".work" / "holo").exists()   # cache cleaned after success


def test_scannet_export_layout(tmp_path):
    """color/<i>.jpg at twice the depth size, depth/<i>.png, pose/<i>.txt, 4x4 intrinsic_color."""
    raw = tmp_path / "scene"
    for d in ("color", "depth", "pose", "intrinsic"):
        (raw / d).mkdir(parents=True)
    stems = sorted(p.stem for p in (DEMO / "images").iterdir())
    lines = (DEMO / "poses.txt").read_text().splitlines()
    for i, stem in enumerate(stems):   # numeric names 0..11: 10 and 11 must sort after 9
        img = cv2.imread(str(DEMO / "images" / f"{stem}.png"))
        big = cv2.resize(img, None, fx=2, fy=2, interpolation=cv2.INTER_CUBIC)
        cv2.imwrite(str(raw / "color" / f"{i}.jpg"), big)
        shutil.copy(DEMO / "depth" / f"{stem}.png", raw / "depth" / f"{i}.png")
        np.savetxt(raw / "pose" / f"{i}.txt", np.array(lines[i].split(), float).reshape(4, 4))
    K = np.loadtxt(DEMO / "K.txt")
    K_big = K.copy()
    K_big[:2] *= 2
    K_big[:2, 2] += 0.5   # pixel centres at integers: x' = 2 (x + 0.5) - 0.5
    K4 = np.eye(4)
    K4[:3, :3] = K_big
    np.savetxt(raw / "intrinsic" / "intrinsic_color.txt", K4)
    path = build(raw, tmp_path / "out", "--offsets=-2,1", "--keyframe-step", "5", "--view-depths",
                 name="scan")
    with Pack(path) as pack:
        assert pack.names == ["scan-5", "scan-10"]
        assert set(pack.view_formats) == {"raw"} and pack.view_size.tolist()[0] == [360, 540]
        s = pack.sample(1, view_depths=True)
        assert s["view_ids"] == ["8", "10", "11"]
        np.testing.assert_allclose(s["intrinsics"][1], K, atol=1e-9)
        assert np.median(reprojection_errors(s, 0)) < 0.01
        assert "pose/10.txt" in pack.attrs["source_checksums"]


def test_float_depth_npy(tmp_path):
    raw = copy_demo(tmp_path / "raw")
    for p in sorted((raw / "depth").glob("*.png")):
        d = cv2.imread(str(p), cv2.IMREAD_UNCHANGED).astype(np.float32) / 1000
        d[d == 0] = np.nan   # float depth marks invalid with NaN here; the pack uses 0
        np.save(p.with_suffix(".npy"), d)
        p.unlink()
    path = build(raw, tmp_path / "out", "--offsets=-1,1", "--keyframe-step", "6")
    with Pack(path) as pack:
        s = pack[0]
        ref = cv2.imread(str(DEMO / "depth" / "00009.png"), cv2.IMREAD_UNCHANGED)
        np.testing.assert_allclose(s["depth"], ref / 1000.0, rtol=1e-6)
        assert (s["depth"] == 0).sum() == (ref == 0).sum()


def test_missing_depth_names_the_file(tmp_path):
    raw = copy_demo(tmp_path / "raw")
    (raw / "depth" / "00008.png").unlink()
    with pytest.raises(UserError, match=r"depth/00008\.png: missing depth for frame 00008\.png"):
        scan(raw)


def test_malformed_pose_line_names_file_and_line(tmp_path):
    raw = copy_demo(tmp_path / "raw")
    lines = (raw / "poses.txt").read_text().splitlines()
    lines[2] = " ".join(lines[2].split()[:12])
    (raw / "poses.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(UserError, match=r"poses\.txt:3: malformed pose line: 12 numbers"):
        scan(raw)
    lines[2] = lines[3].replace("e-01", "e-0x", 1)
    (raw / "poses.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(UserError, match=r"poses\.txt:3: malformed pose line"):
        scan(raw)


def test_wrong_k_shape_names_the_file(tmp_path):
    raw = copy_demo(tmp_path / "raw")
    (raw / "K.txt").write_text("500 0 270\n0 500 180\n")
    with pytest.raises(UserError, match=r"K\.txt: intrinsics must be a 3x3 matrix .* got shape 2x3"):
        scan(raw)


def test_pose_count_mismatch_and_no_samples(tmp_path, capsys):
    raw = copy_demo(tmp_path / "raw")
    lines = (raw / "poses.txt").read_text().splitlines()
    (raw / "poses.txt").write_text("\n".join(lines[:-1]) + "\n")
    with pytest.raises(UserError, match=r"poses\.txt: 11 pose lines but 12 images"):
        scan(raw)
    # through the CLI: one line, exit 1, nothing written
    assert main(["build", "rgbd", "--raw", str(DEMO), "--out", str(tmp_path / "o"),
                 "--offsets=-20,20"]) == 1
    err = capsys.readouterr().err
    assert "no keyframe has all its views" in err and "Traceback" not in err
    assert not (tmp_path / "o" / "rgbd.test.h5").exists()


def test_lost_tracking_pose_skips_its_samples(tmp_path, capsys):
    """ScanNet marks lost tracking with -inf poses: samples touching such a frame are skipped."""
    raw = copy_demo(tmp_path / "raw")
    lines = (raw / "poses.txt").read_text().splitlines()
    lines[5] = " ".join(["-inf"] * 16)   # frame 00008
    (raw / "poses.txt").write_text("\n".join(lines) + "\n")
    path = build(raw, tmp_path / "out", "--offsets=-1,1", "--keyframe-step", "3")
    assert "2 samples, 6 views (2 keyframe(s) skipped" in capsys.readouterr().out
    with Pack(path) as pack:
        assert pack.names == ["holo-00006", "holo-00012"]   # keyframes 3 and 9; 0 and 6 skipped
        assert "00008" not in pack.view_ids
