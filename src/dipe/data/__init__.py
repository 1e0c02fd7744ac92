"""Datasets. Every source yields the same :class:`~dipe.data.sample.Sample`."""

from dipe.data.calib import projection_matrix, read_kitti_calib, read_poses, write_calib, write_poses
from dipe.data.sample import Batch, Sample, collate

__all__ = [
    "Batch",
    "Sample",
    "collate",
    "projection_matrix",
    "read_kitti_calib",
    "read_poses",
    "write_calib",
    "write_poses",
]
