"""Snippets of a trajectory: chaining relative poses and the snippet ATE (docs/method.md#pose-evaluation).

A module of its own below :mod:`dipe.evaluation.pose` and :mod:`dipe.evaluation.two_view_reference`,
which both score snippets.
"""

from __future__ import annotations

import numpy as np

from dipe.evaluation.metrics import ate_snippet

__all__ = ["chain_relative_poses", "chain_steps", "snippet_ates", "snippet_windows"]


def chain_relative_poses(T_next: np.ndarray) -> np.ndarray:
    """``T_{i->i+1}`` ``[N-1, 4, 4]`` -> camera-to-first-camera poses ``[N, 4, 4]`` (``C_0 = I``).

    ``T_{i->i+1}`` maps points of camera i into camera i+1, so ``C_{i+1} = C_i T_{i->i+1}^-1``.
    """
    return chain_steps(np.linalg.inv(np.asarray(T_next)))


def chain_steps(steps: np.ndarray) -> np.ndarray:
    """Steps ``[N-1, 4, 4]`` (camera i+1 in camera i's coordinates) -> camera-to-first-camera poses
    ``[N, 4, 4]``: ``C_0 = I``, ``C_{i+1} = C_i S_i``."""
    poses = [np.eye(4)]
    for step in steps:
        poses.append(poses[-1] @ step)
    return np.stack(poses)


def snippet_windows(poses: np.ndarray, snippet_length: int) -> np.ndarray:
    """Every run of ``snippet_length`` consecutive poses: ``[N, 4, 4]`` -> ``[N - L + 1, L, 4, 4]``."""
    return np.stack([poses[k : k + snippet_length] for k in range(len(poses) - snippet_length + 1)])


def _relative(poses: np.ndarray) -> np.ndarray:
    """Camera-to-world ``[N, 4, 4]`` -> camera-to-first-camera."""
    return np.linalg.inv(poses[0]) @ poses


def snippet_ates(gt_poses: np.ndarray, pred_snippets: np.ndarray) -> np.ndarray:
    """ATE of each snippet; ``gt_poses`` and ``pred_snippets`` are ``[K, L, 4, 4]`` camera-to-any-frame."""
    out = []
    for gt, pred in zip(gt_poses, pred_snippets, strict=True):
        out.append(ate_snippet(_relative(gt)[:, :3, 3], _relative(pred)[:, :3, 3]))
    return np.array(out)
