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

# Split files (issue 5).
from dipe.data.splits import SplitEntry, read_split  # noqa: E402

__all__ += ["SplitEntry", "read_split"]
