"""Depth scored against points triangulated with ground-truth poses: a check of learnt depth for footage
that has poses but no depth sensor (KITTI odometry, a user's clip with ``--poses``).

KLT tracks are chained over ``gap`` frames and triangulated with the ground-truth motion between the first
and the last. A point is kept where its two rays meet at ``min_angle_deg`` or more (depth error about 4% at
1 degree for a 0.5 px track error) and it reprojects within ``max_reproj_px`` in both views. The points lie
mostly off the direction of travel (parked cars, walls, the road's edges); moving objects are not removed.
A prediction is median-scaled per frame at the points. The metrics are taken over all the points of all
scored frames.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dipe.two_view import SparseDepth, TwoViewConfig, corners, read_grey, require_cv2, to_grey_uint8, track_points

__all__ = [
    "HeldOutDepth",
    "chained_tracks",
    "held_out_depth",
    "point_scores",
    "row_prior_of_points",
    "score_at_points",
    "triangulate_with_poses",
    "triangulated_frames",
]

CONSTANT = "one depth for every pixel"
ROW_PRIOR = "row prior (training frames' points)"


def chained_tracks(greys: Sequence[np.ndarray], config: TwoViewConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Corners of the first image tracked frame to frame to the last, each step checked as the pairs of
    :func:`dipe.two_view.pair_geometry` are (:func:`dipe.two_view.track_points`): pixels ``[N, 2]`` in the
    first image and in the last."""
    start = corners(greys[0], config)
    now, alive = start, np.ones(len(start), bool)
    for a, b in zip(greys[:-1], greys[1:], strict=True):
        now, good = track_points(a, b, now, config)
        alive &= good
    return start[alive].astype(np.float64), now[alive].astype(np.float64)


def triangulate_with_poses(
    p0: np.ndarray, p1: np.ndarray, K: np.ndarray, T_ab: np.ndarray, size: tuple[int, int],
    min_angle_deg: float = 1.0, max_reproj_px: float = 1.0, depth_range: tuple[float, float] = (1.0, 80.0),
) -> SparseDepth:
    """Metric depth in view a of matches ``p0`` -> ``p1`` ``[N, 2]``, given the true motion ``T_{a->b}``
    (metres); only well-conditioned points are kept (see the module docstring). ``size``: (width, height)."""
    cv2 = require_cv2()
    if not len(p0):
        return SparseDepth(np.zeros((0, 2), np.float32), np.zeros(0, np.float32), size)
    X = cv2.triangulatePoints(K @ np.eye(4)[:3], K @ T_ab[:3], p0.T.astype(np.float64), p1.T.astype(np.float64))
    X = X[:3] / X[3]
    Xb = T_ab[:3, :3] @ X + T_ab[:3, 3:4]
    centre_b = -T_ab[:3, :3].T @ T_ab[:3, 3]
    ray_b = X - centre_b[:, None]
    cos = (X * ray_b).sum(0) / np.maximum(np.linalg.norm(X, axis=0) * np.linalg.norm(ray_b, axis=0), 1e-12)
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    with np.errstate(divide="ignore", invalid="ignore"):
        err_a = np.linalg.norm(((K @ X)[:2] / (K @ X)[2]).T - p0, axis=1)
        err_b = np.linalg.norm(((K @ Xb)[:2] / (K @ Xb)[2]).T - p1, axis=1)
    depth = X[2]
    good = (
        (Xb[2] > 0) & (angle >= min_angle_deg) & (np.maximum(err_a, err_b) <= max_reproj_px)
        & (depth > depth_range[0]) & (depth < depth_range[1])
    )
    return SparseDepth(p0[good].astype(np.float32), depth[good].astype(np.float32), size)


def triangulated_frames(
    frames: Sequence[str | Path | np.ndarray], K: np.ndarray, poses: np.ndarray, targets: Sequence[int], gap: int = 5
) -> dict[int, SparseDepth]:
    """Triangulated points of each target frame ``t`` (tracked to ``t + gap``); ``frames`` image files or
    arrays (any layout :func:`dipe.two_view.to_grey_uint8` takes); ``poses`` camera-to-world ``[N, 4, 4]``
    in metres, one per frame; targets without ``gap`` frames after them are left out."""
    cache: dict[int, np.ndarray] = {}

    def grey(i: int) -> np.ndarray:
        if i not in cache:
            f = frames[i]
            cache[i] = read_grey(f) if isinstance(f, (str, Path)) else to_grey_uint8(f)
        return cache[i]

    out: dict[int, SparseDepth] = {}
    for t in targets:
        if t + gap >= min(len(frames), len(poses)):
            continue
        greys = [grey(i) for i in range(t, t + gap + 1)]
        p0, p1 = chained_tracks(greys)
        T_ab = np.linalg.inv(poses[t + gap]) @ poses[t]
        out[t] = triangulate_with_poses(p0, p1, K, T_ab, (greys[0].shape[1], greys[0].shape[0]))
        for i in [i for i in cache if i < t + 1]:
            del cache[i]
    return out


