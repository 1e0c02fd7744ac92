"""A step's length from the depth network at the pair's triangulated tracks (``model.pose_length: depth``):
by hand, the translation rescaled with its direction kept, and a pose evaluation of a drive whose speed
changes, scored exactly where the network's constant lengths are not."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dipe.config import RunConfig, validate_config
from dipe.inference.checkpoint import check_inference_overrides
from dipe.teacher import step_length_from_depth, with_step_lengths
from dipe.two_view import PairGeometry, SparseDepth


def _points(n: int, z: float | np.ndarray, size=(32, 16)) -> SparseDepth:
    rng = np.random.default_rng(n)
    xy = rng.uniform(0, 1, (n, 2)) * (np.array(size) - 1)
    return SparseDepth(xy.astype(np.float32), np.broadcast_to(np.asarray(z, np.float32), (n,)).copy(), size)


def test_the_length_is_the_median_ratio_of_depth_to_unit_baseline_depth():
    depth = torch.full((2, 1, 8, 16), 6.0)
    uv = torch.rand(2, 10, 2)
    z = torch.full((2, 10), 2.0)
    z[0, 0] = 50.0  # one bad track: the median ignores it
    valid = torch.ones(2, 10, dtype=torch.bool)
    valid[1, 3:] = False  # 3 points < min_points
    length = step_length_from_depth(depth, uv, z, valid, min_points=8)
    assert length[0].item() == pytest.approx(3.0, rel=1e-5)
    assert torch.isnan(length[1])


def test_with_step_lengths_keeps_direction_and_sign_and_leaves_nan_pairs_alone():
    T = torch.eye(4, dtype=torch.float64).repeat(3, 1, 1)
    T[0, :3, 3] = torch.tensor([0.0, 0.0, -2.0])
    T[1, :3, 3] = torch.tensor([0.6, 0.0, 0.8])
    T[2, :3, 3] = torch.tensor([0.0, 1.0, 0.0])
    out = with_step_lengths(T, torch.tensor([0.5, 3.0, float("nan")], dtype=torch.float64))
    assert torch.allclose(out[0, :3, 3], torch.tensor([0.0, 0.0, -0.5], dtype=torch.float64))
    assert torch.allclose(out[1, :3, 3], torch.tensor([1.8, 0.0, 2.4], dtype=torch.float64))
    assert torch.equal(out[2], T[2]) and torch.equal(out[:, :3, :3], T[:, :3, :3])
    with pytest.raises(ValueError, match="length"):
        with_step_lengths(T, torch.ones(2))


def test_a_drive_that_speeds_up_and_brakes_is_scored_exactly_with_lengths_from_depth():
    from dipe.evaluation.pose import evaluate_pose

    speeds = np.array([0.4, 0.7, 1.1, 1.5, 1.5, 0.9, 0.3, 0.6, 1.2, 0.8, 0.5])
    gt = np.tile(np.eye(4), (len(speeds) + 1, 1, 1))
    gt[1:, 2, 3] = np.cumsum(speeds)  # straight ahead along z, camera-to-world
    scene_depth = 12.0  # every tracked point 12 m ahead of the pair's first camera
    pairs = []
    for s in speeds:
        T = np.eye(4)
        T[2, 3] = -1.0  # T_{i -> i+1}: points move towards the camera; unit length
        # Triangulated with a unit baseline, a point at 12 m reads 12 / s.
        pairs.append(PairGeometry(True, "", T, 100, 90, 0.9, 0.0, 3.0, 3.0, _points(20, scene_depth / s)))
    pairs[5] = PairGeometry(False, "no parallax (median parallax 0.10 px)", np.eye(4), 100, 0, 0.0, 0.0, 0.1, 0.1)
    frames = [torch.zeros(3, 8, 16)] * len(gt)

    def one_metre_forward(frames, offsets):
        T = torch.eye(4).repeat(frames.shape[0], 1, 1, 1)
        T[..., 2, 3] = -1.0
        return T

    def depth_fn(i):  # the depth network's, at its own scale (0.3 of metres) and size
        return torch.full((8, 16), 0.3 * scene_depth)

    network = evaluate_pose(one_metre_forward, frames, gt, plot=False, pose_prior=pairs, prior="two_view_heading")
    depth = evaluate_pose(one_metre_forward, frames, gt, plot=False, pose_prior=pairs, prior="two_view_heading",
                          depth_fn=depth_fn)
    assert network.ate_mean > 0.05
    # Every snippet without the undecided pair is exact; the ones with it keep the network's 1 m there.
    exact = [k for k in range(len(depth.ates)) if not k <= 5 < k + 4]
    assert len(exact) == 4 and np.max(depth.ates[exact]) < 1e-6
    assert np.min(network.ates[exact]) > 0.02 and math.isfinite(depth.ate_mean)


def test_pose_length_is_checked_and_may_be_given_at_inference():
    config = RunConfig()
    config.model.pose_length = "triangulated"
    with pytest.raises(ValueError, match="model.pose_length"):
        validate_config(config)
    assert check_inference_overrides({"model.pose_length": "depth"}) == {"model.pose_length": "depth"}


def test_predict_takes_each_steps_length_from_the_depth_where_the_pair_is_decided(tmp_path, monkeypatch, capsys):
    pytest.importorskip("av", reason="video tests need PyAV: pip install 'dipe[video]'")
    from test_predict import _video
    from test_predict_fixtures import make_checkpoint

    from dipe.apps.predict.runner import _Runner
    from dipe.cli import main
    from dipe.data.calib import read_poses

    ckpt = tmp_path / "prior.ckpt"
    make_checkpoint(ckpt)
    state = torch.load(ckpt, weights_only=True)
    state["dipe_config"]["objective"]["pose_prior"] = "two_view_heading"
    torch.save(state, ckpt)
    video = _video(tmp_path / "drive.mp4", 5)
    z = np.array([4.0, 2.0, 8.0, 0.0])  # unit-baseline depth of every tracked point, per pair; 0: undecided

    def pairs(self, greys):
        h, w = greys[0].shape
        out = []
        for zi in z:
            T = np.eye(4)
            T[2, 3] = -1.0
            if zi > 0:
                out.append(PairGeometry(True, "", T, 100, 90, 0.9, 0.0, 3.0, 3.0, _points(30, zi, (w, h))))
            else:
                out.append(PairGeometry(False, "no parallax", np.eye(4), 100, 0, 0.0, 0.0, 0.1, 0.1))
        return out

    monkeypatch.setattr(_Runner, "two_view_pairs", pairs)
    lengths = {}
    for mode in ("network", "depth"):
        out = tmp_path / mode
        rc = main(["predict", str(video), "--checkpoint", str(ckpt), "--out", str(out), "--trajectory",
                   "--no-progress", "--model.pose_length", mode])
        assert rc == 0, capsys.readouterr().err
        poses = read_poses(out / "drive_poses.txt")
        lengths[mode] = np.linalg.norm(poses[1:, :3, 3] - poses[:-1, :3, 3], axis=1)
    depth = np.stack([np.load(tmp_path / "depth" / f"drive_{i:06d}_depth.npy") for i in range(4)])
    expect = np.median(depth.reshape(4, -1), axis=1) / np.where(z > 0, z, 1.0)
    # The network's depth is near-constant, so the median at the points is near the frame's median.
    np.testing.assert_allclose(lengths["depth"][:3], expect[:3], rtol=0.1)
    assert lengths["depth"][3] == pytest.approx(lengths["network"][3], rel=1e-6)  # undecided: the network's
    assert not np.allclose(lengths["depth"][:3], lengths["network"][:3], rtol=0.1)
