"""KITTI odometry: a fixture in the benchmark's layout and the real sequence 07 sample."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import shared_data
from PIL import Image

from dipe.data.calib import poses_of_frames, read_poses, write_poses
from dipe.data.kitti_odometry import KittiOdometryDataset, camera_offset
from dipe.evaluation.pose import evaluate_pose


def _fixture(root, n=6, W=40, H=16):
    seq = root / "sequences" / "03"
    for cam, mode in (("image_0", "L"), ("image_2", "RGB")):
        (seq / cam).mkdir(parents=True)
        for i in range(n):
            shape = (H, W) if mode == "L" else (H, W, 3)
            Image.fromarray(np.full(shape, 10 * i, np.uint8), mode).save(seq / cam / f"{i:06d}.png")
    P0 = "30 0 19.5 0 0 30 7.5 0 0 0 1 0"
    P2 = "30 0 19.5 1.8 0 30 7.5 0 0 0 1 0"  # camera 2 is 0.06 m to the left of camera 0
    (seq / "calib.txt").write_text(f"P0: {P0}\nP1: {P0}\nP2: {P2}\nP3: {P2}\n")
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 2, 3] = np.arange(n) * 0.5
    (root / "poses").mkdir()
    write_poses(root / "poses" / "03.txt", poses)
    return poses


def test_fixture_greyscale_and_colour(tmp_path):
    poses = _fixture(tmp_path)
    grey = KittiOdometryDataset(tmp_path, "03", offsets=(0, -1, 1), camera=0)
    assert len(grey) == 4  # frames 1..4 have both neighbours
    s = grey[0]
    assert s.frames.shape == (3, 3, 16, 40)
    assert torch.equal(s.frames[:, 0], s.frames[:, 1]) and torch.equal(s.frames[:, 1], s.frames[:, 2])
    assert s.frames[0, 0, 0, 0] == pytest.approx(10 / 255)  # target is frame 1
    assert torch.allclose(s.K_norm, torch.tensor([[30 / 40, 0, 0.5], [0, 30 / 16, 0.5], [0, 0, 1]]))
    assert torch.allclose(s.poses, torch.from_numpy(poses[[1, 0, 2]]).float())
    colour = KittiOdometryDataset(tmp_path, sequences=[3], offsets=(0, 1), camera=2, height=8, width=20)
    c = colour[0]
    assert c.frames.shape == (2, 3, 8, 20)
    # Camera 2 sits at x = -0.06 in camera 0's frame: its poses are camera 0's moved by that offset.
    assert np.allclose(
        camera_offset(np.array([[30, 0, 19.5, 1.8], [0, 30, 7.5, 0], [0, 0, 1, 0.0]]))[0, 3], -0.06
    )
    assert c.poses[0, 0, 3] == pytest.approx(-0.06)


def test_a_sequence_with_too_few_frames_names_its_folder(tmp_path):
    _fixture(tmp_path, n=2)
    folder = tmp_path / "sequences" / "03" / "image_0"
    with pytest.raises(ValueError, match=rf"^{folder}: 2 PNG frames, fewer than the 3 one sample"):
        KittiOdometryDataset(tmp_path, "03", offsets=(0, -1, 1), camera=0)
    for png in folder.glob("*.png"):
        png.unlink()
    with pytest.raises(ValueError, match=rf"^{folder}: 0 PNG frames"):
        KittiOdometryDataset(tmp_path, sequences=[3], offsets=(0, 1), camera=0)


def test_poses_of_a_strided_video_and_too_few_lines():
    poses = np.tile(np.eye(4), (7, 1, 1))
    poses[:, 0, 3] = np.arange(7)  # pose k sits at x = k
    assert poses_of_frames(poses, [0, 3, 6], "p.txt", "v.mp4")[:, 0, 3].tolist() == [0, 3, 6]
    with pytest.raises(ValueError, match=r"^p\.txt: 7 poses for the 8 frames of v\.mp4$"):
        poses_of_frames(poses, [0, 7], "p.txt", "v.mp4")


def test_a_pose_whose_3x3_part_is_no_rotation_is_refused_by_line(tmp_path):
    """5 * I was aligned and scored as a camera pose; a mirror (det -1) too."""
    poses = np.tile(np.eye(4), (4, 1, 1))
    poses[:, 2, 3] = np.arange(4)
    path = tmp_path / "p.txt"
    write_poses(path, poses)
    assert np.allclose(read_poses(path), poses)
    for bad, message in ((5 * np.eye(3), r"\|R\^T R - I\| = 24"), (np.diag([1.0, 1.0, -1.0]), "det R = -1")):
        edited = poses.copy()
        edited[2, :3, :3] = bad
        write_poses(path, edited)
        text = path.read_text()
        path.write_text("\n" + text)  # a blank line first: the line named is the file's, not the pose's index
        with pytest.raises(ValueError, match=r"p\.txt:4: not a camera pose: .*" + message):
            read_poses(path)


def test_split_lines_and_missing_frames(tmp_path):
    _fixture(tmp_path)
    split = tmp_path / "split.txt"
    split.write_text("3 2 l\n3 4 l\n")
    ds = KittiOdometryDataset(tmp_path, split, offsets=(0, -1, 1), camera=0)
    assert [(f.sequence, f.frame, f.camera) for f in ds.frames] == [(3, 2, 0), (3, 4, 0)]
    split.write_text("3 2 l\n3 4 r\n")  # side r is camera 1, absent from the fixture
    with pytest.raises(FileNotFoundError, match=r"image_1/000004\.png.*split\.txt"):
        KittiOdometryDataset(tmp_path, split, offsets=(0, -1, 1), camera=0)
    split.write_text("3 5 l\n")
    with pytest.raises(FileNotFoundError, match=r"000006\.png.*offset \+1"):
        KittiOdometryDataset(tmp_path, split, camera=0)
    (tmp_path / "sequences" / "03" / "calib.txt").unlink()
    with pytest.raises(FileNotFoundError, match="calib.txt"):
        KittiOdometryDataset(tmp_path, "03", camera=0)


def _constant_velocity(frames, offsets):
    T = torch.eye(4, dtype=torch.float64).repeat(frames.shape[0], len(offsets) - 1, 1, 1)
    T[:, :, 2, 3] = -torch.tensor([float(o) for o in offsets[1:]], dtype=torch.float64)
    return T


def test_real_odometry_frames_poses_and_snippet_ate(tmp_path):
    root = shared_data("kitti_odom_sample")
    ds = KittiOdometryDataset(root, "07", offsets=(0, -1, 1), camera=0, height=96, width=320)
    assert len(ds) == 158
    s = ds[10]
    assert s.frames.shape == (3, 3, 96, 320)
    assert torch.equal(s.frames[0, 0], s.frames[0, 2])  # greyscale repeated
    assert s.K_norm[0, 0] == pytest.approx(707.0912 / 1226, rel=1e-6)
    assert s.K_norm[1, 2] == pytest.approx((183.1104 + 0.5) / 370, rel=1e-6)
    file_poses = read_poses(root / "poses" / "07.txt")
    assert file_poses.shape == (1101, 4, 4)
    assert torch.allclose(s.poses, torch.from_numpy(file_poses[[11, 10, 12]]).float())

    gt = ds.camera_poses(7, 0)[:160]
    frames = [torch.zeros(3, 2, 2)] * 160  # the predictors below do not look at the pixels

    ident = evaluate_pose(_ground_truth(gt), _indexed(160), gt, plot=False)
    assert ident.ate_mean == pytest.approx(0.0, abs=1e-9)
    cv = evaluate_pose(_constant_velocity, frames, gt, out_dir=tmp_path)
    # Constant velocity straight ahead against the real drive (0.1..0.85 m per frame, turning):
    # a few centimetres per 5-frame snippet, the scale of the paper's table (0.012..0.017 m).
    assert 0.001 < cv.ate_mean < 0.1
    assert (tmp_path / "trajectory.png").is_file()
    print(
        f"constant-velocity 5-frame ATE on sequence 07 frames 0-159: {cv.ate_mean:.4f} +- {cv.ate_std:.4f} m"
    )


def _indexed(n):
    return [torch.full((3, 2, 2), float(i)) for i in range(n)]


def _ground_truth(gt):
    def predict(frames, offsets):
        out = []
        for clip in frames:
            t = int(clip[0, 0, 0, 0])
            out.append(
                np.stack([np.linalg.inv(gt[int(clip[k, 0, 0, 0])]) @ gt[t] for k in range(1, len(offsets))])
            )
        return torch.from_numpy(np.stack(out))

    return predict
