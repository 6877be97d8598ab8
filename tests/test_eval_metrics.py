"""Metric, alignment, resampling and sparsification values of eval/ (no packs needed)."""
import numpy as np
import pytest

from eval import metrics as M
from eval.alignment import align
from eval.runner import resize_view, upsample_nearest
from eval.sparsification import (FRACTIONS, reference_sparsification_curve, sparsification,
                                 sparsification_curve)
from eval.views import nearest_order, quasi_optimal_order, view_set


def test_hand_computed_absrel_and_inliers():
    gt = np.array([[1.0, 2.0], [4.0, 0.0]], np.float32)
    pred = np.array([[1.1, 2.0], [3.0, 5.0]], np.float32)
    m = M.depth_metrics(gt, pred)
    # rel errors 0.1, 0, 0.25 over the 3 valid pixels; ratios 1.1, 1.0, 4/3 -> 1 inlier
    assert m["absrel"] == pytest.approx((0.1 + 0 + 0.25) / 3 * 100, abs=1e-4)
    assert m["inliers103"] == pytest.approx(100 / 3)
    assert m["density"] == 100.0


def test_sparse_prediction_scored_on_predicted_pixels_only():
    gt = np.array([[1.0, 2.0], [4.0, 8.0]], np.float32)
    pred = np.array([[1.0, 0.0], [4.2, 0.0]], np.float32)
    m = M.depth_metrics(gt, pred, sparse=True)
    assert m["absrel"] == pytest.approx((0 + 0.05) / 2 * 100, abs=1e-4)
    assert m["inliers103"] == pytest.approx(50.0)
    assert m["density"] == pytest.approx(50.0)
    dense = M.depth_metrics(gt, pred, sparse=False)       # a dense 0 is an error and an outlier
    assert dense["absrel"] == pytest.approx((0 + 1 + 0.05 + 1) / 4 * 100, abs=1e-4)
    assert dense["inliers103"] == pytest.approx(25.0)


def test_median_alignment_makes_a_scaled_prediction_exact():
    rng = np.random.default_rng(0)
    gt = rng.uniform(1, 20, (30, 40)).astype(np.float32)
    gt[:3] = 0
    aligned, info = align(3.7 * gt + (gt == 0) * 99, gt, gt > 0, "median")
    assert info["scale"] == pytest.approx(1 / 3.7, rel=1e-6)
    assert M.depth_metrics(gt, aligned)["absrel"] < 1e-4
    assert M.depth_metrics(gt, aligned)["inliers103"] == 100.0


def test_lsq_alignment_recovers_scale_and_shift_in_inverse_depth():
    rng = np.random.default_rng(1)
    gt = rng.uniform(1, 20, (30, 40)).astype(np.float32)
    pred = (1 / ((1 / gt - 0.02) / 2.5)).astype(np.float32)    # inv_gt = 2.5 inv_pred + 0.02
    aligned, info = align(pred, gt, gt > 0, "lsq")
    assert info["scale"] == pytest.approx(2.5, rel=1e-4)
    assert info["shift"] == pytest.approx(0.02, abs=1e-5)
    assert np.abs(aligned / gt - 1).max() < 1e-4


def test_nearest_upsampling_uses_pixel_centres():
    a = np.arange(6, dtype=np.float32).reshape(2, 3)
    up = upsample_nearest(a, (4, 6))
    assert np.array_equal(up, np.repeat(np.repeat(a, 2, 0), 2, 1))
    down = upsample_nearest(np.arange(8, dtype=np.float32).reshape(1, 8), (1, 4))
    assert down.tolist() == [[1, 3, 5, 7]]           # floor((i + 0.5) * 2)


def test_resized_intrinsics_keep_projections():
    K = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    img = np.zeros((48, 64, 3), np.uint8)
    out, K2 = resize_view(img, K, (96, 128))
    assert out.shape == (96, 128, 3)
    # the principal point sits at the image centre in both (pixel centres at integers)
    assert K2[0, 2] == pytest.approx((128 - 1) / 2) and K2[1, 2] == pytest.approx((96 - 1) / 2)
    assert K2[0, 0] == pytest.approx(200.0) and K2[1, 1] == pytest.approx(200.0)


