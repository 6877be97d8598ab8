"""Training augmentations: the paper's scale augmentation, and that photometric/spatial changes
are the same for all views while the eraser touches only source views."""
from __future__ import annotations

import numpy as np
import torch

from baseline.augment import INVDEPTH_VALID, ScaleAugmentation, eraser, photometric, scale_crop


def _sample(rng, h=16, w=24):
    # depths spread around a sample-specific median between 2 and 8 m
    med = rng.uniform(2, 8)
    d = med * np.exp(rng.normal(0, 0.3, size=(1, h, w)))
    d[0, :2] = 0                                                   # some invalid pixels
    poses = torch.eye(4).repeat(5, 1, 1)
    poses[1:, :3, 3] = torch.from_numpy(rng.normal(0, 0.2, size=(4, 3))).float()
    return torch.from_numpy(d.astype(np.float32)), poses


def test_scale_factor_is_lowest_bin_over_median():
    rng = np.random.default_rng(0)
    aug = ScaleAugmentation(bins=32, seed=1)
    for _ in range(20):
        depth, poses = _sample(rng)
        before = aug.counts.copy()
        lowest = set(np.flatnonzero(before == before.min()).tolist())
        state = aug.rng.bit_generator.state
        inv, p2, f, add = aug.apply(depth, poses)
        # the factor maps the median GT depth onto the centre of a lowest-count bin
        d = depth.numpy()
        med_scaled = np.median(d[d > 0]) * f
        b = int(np.argmin(np.abs(np.log(aug.centres) - np.log(med_scaled))))
        assert b in lowest and np.isclose(aug.centres[b], med_scaled, rtol=1e-6)
        # translations × factor, rotations unchanged; inverse depth / factor, masked to range
        torch.testing.assert_close(p2[:, :3, 3], poses[:, :3, 3] * f)
        torch.testing.assert_close(p2[:, :3, :3], poses[:, :3, :3])
        inv = inv.numpy()
        expect = np.where(d > 0, 1 / np.where(d > 0, d * f, 1), 0)
        inside = (expect >= INVDEPTH_VALID[0]) & (expect <= INVDEPTH_VALID[1])
        np.testing.assert_allclose(inv[inside], expect[inside], rtol=1e-5)
        assert np.all(inv[~inside] == 0)
        assert np.all(inv[d == 0] == 0)
        aug.update(add)
        assert aug.counts.sum() == before.sum() + int((inv > 0).sum())
        # the choice is reproducible from the saved state
        aug2 = ScaleAugmentation(bins=32)
        aug2.load_state_dict({"counts": before, "edges": aug.edges, "rng": state})
        assert aug2.apply(depth, poses)[2] == f


def test_scale_augmentation_flattens_depth_histogram():
    """Samples all near 2-8 m end up covering the whole valid range (0.36..111 m) evenly."""
    rng = np.random.default_rng(3)
    aug = ScaleAugmentation(bins=16, seed=0)
    medians = []
    for _ in range(160):
        depth, poses = _sample(rng)
        inv, _, f, add = aug.apply(depth, poses)
        aug.update(add)
        d = depth.numpy()
        medians.append(np.median(d[d > 0]) * f)
    medians = np.array(medians)
    lo, hi = 1 / INVDEPTH_VALID[1], 1 / INVDEPTH_VALID[0]
    assert medians.min() < lo * 1.5 and medians.max() > hi / 1.5
    # every bin is chosen (16 bins, 160 samples: ~10 each; the edge bins more often, since
    # part of their samples' depths fall outside the valid range and are not counted)
    per_bin = np.histogram(medians, bins=aug.edges)[0]
    assert per_bin.min() >= 2 and per_bin.max() <= 20, per_bin
    # and the histogram of seen depths is nearly flat inside the range
    c = aug.counts[1:-1]
    assert c.max() / c.min() < 2.0, aug.counts
    # without rescaling, depths keep their scale (factor 1) but are still masked
    inv, p2, f, _ = aug.apply(depth, poses, rescale=False)
    assert f == 1.0 and torch.equal(p2, poses)


def test_photometric_same_for_all_views_and_eraser_only_sources():
    rng = np.random.default_rng(0)
    base = rng.uniform(0, 1, size=(1, 3, 20, 30)).astype(np.float32)
    ims = np.repeat(base, 3, axis=0)
    out = photometric(ims, np.random.default_rng(5))
    # identical views stay identical up to the small per-pixel noise
    assert np.abs(out[0] - out[1]).mean() < 0.03 and np.abs(out[0] - ims[0]).mean() > 0.01
    er = eraser(ims, np.random.default_rng(1), source_indices=[1, 2], prob=1.0)
    assert np.array_equal(er[0], ims[0])
    assert not np.array_equal(er[1], ims[1]) and not np.array_equal(er[2], ims[2])


def test_scale_crop_keeps_projection_consistent():
    """A 3-D point projected with the new K lands where the resized+cropped image has the
    point's mark, for every view alike."""
    rng = np.random.default_rng(2)
    h, w = 40, 60
    K = np.array([[50.0, 0, 29.5], [0, 50.0, 19.5], [0, 0, 1]])
    X = np.array([0.1, -0.05, 1.0])
    x = K @ X
    x = x[:2] / x[2]
    ys, xs = np.mgrid[0:h, 0:w]
    blob = np.exp(-((xs - x[0]) ** 2 + (ys - x[1]) ** 2) / 8.0).astype(np.float32)
    im = np.repeat(blob[..., None], 3, axis=2)
    ims, Ks, _ = scale_crop([im, im.copy()], [K, K], [None, None], (32, 48), rng, max_extra_scale=0.5)
    for im2, K2 in zip(ims, Ks):
        assert im2.shape == (32, 48, 3)
        x2 = K2 @ X
        x2 = x2[:2] / x2[2]
        g = im2[..., 0]
        yy, xx = np.mgrid[0:32, 0:48]
        com = np.array([(g * xx).sum() / g.sum(), (g * yy).sum() / g.sum()])
        np.testing.assert_allclose(com, x2, atol=0.15)
    assert np.allclose(Ks[0], Ks[1])
