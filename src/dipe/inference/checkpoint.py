"""A ``dipe train`` checkpoint or model folder -> its run config and networks, ready for inference.

All checkpoint reading goes through :mod:`dipe.models.checkpoint`, the one safe reader (no unpickling).
What a caller may change about a trained model (its input size, the depth range of the disparity-to-depth
conversion) is :data:`INFERENCE_OVERRIDES`; everything else is fixed by the weights, and overriding it is an
error rather than a network that silently disagrees with its config.
"""

from __future__ import annotations

import difflib
import os
from collections.abc import Mapping
from typing import Any

import torch
from torch import nn

from dipe.config import RunConfig, apply_overrides, config_from_dict, config_to_dict
from dipe.models.checkpoint import TrainingCheckpoint, load_networks, read_training_checkpoint

__all__ = ["INFERENCE_OVERRIDES", "check_inference_overrides", "load_checkpoint", "read_checkpoint", "resolve_device"]

#: The config keys a trained model may be given at inference: its input size, its depth range and how a step's
#: length is made where a pose prior holds.
INFERENCE_OVERRIDES = ("data.height", "data.width", "objective.min_depth", "objective.max_depth", "model.pose_length")


def resolve_device(device: str | torch.device = "auto") -> torch.device:
    """``"auto"`` -> CUDA when available, else CPU; a name torch does not know, or a CUDA device that this
    machine lacks, is one ``ValueError`` naming the value (torch would fail later, at the first tensor moved)."""
    if str(device) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        resolved = torch.device(device)
    except (RuntimeError, TypeError):
        raise ValueError(f"--device {device!r} is not a device: auto, cpu, cuda or cuda:N") from None
    if resolved.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise ValueError(f"--device {device}: no CUDA device is available here; use --device cpu or auto")
        if resolved.index is not None and resolved.index >= count:
            raise ValueError(f"--device {device}: this machine has {count} CUDA device(s), 0..{count - 1}")
    return resolved


def check_inference_overrides(overrides: Mapping[str, Any] | None) -> dict[str, Any]:
    """The overrides a trained model accepts (see :data:`INFERENCE_OVERRIDES`), or one error naming the key."""
    overrides = dict(overrides or {})
    for key in overrides:
        if key not in INFERENCE_OVERRIDES:
            close = difflib.get_close_matches(key, INFERENCE_OVERRIDES, n=1)
            hint = f"did you mean --{close[0]}? " if close else ""
            raise ValueError(
                f"config key {key!r} cannot be overridden for a trained model (its weights fix the rest); "
                f"{hint}these can: {', '.join('--' + k for k in INFERENCE_OVERRIDES)}"
            )
    return overrides


def read_checkpoint(path: str | os.PathLike) -> TrainingCheckpoint:
    """The checkpoint's config and network weights, read without unpickling anything
    (:func:`dipe.models.checkpoint.read_training_checkpoint`); a missing or foreign file is one error naming it."""
    return read_training_checkpoint(path)


def load_checkpoint(
    path: str | os.PathLike, overrides: Mapping[str, Any] | None = None
) -> tuple[RunConfig, nn.Module, nn.Module]:
    """A ``dipe train`` checkpoint, a model folder or a published model's name -> ``(config, depth_net,
    pose_net)`` on the CPU, in eval mode, nothing unpickled (:func:`dipe.models.checkpoint.load_networks`).

    A name such as ``"monodepth2/mono_640x192"`` (``dipe models`` lists them) is downloaded and cached on
    first use (:func:`dipe.models.zoo.resolve_model_path`, the one place names are resolved); a path that
    exists wins over a name. ``overrides`` (dotted keys, only :data:`INFERENCE_OVERRIDES`) change the
    returned config, not the weights.
    """
    from dipe.models.zoo import name_hint, resolve_model_path

    overrides = check_inference_overrides(overrides)
    path = resolve_model_path(path)
    if not path.exists():
        raise FileNotFoundError(f"checkpoint not found: {path}{name_hint(path)}")
    config, depth_net, pose_net = load_networks(path)
    if overrides:
        config = config_from_dict(apply_overrides(config_to_dict(config), overrides))
    return config, depth_net, pose_net
