"""A tiny on-disk dataset in the synthetic benchmark's layout, shared by the training tests.

``OUT/<split>/<seq>/image/000000.png``, ``depth/`` (uint16, metres * 256), ``calib.txt``: a textured
fronto-parallel plane at ``depth`` metres seen by a camera sliding sideways, so that consecutive frames
differ by a known, exact horizontal shift and the ground truth is known.
"""

from __future__ import annotations

import json
from pathlib import Path

import lightning as L
import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image

from dipe.data.calib import write_calib


def _texture(height: int, width: int, seed: int) -> np.ndarray:
    """Smooth random colour texture ``[H, W, 3]`` in [0, 1] (blurred noise at a few scales)."""
    g = torch.Generator().manual_seed(seed)
    out = torch.zeros(3, height, width)
    for cell, weight in ((4, 0.5), (8, 0.3), (16, 0.2)):
        coarse = torch.rand(1, 3, height // cell + 2, width // cell + 2, generator=g)
        out += weight * F.interpolate(coarse, size=(height, width), mode="bicubic", align_corners=False)[0]
    return out.clamp(0, 1).permute(1, 2, 0).numpy()


def make_tiny_dataset(
    root: Path,
    splits: dict[str, int] | None = None,
    height: int = 64,
    width: int = 64,
    shift: int = 2,
    depth: float = 10.0,
    seed: int = 0,
) -> Path:
    """Write ``{split: number of frames}`` (one sequence per split) and return ``root``."""
    splits = splits or {"train": 10, "val": 5}
    fx = fy = 0.8 * width
    K = np.array([[fx, 0, width / 2 - 0.5], [0, fy, height / 2 - 0.5], [0, 0, 1]])
    for k, (split, n) in enumerate(splits.items()):
        seq = Path(root) / split / "seq00"
        (seq / "image").mkdir(parents=True, exist_ok=True)
        (seq / "depth").mkdir(parents=True, exist_ok=True)
        tex = _texture(height, width + shift * n + 1, seed + k)
        for i in range(n):
            frame = tex[:, i * shift : i * shift + width]
            Image.fromarray((frame * 255).round().astype(np.uint8)).save(seq / "image" / f"{i:06d}.png")
            Image.fromarray(np.full((height, width), int(depth * 256), dtype=np.uint16)).save(
                seq / "depth" / f"{i:06d}.png"
            )
        write_calib(seq / "calib.txt", K)
    return Path(root)


def tiny_overrides(data_root: Path, out: Path, **extra) -> dict:
    """Overrides for a CPU run of a few steps at 64x64 on :func:`make_tiny_dataset` data."""
    base = {
        "name": "tiny",
        "out": str(out),
        "data.dataset": "folder",
        "data.root": str(data_root),
        "data.height": 64,
        "data.width": 64,
        "data.batch_size": 2,
        "data.val_batch_size": 2,
        "data.num_workers": 0,
        "model.pretrained": "scratch",
        "trainer.accelerator": "cpu",
        "trainer.progress_bar": False,
        "trainer.checkpoint_every_n_steps": 0,
        "log.every_n_steps": 1,
        "log.images_every_n_steps": 0,
        "log.histogram_samples": 2,
    }
    base.update(extra)
    return base


def lr_schedule_run(tmp_path: Path, **keys):
    """A 5-step run at lr 1e-3 on 8 tiny samples, a checkpoint every 2 steps, plus ``keys`` (the lr schedule
    under test), and its metrics file: the set-up of the warm-up's and cool-down's resume tests."""
    from dipe.config import load_config

    root = make_tiny_dataset(tmp_path / "data", {"train": 8})
    extra = {"data.val_split": "", "log.histogram_samples": 0, "log.tensorboard": False, "optim.lr": 1e-3,
             "trainer.max_steps": 5, "trainer.checkpoint_every_n_steps": 2, **keys}  # fmt: skip
    return load_config(None, tiny_overrides(root, tmp_path / "run", **extra)), tmp_path / "run" / "metrics.jsonl"


def logged_lrs(metrics: Path) -> dict[int, float]:
    """The lr each logged training step used, by step (counted from 1: the step just taken)."""
    rows = [json.loads(line) for line in metrics.read_text().splitlines()]
    return {r["step"]: r["lr"] for r in rows if "loss" in r}


def test_tiny_dataset_frames_shift_by_known_amount(tmp_path):
    from dipe.data.folder import FolderDataset

    root = make_tiny_dataset(tmp_path, {"train": 4})
    ds = FolderDataset(root, "train", offsets=(0, -1, 1), height=64, width=64)
    s = ds[1]
    # the next frame is the target moved 2 px left: its columns 0.. equal the target's columns 2..
    assert torch.allclose(s.frames[2][..., :-2], s.frames[0][..., 2:], atol=1 / 255 + 1e-6)
    assert s.depth is not None and torch.allclose(s.depth, torch.full_like(s.depth, 10.0))


class StopAfter(L.Callback):
    """Stops the loop after ``step`` as ``max_time`` does: mid-epoch, then Lightning's epoch-end hooks run."""

    def __init__(self, step: int) -> None:
        self.step = step

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if trainer.global_step == self.step:
            trainer.should_stop = True
