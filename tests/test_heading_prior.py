"""``objective.pose_prior: two_view_heading``: the two views' rotation, and the translation along the optical
axis turned by half the rotation (a forward camera on an arc). Known answers by hand, the chord of a
simulated arc, and the training step and pose evaluation that use it."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dipe.teacher import apply_pose_prior, heading_direction, pose_on_prior
from dipe.two_view import PairGeometry


def _yaw(angle_deg: float, t=(0.0, 0.0, 0.0)) -> torch.Tensor:
    a = math.radians(angle_deg)
    T = torch.eye(4, dtype=torch.float64)
    T[0, 0], T[0, 2], T[2, 0], T[2, 2] = math.cos(a), math.sin(a), -math.sin(a), math.cos(a)
    T[:3, 3] = torch.tensor(t, dtype=torch.float64)
    return T


def _arc_poses(axis, rate: float, n: int) -> np.ndarray:
    """Camera-to-world poses, one per unit of time, of a camera moving at unit speed along its own z axis
    while turning at ``rate`` rad per unit about ``axis`` (in its own frame, at right angles to z)."""
    w = torch.tensor(axis, dtype=torch.float64)
    w = rate * w / w.norm()
    W = torch.tensor([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]], dtype=torch.float64)
    fine = 2000  # the position integrated by the midpoint rule: exact to ~1e-8 at these rates
    poses, R, p = [], torch.eye(3, dtype=torch.float64), torch.zeros(3, dtype=torch.float64)
    step = torch.linalg.matrix_exp(W / fine)
    half = torch.linalg.matrix_exp(W / (2 * fine))
    for _ in range(n):
        P = torch.eye(4, dtype=torch.float64)
        P[:3, :3], P[:3, 3] = R, p
        poses.append(P.numpy())
        for _ in range(fine):
            p = p + (R @ half)[:, 2] / fine
            R = R @ step
    return np.stack(poses)


def test_the_heading_is_the_optical_axis_turned_by_half_the_rotation():
    """By hand: no rotation -> straight ahead; a yaw of 10 degrees -> (sin 5, 0, cos 5) degrees."""
    assert torch.allclose(heading_direction(torch.eye(3, dtype=torch.float64)),
                          torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    a = math.radians(5.0)
    got = heading_direction(_yaw(10.0)[:3, :3])
    assert torch.allclose(got, torch.tensor([math.sin(a), 0.0, math.cos(a)], dtype=torch.float64), atol=1e-12)
    R = torch.stack([_yaw(d)[:3, :3] for d in (-20.0, 0.5, 30.0)])[None]  # any leading shape, unit length
    assert heading_direction(R).shape == (1, 3, 3)
    assert torch.allclose(heading_direction(R).norm(dim=-1), torch.ones(1, 3, dtype=torch.float64))
    with pytest.raises(ValueError, match="must be"):
        heading_direction(torch.eye(4))


@pytest.mark.parametrize("axis", [(0.0, 1.0, 0.0), (0.6, 0.8, 0.0)])
def test_a_camera_on_an_arc_moves_along_its_heading_to_the_next_frame_and_from_the_last(axis):
    """A simulated drive turning 4 degrees per frame (a yaw, or a yaw with a pitch): the translation of
    ``T_target_to_source`` for the source after the target and the one before is along the heading of that
    pose's own rotation (opposite signs), while the plain optical axis is 2 degrees off."""
    P = _arc_poses(axis, math.radians(4.0), 3)
    for source in (2, 0):
        T = torch.from_numpy(np.linalg.inv(P[source]) @ P[1])
        t = T[:3, 3] / T[:3, 3].norm()
        u = heading_direction(T[:3, :3])
        assert abs(float(t @ u)) == pytest.approx(1.0, abs=1e-9)
        assert float(t @ u) * (1 if source == 0 else -1) > 0
        assert math.degrees(math.acos(abs(float(t[2])))) == pytest.approx(2.0, abs=1e-4)


