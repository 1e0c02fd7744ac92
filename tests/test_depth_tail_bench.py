"""bench/video_depth_tail.py: its scores worked by hand, and its triangulated ground truth on the real
KITTI 07 frames put the road where the camera's mounting height says it is."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "bench" / "video_depth_tail.py"


def _bench():
    spec = importlib.util.spec_from_file_location("video_depth_tail", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_scores_median_scale_then_sum_over_points():
    bench = _bench()
    gt = np.array([1.0, 2.0, 4.0])
    # A constant is scaled to the median, 2: errors 1/1, 0, 2/4; logs ln 2, 0, ln 1/2; one ratio below 1.25.
    abs_rel, sq_log, within = bench.scores(np.ones(3), gt)
    assert abs_rel == pytest.approx(1.5)
    assert sq_log == pytest.approx(2 * np.log(2) ** 2)
    assert within == 1
    # Any depth proportional to the truth scores perfectly.
    assert bench.scores(7 * gt, gt) == pytest.approx((0.0, 0.0, 3.0))


def test_triangulated_road_lies_at_the_camera_height(shared):
    cv2 = pytest.importorskip("cv2")
    assert cv2 is not None
    from dipe.data.calib import projection_matrix, read_kitti_calib, read_poses
    from dipe.two_view import read_grey

    bench = _bench()
    data = shared("kitti_odom_sample")
    seq = data / "sequences" / "07"
    K = projection_matrix(read_kitti_calib(seq / "calib.txt"), "P0")[:, :3]
    poses = read_poses(data / "poses" / "07.txt")
    t = 150
    greys = [read_grey(seq / "image_0" / f"{k:06d}.png") for k in range(t, t + bench.GAP + 1)]
    xy, depth = bench.triangulated_points(greys, K, np.linalg.inv(poses[t + bench.GAP]) @ poses[t])
    assert len(xy) >= 100 and np.all((depth > 1) & (depth < 80))
    below = ((np.linalg.inv(K) @ np.c_[xy, np.ones(len(xy))].T) * depth)[1]  # y points down
    low = xy[:, 1] > K[1, 2] + 50
    # KITTI's cameras are mounted 1.65 m above the road: the lowest points are the road, none far below it.
    assert 1.4 < np.percentile(below[low], 90) < 1.75
    assert below.max() < 2.0
