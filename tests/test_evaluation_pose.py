"""Pose runner: ground-truth predictors score 0, known perturbations their known value, plots written."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dipe.evaluation.pose import chain_relative_poses, check_pose_mode, evaluate_pose, window_offsets


def _trajectory(n: int) -> np.ndarray:
    """A car-like path: forward 1 m per frame while turning slowly, camera-to-world [n, 4, 4]."""
    poses, T = [], np.eye(4)
    for i in range(n):
        poses.append(T.copy())
        a = 0.02 * np.sin(i / 15)
        step = np.eye(4)
        step[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
        step[:3, 3] = [0.05 * np.cos(i / 7), 0.0, 1.0]
        T = T @ step
    return np.stack(poses)


def _frames(n: int) -> list[torch.Tensor]:
    """Tiny frames that carry their own index, so a predictor can look up the ground truth."""
    return [torch.full((3, 2, 2), float(i)) for i in range(n)]


def _oracle(gt: np.ndarray, scale: float = 1.0):
    def predict(frames: torch.Tensor, offsets: tuple[int, ...]) -> torch.Tensor:
        out = []
        for clip in frames:
            idx = [int(clip[k, 0, 0, 0]) for k in range(len(offsets))]
            t = idx[0]
            Ts = []
            for s in idx[1:]:
                T = np.linalg.inv(gt[s]) @ gt[t]  # target camera -> source camera
                T[:3, 3] *= scale
                Ts.append(T)
            out.append(np.stack(Ts))
        return torch.from_numpy(np.stack(out))

    return predict


def _constant_velocity(frames: torch.Tensor, offsets: tuple[int, ...]) -> torch.Tensor:
    """Straight ahead at one unit per frame: T_{t->t+o} moves points back by o along z."""
    T = torch.eye(4, dtype=torch.float64).repeat(frames.shape[0], len(offsets) - 1, 1, 1)
    T[:, :, 2, 3] = -torch.tensor([float(o) for o in offsets[1:]], dtype=torch.float64)
    return T


def test_window_offsets_and_chaining():
    assert window_offsets(5) == (0, -2, -1, 1, 2)
    assert window_offsets(3) == (0, -1, 1)
    step = np.eye(4)
    step[2, 3] = -1.0  # points move back: the camera moved forward by 1
    traj = chain_relative_poses(np.stack([step] * 3))
    assert np.allclose(traj[:, 2, 3], [0, 1, 2, 3])


@pytest.mark.parametrize("mode,num_frames", [("pairs", 2), ("all", 5), ("all", 3)])
def test_ground_truth_predictor_scores_zero(tmp_path, mode, num_frames):
    gt = _trajectory(40)
    # Up to scale: a predictor whose translations are 0.3 of the truth still scores 0.
    report = evaluate_pose(_oracle(gt, 0.3), _frames(40), gt, mode, num_frames, out_dir=tmp_path)
    assert report.snippets == (40 - 4 if (mode, num_frames) != ("all", 5) else 36)
    assert report.ate_mean == pytest.approx(0.0, abs=1e-9)
    assert report.trajectory_ate == pytest.approx(0.0, abs=1e-6)
    assert report.trajectory_scale == pytest.approx(1 / 0.3, rel=1e-6)
    for name in ("metrics.json", "metrics.md", "trajectory.png", "trajectory_pred_aligned.txt"):
        assert (tmp_path / name).is_file()
    assert (tmp_path / "trajectory.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_constant_velocity_on_a_straight_path_is_exact_and_a_lateral_drift_is_not():
    straight = np.tile(np.eye(4), (12, 1, 1))
    straight[:, 2, 3] = 0.8 * np.arange(12)
    r = evaluate_pose(_constant_velocity, _frames(12), straight, plot=False)
    assert r.ate_mean == pytest.approx(0.0, abs=1e-12)
    # Ground truth that also drifts sideways by 0.1 per frame on frame 4 of each snippet only is not.
    drift = straight.copy()
    drift[:, 0, 3] = 0.1 * (np.arange(12) % 5 == 4)
    r = evaluate_pose(_constant_velocity, _frames(12), drift, plot=False)
    assert r.ate_mean > 0


def test_segment_errors_on_a_long_trajectory():
    gt = _trajectory(130)
    r = evaluate_pose(_oracle(gt), _frames(130), gt, plot=False)
    assert r.segments > 0 and r.t_err == pytest.approx(0.0, abs=1e-6)
    r = evaluate_pose(_constant_velocity, _frames(130), gt, plot=False)
    assert r.t_err > 0.1 and r.r_err > 0.1


def test_pose_mode_mismatch_is_reported():
    with pytest.raises(ValueError, match="'pairs' mode.*asked for 'all'"):
        check_pose_mode("pairs", 2, "all")
    with pytest.raises(ValueError, match="odd number"):
        check_pose_mode("all", 4)
    with pytest.raises(ValueError, match="unknown pose mode"):
        check_pose_mode("triples", 3)
    with pytest.raises(ValueError, match="one ground-truth pose"):
        evaluate_pose(_constant_velocity, _frames(10), _trajectory(9), plot=False)


@pytest.mark.parametrize(("option", "message"), [(["--snippet", "0"], "snippet length must be an integer >= 2"),
                                                 (["--snippet", "-2"], "snippet length"),
                                                 (["--batch-size", "0"], "batch size must be an integer >= 1"),
                                                 (["--device", "bogus"], "'bogus' is not a device")])
def test_bad_pose_options_fail_before_the_model_is_read(tmp_path, capsys, option, message):
    """The checkpoint does not exist: an error about the option, not about it, shows the order. --snippet 0
    was an IndexError, --batch-size 0 a range() error."""
    from dipe.cli import main

    rc = main(["evaluate", "pose", "--checkpoint", str(tmp_path / "none.ckpt"), "--dataset", "kitti_odom",
               "--data", str(tmp_path), "--sequence", "07", "--out", str(tmp_path / "o"), *option])
    assert rc == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_options_that_would_be_ignored_are_refused(tmp_path, capsys):
    from dipe.cli import main

    base = ["evaluate", "pose", "--checkpoint", str(tmp_path / "none.ckpt"), "--dataset", "kitti_odom",
            "--data", str(tmp_path), "--sequence", "07", "--out", str(tmp_path / "o")]
    assert main([*base, "--stride", "0", "--poses", str(tmp_path / "p.txt")]) == 2
    err = capsys.readouterr().err
    assert "--poses, --stride: options of a video's evaluation, ignored by --dataset kitti_odom" in err
    depth = ["evaluate", "depth", "--checkpoint", str(tmp_path / "none.ckpt"), "--data", str(tmp_path),
             "--out", str(tmp_path / "o"), "--gt", str(tmp_path / "gt.npz")]
    assert main([*depth, "--dataset", "kitti", "--improved-gt"]) == 2
    assert "give --gt FILE or --improved-gt, not both" in capsys.readouterr().err
    assert main([*depth, "--dataset", "folder"]) == 2
    assert "--gt and --improved-gt are KITTI ground truth; folder data" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
