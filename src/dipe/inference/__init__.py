"""Depth and pose from a trained model: the library's public inference API.

- :class:`DepthEstimator` / :class:`PoseEstimator` (``from_checkpoint``, ``predict``) wrap the networks;
- :func:`predict_images` and :func:`to_image_batch` turn images in any form into depth at their own size;
- :func:`sequence_poses` / :func:`relative_poses` give the motion between consecutive frames;
- :class:`DepthEnsemble` averages several depth models' scale-free depths;
- :func:`load_checkpoint` reads a ``dipe train`` checkpoint (config + networks).
"""

from dipe.inference.checkpoint import (
    INFERENCE_OVERRIDES,
    check_inference_overrides,
    load_checkpoint,
    read_checkpoint,
    resolve_device,
)
from dipe.inference.ensemble import DepthEnsemble
from dipe.inference.estimators import DepthEstimator, PoseEstimator, lengths_from_depth, needs_two_view
from dipe.inference.images import DepthModel, DepthPrediction, infer_disparities, predict_images, to_image_batch
from dipe.inference.sequence import relative_poses, sequence_poses

__all__ = [
    "INFERENCE_OVERRIDES",
    "DepthEnsemble",
    "DepthEstimator",
    "DepthModel",
    "DepthPrediction",
    "PoseEstimator",
    "check_inference_overrides",
    "infer_disparities",
    "lengths_from_depth",
    "load_checkpoint",
    "needs_two_view",
    "predict_images",
    "read_checkpoint",
    "relative_poses",
    "resolve_device",
    "sequence_poses",
    "to_image_batch",
]
