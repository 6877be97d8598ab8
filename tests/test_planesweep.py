"""The classical plane-sweep model (baseline/planesweep.py) on rendered scenes with exact depth
(StaticThings test samples from the project's builder; small textured scenes from
toolkit.render for the unit checks) and on real HoloLens frames (../shared, skipped when
absent)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

import baseline.planesweep as ps
from baseline.planesweep_reference import (cost_volume_remap, cost_volume_torch,
                                           guided_filter_torch)
from tests._planesweep_helpers import HOLOLENS, absrel, hololens_sample, rendered_sample, upsample
from toolkit import cli
from toolkit.errors import UserError
from toolkit.pack import Pack


@pytest.fixture(scope="module")
def staticthings(tmp_path_factory):
    """The first StaticThings test sample, rendered by the project's builder at 270×480."""
    out = tmp_path_factory.mktemp("staticthings")
    rc = cli.main(["build", "staticthings", "--split", "test", "--sequences", "1",
                   "--size", "270x480", "--out", str(out), "--work-dir", str(out / "work")])
    assert rc == 0
    with Pack(out / "staticthings.test.h5") as pack:
        return pack[0]


@pytest.fixture(scope="module")
def small_scene():
    return rendered_sample(size=(96, 128), num_views=3, baseline=0.6, seed=1, photometric=0.0)


def _views(sample, size):
    grays = [ps._gray(im) for im in sample["images"]]
    rel = ps._relative_poses(sample["poses"], sample["keyview_idx"])
    return ps._prepare(grays, sample["intrinsics"], rel, sample["keyview_idx"], size)


def test_cost_volume_matches_independent_implementations(small_scene):
    """OpenCV homography warps == torch projected grid_sample == numpy maps + cv2.remap."""
    v = _views(small_scene, (96, 128))
    rho = torch.linspace(1 / 10.5, 1 / 2.0, 24)
    cfg = ps.PlaneSweepConfig(threads=2)
    ours, seen = ps._cost_volume(v, rho, cfg, filtered=False)
    for ref in (cost_volume_torch, cost_volume_remap):
        other, other_seen = ref(v, rho, cfg)
        assert other.shape == ours.shape == (24, 96, 128)
        assert float((seen - other_seen).abs().max()) < 0.1
        assert float((seen - other_seen).abs().mean()) < 1e-3
        assert float((ours - other).abs().mean()) < 1e-3
        assert float((ours.argmin(0) == other.argmin(0)).float().mean()) > 0.99
    filtered, _ = ps._cost_volume(v, rho, cfg)
    expect = guided_filter_torch(ours, v.key, cfg.filter_radius, cfg.filter_eps)
    assert float((filtered - expect).abs().max()) < 1e-4


def test_true_plane_is_the_best_match(small_scene):
    """Raw per-pixel argmin of the cost (no filtering, no smoothing) sits at the plane nearest
    the true depth for the large majority of pixels: the sweep's geometry is right."""
    v = _views(small_scene, (96, 128))
    rho = torch.linspace(1 / 10.5, 1 / 2.0, 48)
    cost, _ = ps._cost_volume(v, rho, ps.PlaneSweepConfig(filter_radius=0), filtered=False)
    gt = torch.from_numpy(small_scene["depth"])
    true_idx = (rho[:, None, None] - 1 / gt[None]).abs().argmin(0)
    hit = (cost.argmin(0) - true_idx).abs() <= 1
    assert float(hit.float().mean()) > 0.85


