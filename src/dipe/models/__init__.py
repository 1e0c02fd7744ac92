"""Networks: depth (ResNet encoder + U-Net decoder, sigmoid disparity per scale) and pose.

They take tensors and return tensors or small dataclasses; no loss code lives here. ImageNet weights
come from a named file, ``DIPE_IMAGENET_WEIGHTS`` or the torch hub cache, else torchvision's download
(:mod:`dipe.models.weights`). Trained models are read without unpickling: :mod:`dipe.models.checkpoint`
(training checkpoints), :mod:`dipe.models.model_folder` (safetensors), :mod:`dipe.models.import_monodepth2`.

The names below load on first use (PEP 562): :mod:`dipe.models.zoo` and its registry need no torch, so
``dipe models`` lists the published models without the 6 s that torch and torchvision take to import.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from dipe.models.depth import DECODER_WIDTHS, DepthDecoder, DepthNet
    from dipe.models.encoder import ENCODER_LAYERS, ResnetEncoder, multi_image_conv_weight
    from dipe.models.pose import POSE_MODES, POSE_SCALE, PoseDecoder, PoseNet, PoseOutput
    from dipe.models.weights import ENV_VAR, find_imagenet_file, load_imagenet_weights

__all__ = [
    "DECODER_WIDTHS",
    "ENCODER_LAYERS",
    "ENV_VAR",
    "POSE_MODES",
    "POSE_SCALE",
    "DepthDecoder",
    "DepthNet",
    "PoseDecoder",
    "PoseNet",
    "PoseOutput",
    "ResnetEncoder",
    "find_imagenet_file",
    "load_imagenet_weights",
    "multi_image_conv_weight",
]


def __getattr__(name: str) -> Any:
    if name in ("DECODER_WIDTHS", "DepthDecoder", "DepthNet"):
        from dipe.models import depth as module
    elif name in ("ENCODER_LAYERS", "ResnetEncoder", "multi_image_conv_weight"):
        from dipe.models import encoder as module
    elif name in ("POSE_MODES", "POSE_SCALE", "PoseDecoder", "PoseNet", "PoseOutput"):
        from dipe.models import pose as module
    elif name in ("ENV_VAR", "find_imagenet_file", "load_imagenet_weights"):
        from dipe.models import weights as module
    else:
        raise AttributeError(f"module 'dipe.models' has no attribute {name!r}")
    value = getattr(module, name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
