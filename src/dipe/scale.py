"""Metric scale without ground truth, from the known height of the camera above the road.

Self-supervised monocular depth is correct only up to one unknown factor. A car-mounted camera sits
at a known height (1.65 m on KITTI and in ``dipe.synth``), and the lower part of a driving image is
mostly road. So: back-project the lower rows of the predicted depth to 3-D, fit a plane to them with
RANSAC (then least squares on the inliers), require that plane to lie below the camera with a roughly
vertical normal (camera y points down), and read the camera height in prediction units as the
distance of the camera centre to the plane. ``scale = camera_height / that``.

Residuals are relative depth errors, so the fit does not depend on the unknown scale and far road
points (whose predicted depth is noisier in metres) are not thrown out wholesale.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["GroundPlane", "backproject_lower_rows", "camera_height_scale", "fit_ground_plane"]


@dataclass(frozen=True)
class GroundPlane:
    """The road plane ``normal . p = height`` in camera coordinates (x right, y down, z forward).

    Attributes:
        normal: unit normal ``[3]`` pointing away from the camera, towards the road (``normal[1] > 0``).
        height: distance of the camera centre to the plane, in the units of the depth it was fitted to.
        tilt_deg: angle between ``normal`` and the camera's y axis.
        inlier_fraction: share of the fitted points within the residual threshold.
        num_points: points the fit saw (after subsampling).
    """

    normal: np.ndarray
    height: float
    tilt_deg: float
    inlier_fraction: float
    num_points: int


def backproject_lower_rows(depth: np.ndarray, K: np.ndarray, rows: float = 0.4) -> np.ndarray:
    """Camera points ``[N, 3]`` of the bottom ``rows`` fraction of ``depth [H, W]`` (``K`` in its pixels).

    Continuous pixel coordinates (centre of pixel ``(i, j)`` at ``(j + 0.5, i + 0.5)``), as in
    :mod:`dipe.geometry`. Non-finite and non-positive depths are dropped.
    """
    H, W = depth.shape
    first = min(H - 1, int(math.floor(H * (1.0 - rows))))
    v, u = np.meshgrid(np.arange(first, H) + 0.5, np.arange(W) + 0.5, indexing="ij")
    z = depth[first:]
    keep = np.isfinite(z) & (z > 0)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    z = z[keep]
    return np.stack([(u[keep] - cx) / fx * z, (v[keep] - cy) / fy * z, z], axis=1)


def _plane(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse-depth coefficients ``w [M, 3]`` -> planes ``n . p = d``: ``(unit normals [M, 3], d [M])``."""
    norm = np.linalg.norm(w, axis=-1)
    return w / norm[:, None], 1.0 / norm


