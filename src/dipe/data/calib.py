"""Readers and writers for the KITTI text formats (odometry ``calib.txt``, ``poses/NN.txt``, raw
``calib_cam_to_cam.txt``) that every dataset in this package and the synthetic benchmark share.

Errors name the file and line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def read_kitti_calib(path: str | Path) -> dict[str, np.ndarray]:
    """Parse ``KEY: v1 v2 ...`` lines into float arrays (non-numeric values, e.g. dates, are skipped)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"calibration file not found: {path}")
    out: dict[str, np.ndarray] = {}
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line:
            continue
        if ":" not in line:
            raise ValueError(f"{path}:{lineno}: expected 'KEY: values', got {line[:60]!r}")
        key, value = line.split(":", 1)
        try:
            out[key.strip()] = np.array([float(v) for v in value.split()], dtype=np.float64)
        except ValueError:
            continue  # e.g. "calib_time: 09-Jan-2012 13:57:47"
    return out


def projection_matrix(calib: dict[str, np.ndarray], key: str, path: str | Path = "") -> np.ndarray:
    """The 3x4 projection matrix ``key`` (``P2``, ``P_rect_02``) of a parsed calibration."""
    if key not in calib:
        raise ValueError(f"{path}: no {key} in calibration (has {sorted(calib)})")
    P = calib[key]
    if P.size != 12:
        raise ValueError(f"{path}: {key} must have 12 numbers, got {P.size}")
    P = P.reshape(3, 4)
    if not np.all(np.isfinite(P)) or P[0, 0] <= 0 or P[1, 1] <= 0:
        raise ValueError(f"{path}: {key} is not a valid camera matrix (fx, fy must be positive): {P.tolist()}")
    return P


def read_poses(path: str | Path) -> np.ndarray:
    """KITTI odometry poses: one row-major 3x4 camera-to-world per line -> ``[N, 4, 4]`` float64."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pose file not found: {path}")
    rows, linenos = [], []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            values = [float(v) for v in line.split()]
        except ValueError as exc:
            raise ValueError(f"{path}:{lineno}: not a pose line: {line[:60]!r}") from exc
        if len(values) != 12:
            raise ValueError(f"{path}:{lineno}: expected 12 numbers, got {len(values)}")
        rows.append(values)
        linenos.append(lineno)
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    if rows:
        poses[:, :3, :] = np.asarray(rows).reshape(-1, 3, 4)
    if not np.all(np.isfinite(poses)):
        raise ValueError(f"{path}: poses contain NaN or inf")
    if len(poses):
        # Each 3x3 block must be a rotation (KITTI's 7 significant digits leave ~1e-6); a scaled or sheared one
        # would be aligned and scored as if it were a camera pose.
        R = poses[:, :3, :3]
        error = np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(axis=(1, 2))
        det = np.linalg.det(R)
        bad = np.flatnonzero((error > 1e-3) | (det < 0))
        if len(bad):
            i = int(bad[0])
            raise ValueError(
                f"{path}:{linenos[i]}: not a camera pose: its 3x3 part is no rotation "
                f"(|R^T R - I| = {error[i]:.3g}, det R = {det[i]:.3g})"
            )
    return poses


def poses_of_frames(poses: np.ndarray, indices, path: str | Path, clip: str | Path) -> np.ndarray:
    """The poses of a decoded video's frames ``indices`` (its frame numbers, at its stride); a pose file with
    too few lines for them is an error naming the file and the clip."""
    if len(poses) <= indices[-1]:
        raise ValueError(f"{path}: {len(poses)} poses for the {indices[-1] + 1} frames of {clip}")
    return poses[indices]


def write_poses(path: str | Path, poses: np.ndarray) -> None:
    """Write ``[N, 4, 4]`` (or ``[N, 3, 4]``) camera-to-world poses in KITTI odometry format."""
    poses = np.asarray(poses)
    with open(path, "w") as f:
        for T in poses:
            f.write(" ".join(f"{v:.9e}" for v in T[:3, :4].reshape(-1)) + "\n")


def write_calib(path: str | Path, K: np.ndarray, key: str = "P2") -> None:
    """Write a KITTI-odometry-style ``calib.txt`` with ``P0..P3`` lines equal to ``[K | 0]`` (pixels,
    integer pixel centres as in KITTI's own files); ``key`` is always among them."""
    P = np.zeros((3, 4))
    P[:, :3] = K
    line = " ".join(f"{v:.12e}" for v in P.reshape(-1))
    keys = ["P0", "P1", "P2", "P3"] if key in ("P0", "P1", "P2", "P3") else [key]
    with open(path, "w") as f:
        for k in keys:
            f.write(f"{k}: {line}\n")
