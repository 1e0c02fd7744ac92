"""The depth and pose networks of a run, built from its config: one place, used by training, inference,
export and model import alike (so the library never reaches into ``training`` to get a network)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from dipe.models.depth import DepthNet
from dipe.models.pose import PoseNet

if TYPE_CHECKING:
    from dipe.config import RunConfig

__all__ = ["build_networks"]


def build_networks(config: RunConfig, pretrained: str | None = None) -> tuple[torch.nn.Module, torch.nn.Module]:
    """Depth and pose networks of a run (``pretrained`` overrides ``model.pretrained``: "scratch" when the
    weights are about to be loaded from a checkpoint or model folder anyway)."""
    weights = config.model.pretrained if pretrained is None else pretrained
    depth_net = DepthNet(
        num_layers=config.model.num_layers, pretrained=weights, num_scales=config.objective.num_scales
    )
    pose_net = PoseNet(
        mode=config.model.pose_mode,
        num_frames=len(config.data.offsets),
        num_layers=config.model.pose_num_layers,
        pretrained=weights,
        input_downsample=config.model.pose_downsample,
        translation_scale=config.model.pose_translation_scale,
    )
    return depth_net, pose_net