def test_the_heading_prior_keeps_the_length_along_the_heading_and_ignores_the_two_views_direction():
    """By hand: the network says '5 degrees, 2 m forward, 0.3 m right', two views say '10 degrees, towards
    (3, 0, 4)'. The pose turns 15 degrees and moves ``0.3 sin 7.5 + 2 cos 7.5`` along (sin 7.5, 0, cos 7.5)."""
    net = _yaw(5.0, (0.3, 0.0, 2.0)).requires_grad_(True)
    prior = _yaw(10.0, (3.0, 0.0, 4.0))
    T = apply_pose_prior(net[None], prior[None], torch.tensor([True]), "two_view_heading")[0]
    a = math.radians(7.5)
    u = torch.tensor([math.sin(a), 0.0, math.cos(a)], dtype=torch.float64)
    assert torch.allclose(T[:3, :3], _yaw(15.0)[:3, :3], atol=1e-12)
    assert torch.allclose(T[:3, 3], (0.3 * math.sin(a) + 2 * math.cos(a)) * u, atol=1e-9)
    other = prior.clone()
    other[:3, 3] = torch.tensor([-1.0, 0.5, 0.2], dtype=torch.float64)
    again = apply_pose_prior(net[None], other[None], torch.tensor([True]), "two_view_heading")[0]
    assert torch.allclose(again, T, atol=1e-12)
    T[:3, 3].sum().backward()
    assert net.grad[:3, 3].tolist() == pytest.approx((u * u.sum()).tolist(), rel=1e-5)  # eps in the norm
    assert float(net.grad[:3, :3].abs().sum()) > 0  # the direction follows the network's rotation residual
    kept = apply_pose_prior(net[None], prior[None], torch.tensor([False]), "two_view_heading")[0]
    assert torch.equal(kept, net)


def test_the_prior_names_map_to_what_they_keep():
    net, prior, yes = _yaw(5.0, (0.3, 0.0, 2.0))[None], _yaw(10.0, (3.0, 0.0, 4.0))[None], torch.tensor([True])
    assert torch.equal(apply_pose_prior(net, prior, yes, "two_view"), pose_on_prior(net, prior, yes))
    assert torch.equal(apply_pose_prior(net, prior, yes, "two_view_rotation"),
                       pose_on_prior(net, prior, yes, rotation_only=True))
    for bad in ("none", "heading"):
        with pytest.raises(ValueError, match="prior must be one of"):
            apply_pose_prior(net, prior, yes, bad)
    with pytest.raises(ValueError, match="exclude each other"):
        pose_on_prior(net, prior, yes, rotation_only=True, heading=True)
    from dipe.objective import ObjectiveConfig

    assert ObjectiveConfig(pose_prior="two_view_heading").pose_prior == "two_view_heading"


def test_a_training_step_and_a_pose_evaluation_use_the_heading_prior():
    """The step puts the network's poses on the heading prior; the evaluation, told the prior, scores a
    '1 m forward' network on a turning drive as the path itself even where the two views' directions are
    wrong, which the full two-view prior does not."""
    from dipe.data.sample import Sample, collate
    from dipe.evaluation.pose import evaluate_pose
    from dipe.models import DepthNet, PoseNet
    from dipe.objective import ObjectiveConfig
    from dipe.training.step import compute_losses

    torch.manual_seed(0)
    K = torch.tensor([[0.6, 0, 0.5], [0, 1.2, 0.5], [0, 0, 1]])
    two_view = torch.stack([_yaw(4.0, (0.0, 0.0, -1.0)), _yaw(-4.0, (0.1, 0.0, 1.0))]).float()
    batch = collate([Sample(torch.rand(3, 3, 64, 128), (0, -1, 1), K, teacher_T=two_view,
                            teacher_valid=torch.tensor([True, False]))] * 2)
    depth, pose = DepthNet(pretrained=False).eval(), PoseNet(pretrained=False).eval()
    plain = compute_losses(batch, depth, pose, ObjectiveConfig())
    on = compute_losses(batch, depth, pose, ObjectiveConfig(pose_prior="two_view_heading"))
    expect = apply_pose_prior(plain.T_target_to_source, batch.teacher_T, batch.teacher_valid, "two_view_heading")
    assert torch.allclose(on.T_target_to_source, expect, atol=1e-6)
    assert torch.equal(on.T_target_to_source[:, 1], plain.T_target_to_source[:, 1])  # undecided: the network's

    gt = _arc_poses((0.0, 1.0, 0.0), math.radians(6.0), 12)
    rel = [np.linalg.inv(gt[i + 1]) @ gt[i] for i in range(len(gt) - 1)]  # T_{i -> i+1}
    wrong = [T.copy() for T in rel]
    for T in wrong:
        T[:3, 3] = [0.7, 0.0, -0.7]
    pairs = [PairGeometry(True, "", T, 100, 90, 0.9, 6.0, 3.0, 3.0) for T in wrong]
    frames = [torch.zeros(3, 8, 8)] * len(gt)

    def one_metre_forward(frames, offsets):
        T = torch.eye(4).repeat(frames.shape[0], 1, 1, 1)
        T[..., 2, 3] = -1.0
        return T

    heading = evaluate_pose(one_metre_forward, frames, gt, plot=False, pose_prior=pairs, prior="two_view_heading")
    full = evaluate_pose(one_metre_forward, frames, gt, plot=False, pose_prior=pairs)
    assert heading.ate_mean < 1e-5 and full.ate_mean > 0.05
