"""Sparse depth from two views: triangulation against known depth, the scale-free loss by hand, its
plumbing through samples, flips and the training step."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dipe.data.augment import flip_sample
from dipe.data.sample import Sample, collate
from dipe.data.teacher import SPARSE_POINTS, sparse_points
from dipe.teacher import sparse_depth_loss
from dipe.two_view import PairGeometry, SparseDepth


def _uniform(value: float, h: int = 4, w: int = 6, b: int = 1) -> torch.Tensor:
    return torch.full((b, 1, h, w), float(value))


def test_the_loss_by_hand_is_the_mean_absolute_log_error_about_its_median():
    z = torch.tensor([[1.0, 2.0, 4.0]])
    uv = torch.full((1, 3, 2), 0.5)
    valid = torch.ones(1, 3, dtype=torch.bool)
    # r = log 2 - log z = (log 2, 0, -log 2): median 0, mean |r| = 2 log 2 / 3.
    got = sparse_depth_loss(_uniform(2.0), uv, z, valid)
    assert float(got) == pytest.approx(2 * math.log(2) / 3, rel=1e-5)


def test_the_loss_ignores_the_scale_of_either_depth_and_the_invalid_points():
    g = torch.Generator().manual_seed(0)
    depth = torch.rand(2, 1, 8, 12, generator=g) * 10 + 1
    uv = torch.rand(2, 20, 2, generator=g)
    z = torch.rand(2, 20, generator=g) * 30 + 1
    valid = torch.rand(2, 20, generator=g) > 0.3
    base = sparse_depth_loss(depth, uv, z, valid)
    assert float(base) > 0
    assert float(sparse_depth_loss(depth * 7.0, uv, z * 0.1, valid)) == pytest.approx(float(base), rel=1e-4)
    z_junk = torch.where(valid, z, torch.full_like(z, 1e6))
    assert float(sparse_depth_loss(depth, uv, z_junk, valid)) == pytest.approx(float(base), rel=1e-6)
    # An image with no valid point does not count (the mean is over the images that have some).
    first = sparse_depth_loss(depth[:1], uv[:1], z[:1], valid[:1])
    none = valid.clone()
    none[1] = False
    assert float(sparse_depth_loss(depth, uv, z, none)) == pytest.approx(float(first), rel=1e-6)
    nothing = sparse_depth_loss(depth.requires_grad_(), uv, z, torch.zeros_like(valid))
    nothing.backward()
    assert float(nothing.detach()) == 0.0 and float(depth.grad.abs().sum()) == 0.0


def test_a_point_at_a_pixel_centre_reads_that_pixel_and_only_it_gets_gradient():
    depth = _uniform(1.0, 4, 6).requires_grad_()
    with torch.no_grad():
        depth[0, 0, 2, 3] = 5.0
    # Pixel (x=3, y=2) of a 6 x 4 image has its centre at ((3 + 0.5) / 6, (2 + 0.5) / 4).
    uv = torch.tensor([[[3.5 / 6, 2.5 / 4], [0.5 / 6, 0.5 / 4]]])
    z = torch.tensor([[1.0, 1.0]])
    loss = sparse_depth_loss(depth, uv, z, torch.ones(1, 2, dtype=torch.bool))
    # r = (log 5, 0); the median of two values is the lower one (0), so mean |r - m| = log 5 / 2 and only
    # the pixel under the first point, the one off the median, gets a gradient.
    assert float(loss) == pytest.approx(math.log(5) / 2, rel=1e-5)
    loss.backward()
    touched = depth.grad[0, 0] != 0
    assert touched.sum() == 1 and touched[2, 3] and float(depth.grad[0, 0, 2, 3]) == pytest.approx(0.5 / 5)


def test_bad_shapes_are_named():
    with pytest.raises(ValueError, match="depth must be"):
        sparse_depth_loss(torch.ones(1, 4, 6), torch.zeros(1, 2, 2), torch.ones(1, 2), torch.ones(1, 2))
    with pytest.raises(ValueError, match="z and valid"):
        sparse_depth_loss(_uniform(1.0), torch.zeros(1, 2, 2), torch.ones(1, 3), torch.ones(1, 2))


def test_triangulation_recovers_known_depth_and_drops_points_behind_the_cameras():
    pytest.importorskip("cv2")
    from dipe.two_view import triangulate

    K = np.array([[300.0, 0, 319.5], [0, 300.0, 95.5], [0, 0, 1]])
    rng = np.random.default_rng(0)
    X = np.c_[rng.uniform(-10, 10, 100), rng.uniform(-2, 2, 100), rng.uniform(4, 40, 100)]
    a = np.radians(3.0)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    T[:3, 3] = np.array([0.1, 0.0, -1.0]) / np.linalg.norm([0.1, 0.0, -1.0])

    def project(P):
        x = P @ K.T
        return x[:, :2] / x[:, 2:]

    p0, p1 = project(X), project(X @ T[:3, :3].T + T[:3, 3])
    got = triangulate(K, T, p0, p1, (640, 192))
    assert len(got) == 100 and got.size == (640, 192)
    assert np.allclose(got.depth, X[:, 2], rtol=1e-4)
    # The same matches under the opposite translation put every point behind the cameras.
    T_back = T.copy()
    T_back[:3, 3] *= -1
    assert len(triangulate(K, T_back, p0, p1, (640, 192))) == 0


def test_a_decided_pair_carries_its_triangulated_inliers_at_their_true_depth():
    pytest.importorskip("cv2")
    from test_two_view import K, _render, _rot_y, _scene

    from dipe.two_view import pair_geometry

    points, values = _scene()
    a = _render(points, values, np.eye(3), np.zeros(3))
    R = _rot_y(2.0)
    c = np.array([0.1, 0.0, 0.3])
    b = _render(points, values, R, -R @ c)
    pair = pair_geometry(a, b, K)
    assert pair.ok and pair.points is not None and len(pair.points) > 50
    assert "points" not in pair.to_dict()
    # The scene's planes are at 4, 7 and 12 m by image column; the baseline is |c| in metres.
    u = pair.points.xy[:, 0]
    true = np.where(u < 320 / 3, 4.0, np.where(u < 2 * 320 / 3, 7.0, 12.0))
    ratio = pair.points.depth * np.linalg.norm(c) / true
    edge = np.min(np.abs(u[:, None] - np.array([320 / 3, 2 * 320 / 3])[None]), axis=1) < 8
    # Splatted renders track to a few tenths of a pixel: each point within about 10%, their median on 1.
    assert np.median(np.abs(ratio[~edge] - 1)) < 0.15 and abs(np.median(ratio[~edge]) - 1) < 0.05
    scaled = pair.points.depth * np.linalg.norm(c)
    planes = [np.median(scaled[~edge & (true == d)]) for d in (4.0, 7.0, 12.0)]
    # Ordered, and the farther a plane the less its parallax and the rougher its depth (the 12 m plane's
    # points move 1.5-4 px here).
    assert planes[0] < planes[1] < planes[2]
    assert np.all(np.abs(np.array(planes) / (4.0, 7.0, 12.0) - 1) < (0.05, 0.1, 0.25))


def _pair_with_points(n: int) -> PairGeometry:
    xy = np.c_[np.arange(n, dtype=np.float32), np.zeros(n, np.float32)]
    pts = SparseDepth(xy, np.arange(1, n + 1, dtype=np.float32), (640, 192))
    return PairGeometry(True, "", np.eye(4), n, n, 1.0, 1.0, 2.0, 2.0, pts)


def test_the_points_of_a_sample_are_padded_or_spread_to_one_count():
    uv, depth, valid = sparse_points(_pair_with_points(10))
    assert uv.shape == (SPARSE_POINTS, 2) and valid.sum() == 10 and not valid[10:].any()
    assert uv[3, 0] == pytest.approx(3.5 / 640) and uv[3, 1] == pytest.approx(0.5 / 192) and depth[3] == 4
    uv, depth, valid = sparse_points(_pair_with_points(1000))
    assert valid.all() and depth[0] == 1 and depth[-1] == 1000  # the first and the last, and between
    assert np.all(np.diff(depth) > 0)
    _, _, valid = sparse_points(None)
    assert not valid.any()


def test_a_flip_moves_the_points_with_the_image():
    g = torch.Generator().manual_seed(0)
    frames = torch.rand(3, 3, 8, 12, generator=g)
    K = torch.tensor([[0.6, 0, 0.5], [0, 1.2, 0.5], [0, 0, 1]])
    uv = torch.rand(5, 2, generator=g)
    s = Sample(frames, (0, -1, 1), K, sparse_uv=uv, sparse_depth=torch.ones(5), sparse_valid=torch.ones(5, dtype=bool))
    f = flip_sample(s)
    assert torch.allclose(f.sparse_uv[:, 0], 1 - uv[:, 0]) and torch.equal(f.sparse_uv[:, 1], uv[:, 1])
    # Sampling the flipped image at the flipped points reads what the image had at the points.
    depth = torch.rand(1, 1, 8, 12, generator=g) + 1
    grid = lambda p: (p * 2 - 1)[None, :, None, :]  # noqa: E731
    read = torch.nn.functional.grid_sample(depth, grid(uv), align_corners=False)
    read_flipped = torch.nn.functional.grid_sample(depth.flip(-1), grid(f.sparse_uv), align_corners=False)
    assert torch.allclose(read, read_flipped, atol=1e-6)


def test_a_training_step_adds_the_weighted_sparse_depth_term():
    from dipe.geometry import disp_to_depth
    from dipe.models import DepthNet, PoseNet
    from dipe.objective import ObjectiveConfig
    from dipe.training.step import compute_losses

    torch.manual_seed(0)
    frames = torch.rand(3, 3, 64, 128)
    K = torch.tensor([[0.6, 0, 0.5], [0, 1.2, 0.5], [0, 0, 1]])
    uv = torch.rand(16, 2)
    s = Sample(frames, (0, -1, 1), K, sparse_uv=uv, sparse_depth=torch.rand(16) + 1,
               sparse_valid=torch.ones(16, dtype=torch.bool))
    batch = collate([s, s])
    assert batch.sparse_uv.shape == (2, 16, 2) and batch.sparse_valid.shape == (2, 16)
    depth_net, pose_net = DepthNet(pretrained=False).eval(), PoseNet(pretrained=False).eval()
    off = compute_losses(batch, depth_net, pose_net, ObjectiveConfig())
    on = compute_losses(batch, depth_net, pose_net, ObjectiveConfig(sparse_depth_weight=0.5))
    assert off.sparse_depth_loss is None and on.sparse_depth_loss is not None
    cfg = ObjectiveConfig()
    _, d = disp_to_depth(on.disps[0], cfg.min_depth, cfg.max_depth)
    expect = sparse_depth_loss(d, batch.sparse_uv, batch.sparse_depth, batch.sparse_valid)
    assert float(on.loss) == pytest.approx(float(off.loss) + 0.5 * float(expect), rel=1e-5)
    with pytest.raises(ValueError, match="sparse_depth_weight"):
        ObjectiveConfig(sparse_depth_weight=-1.0)


def test_the_step_length_by_hand_is_the_depths_ratio_to_the_unit_baseline_tracks():
    """Depth 6 at points triangulated at 2 (unit baseline): the camera moved 3 in the depth's units. A step
    of 3 scores 0, one of 1.5 scores log 2; the mean is over images with enough points."""
    from dipe.teacher import pose_length_loss

    uv = torch.rand(2, 20, 2)
    z = torch.full((2, 20), 2.0)
    valid = torch.ones(2, 20, dtype=torch.bool)
    t = torch.tensor([[0.0, 0.0, 3.0], [0.0, 0.0, 1.5]], requires_grad=True)
    got = pose_length_loss(t, _uniform(6.0, b=2), uv, z, valid).detach()
    assert float(got) == pytest.approx(math.log(2) / 2, rel=1e-5)
    # The median keeps a few far-off points (a moving car) from moving the target.
    z_out = z.clone()
    z_out[:, :5] = 100.0
    robust = pose_length_loss(t, _uniform(6.0, b=2), uv, z_out, valid).detach()
    assert float(robust) == pytest.approx(math.log(2) / 2, rel=1e-5)
    # Only the pose learns: the depth gets no gradient, the short step is pulled longer.
    depth = _uniform(6.0, b=2).requires_grad_(True)
    pose_length_loss(t, depth, uv, z, valid).backward()
    assert depth.grad is None or float(depth.grad.abs().sum()) == 0.0
    assert float(t.grad[1, 2]) < 0 and float(t.grad[0].abs().sum()) == 0.0
    # An image with fewer than min_points points is left out; none at all is 0 with a zero gradient.
    few = valid.clone()
    few[1, 3:] = False
    assert float(pose_length_loss(t, _uniform(6.0, b=2), uv, z, few).detach()) == pytest.approx(0.0, abs=1e-6)
    none = pose_length_loss(t, _uniform(6.0, b=2), uv, z, torch.zeros_like(valid)).detach()
    assert float(none) == 0.0
    with pytest.raises(ValueError, match="translation must be"):
        pose_length_loss(t[:1], _uniform(6.0, b=2), uv, z, valid)


def test_a_training_step_adds_the_weighted_step_length_term_on_the_next_frame():
    from dipe.geometry import disp_to_depth
    from dipe.models import DepthNet, PoseNet
    from dipe.objective import ObjectiveConfig
    from dipe.teacher import pose_length_loss
    from dipe.training.step import compute_losses

    torch.manual_seed(0)
    K = torch.tensor([[0.6, 0, 0.5], [0, 1.2, 0.5], [0, 0, 1]])
    s = Sample(torch.rand(3, 3, 64, 128), (0, -1, 1), K, sparse_uv=torch.rand(16, 2),
               sparse_depth=torch.rand(16) + 1, sparse_valid=torch.ones(16, dtype=torch.bool))
    batch = collate([s, s])
    depth_net, pose_net = DepthNet(pretrained=False).eval(), PoseNet(pretrained=False).eval()
    off = compute_losses(batch, depth_net, pose_net, ObjectiveConfig())
    on = compute_losses(batch, depth_net, pose_net, ObjectiveConfig(pose_length_weight=2.0))
    assert off.pose_length_loss is None and on.pose_length_loss is not None and on.sparse_depth_loss is None
    cfg = ObjectiveConfig()
    _, d = disp_to_depth(on.disps[0], cfg.min_depth, cfg.max_depth)
    t_next = on.T_target_to_source[:, batch.source_offsets.index(1), :3, 3]  # the source at +1, not -1
    expect = pose_length_loss(t_next, d, batch.sparse_uv, batch.sparse_depth, batch.sparse_valid)
    assert float(on.loss) == pytest.approx(float(off.loss) + 2.0 * float(expect), rel=1e-5)
    t_prev = on.T_target_to_source[:, batch.source_offsets.index(-1), :3, 3]
    other = pose_length_loss(t_prev, d, batch.sparse_uv, batch.sparse_depth, batch.sparse_valid)
    assert abs(float(other) - float(expect)) > 1e-6
    # A snippet without a next frame has no pair t -> t+1 to measure: the term is left out.
    back = collate([Sample(torch.rand(2, 3, 64, 128), (0, -1), K, sparse_uv=torch.rand(16, 2),
                           sparse_depth=torch.rand(16) + 1, sparse_valid=torch.ones(16, dtype=torch.bool))])
    assert compute_losses(back, depth_net, pose_net, ObjectiveConfig(pose_length_weight=2.0)).pose_length_loss is None
    with pytest.raises(ValueError, match="pose_length_weight"):
        ObjectiveConfig(pose_length_weight=-1.0)


def test_a_step_against_the_two_views_direction_gets_no_length_pull():
    """Tracks in front of both cameras fix the step's sign: a backwards step of the right length would
    score 0 on its length alone, so it is left out rather than held there."""
    from dipe.teacher import pose_length_loss

    uv = torch.rand(2, 20, 2)
    z = torch.full((2, 20), 2.0)
    valid = torch.ones(2, 20, dtype=torch.bool)
    t = torch.tensor([[0.0, 0.0, -1.5], [0.0, 0.0, 1.5]], requires_grad=True)  # target 3 for both
    forward = torch.tensor([[0.0, 0.0, 2.0], [0.0, 0.0, 2.0]])
    assert float(pose_length_loss(t, _uniform(6.0, b=2), uv, z, valid).detach()) == pytest.approx(math.log(2))
    got = pose_length_loss(t, _uniform(6.0, b=2), uv, z, valid, direction=forward)
    assert float(got.detach()) == pytest.approx(math.log(2))  # the mean over the one image that agrees
    got.backward()
    assert float(t.grad[0].abs().sum()) == 0.0 and float(t.grad[1, 2]) < 0
    with pytest.raises(ValueError, match="direction must be"):
        pose_length_loss(t, _uniform(6.0, b=2), uv, z, valid, direction=forward[:1])
