"""Depth against points triangulated with ground-truth poses (dipe.evaluation.triangulated_depth): known
answers by hand, a synthetic scene triangulated exactly, and the real KITTI 07 road at the camera's height."""

from __future__ import annotations

import numpy as np
import pytest

from dipe.evaluation.triangulated_depth import (
    point_scores,
    row_prior_of_points,
    score_at_points,
    triangulate_with_poses,
    triangulated_frames,
)
from dipe.two_view import SparseDepth

K = np.array([[500.0, 0, 320], [0, 500, 120], [0, 0, 1]])


def test_point_scores_median_scale_then_sum():
    gt = np.array([1.0, 2.0, 4.0])
    # A constant is scaled to the median, 2: errors 1/1, 0, 2/4; logs ln 2, 0, ln 1/2; one ratio below 1.25.
    abs_rel, sq_log, within = point_scores(np.ones(3), gt)
    assert abs_rel == pytest.approx(1.5)
    assert sq_log == pytest.approx(2 * np.log(2) ** 2)
    assert within == 1
    assert point_scores(7 * gt, gt) == pytest.approx((0.0, 0.0, 3.0))


def test_score_at_points_pools_frames_by_their_points():
    points = {0: SparseDepth(np.zeros((3, 2), np.float32), np.array([1, 2, 4], np.float32), (10, 10)),
              5: SparseDepth(np.zeros((1, 2), np.float32), np.array([3], np.float32), (10, 10))}
    r = score_at_points(lambda t, xy: np.ones(len(xy)), points)
    assert r["abs_rel"] == pytest.approx(1.5 / 4)  # the single-point frame scores 0 after median scaling
    assert r["a1"] == pytest.approx(2 / 4)
    with pytest.raises(ValueError, match="no triangulated points"):
        score_at_points(lambda t, xy: xy[:, 0], {0: SparseDepth(np.zeros((0, 2)), np.zeros(0), (10, 10))})


def test_triangulation_with_the_true_motion_recovers_depth_and_drops_narrow_rays():
    pytest.importorskip("cv2")
    X = np.array([[-4.0, 1.0, 8.0], [3.0, 1.5, 12.0], [5.0, -1.0, 20.0], [0.05, 0.0, 60.0]]).T  # last: ahead
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, -1.5]  # the camera drives 1.5 m forward: points move by -1.5 m in z
    Xb = T[:3, :3] @ X + T[:3, 3:4]
    p0 = ((K @ X)[:2] / X[2]).T
    p1 = ((K @ Xb)[:2] / Xb[2]).T
    got = triangulate_with_poses(p0, p1, K, T, (640, 240))
    assert len(got) == 3  # the point straight ahead meets its other ray at far below a degree
    assert got.depth == pytest.approx([8.0, 12.0, 20.0], rel=1e-4)
    # The wrong motion (backwards) puts no point in front of both cameras within the reprojection limit.
    assert len(triangulate_with_poses(p0, p1 + 5.0, K, T, (640, 240))) < 3


def test_row_prior_interpolates_rows_without_points():
    points = {0: SparseDepth(np.array([[0, 0], [3, 0], [1, 4]], np.float32), np.array([2, 4, 10], np.float32), (5, 5))}
    assert row_prior_of_points(points, 5) == pytest.approx([3, 4.75, 6.5, 8.25, 10])
    with pytest.raises(ValueError, match="no triangulated points"):
        row_prior_of_points({}, 5)


def test_kitti07_road_lies_at_the_camera_height(shared):
    pytest.importorskip("cv2")
    from dipe.data.calib import projection_matrix, read_kitti_calib, read_poses

    data = shared("kitti_odom_sample")
    seq = data / "sequences" / "07"
    Kp = projection_matrix(read_kitti_calib(seq / "calib.txt"), "P0")[:, :3]
    poses = read_poses(data / "poses" / "07.txt")
    frames = sorted((seq / "image_0").glob("*.png"))
    got = triangulated_frames(frames, Kp, poses, [150, 157])
    assert list(got) == [150]  # 157 has no 5 frames after it in the 160 of the sample
    p = got[150]
    assert len(p) >= 100 and np.all((p.depth > 1) & (p.depth < 80))
    below = ((np.linalg.inv(Kp) @ np.c_[p.xy, np.ones(len(p))].T) * p.depth)[1]  # y points down
    low = p.xy[:, 1] > Kp[1, 2] + 50
    # KITTI's cameras are mounted 1.65 m above the road: the lowest points are the road, none far below it.
    assert 1.4 < np.percentile(below[low], 90) < 1.75
    assert below.max() < 2.0


def test_held_out_depth_refuses_a_tail_too_short_to_triangulate():
    from dipe.evaluation.triangulated_depth import held_out_depth

    frames = [np.zeros((8, 8), np.uint8)] * 6
    poses = np.repeat(np.eye(4)[None], 6, axis=0)
    with pytest.raises(ValueError, match="has 5 frames after it, inside the range"):
        held_out_depth({"net": lambda t: np.ones((8, 8))}, frames, K, poses, score=[3, 4, 5], prior=[0])
