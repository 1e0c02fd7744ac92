"""The two-view pose teacher: its loss on known rotations and directions, the chaining of pairs into each
sample's source poses, and a training step that uses it."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dipe.data.teacher import teacher_poses
from dipe.teacher import pose_teacher_loss
from dipe.two_view import PairGeometry


def _T(angle_deg: float = 0.0, t=(0.0, 0.0, -1.0)) -> torch.Tensor:
    a = math.radians(angle_deg)
    T = torch.eye(4, dtype=torch.float64)
    T[0, 0], T[0, 2], T[2, 0], T[2, 2] = math.cos(a), math.sin(a), -math.sin(a), math.cos(a)
    T[:3, 3] = torch.tensor(t, dtype=torch.float64)
    return T


def test_the_loss_is_the_rotation_angle_plus_the_direction_angle_and_ignores_length():
    teacher = _T(0.0, (0, 0, -1))[None, None]
    # 2 degrees of rotation, translation 3x as long in the same direction: only the rotation counts.
    pred = _T(2.0, (0, 0, -3))[None, None]
    valid = torch.ones(1, 1, dtype=torch.bool)
    loss = pose_teacher_loss(pred, teacher, valid)
    assert float(loss) == pytest.approx(math.radians(2.0), rel=1e-3)
    # A translation direction 5 degrees off, no rotation: the chord between the unit vectors.
    a = math.radians(5.0)
    pred = _T(0.0, (math.sin(a), 0, -math.cos(a)))[None, None]
    assert float(pose_teacher_loss(pred, teacher, valid)) == pytest.approx(2 * math.sin(a / 2), rel=1e-6)


def test_invalid_pairs_carry_no_loss_and_no_gradient():
    teacher = torch.stack([_T(0.0), _T(0.0)])[None]
    pred = torch.stack([_T(0.0), _T(30.0, (1, 0, 0))])[None].requires_grad_(True)
    valid = torch.tensor([[True, False]])
    loss = pose_teacher_loss(pred, teacher, valid)
    assert float(loss.detach()) == pytest.approx(0.0, abs=1e-6)
    loss.backward()
    assert torch.all(pred.grad[0, 1] == 0)
    with pytest.raises(ValueError, match="valid"):
        pose_teacher_loss(pred, teacher, torch.ones(2, 2))


def _pair(T: np.ndarray, ok: bool = True) -> PairGeometry:
    return PairGeometry(ok, "" if ok else "no parallax", T, 100, 90, 0.9, 0.0, 2.0, 2.0)


def test_source_poses_chain_the_pairs_both_ways():
    rng = np.random.default_rng(0)
    pairs = []
    for _ in range(4):
        T = _T(float(rng.uniform(-3, 3)), tuple(rng.normal(size=3))).numpy()
        T[:3, 3] /= np.linalg.norm(T[:3, 3])
        pairs.append(_pair(T))
    T, valid = teacher_poses(pairs, 2, (0, -2, -1, 1, 2))
    assert valid.all() and T.shape == (4, 4, 4)
    expect = {
        -1: np.linalg.inv(pairs[1].T),
        -2: np.linalg.inv(pairs[0].T) @ np.linalg.inv(pairs[1].T),
        1: pairs[2].T,
        2: pairs[3].T @ pairs[2].T,
    }
    for k, o in enumerate((-2, -1, 1, 2)):
        np.testing.assert_allclose(T[k][:3, :3], expect[o][:3, :3], atol=1e-12)
        direction = expect[o][:3, 3] / np.linalg.norm(expect[o][:3, 3])
        np.testing.assert_allclose(T[k][:3, 3], direction, atol=1e-12)
    pairs[1] = _pair(np.eye(4), ok=False)
    _, valid = teacher_poses(pairs, 2, (0, -2, -1, 1, 2))
    assert list(valid) == [False, False, True, True]


def test_a_training_step_adds_the_weighted_teacher_term():
    from dipe.data.sample import Sample, collate
    from dipe.models import DepthNet, PoseNet
    from dipe.objective import ObjectiveConfig
    from dipe.training.step import compute_losses

    torch.manual_seed(0)
    H, W = 64, 128
    K = torch.tensor([[0.6, 0, 0.5], [0, 1.2, 0.5], [0, 0, 1]])
    frames = torch.rand(3, 3, H, W)
    teacher = torch.stack([_T(0.0), _T(0.0)]).float()
    s = Sample(frames, (0, -1, 1), K, teacher_T=teacher, teacher_valid=torch.tensor([True, True]))
    batch = collate([s, s])
    assert batch.teacher_T.shape == (2, 2, 4, 4) and batch.teacher_valid.shape == (2, 2)
    depth, pose = DepthNet(pretrained=False).eval(), PoseNet(pretrained=False).eval()
    off = compute_losses(batch, depth, pose, ObjectiveConfig())
    on = compute_losses(batch, depth, pose, ObjectiveConfig(pose_teacher_weight=2.0))
    assert off.teacher_loss is None and on.teacher_loss is not None
    expect = pose_teacher_loss(on.T_target_to_source, batch.teacher_T, batch.teacher_valid)
    assert float(on.loss) == pytest.approx(float(off.loss) + 2.0 * float(expect), rel=1e-5)
    with pytest.raises(ValueError, match="pose_teacher_weight"):
        ObjectiveConfig(pose_teacher_weight=-1.0)


def test_the_wrapper_attaches_teacher_poses_and_keeps_the_datasets_checks(tmp_path):
    """On a frame folder: every sample gets [S, 4, 4] teacher poses and validity, and the training data
    check and the split record still see the wrapped dataset."""
    pytest.importorskip("cv2")
    from test_train_fixtures import make_tiny_dataset

    from dipe.data.folder import FolderDataset
    from dipe.data.teacher import TwoViewTeacher
    from dipe.training.data import RunDatasets, check_training_data

    root = make_tiny_dataset(tmp_path / "d", {"train": 8})
    base = FolderDataset(root, "train")
    lines = []
    wrapped = TwoViewTeacher(base, printer=lines.append)
    assert len(wrapped) == len(base) and wrapped.sequences is base.sequences
    assert lines and lines[0].startswith("  pose teacher: two-view geometry decided")
    s = wrapped[0]
    assert s.teacher_T.shape == (2, 4, 4) and s.teacher_valid.shape == (2,) and s.teacher_valid.dtype == torch.bool
    assert torch.equal(s.frames, base[0].frames)
    _, t = base.index[0]
    expect, valid = teacher_poses(wrapped.pairs[0], t, base.offsets)
    assert np.allclose(s.teacher_T.numpy(), expect, atol=1e-6) and list(s.teacher_valid.numpy()) == list(valid)
    report = check_training_data(RunDatasets(train=wrapped, val=None), _config(root, tmp_path))
    assert report is not None and report.usable_samples > 0


def _config(root, tmp_path):
    from test_train_fixtures import tiny_overrides

    from dipe.config import load_config

    return load_config(None, tiny_overrides(root, tmp_path / "run"))


def test_the_prior_takes_rotation_and_direction_from_two_views_and_the_length_from_the_network():
    """By hand: the network says 'no rotation, 2 m forward'; two views say '10 degrees, towards (3, 0, 4)'.
    The pose is the prior's rotation and 2 * 0.8 = 1.6 m along (0.6, 0, 0.8)."""
    from dipe.teacher import pose_on_prior

    net = _T(0.0, (0.0, 0.0, 2.0))
    prior = _T(10.0, (3.0, 0.0, 4.0))
    T = pose_on_prior(net[None], prior[None], torch.tensor([True]))[0]
    assert torch.allclose(T[:3, :3], prior[:3, :3], atol=1e-12)
    assert torch.allclose(T[:3, 3], torch.tensor([0.96, 0.0, 1.28], dtype=torch.float64), atol=1e-6)
    assert torch.equal(T[3], torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64))
    # The network's rotation is a residual on the prior's: R = R_net R_prior.
    T2 = pose_on_prior(_T(5.0, (0.0, 0.0, 2.0))[None], prior[None], torch.tensor([True]))[0]
    assert torch.allclose(T2[:3, :3], _T(15.0)[:3, :3], atol=1e-12)
    # Where two views could not decide, the network's pose stands.
    kept = pose_on_prior(net[None], prior[None], torch.tensor([False]))[0]
    assert torch.equal(kept, net)


