"""`toolkit build staticthings`: pack layout, samples, determinism, geometric consistency."""
import numpy as np
import pytest

from toolkit.pack import Pack

from _staticthings_helpers import build, depth_edges, warp_into_key


@pytest.fixture(scope="module")
def test_pack(tmp_path_factory):
    return build(tmp_path_factory.mktemp("st_test"), size="135x240")


def test_test_split_layout(test_pack):
    with Pack(test_pack) as pack:
        assert pack.dataset == "staticthings" and pack.split == "test"
        assert pack.names == ["00000", "00010"]          # every 10th sequence
        s = pack.sample(0, view_depths=True)
        assert s["keyview_idx"] == 4 and len(s["images"]) == 10
        assert s["view_ids"] == [f"00000/{f:02d}" for f in range(10)]
        assert s["images"][0].shape == (135, 240, 3) and s["images"][0].dtype == np.uint8
        # background box around the cameras: every pixel has a depth
        assert (s["depth"] > 0).all()
        np.testing.assert_array_equal(s["view_depths"][4], s["depth"])
        lo, hi = s["depth_range"]
        assert lo == pytest.approx(s["depth"].min()) and hi == pytest.approx(s["depth"].max())
        K = s["intrinsics"][0]
        assert K[0, 0] == pytest.approx(1050 * 240 / 960) and K[0, 2] == pytest.approx(119.5)
        np.testing.assert_array_equal(s["poses"][4], np.eye(4))
        params = pack.attrs["builder_params"]
        assert params["skipped_meshes"] == 0 and params["meshes"] == "procedural"
        # scenes are busy: many distinct depth layers
        assert len(np.unique(np.round(s["depth"], 1))) > 50


def test_views_reproject_consistently(test_pack):
    """Warping source views into the keyview with the keyview's GT depth, K and the relative
    poses reproduces the keyview on visible pixels, and better than the same warp shifted by
    half a pixel or with the pose off by 1°. This pins the pose (world-to-camera), K (pixel
    centres at integers) and depth (z) conventions of the renderer and the pack together."""
    with Pack(test_pack) as pack:
        s = pack.sample(1, view_depths=True)
    key = s["images"][4].astype(np.float32)
    interior = ~depth_edges(s["depth"])

    def warp(j, pose=None, shift=(0.0, 0.0)):
        return warp_into_key(s["images"][j], s["depth"], s["intrinsics"][4], s["intrinsics"][j],
                             s["poses"][j] if pose is None else pose, s["view_depths"][j], shift)

    def error(warped, m):
        return float(np.abs(warped.astype(np.float32) - key)[m].mean())

    a = np.radians(1.0)
    tilt = np.eye(4)
    tilt[:3, :3] = [[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]]
    for j in (0, 3, 5, 9):
        warped, visible = warp(j)
        m = visible & interior
        assert m.mean() > 0.3
        e = error(warped, m)
        # grey levels of 255; what remains is the bilinear resampling of fine texture
        assert e < 6.0, (j, e)
        for shift in ((0.5, 0), (-0.5, 0), (0, 0.5), (0, -0.5)):
            assert error(warp(j, shift=shift)[0], m) > 1.3 * e, (j, shift)
        assert error(warp(j, pose=tilt @ s["poses"][j])[0], m) > 2 * e


def test_same_seed_same_digest_any_jobs(test_pack, tmp_path):
    again = build(tmp_path / "a", "--jobs", "2", size="135x240")
    with Pack(test_pack) as a, Pack(again) as b:
        assert a.content_digest == b.content_digest


def test_different_seed_different_scenes(test_pack, tmp_path):
    other = build(tmp_path / "b", "--seed", "1", size="135x240")
    with Pack(test_pack) as a, Pack(other) as b:
        assert a.content_digest != b.content_digest
        ia, ib = a.sample(0)["images"][4], b.sample(0)["images"][4]
        assert np.abs(ia.astype(int) - ib.astype(int)).mean() > 20
        assert not np.allclose(a.sample(0)["poses"][0], b.sample(0)["poses"][0])


def test_train_split_samples(tmp_path):
    path = build(tmp_path, split="train", sequences=1, size="54x96")
    with Pack(path) as pack:
        assert len(pack) == 8                       # keyframes with >= 4 sources within ±3
        assert pack.names[0] == "00000/01"
        for i, name in enumerate(pack.names):
            s = pack.sample(i, images=False)
            k = int(name.split("/")[1])
            frames = [int(v.split("/")[1]) for v in s["view_ids"]]
            assert frames == list(range(max(0, k - 3), min(10, k + 4)))
            assert frames[s["keyview_idx"]] == k
        assert pack.has_view_depth()


def test_build_resumes_from_the_work_folder(tmp_path):
    """Finished sequences are cached per unit: a rebuild (e.g. after an interruption) reuses
    them, renders only what is missing and writes the same pack; without --keep-work the cache
    is removed at the end."""
    import pickle

    work = tmp_path / "work"
    first = build(tmp_path / "a", "--work-dir", work, "--keep-work", sequences=2, size="54x96")
    cached = sorted(work.glob("*.pkl"))
    assert len(cached) == 2
    cached[1].unlink()                 # as if the build had been interrupted before unit 2
    again = build(tmp_path / "b", "--work-dir", work, "--keep-work", sequences=2, size="54x96")
    with Pack(first) as a, Pack(again) as b:
        assert a.content_digest == b.content_digest
    # a cached unit is really reused: mark it, rebuild, find the mark in the pack
    unit = pickle.loads(cached[0].read_bytes())
    unit["frames"][0]["pose"] = unit["frames"][0]["pose"].copy()
    unit["frames"][0]["pose"][0, 3] += 123.0
    cached[0].write_bytes(pickle.dumps(unit))
    marked = build(tmp_path / "c", "--work-dir", work, sequences=2, size="54x96")
    with Pack(marked) as c:
        assert c.view_pose[c.view_ids.index("00000/00")][0, 3] == unit["frames"][0]["pose"][0, 3]
    assert not list(work.glob("*.pkl"))           # removed after success
