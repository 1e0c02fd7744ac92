"""FolderDataset: plain frame folders with intrinsics, and the synthetic benchmark's layout."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from PIL import Image

from dipe.data.calib import write_calib, write_poses
from dipe.data.folder import FolderDataset, parse_intrinsics


def _frames(folder, n, W=20, H=10, start=0):
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        Image.fromarray(np.full((H, W, 3), 20 * (i + start), np.uint8)).save(folder / f"{i:06d}.png")


def test_plain_folder_with_intrinsics_option(tmp_path):
    _frames(tmp_path / "video", 5)
    ds = FolderDataset(tmp_path / "video", intrinsics="10,12,9.5,4.5")
    assert len(ds) == 3  # frames 1..3 have both neighbours
    s = ds[0]
    assert s.frames.shape == (3, 3, 10, 20)
    assert s.frames[0, 0, 0, 0] == pytest.approx(20 / 255) and s.frames[1, 0, 0, 0] == 0  # target 1, then 0
    assert torch.allclose(s.K_norm, torch.tensor([[0.5, 0, 0.5], [0, 1.2, 0.5], [0, 0, 1]]))
    # Already-normalised values (all <= 2) are taken as they are.
    n = FolderDataset(tmp_path / "video", intrinsics=(0.58, 1.92, 0.5, 0.5), height=4, width=8)[0]
    assert n.frames.shape == (3, 3, 4, 8) and n.K_norm[1, 1] == pytest.approx(1.92)


def test_subfolders_are_sequences_and_calib_is_found(tmp_path):
    _frames(tmp_path / "a", 3)
    _frames(tmp_path / "b", 4)
    write_calib(tmp_path / "calib.txt", np.array([[10.0, 0, 9.5], [0, 10.0, 4.5], [0, 0, 1]]))
    ds = FolderDataset(tmp_path, offsets=(0, 1))
    assert len(ds) == 2 + 3 and [s.name for s in ds.sequences] == ["a", "b"]
    assert ds[2].name == "b/000000"
    assert ds[0].K_norm[0, 2] == pytest.approx(0.5)


def test_synthetic_benchmark_layout(tmp_path):
    seq = tmp_path / "test" / "seq000"
    _frames(seq / "image", 3)
    (seq / "depth").mkdir()
    (seq / "motion").mkdir()
    for i in range(3):
        Image.fromarray(np.full((10, 20), 256 * (i + 1), np.uint16)).save(seq / "depth" / f"{i:06d}.png")
        Image.fromarray(np.full((10, 20), i % 3, np.uint8)).save(seq / "motion" / f"{i:06d}.png")
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, 0, 3] = [0, 1, 2]
    write_poses(seq / "poses.txt", poses)
    write_calib(seq / "calib.txt", np.array([[10.0, 0, 9.5], [0, 10.0, 4.5], [0, 0, 1]]))
    s = FolderDataset(tmp_path, "test", offsets=(0, -1, 1))[0]
    assert s.depth.shape == (1, 10, 20) and float(s.depth.max()) == pytest.approx(2.0)  # frame 1: 512/256
    assert int(s.motion.max()) == 1
    assert torch.allclose(s.poses[:, 0, 3], torch.tensor([1.0, 0.0, 2.0]))


def test_bad_input(tmp_path):
    with pytest.raises(FileNotFoundError, match="frame folder not found"):
        FolderDataset(tmp_path / "nothing")
    _frames(tmp_path / "v", 3)
    with pytest.raises(FileNotFoundError, match="--intrinsics"):
        FolderDataset(tmp_path / "v")
    for bad in ("1,2,3", "a,b,c,d", "0,1,2,3", "nan,1,1,1"):
        with pytest.raises(ValueError, match="intrinsics"):
            parse_intrinsics(bad)
    (tmp_path / "v" / "000001.png").write_bytes(b"not a png")
    ds = FolderDataset(tmp_path / "v", intrinsics="10,10,5,5")
    with pytest.raises(ValueError, match="000001.png"):
        ds[0]