def test_the_prior_passes_gradient_only_to_the_length_along_its_direction():
    from dipe.teacher import pose_on_prior

    net = _T(3.0, (0.2, -0.1, 1.0)).requires_grad_(True)
    prior = _T(10.0, (0.0, 0.0, 5.0))
    pose_on_prior(net[None, None], prior[None, None], torch.ones(1, 1, dtype=torch.bool))[0, 0, :3, 3].sum().backward()
    assert net.grad[:3, 3].tolist() == pytest.approx([0.0, 0.0, 1.0])  # x and y of t_net do not matter
    with pytest.raises(ValueError, match="valid must be"):
        pose_on_prior(net[None], prior[None], torch.ones(2, dtype=torch.bool))
    with pytest.raises(ValueError, match="pose_prior must be one of"):
        from dipe.objective import ObjectiveConfig

        ObjectiveConfig(pose_prior="gps")


def _step_on_prior(pose_prior: str, valid: list[bool]):
    """One training step's poses without and with ``objective.pose_prior`` on a batch of two samples."""
    from dipe.data.sample import Sample, collate
    from dipe.models import DepthNet, PoseNet
    from dipe.objective import ObjectiveConfig
    from dipe.training.step import compute_losses

    torch.manual_seed(0)
    K = torch.tensor([[0.6, 0, 0.5], [0, 1.2, 0.5], [0, 0, 1]])
    prior = torch.stack([_T(4.0, (0.0, 0.0, -1.0)), _T(-4.0, (0.1, 0.0, 1.0))]).float()
    s = Sample(torch.rand(3, 3, 64, 128), (0, -1, 1), K, teacher_T=prior, teacher_valid=torch.tensor(valid))
    batch = collate([s, s])
    depth, pose = DepthNet(pretrained=False).eval(), PoseNet(pretrained=False).eval()
    plain = compute_losses(batch, depth, pose, ObjectiveConfig())
    on = compute_losses(batch, depth, pose, ObjectiveConfig(pose_prior=pose_prior))
    return batch, plain, on