def test_semi_global_matches_direct_recursion():
    """The buffered numpy SGM equals the textbook recursion written out per path and pixel."""
    rng = np.random.default_rng(0)
    D, H, W = 5, 4, 6
    cost = rng.random((D, H, W)).astype(np.float32)
    guide = rng.random((H, W)).astype(np.float32)
    p1, p2, edge = 0.1, 0.6, 3.0
    total = np.zeros((D, H, W))
    for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        L = np.zeros((D, H, W))
        ys = range(H) if dy >= 0 else range(H - 1, -1, -1)
        xs = range(W) if dx >= 0 else range(W - 1, -1, -1)
        for y in ys:
            for x in xs:
                py, px = y - dy, x - dx
                if not (0 <= py < H and 0 <= px < W):
                    L[:, y, x] = cost[:, y, x]
                    continue
                prev = L[:, py, px]
                pen = max(p1, p2 / (1 + edge * abs(float(guide[y, x]) - float(guide[py, px]))))
                for d in range(D):
                    cands = [prev[d], prev.min() + pen]
                    cands += [prev[d - 1] + p1] if d > 0 else []
                    cands += [prev[d + 1] + p1] if d < D - 1 else []
                    L[d, y, x] = cost[d, y, x] + min(cands) - prev.min()
        total += L
    ours = ps.semi_global(torch.from_numpy(cost), torch.from_numpy(guide), p1, p2, edge)
    np.testing.assert_allclose(ours.numpy(), total / 4, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("setting", ["depth range", "no depth range"])
def test_staticthings_absrel(staticthings, setting):
    s = staticthings
    gt = s["depth"]
    rng = tuple(s["depth_range"]) if setting == "depth range" else None
    out = ps.estimate_depth(s["images"], s["intrinsics"], s["poses"], s["keyview_idx"], rng,
                            ps.create().config)
    depth, unc = out["depth"], out["depth_uncertainty"]
    assert depth.dtype == unc.dtype == np.float32 and depth.shape == unc.shape
    assert np.isfinite(depth).all() and (depth > 0).all() and np.isfinite(unc).all()
    err = absrel(depth, gt)
    assert err <= 0.10, err
    # the uncertainty ranks errors: the more confident half is clearly more accurate
    e = np.abs(upsample(depth, gt.shape) - gt) / gt
    u = upsample(unc, gt.shape)
    confident = u <= np.median(u)
    assert e[confident].mean() < 0.6 * e[~confident].mean()
    if rng is None:
        # coarse to fine: (0.1, 100) m narrowed to an interval that still holds the scene
        lo, hi = out["info"]["depth_interval"]
        assert out["info"]["coarse"]
        assert 0.1 < lo <= gt.min() and np.percentile(gt, 99) <= hi < 100


def test_views_without_parallax_are_dropped(small_scene):
    s = small_scene
    k = s["keyview_idx"]
    images = s["images"] + [s["images"][k]]                 # a duplicate of the keyview
    Ks = s["intrinsics"] + [s["intrinsics"][k]]
    poses = s["poses"] + [s["poses"][k]]
    gt = s["depth"]
    rng = (2.0, 10.5)
    cfg = ps.PlaneSweepConfig()
    out = ps.estimate_depth(images, Ks, poses, k, rng, cfg)
    assert out["info"]["sources"] == [i for i in range(len(s["images"])) if i != k]
    base = ps.estimate_depth(s["images"], s["intrinsics"], s["poses"], k, rng, cfg)
    np.testing.assert_allclose(out["depth"], base["depth"], rtol=1e-5)
    assert absrel(out["depth"], gt) < 0.1


def test_working_resolution_cap(small_scene):
    model = ps.create(max_pixels="3072", num_planes="16")
    out = model({**small_scene, "depth_range": (2.0, 10.5)})
    h, w = out["depth"].shape
    assert h * w <= 3072 * 1.02 and abs(w / h - 128 / 96) < 0.05


def test_create_and_interface():
    m = ps.create(num_planes="32", window="9", temperature="0.1", top_k="2", input_size="240x320")
    assert m.name == "planesweep"
    assert m.inputs == {"images", "intrinsics", "poses", "depth_range"}
    assert m.input_size == (240, 320)
    assert m.config.num_planes == 32 and m.config.window == 9 and m.config.temperature == 0.1
    assert ps.create().input_size is None and ps.create(input_size="native").input_size == "native"
    for bad in (dict(foo="1"), dict(window="8"), dict(num_planes="1.5"), dict(num_planes="x"),
                dict(weights="w.pt"), dict(input_size="12")):
        with pytest.raises(UserError):
            ps.create(**bad)


def test_bad_samples_are_refused(small_scene):
    s = small_scene
    with pytest.raises(ValueError, match="at least one source"):
        ps.estimate_depth(s["images"][:1], s["intrinsics"][:1], s["poses"][:1], 0)
    with pytest.raises(ValueError, match="depth_range"):
        ps.estimate_depth(s["images"], s["intrinsics"], s["poses"], 1, (5.0, 2.0))
    with pytest.raises(ValueError, match="poses"):
        ps.create()({**s, "poses": None})


@pytest.mark.skipif(not HOLOLENS.is_dir(), reason="../shared/fixtures/hololens is not available")
def test_hololens_real_frames():
    """Real indoor frames (motion blur, textureless walls, parts of the keyview outside every
    source): a loose bound; the figures are in docs/planesweep.md."""
    s = hololens_sample(key=20, offsets=(-6, -3, 3, 6))
    gt = s["depth"]
    out = ps.create()({**s, "depth_range": None})
    err = absrel(out["depth"], gt)
    assert err < 0.2, err
    e = np.abs(upsample(out["depth"], gt.shape) - gt) / np.maximum(gt, 1e-6)
    u = upsample(out["depth_uncertainty"], gt.shape)
    m = gt > 0
    confident = m & (u <= np.median(u[m]))
    assert e[confident].mean() < 0.1
