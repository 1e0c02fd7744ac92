"""Which part of a pose estimate's error is its rotation, its direction of travel or its step lengths.

Each step of a trajectory (camera i+1 in camera i's coordinates) is split into a rotation, a unit direction
of travel and a length. Mixing the parts of the estimate with those of the ground truth and scoring each mix
in the snippet ATE (docs/method.md#pose-evaluation) says what getting one part right would buy, which the
ATE alone cannot: a network can lose to constant velocity through its directions while its rotations are
the geometry's. ``constant`` lengths are every step at the ground truth's mean step, constant velocity's
lengths (the snippet ATE fits one scale per snippet, so any constant scores the same).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dipe.evaluation.metrics import _rotation_angle
from dipe.evaluation.snippets import chain_steps, snippet_ates, snippet_windows

__all__ = ["PoseErrorParts", "StepParts", "mix_steps", "pose_error_parts", "step_parts"]

_SOURCES = ("estimate", "truth")
_LENGTHS = ("estimate", "truth", "constant")


@dataclass(frozen=True)
class StepParts:
    """The steps of a trajectory of N poses: ``rotation [N-1, 3, 3]``, ``direction [N-1, 3]`` (unit; zero
    for a step of no length), ``length [N-1]``."""

    rotation: np.ndarray
    direction: np.ndarray
    length: np.ndarray


def step_parts(poses: np.ndarray) -> StepParts:
    """Split camera-to-world poses ``[N, 4, 4]`` into their steps' rotations, directions and lengths."""
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) < 2:
        raise ValueError(f"need camera-to-world poses [N >= 2, 4, 4], got {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise ValueError("poses contain NaN or inf")
    steps = np.linalg.inv(poses[:-1]) @ poses[1:]
    t = steps[:, :3, 3]
    length = np.linalg.norm(t, axis=1)
    direction = np.divide(t, length[:, None], out=np.zeros_like(t), where=length[:, None] > 1e-12)
    return StepParts(steps[:, :3, :3], direction, length)


def mix_steps(rotation: np.ndarray, direction: np.ndarray, length: np.ndarray) -> np.ndarray:
    """Camera-to-first-camera poses ``[N, 4, 4]`` chained from steps' parts (the inverse of
    :func:`step_parts` up to the first pose)."""
    steps = np.tile(np.eye(4), (len(length), 1, 1))
    steps[:, :3, :3] = rotation
    steps[:, :3, 3] = direction * np.asarray(length, dtype=np.float64)[:, None]
    return chain_steps(steps)


@dataclass(frozen=True)
class PoseErrorParts:
    """Per-step medians of the estimate's errors, and the snippet ATE (mean, metres) of every mix of parts.

    ``ates[(rotation, direction, length)]``: each entry names where that part came from, ``"estimate"`` or
    ``"truth"`` (the length also ``"constant"``); ``("estimate",) * 3`` is the estimate itself and
    ``("truth",) * 3`` the ground truth (0).
    """

    rotation_error_deg: float
    direction_error_deg: float
    length_correlation: float  # Pearson, estimate's step lengths against the truth's; nan for constant ones
    ates: dict[tuple[str, str, str], float]

    def rows(self) -> list[list[str]]:
        """The mixes as table rows (rotation, direction, length, ATE), the estimate first."""
        order = sorted(self.ates, key=lambda k: (k != ("estimate",) * 3, -self.ates[k]))
        return [[*k, f"{self.ates[k]:.4f}"] for k in order]


def pose_error_parts(pred_poses: np.ndarray, gt_poses: np.ndarray, snippet_length: int = 5) -> PoseErrorParts:
    """Decompose an estimate's snippet ATE against the ground truth (both camera-to-world ``[N, 4, 4]``)."""
    pred, gt = step_parts(pred_poses), step_parts(gt_poses)
    if pred.length.shape != gt.length.shape:
        raise ValueError(f"estimate and ground truth differ in length: {len(pred.length) + 1} and "
                         f"{len(gt.length) + 1} poses")
    n = len(gt.length) + 1
    if n < snippet_length:
        raise ValueError(f"trajectory of {n} poses is shorter than a snippet ({snippet_length})")
    truth = mix_steps(gt.rotation, gt.direction, gt.length)
    gt_snips = snippet_windows(truth, snippet_length)
    sources = {"estimate": pred, "truth": gt}
    lengths = {"estimate": pred.length, "truth": gt.length, "constant": np.full_like(gt.length, gt.length.mean())}
    ates = {}
    for r in _SOURCES:
        for d in _SOURCES:
            for length in _LENGTHS:
                poses = mix_steps(sources[r].rotation, sources[d].direction, lengths[length])
                ates[(r, d, length)] = float(np.mean(snippet_ates(gt_snips, snippet_windows(poses, snippet_length))))
    moving = (pred.length > 1e-12) & (gt.length > 1e-12)
    cos = np.sum(pred.direction[moving] * gt.direction[moving], axis=1)
    direction_error = float(np.median(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))) if moving.any() else np.nan
    rotation_error = [_rotation_angle(a.T @ b) for a, b in zip(pred.rotation, gt.rotation, strict=True)]
    varies = all(np.std(x) > 1e-9 * max(np.mean(x), 1e-12) for x in (pred.length, gt.length))  # not round-off
    return PoseErrorParts(
        rotation_error_deg=float(np.degrees(np.median(rotation_error))),
        direction_error_deg=direction_error,
        length_correlation=float(np.corrcoef(pred.length, gt.length)[0, 1]) if varies else float("nan"),
        ates=ates,
    )
