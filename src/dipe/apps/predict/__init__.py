"""``dipe predict``: a trained depth model over pictures and videos, and what it sees written to disk.

:func:`predict_inputs` takes files, folders, globs and videos and writes, per frame,
``<stem>_depth.png`` (magma, percentile normalisation: :func:`dipe.visual.colorize_disparity`) and
``<stem>_depth.npy`` (float32 depth at the input size), on request ``<stem>_points.ply`` (coloured
points); for a video also ``<video>_side_by_side.mp4`` and, with a pose model, the chained camera path
(``<video>_poses.txt`` KITTI, ``<video>_poses_tum.txt`` TUM, ``<video>_trajectory.png``).

An input that cannot be read is reported by name and skipped; the report says which ones failed. The
in-memory API (images -> depth) is the library's: :mod:`dipe.inference`.
"""

from dipe.apps.predict.backend import BACKENDS, BackendChoice, choose_backend
from dipe.apps.predict.camera import K_norm_from_calib, K_norm_from_intrinsics, default_K_norm
from dipe.apps.predict.inputs import (
    IMAGE_EXTENSIONS,
    VIDEO_EXTENSIONS,
    InputItem,
    collect_inputs,
    first_frame,
    frame_size,
    total_frames,
)
from dipe.apps.predict.pointcloud import depth_to_points, read_ply, write_ply
from dipe.apps.predict.report import FailedInput, FrameResult, PredictReport, VideoResult
from dipe.apps.predict.runner import check_predict_options, predict_inputs

__all__ = [
    "BACKENDS",
    "IMAGE_EXTENSIONS",
    "VIDEO_EXTENSIONS",
    "BackendChoice",
    "FailedInput",
    "FrameResult",
    "InputItem",
    "K_norm_from_calib",
    "K_norm_from_intrinsics",
    "PredictReport",
    "VideoResult",
    "check_predict_options",
    "choose_backend",
    "collect_inputs",
    "default_K_norm",
    "depth_to_points",
    "first_frame",
    "frame_size",
    "predict_inputs",
    "read_ply",
    "total_frames",
    "write_ply",
]
