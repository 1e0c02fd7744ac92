"""Metric functions against hand-computed values and invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dipe.evaluation import ate_snippet, compute_scale, depth_metrics, garg_crop_mask, umeyama_alignment
from dipe.evaluation.metrics import eigen_crop_mask, kitti_segment_errors


def test_depth_metrics_by_hand():
    gt = np.array([1.0, 2.0, 4.0])
    pred = np.array([2.0, 2.0, 2.0])
    m = depth_metrics(gt, pred)
    # |g-p|/g = 1, 0, 0.5 ; (g-p)^2/g = 1, 0, 1 ; (g-p)^2 = 1, 0, 4 ; log ratios ln2, 0, ln2
    assert m["abs_rel"] == pytest.approx(0.5)
    assert m["sq_rel"] == pytest.approx(2.0 / 3.0)
    assert m["rmse"] == pytest.approx(math.sqrt(5.0 / 3.0))
    assert m["rmse_log"] == pytest.approx(math.sqrt(2.0 * math.log(2.0) ** 2 / 3.0))
    # max(g/p, p/g) = 2, 1, 2: only the middle pixel is under 1.25 and 1.5625; 2 < 1.953 is false
    assert m["a1"] == pytest.approx(1 / 3)
    assert m["a2"] == pytest.approx(1 / 3)
    assert m["a3"] == pytest.approx(1 / 3)
    m = depth_metrics(np.array([10.0]), np.array([11.0]))
    assert m["abs_rel"] == pytest.approx(0.1) and m["a1"] == 1.0


def test_median_scaling_of_a_scaled_copy_scores_perfectly():
    rng = np.random.default_rng(0)
    gt = rng.uniform(2, 60, size=500)
    pred = 0.037 * gt
    s = compute_scale(gt, pred)
    assert s == pytest.approx(1 / 0.037)
    m = depth_metrics(gt, pred * s)
    assert m["abs_rel"] == pytest.approx(0.0, abs=1e-12)
    assert m["a1"] == 1.0 and m["rmse"] == pytest.approx(0.0, abs=1e-9)


def test_metrics_reject_bad_input():
    with pytest.raises(ValueError, match="same number"):
        depth_metrics(np.ones(3), np.ones(4))
    with pytest.raises(ValueError, match="finite"):
        depth_metrics(np.array([1.0, np.nan]), np.ones(2))
    with pytest.raises(ValueError, match="positive"):
        depth_metrics(np.array([1.0, 0.0]), np.ones(2))
    assert all(math.isnan(v) for v in depth_metrics(np.zeros(0), np.zeros(0)).values())


def test_crops_match_method_fractions():
    m = garg_crop_mask(375, 1242)
    rows, cols = np.nonzero(m.any(1))[0], np.nonzero(m.any(0))[0]
    assert (rows[0], rows[-1] + 1) == (int(0.40810811 * 375), int(0.99189189 * 375)) == (153, 371)
    assert (cols[0], cols[-1] + 1) == (44, 1197)
    e = eigen_crop_mask(375, 1242)
    assert np.nonzero(e.any(1))[0][0] == int(0.3324324 * 375)


def test_ate_snippet_scale_invariant_and_known_perturbation():
    gt = np.array([[0, 0, 0], [0, 0, 1], [0, 0, 2], [0, 0, 3], [0, 0, 4]], dtype=float) + 7.0
    assert ate_snippet(gt, 0.25 * (gt - 7.0) - 3.0) == pytest.approx(0.0, abs=1e-12)
    # Shift the last frame sideways by 0.5: sum(gt*pred) = 30, sum(pred^2) = 30.25, s = 30/30.25;
    # residuals (s-1)k along z for k = 0..4 and 0.5 s sideways on the last frame.
    pred = gt.copy()
    pred[-1, 0] += 0.5
    s = 30 / 30.25
    expected = math.sqrt(30 * (s - 1) ** 2 + (0.5 * s) ** 2) / 5
    assert ate_snippet(gt, pred) == pytest.approx(expected, rel=1e-12)


def test_umeyama_recovers_a_similarity():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(20, 3))
    angle = 0.7
    R = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    y = 2.5 * x @ R.T + np.array([1.0, -2.0, 3.0])
    S = umeyama_alignment(x, y)
    assert np.allclose(S[:3, :3], 2.5 * R) and np.allclose(S[:3, 3], [1, -2, 3])


def _straight(n, step=1.0, yaw_rate=0.0):
    poses = []
    T = np.eye(4)
    for _ in range(n):
        poses.append(T.copy())
        c, s = np.cos(yaw_rate), np.sin(yaw_rate)
        step_T = np.eye(4)
        step_T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
        step_T[2, 3] = step
        T = T @ step_T
    return np.stack(poses)


def test_kitti_segment_errors():
    gt = _straight(300, step=1.0)
    assert kitti_segment_errors(gt, gt)["t_err"] == pytest.approx(0.0, abs=1e-9)
    # A prediction 10% too long, 1 m per frame: a segment of L metres ends at the first frame *beyond* L
    # (L + 1 frames on), so its error is 0.1 (L + 1) / L, as in the KITTI devkit.
    pred = gt.copy()
    pred[:, :3, 3] *= 1.1
    seg = kitti_segment_errors(gt, pred, lengths=(100, 200))
    expected = [0.1 * (L + 1) / L for i in range(0, 300, 10) for L in (100, 200) if i + L + 1 < 300]
    assert seg["segments"] == len(expected) == 30
    assert seg["t_err"] == pytest.approx(100 * np.mean(expected), rel=1e-9)
    assert seg["r_err"] == pytest.approx(0.0, abs=1e-6)
    assert math.isnan(kitti_segment_errors(gt[:50], gt[:50])["t_err"])