def _turning_drive(N: int = 12) -> tuple[list[np.ndarray], np.ndarray]:
    """``T_{i->i+1}`` of a camera moving 1 m forward and turning 6 degrees per frame, and its poses."""
    rel = [_T(6.0, (0.0, 0.0, -1.0)).numpy() for _ in range(N - 1)]
    gt = [np.eye(4)]
    for T in rel:
        gt.append(gt[-1] @ np.linalg.inv(T))
    return rel, np.stack(gt)


def _one_metre_forward(frames, offsets):
    T = torch.eye(4).repeat(frames.shape[0], 1, 1, 1)
    T[..., 2, 3] = -1.0  # T_{i->i+1} of a camera moving forward: the point ahead comes 1 m closer
    return T


def test_a_training_step_puts_the_network_poses_on_the_prior():
    from dipe.teacher import pose_on_prior

    batch, plain, on = _step_on_prior("two_view", [True, False])
    expect = pose_on_prior(plain.T_target_to_source, batch.teacher_T, batch.teacher_valid)
    assert torch.allclose(on.T_target_to_source, expect, atol=1e-6)
    assert torch.equal(on.T_target_to_source[:, 1], plain.T_target_to_source[:, 1])  # undecided: the network's
    assert not torch.allclose(on.T_target_to_source[:, 0], plain.T_target_to_source[:, 0])


def test_a_pose_evaluation_on_the_prior_scores_the_corrected_poses():
    """A turning camera at a steady 1 m per frame forward: a network that only says '1 m forward' is a
    straight line; put on the true pairs' rotation and direction it is the path itself (ATE 0)."""
    from dipe.evaluation.pose import evaluate_pose

    rel, gt = _turning_drive()
    pairs = [PairGeometry(True, "", T, 100, 90, 0.9, 6.0, 3.0, 3.0) for T in rel]
    frames = [torch.zeros(3, 8, 8)] * len(gt)
    alone = evaluate_pose(_one_metre_forward, frames, gt, plot=False)
    on = evaluate_pose(_one_metre_forward, frames, gt, plot=False, pose_prior=pairs)
    assert alone.ate_mean > 0.05 and on.ate_mean < 1e-6
    with pytest.raises(ValueError, match="one pair geometry per neighbouring pair"):
        evaluate_pose(_one_metre_forward, frames, gt, plot=False, pose_prior=pairs[:-1])


