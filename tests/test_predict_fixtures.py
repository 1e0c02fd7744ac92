"""Checkpoints for the inference tests, written the way ``dipe train`` writes them, from untrained
scratch networks at a tiny input size (no training, no downloaded weights)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from dipe import __version__
from dipe.config import RunConfig, config_to_dict


def make_checkpoint(
    path: Path, height: int = 64, width: int = 96, pose_mode: str = "pairs", offsets=(0, -1, 1), seed: int = 0
) -> Path:
    """A Lightning-layout checkpoint (``state_dict`` with ``depth_net.``/``pose_net.`` prefixes, the run
    config as ``dipe_config``, the version) of randomly initialised ResNet-18 networks."""
    from dipe.training.module import DiPEModule

    config = RunConfig()
    config.data.height, config.data.width, config.data.offsets = height, width, tuple(offsets)
    config.model.pretrained = "scratch"
    config.model.pose_mode = pose_mode
    torch.manual_seed(seed)
    module = DiPEModule(config, pretrained="scratch")
    ckpt = {
        "epoch": 0,
        "global_step": 0,
        "state_dict": module.state_dict(),
        "dipe_config": config_to_dict(config),
        "dipe_version": __version__,
    }
    torch.save(ckpt, path)
    return Path(path)


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Tiny networks gain nothing from intra-op threads, and on a shared, oversubscribed CPU two
    OpenMP threads were measured 10-40x slower than one (barrier spinning). Restored afterwards."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