def _residuals(rays: np.ndarray, depth: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Relative depth error ``|z / z_plane - 1| = |z (w . r) - 1|`` of points ``[N]`` for planes ``[M]``."""
    return np.abs(depth[None, :] * (w @ rays.T) - 1.0)


def fit_ground_plane(
    points: np.ndarray,
    threshold: float = 0.02,
    max_tilt_deg: float = 20.0,
    iterations: int = 300,
    max_points: int = 20000,
    seed: int = 0,
) -> GroundPlane:
    """RANSAC plane below the camera through ``points [N, 3]``, refined by least squares on its inliers.

    The plane ``n . p = d`` is fitted in inverse-depth form: with ``p = z r`` (``r = (x/z, y/z, 1)``,
    exact pixel rays), ``1/z = w . r`` with ``w = n / d``, which is linear in ``w``. The residual is the
    relative depth error ``|z (w . r) - 1|``: scale-free and unbiased under multiplicative depth noise
    (a total-least-squares fit of 3-D points is not: depth noise runs along the rays, not isotropically).
    Only planes below the camera whose normal is within ``max_tilt_deg`` of the y axis count, so walls,
    car backs and the sky cannot win.
    """
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be [N, 3], got {points.shape}")
    points = points[np.isfinite(points).all(1) & (points[:, 2] > 0)]
    rng = np.random.default_rng(seed)
    if len(points) > max_points:
        points = points[rng.choice(len(points), max_points, replace=False)]
    if len(points) < 30:
        raise ValueError(f"too few valid points ({len(points)}) in the lower image to fit a ground plane")
    depth = points[:, 2]
    rays = points / depth[:, None]
    cos_tilt = math.cos(math.radians(max_tilt_deg))

    # Candidates from random pixel triples, all solved at once; scored on a subsample.
    pick = rng.integers(0, len(points), size=(iterations, 3))
    A = rays[pick]  # [M, 3, 3]
    ok = np.abs(np.linalg.det(A)) > 1e-12
    w = np.linalg.solve(A[ok], (1.0 / depth[pick[ok]])[..., None])[..., 0]  # [M, 3]
    normal, _ = _plane(w)
    w = w[normal[:, 1] >= cos_tilt]
    if len(w) == 0:
        raise ValueError(
            f"no plane below the camera within {max_tilt_deg} degrees of horizontal among {iterations} "
            "RANSAC candidates: the lower image does not look like a road"
        )
    sub = rng.choice(len(points), min(len(points), 3000), replace=False)
    counts = (_residuals(rays[sub], depth[sub], w) < threshold).sum(1)
    best = w[int(np.argmax(counts))]

    # Refine by least squares on the inliers (which may change the inlier set). The band stays narrow:
    # a kerb or pavement 12 cm above the road is 7% off the plane, and a wider band lets it tilt the fit.
    for _ in range(3):
        inliers = _residuals(rays, depth, best[None])[0] < threshold
        if inliers.sum() < 3:
            break
        design = rays[inliers] * depth[inliers, None]  # rows z r: minimise sum (z (w . r) - 1)^2
        refined = np.linalg.lstsq(design, np.ones(len(design)), rcond=None)[0]
        if _plane(refined[None])[0][0, 1] < cos_tilt:
            break
        best = refined
    inliers = _residuals(rays, depth, best[None])[0] < threshold
    normal, offset = _plane(best[None])
    tilt = math.degrees(math.acos(min(1.0, float(normal[0, 1]))))
    return GroundPlane(
        normal=normal[0], height=float(offset[0]), tilt_deg=tilt, inlier_fraction=float(inliers.mean()),
        num_points=len(points),
    )


def camera_height_scale(
    depth: np.ndarray,
    K: np.ndarray,
    camera_height: float,
    rows: float = 0.4,
    threshold: float = 0.02,
    max_tilt_deg: float = 20.0,
    iterations: int = 300,
    min_inlier_fraction: float = 0.1,
    seed: int = 0,
) -> tuple[float, GroundPlane]:
    """The factor that makes ``depth`` metric, given the camera's height above the road in metres.

    Args:
        depth: predicted depth ``[H, W]`` or ``[1, H, W]`` (numpy or anything ``np.asarray`` takes).
        K: pixel intrinsics ``[3, 3]`` at the resolution of ``depth`` (continuous pixel convention).
        camera_height: metres, e.g. 1.65 on KITTI.
        rows: fraction of image rows, from the bottom, that are back-projected.
        threshold: inlier residual, relative to each point's depth.
        min_inlier_fraction: a plane that explains fewer of the lower points is rejected.

    Returns:
        ``(scale, plane)``: multiply ``depth`` by ``scale``; ``plane`` is the fit in prediction units.
    """
    depth = np.asarray(depth, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    if depth.ndim == 3 and depth.shape[0] == 1:
        depth = depth[0]
    if depth.ndim != 2:
        raise ValueError(f"depth must be [H, W] or [1, H, W], got shape {depth.shape}")
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"K must be a 3x3 camera matrix with positive focal lengths, got {K.tolist()}")
    if not (math.isfinite(camera_height) and camera_height > 0):
        raise ValueError(f"camera height must be a positive number of metres, got {camera_height}")
    if not 0 < rows <= 1:
        raise ValueError(f"rows must be a fraction in (0, 1], got {rows}")
    if np.isnan(depth).any():
        raise ValueError(f"depth contains {int(np.isnan(depth).sum())} NaN values")
    points = backproject_lower_rows(depth, K, rows)
    plane = fit_ground_plane(points, threshold, max_tilt_deg, iterations, seed=seed)
    if plane.inlier_fraction < min_inlier_fraction:
        raise ValueError(
            f"ground plane explains only {plane.inlier_fraction:.0%} of the lower image "
            f"(need {min_inlier_fraction:.0%}): no road to measure the camera height against"
        )
    return camera_height / plane.height, plane
