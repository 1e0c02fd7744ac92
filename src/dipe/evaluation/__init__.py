"""Evaluation: metrics as pure functions over arrays, runners that write JSON and Markdown reports."""

from dipe.evaluation.metrics import (
    DEPTH_METRICS,
    ate_snippet,
    compute_scale,
    depth_metrics,
    eigen_crop_mask,
    garg_crop_mask,
    kitti_segment_errors,
    umeyama_alignment,
)

__all__ = [
    "DEPTH_METRICS",
    "ate_snippet",
    "compute_scale",
    "depth_metrics",
    "eigen_crop_mask",
    "garg_crop_mask",
    "kitti_segment_errors",
    "umeyama_alignment",
]