def test_the_synthetic_benchmark_gets_teacher_poses_like_a_frame_folder(tmp_path):
    """``dipe demo --objective.pose_prior two_view`` trains on the benchmark: its dataset lists each
    sequence's frames in order and its samples' (sequence, target) index, which the wrapper reads."""
    pytest.importorskip("cv2")
    from dipe.cli import main
    from dipe.data.synth import SynthDataset
    from dipe.data.teacher import TwoViewTeacher

    out = tmp_path / "synth"
    assert main(["synth", "--preset", "tiny", "--out", str(out), "--workers", "1", "--no-progress"]) == 0
    base = SynthDataset(out, "train", offsets=(0, -1, 1))
    seq = base.sequences[0]
    assert [p.name for p in seq.frames] == [f"{i:06d}.png" for i in range(seq.n_frames)]
    assert all(p.is_file() for p in seq.frames)
    assert base.index == [(0, t) for t in range(1, seq.n_frames - 1)]
    wrapped = TwoViewTeacher(base, printer=None)
    assert len(wrapped.pairs[0]) == seq.n_frames - 1
    s, (_, t) = wrapped[2], base.index[2]
    expect, valid = teacher_poses(wrapped.pairs[0], t, base.offsets)
    assert np.allclose(s.teacher_T.numpy(), expect, atol=1e-6) and list(s.teacher_valid.numpy()) == list(valid)
    assert torch.equal(s.frames, base[2].frames)


def test_the_rotation_prior_keeps_the_networks_whole_translation():
    """``two_view_rotation``: the network says '5 degrees, 2 m forward, 0.3 m right'; two views say
    '10 degrees, towards (3, 0, 4)'. The pose turns 15 degrees and moves exactly as the network said."""
    from dipe.teacher import pose_on_prior

    net = _T(5.0, (0.3, 0.0, 2.0)).requires_grad_(True)
    prior = _T(10.0, (3.0, 0.0, 4.0))
    T = pose_on_prior(net[None], prior[None], torch.tensor([True]), rotation_only=True)[0]
    assert torch.allclose(T[:3, :3], _T(15.0)[:3, :3], atol=1e-12)
    assert torch.equal(T[:3, 3], net[:3, 3])
    T[:3, 3].sum().backward()
    assert net.grad[:3, 3].tolist() == [1.0, 1.0, 1.0]  # every component of t_net reaches the loss
    kept = pose_on_prior(net[None], prior[None], torch.tensor([False]), rotation_only=True)[0]
    assert torch.equal(kept, net)


def test_a_training_step_and_a_pose_evaluation_use_the_rotation_prior():
    """The step puts the network's poses on the prior's rotation only; the evaluation, told the network's
    prior, scores a '1 m forward' network on a turning drive as the path itself."""
    from dipe.evaluation.pose import evaluate_pose
    from dipe.teacher import pose_on_prior

    batch, plain, on = _step_on_prior("two_view_rotation", [True, True])
    expect = pose_on_prior(plain.T_target_to_source, batch.teacher_T, batch.teacher_valid, rotation_only=True)
    assert torch.allclose(on.T_target_to_source, expect, atol=1e-6)
    assert torch.equal(on.T_target_to_source[..., :3, 3], plain.T_target_to_source[..., :3, 3])

    rel, gt = _turning_drive()
    # Two views with the right rotation and a wrong direction (half to the side): only the rotation is used.
    wrong = [T.copy() for T in rel]
    for T in wrong:
        T[:3, 3] = [0.7, 0.0, -0.7]
    pairs = [PairGeometry(True, "", T, 100, 90, 0.9, 6.0, 3.0, 3.0) for T in wrong]
    frames = [torch.zeros(3, 8, 8)] * len(gt)
    rot = evaluate_pose(_one_metre_forward, frames, gt, plot=False, pose_prior=pairs, prior="two_view_rotation")
    full = evaluate_pose(_one_metre_forward, frames, gt, plot=False, pose_prior=pairs)
    assert rot.ate_mean < 1e-6 and full.ate_mean > 0.05
