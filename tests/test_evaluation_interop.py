"""Handing predictions between tools: --pred-disps / --save-pred-disps (Monodepth2's .npy format), the KITTI
ground-truth convention stated and switchable, pose trajectories as KITTI/TUM files, cityscapes by name."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from test_kitti import DATE, DRIVE, _write_fixture
from test_kitti_odometry import _fixture as _odometry_fixture
from test_predict_fixtures import make_checkpoint, one_thread  # noqa: F401 - autouse fixture
from test_train_fixtures import make_tiny_dataset

import dipe.inference
from dipe.cli import main
from dipe.evaluation.trajectory_io import read_kitti_poses, read_tum_poses


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    return make_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.ckpt", height=64, width=96, seed=4)


@pytest.fixture(scope="module")
def folder_data(tmp_path_factory) -> Path:
    return make_tiny_dataset(tmp_path_factory.mktemp("data"), {"test": 5}, height=64, width=80, depth=12.0)


def _metrics(out: Path) -> dict:
    data = json.loads((out / "metrics.json").read_text())
    return {k: v for k, v in data.items() if isinstance(v, float)}


def test_pred_disps_reproduce_the_direct_evaluation_exactly(tmp_path, checkpoint, folder_data, capsys):
    base = ["evaluate", "depth", "--dataset", "folder", "--data", str(folder_data), "--split", "test"]
    saved = tmp_path / "pred_disps.npy"
    assert main([*base, "--checkpoint", str(checkpoint), "--out", str(tmp_path / "a"), "--save-pred-disps",
                 str(saved)]) == 0
    disps = np.load(saved)
    assert disps.shape == (5, 64, 96) and disps.dtype == np.float32  # the network's size, one per image
    assert main([*base, "--pred-disps", str(saved), "--out", str(tmp_path / "b")]) == 0
    direct, scored = _metrics(tmp_path / "a"), _metrics(tmp_path / "b")
    assert direct and direct == scored  # exactly, every metric
    assert direct["abs_rel"] > 0

    # the saved disparities are 1/depth of the estimator's own predictions
    est = dipe.inference.DepthEstimator.from_checkpoint(checkpoint, device="cpu")
    from dipe.data.folder import FolderDataset

    target = FolderDataset(folder_data, "test", offsets=(0,), height=64, width=96)[2].target
    torch.testing.assert_close(torch.from_numpy(disps[2]), 1.0 / est.predict_batch(target[None])[0, 0])


def test_evaluate_depth_runs_the_checkpoint_at_an_overridden_size(tmp_path, checkpoint, folder_data, capsys):
    base = ["evaluate", "depth", "--dataset", "folder", "--data", str(folder_data), "--split", "test"]
    saved = tmp_path / "pred_disps.npy"
    assert main([*base, "--checkpoint", str(checkpoint), "--data.height", "96", "--data.width", "128",
                 "--out", str(tmp_path / "a"), "--save-pred-disps", str(saved)]) == 0
    assert np.load(saved).shape == (5, 96, 128)  # the network ran at the overridden size, not 64x96
    assert 0 < _metrics(tmp_path / "a")["abs_rel"] < 10
    assert main([*base, "--checkpoint", str(checkpoint), "--data.heigth", "32", "--out", str(tmp_path / "b")]) == 2
    assert "did you mean --data.height" in capsys.readouterr().err
    assert main([*base, "--pred-disps", str(saved), "--data.height", "32", "--out", str(tmp_path / "c")]) == 2
    assert "overrides need --checkpoint" in capsys.readouterr().err
    assert not (tmp_path / "b").exists() and not (tmp_path / "c").exists()


def test_pred_disps_wrong_count_or_shape_says_expected_and_got(tmp_path, folder_data, capsys):
    base = ["evaluate", "depth", "--dataset", "folder", "--data", str(folder_data), "--split", "test",
            "--out", str(tmp_path / "o")]
    few = tmp_path / "few.npy"
    np.save(few, np.full((3, 64, 96), 0.1, np.float32))
    assert main([*base, "--pred-disps", str(few)]) == 2
    err = capsys.readouterr().err
    assert "expected 5" in err and "got 3" in err
    flat = tmp_path / "flat.npy"
    np.save(flat, np.full((64, 96), 0.1, np.float32))
    assert main([*base, "--pred-disps", str(flat)]) == 2
    err = capsys.readouterr().err
    assert "[N, H, W]" in err and "(64, 96)" in err and str(flat) in err
    pickled = tmp_path / "obj.npy"
    np.save(pickled, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    assert main([*base, "--pred-disps", str(pickled)]) == 2
    assert str(pickled) in capsys.readouterr().err
    assert main([*base, "--pred-disps", str(few), "--checkpoint", "x.ckpt"]) == 2
    assert "one of them" in capsys.readouterr().err
    assert not (tmp_path / "o" / "metrics.json").exists()


def test_pred_disps_with_nan_fail_by_map_before_any_image_is_scored(tmp_path, folder_data, monkeypatch, capsys):
    import dipe.evaluation.depth

    def not_reached(*args, **kwargs):
        raise AssertionError("an image was scored before the disparities were checked")

    monkeypatch.setattr(dipe.evaluation.depth, "evaluate_image", not_reached)
    disps = np.full((5, 64, 96), 0.1, np.float32)
    disps[3, 10, 20] = np.nan
    bad = tmp_path / "nan.npy"
    np.save(bad, disps)
    assert main(["evaluate", "depth", "--dataset", "folder", "--data", str(folder_data), "--split", "test",
                 "--out", str(tmp_path / "o"), "--pred-disps", str(bad)]) == 2
    assert "predicted disparities: map 3 contains NaN or inf" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
    disps[3, 10, 20] = 0.1
    disps[4, :2, :3] = -0.5  # e.g. log-depth saved by mistake: 1/d would score it as 1e-3 m or 80 m
    np.save(bad, disps)
    assert main(["evaluate", "depth", "--dataset", "folder", "--data", str(folder_data), "--split", "test",
                 "--out", str(tmp_path / "o"), "--pred-disps", str(bad)]) == 2
    assert "predicted disparities: map 4 has 6 negative values" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
    disps[4] = 0.0  # an array never filled in: every pixel would be clamped "far" and scored as a constant
    np.save(bad, disps)
    assert main(["evaluate", "depth", "--dataset", "folder", "--data", str(folder_data), "--split", "test",
                 "--out", str(tmp_path / "o"), "--pred-disps", str(bad)]) == 2
    assert "predicted disparities: map 4 is all zero" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_pred_disps_npz_archive_and_infinite_cap_are_named(tmp_path, folder_data, capsys):
    base = ["evaluate", "depth", "--dataset", "folder", "--data", str(folder_data), "--split", "test",
            "--out", str(tmp_path / "o")]
    archive = tmp_path / "disps.npz"
    np.savez(archive, pred=np.full((5, 64, 96), 0.1, np.float32), extra=np.zeros(2))
    assert main([*base, "--pred-disps", str(archive)]) == 2
    err = capsys.readouterr().err
    assert f"{archive}: an .npz archive (pred, extra)" in err and "shape None" not in err
    ok = tmp_path / "ok.npy"
    np.save(ok, np.full((5, 64, 96), 0.1, np.float32))
    assert main([*base, "--pred-disps", str(ok), "--cap", "inf"]) == 2
    assert "max_depth < inf, got 0.001, inf" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_save_pred_disps_to_a_folder_fails_before_the_evaluation(tmp_path, folder_data, monkeypatch, capsys):
    """The disparities are written after the evaluation: a name that cannot be a file is refused first."""
    import dipe.evaluation.depth

    def not_reached(*args, **kwargs):
        raise AssertionError("evaluated before --save-pred-disps was checked")

    monkeypatch.setattr(dipe.evaluation.depth, "evaluate_depth", not_reached)
    monkeypatch.setattr(dipe.inference.DepthEstimator, "from_checkpoint", classmethod(not_reached))
    (tmp_path / "a_file").write_text("")
    base = ["evaluate", "depth", "--dataset", "folder", "--data", str(folder_data), "--split", "test",
            "--checkpoint", "c.ckpt", "--out", str(tmp_path / "o"), "--save-pred-disps"]
    assert main([*base, str(tmp_path)]) == 2
    assert f"--save-pred-disps must name a file in a folder, got {tmp_path}\n" in capsys.readouterr().err
    under_a_file = tmp_path / "a_file" / "d.npy"
    assert main([*base, str(under_a_file)]) == 2
    assert f"--save-pred-disps must name a file in a folder, got {under_a_file}" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


class _Gradient:
    """Depth growing to the right and down: a one-pixel shift of the ground truth changes the metrics."""

    height, width = 8, 16

    def predict_batch(self, images):
        B = images.shape[0]
        u = torch.arange(self.width, dtype=torch.float32)[None, :]
        v = torch.arange(self.height, dtype=torch.float32)[:, None]
        return (2.0 + u + 0.5 * v).expand(B, 1, self.height, self.width).clone()


def test_kitti_default_is_the_published_convention_and_says_so(tmp_path, monkeypatch, capsys):
    from dipe.data.kitti import KittiRawDataset
    from dipe.evaluation.depth import DepthOptions, evaluate_depth

    monkeypatch.setattr(
        dipe.inference.DepthEstimator, "from_checkpoint", classmethod(lambda cls, p, **options: _Gradient())
    )
    _write_fixture(tmp_path / "kitti")
    split = tmp_path / "one.txt"
    split.write_text(f"{DATE}/{DRIVE} 1 l\n")
    argv = ["evaluate", "depth", "--checkpoint", "c", "--dataset", "kitti", "--data", str(tmp_path / "kitti"),
            "--split", str(split), "--no-crop"]
    assert main([*argv, "--out", str(tmp_path / "default")]) == 0
    shown = capsys.readouterr().out
    assert "published pixel convention" in shown and "--gt-convention corrected" in shown
    assert main([*argv, "--out", str(tmp_path / "corr"), "--gt-convention", "corrected"]) == 0
    assert "corrected pixel convention" in capsys.readouterr().out

    def library(legacy: bool) -> float:
        ds = KittiRawDataset(tmp_path / "kitti", split, offsets=(0,), height=8, width=16, depth="velodyne",
                             legacy_minus_one=legacy)
        return evaluate_depth(_Gradient().predict_batch, ds, DepthOptions(crop="none")).metrics["abs_rel"]

    default, corrected = _metrics(tmp_path / "default")["abs_rel"], _metrics(tmp_path / "corr")["abs_rel"]
    assert default == pytest.approx(library(True), rel=1e-12)
    assert corrected == pytest.approx(library(False), rel=1e-12)
    assert default != pytest.approx(corrected, rel=1e-6)
    md = (tmp_path / "default" / "metrics.md").read_text()
    assert "Ground truth: KITTI Velodyne" in md
    assert "published" in json.loads((tmp_path / "default" / "metrics.json").read_text())["options"]["ground_truth"]
    assert main([*argv, "--out", str(tmp_path / "x"), "--gt-convention", "corrected", "--improved-gt"]) == 2


class _WobblyPose:
    """Forward motion with a per-pair wobble, so the estimate differs from the ground truth."""

    height, width, pose_mode, num_frames = 8, 16, "pairs", 3

    def predict(self, frames, offsets):
        B = frames.shape[0]
        T = torch.eye(4, dtype=torch.float64).repeat(B, len(offsets) - 1, 1, 1)
        wobble = frames[:, 1].mean(dim=(1, 2, 3)).double()
        T[:, 0, 2, 3] = -(0.5 + 0.3 * wobble)
        T[:, 0, 0, 3] = 0.05 * wobble
        return T


def _curved_odometry(root: Path, n: int = 8) -> None:
    """The odometry fixture with a curving ground-truth path (a straight line cannot be Sim(3)-aligned)."""
    from dipe.evaluation.trajectory_io import write_kitti_poses

    _odometry_fixture(root, n=n)
    poses = np.tile(np.eye(4), (n, 1, 1))
    i = np.arange(n)
    poses[:, 0, 3], poses[:, 2, 3] = 0.4 * np.sin(i / 2.0), 0.5 * i
    write_kitti_poses(root / "poses" / "03.txt", poses)


def _sim3_ate(gt: np.ndarray, est: np.ndarray) -> float:
    """Umeyama with scale on positions, then RMSE (what `evo_ape -as` reports), written independently."""
    mu_g, mu_e = gt.mean(0), est.mean(0)
    G, E = gt - mu_g, est - mu_e
    U, D, Vt = np.linalg.svd(G.T @ E / len(gt))
    S = np.eye(3)
    S[2, 2] = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    R = U @ S @ Vt
    s = np.trace(np.diag(D) @ S) / (E**2).sum(1).mean()
    aligned = s * (R @ est.T).T + (mu_g - s * R @ mu_e)
    return float(np.sqrt(((aligned - gt) ** 2).sum(1).mean()))


def _evaluate_wobbly_pose(tmp_path, monkeypatch):
    """``dipe evaluate pose`` of the wobbly estimator on the curved odometry fixture -> its output folder."""
    monkeypatch.setattr(
        dipe.inference.PoseEstimator, "from_checkpoint", classmethod(lambda cls, p, **options: _WobblyPose())
    )
    _curved_odometry(tmp_path / "odom")
    out = tmp_path / "pose"
    assert main(["evaluate", "pose", "--checkpoint", "c", "--dataset", "kitti_odom", "--data",
                 str(tmp_path / "odom"), "--sequence", "03", "--camera", "0", "--out", str(out)]) == 0
    return out


def test_evaluate_pose_writes_unaligned_trajectories_other_tools_read(tmp_path, monkeypatch):
    out = _evaluate_wobbly_pose(tmp_path, monkeypatch)
    pred, gt = read_kitti_poses(out / "trajectory_pred.kitti.txt"), read_kitti_poses(out / "trajectory_gt.kitti.txt")
    assert pred.shape == gt.shape == (8, 4, 4)
    np.testing.assert_allclose(pred[0], np.eye(4), atol=1e-12)  # unaligned: starts at the origin
    aligned = np.loadtxt(out / "trajectory_pred_aligned.txt").reshape(-1, 3, 4)
    assert not np.allclose(aligned[:, :, 3], pred[:, :3, 3], atol=1e-3)  # really before alignment
    report = json.loads((out / "metrics.json").read_text())
    assert report["trajectory_ate"] > 1e-4
    assert _sim3_ate(gt[:, :3, 3], pred[:, :3, 3]) == pytest.approx(report["trajectory_ate"], rel=1e-6)
    stamps, tum = read_tum_poses(out / "trajectory_pred.tum.txt")
    np.testing.assert_allclose(stamps, np.arange(8))
    np.testing.assert_allclose(tum, pred, atol=1e-8)
    np.testing.assert_allclose(read_tum_poses(out / "trajectory_gt.tum.txt")[1], gt, atol=1e-8)


def test_cityscapes_is_registered_with_a_packaged_config(tmp_path):
    from test_cityscapes import _fixture as _cityscapes_fixture

    from dipe.config import load_config
    from dipe.data.registry import build_dataset

    config = load_config("cityscapes")
    assert config.data.dataset == "cityscapes" and config.model.pretrained == "imagenet"
    assert (config.data.height, config.data.width) == (192, 512)
    _cityscapes_fixture(tmp_path)
    ds = build_dataset("cityscapes", str(tmp_path), "train", (0, -1, 1), 64, 128, config.data.options)
    assert len(ds) == 3 and ds[0].frames.shape == (3, 3, 64, 128)


def test_evo_reproduces_the_trajectory_ate(tmp_path, monkeypatch):
    """Optional cross-check with evo (`pip install evo`): its Sim(3)-aligned APE of our files is our ATE."""
    trajectory = pytest.importorskip("evo.core.trajectory", reason="evo is not installed (optional)")
    metrics = pytest.importorskip("evo.core.metrics", reason="evo is not installed (optional)")
    out = _evaluate_wobbly_pose(tmp_path, monkeypatch)
    gt = trajectory.PosePath3D(poses_se3=list(read_kitti_poses(out / "trajectory_gt.kitti.txt")))
    est = trajectory.PosePath3D(poses_se3=list(read_kitti_poses(out / "trajectory_pred.kitti.txt")))
    est.align(gt, correct_scale=True)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((gt, est))
    ours = json.loads((out / "metrics.json").read_text())["trajectory_ate"]
    assert ape.get_statistic(metrics.StatisticsType.rmse) == pytest.approx(ours, rel=1e-6)
