"""CityscapesDataset on a fixture in the dataset's own layout."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image

from dipe.data.cityscapes import CityscapesDataset


def _fixture(root, W=32, H=16):
    img = root / "leftImg8bit_sequence" / "train" / "aachen"
    img.mkdir(parents=True)
    for f in range(17, 22):
        a = np.zeros((H, W, 3), np.uint8)
        a[: H * 3 // 4] = 100
        a[H * 3 // 4 :] = 250  # the bonnet rows that get cropped
        Image.fromarray(a).save(img / f"aachen_000000_{f:06d}_leftImg8bit.png")
    cam = root / "camera" / "train" / "aachen"
    cam.mkdir(parents=True)
    (cam / "aachen_000000_000019_camera.json").write_text(
        json.dumps({"extrinsic": {}, "intrinsic": {"fx": 20.0, "fy": 24.0, "u0": 15.5, "v0": 7.5}})
    )


def test_sequence_frames_crop_and_intrinsics(tmp_path):
    _fixture(tmp_path)
    ds = CityscapesDataset(tmp_path, "train", offsets=(0, -1, 1))
    assert len(ds) == 3  # frames 18, 19, 20
    s = ds[0]
    assert s.frames.shape == (3, 3, 12, 32)  # bottom quarter removed
    assert torch.allclose(s.frames, torch.full_like(s.frames, 100 / 255))
    # fx/W, (u0 + 0.5)/W; fy and cy normalised by the cropped height 12.
    assert torch.allclose(s.K_norm, torch.tensor([[20 / 32, 0, 0.5], [0, 24 / 12, 8 / 12], [0, 0, 1]]))
    r = CityscapesDataset(tmp_path, "train", offsets=(0,), height=6, width=16, crop_bottom=0.0)[0]
    assert r.frames.shape == (1, 3, 6, 16) and r.K_norm[1, 1] == pytest.approx(24 / 16)


def test_missing_camera_or_frames(tmp_path):
    with pytest.raises(FileNotFoundError, match="leftImg8bit_sequence"):
        CityscapesDataset(tmp_path, "train")
    _fixture(tmp_path)
    (tmp_path / "camera" / "train" / "aachen" / "aachen_000000_000019_camera.json").write_text("{}")
    with pytest.raises(ValueError, match="aachen_000000_000019_camera.json"):
        CityscapesDataset(tmp_path, "train")
    with pytest.raises(ValueError, match="no frame has all of the offsets"):
        CityscapesDataset(tmp_path, "train", offsets=(0, -9))