def _pixel(coords: np.ndarray, size: int) -> np.ndarray:
    """Nearest pixel index of coordinates (OpenCV's: pixel centres at integers), clamped to ``[0, size)``."""
    return np.clip(np.round(coords).astype(int), 0, size - 1)


def row_prior_of_points(points: Mapping[int, SparseDepth], height: int) -> np.ndarray:
    """Mean point depth per image row ``[height]``, rows without points interpolated from their neighbours."""
    total, count = np.zeros(height), np.zeros(height)
    for p in points.values():
        rows = _pixel(p.xy[:, 1], height)
        np.add.at(total, rows, p.depth)
        np.add.at(count, rows, 1)
    if not count.any():
        raise ValueError("row prior: no triangulated points in the prior's frames")
    filled = count > 0
    return np.interp(np.arange(height), np.flatnonzero(filled), total[filled] / count[filled])


def point_scores(pred: np.ndarray, gt: np.ndarray) -> tuple[float, float, float]:
    """Sums over the points of AbsRel, squared log error and ``delta < 1.25``, ``pred`` median-scaled to
    ``gt`` first (sums, so that frames can be pooled by their points)."""
    pred = np.asarray(pred, np.float64) * np.median(gt) / np.median(pred)
    gt = np.asarray(gt, np.float64)
    ratio = np.maximum(pred / gt, gt / pred)
    return float(np.sum(np.abs(pred - gt) / gt)), float(np.sum(np.log(pred / gt) ** 2)), float(np.sum(ratio < 1.25))


def score_at_points(
    depth_at: Callable[[int, np.ndarray], np.ndarray], points: Mapping[int, SparseDepth]
) -> dict[str, float]:
    """``abs_rel``, ``rmse_log`` and ``a1`` over all points; ``depth_at(t, xy)`` gives the prediction at
    pixels ``xy`` ``[N, 2]`` of frame ``t``."""
    total, n = np.zeros(3), 0
    for t, p in points.items():
        if len(p):
            total += point_scores(depth_at(t, p.xy), p.depth)
            n += len(p)
    if n == 0:
        raise ValueError("no triangulated points to score")
    return {"abs_rel": total[0] / n, "rmse_log": float(np.sqrt(total[1] / n)), "a1": total[2] / n}


@dataclass
class HeldOutDepth:
    """Scores of a depth predictor and its references at triangulated points (:func:`held_out_depth`)."""

    frames: list[int]  # the scored frames
    points: int  # triangulated points over them
    results: dict[str, dict[str, float]]  # predictor -> abs_rel, rmse_log, a1


def held_out_depth(
    depth_maps: Mapping[str, Callable[[int], np.ndarray]],
    frames: Sequence[str | Path | np.ndarray], K: np.ndarray, poses: np.ndarray,
    score: Sequence[int], prior: Sequence[int], gap: int = 5,
) -> HeldOutDepth:
    """Each ``depth_maps[name](t)`` (the depth ``[H, W]`` of frame ``t`` at the frames' size) scored at the
    points triangulated on ``score`` frames, beside one depth for every pixel and the row prior of the
    points on ``prior`` frames. Only frames whose tracks end inside their own range are used, so that the
    held-out frames never shape the prior."""
    score = [t for t in score if t + gap in score]
    prior = [t for t in prior if t + gap in prior]
    scored = triangulated_frames(frames, K, poses, score, gap)
    if not scored:
        raise ValueError(f"no frame of the scored range has {gap} frames after it, inside the range, to "
                         "triangulate with")
    some = next(iter(scored.values()))
    height = some.size[1]
    row_prior = row_prior_of_points(triangulated_frames(frames, K, poses, prior, gap), height)

    def sample(depth: np.ndarray, xy: np.ndarray) -> np.ndarray:
        return depth[_pixel(xy[:, 1], depth.shape[0]), _pixel(xy[:, 0], depth.shape[1])]

    results = {name: score_at_points(lambda t, xy, fn=fn: sample(fn(t), xy), scored) for name, fn in depth_maps.items()}
    results[ROW_PRIOR] = score_at_points(lambda t, xy: row_prior[_pixel(xy[:, 1], height)], scored)
    results[CONSTANT] = score_at_points(lambda t, xy: np.ones(len(xy)), scored)
    return HeldOutDepth(sorted(scored), sum(len(p) for p in scored.values()), results)