def test_sparsification_hand_computed():
    err = np.array([4.0, 3.0, 2.0, 1.0])
    curve = sparsification_curve(err, err)
    # points (0, 1), (0.25, 2/2.5), (0.5, 1.5/2.5), (0.75, 1/2.5), then constant
    assert curve[0] == pytest.approx(1.0)
    assert curve[25] == pytest.approx(0.8)
    assert curve[50] == pytest.approx(0.6)
    assert curve[99] == pytest.approx(0.4)
    assert curve[10] == pytest.approx(1 - 0.2 * 0.4)
    worst = sparsification_curve(err, -err)                 # removing the best pixels first
    assert worst[75] == pytest.approx(4 / 2.5)


@pytest.mark.parametrize("shape,n_holes", [((48, 64), 300), ((7, 9), 20), ((31, 17), 0)])
def test_ause_equals_direct_per_pixel_procedure(shape, n_holes):
    rng = np.random.default_rng(shape[0])
    gt = rng.uniform(0.5, 30, shape).astype(np.float32)
    gt.ravel()[rng.choice(gt.size, n_holes, replace=False)] = 0
    pred = (gt * np.exp(0.1 * rng.standard_normal(shape))).astype(np.float32) + 0.01
    mask = M.eval_mask(gt, pred, sparse=False)
    unc = (np.abs(pred - gt) * rng.uniform(0.2, 3, shape)).astype(np.float32)
    fast = sparsification(gt, pred, unc, mask)
    err_map = M.pointwise_absrel(gt, pred, mask)
    ref_oracle = reference_sparsification_curve(gt, pred, err_map, mask)
    ref_pred = reference_sparsification_curve(gt, pred, unc, mask)
    assert np.abs(fast["oracle"] - ref_oracle).max() < 1e-6
    assert np.abs(fast["pred"] - ref_pred).max() < 1e-6
    ref_ause = float(np.sum(ref_pred - ref_oracle) / 100)
    assert abs(fast["ause"] - ref_ause) < 1e-6
    assert fast["ause"] > 0                                # a noisy ranking is worse than the oracle


def test_perfect_uncertainty_gives_zero_ause_and_zero_error_gives_zero_curves():
    rng = np.random.default_rng(3)
    gt = rng.uniform(1, 10, (20, 30)).astype(np.float32)
    pred = gt * 1.1 ** rng.standard_normal(gt.shape).astype(np.float32)
    mask = gt > 0
    sp = sparsification(gt, pred, np.abs(pred - gt) / gt, mask)
    assert sp["ause"] == pytest.approx(0.0, abs=1e-12)
    exact = sparsification(gt, gt.copy(), rng.random(gt.shape), mask)
    assert exact["ause"] == 0.0 and not exact["oracle"].any()
    assert np.all(np.diff(sp["oracle"]) <= 1e-12)          # oracle curve never rises
    assert FRACTIONS[-1] == pytest.approx(0.99)


def test_view_orderings():
    assert nearest_order(5, 2) == [1, 3, 0, 4]
    assert quasi_optimal_order({0: 3.0, 1: float("nan"), 3: 1.0, 4: 2.0}, 5, 2) == [3, 4, 0, 1]
    assert view_set(2, [4, 0]) == ([0, 2, 4], 1)



def test_packed_key_order_equals_stable_argsort_with_ties_and_negatives():
    from eval.sparsification import _descending_order
    rng = np.random.default_rng(5)
    for ranking in (rng.integers(-5, 5, 5000).astype(np.float32),          # many ties, negatives
                    rng.standard_normal(5000).astype(np.float32),
                    np.r_[np.float32(-0.0), np.float32(0.0), rng.random(100).astype(np.float32)]):
        expected = np.argsort(-ranking.astype(np.float64), kind="stable")
        assert np.array_equal(_descending_order(ranking).astype(np.int64), expected)
