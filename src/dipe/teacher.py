"""Classical geometry as a teacher for the pose network ("Supervising the new with the old", Klodt &
Vedaldi, ECCV 2018): not part of DiPE, off unless ``objective.pose_teacher_weight`` is above 0 or
``objective.pose_prior`` is not ``none``.

Two views fix the camera's rotation and the *direction* of its translation, never its length. The teacher
term therefore pulls the predicted rotation and translation direction towards the two-view ones
(:mod:`dipe.two_view`) and leaves the length, and so the scale of depth, to the photometric loss. Both parts
are angles in radians: the rotation's ``||R_pred - R_teacher||_F / sqrt(2)`` (the rotation angle for small
angles) and the distance between unit translations (the angle between them for small angles). Pairs the
geometry could not decide carry ``valid = False`` and no loss.

The prior (:func:`pose_on_prior`) goes further and takes the rotation and the direction from the two views
outright: the pose network then corrects the rotation by a residual and gives only the translation's
length, the one thing two views cannot know and the photometric loss can. ``two_view_heading`` takes the
rotation alone from the two views and the direction from the vehicle's motion instead (:func:`heading_direction`):
a camera that looks along its direction of travel, on a path of constant curvature over one step, moves along
its optical axis turned by half the step's rotation (the chord of an arc; Scaramuzza et al., "Real-time
monocular visual odometry for on-road vehicles with 1-point RANSAC", ICRA 2009). That holds for a camera
mounted along a car's direction of travel (the synthetic benchmark's), not for one mounted a degree or two
off it (KITTI's, docs/results.md) nor for a hand-held one.

The sparse depth term (:func:`sparse_depth_loss`, ``objective.sparse_depth_weight``) is the same idea for
depth: the two views' inlier tracks, triangulated (:class:`dipe.two_view.SparseDepth`), give the depth of a
few hundred points per frame up to one scale, and the term pulls the predicted depth's *shape* at those
points towards them, never its scale.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = [
    "POSE_PRIORS", "apply_pose_prior", "heading_direction", "pose_length_loss", "pose_on_prior", "pose_teacher_loss",
    "sparse_depth_loss", "step_length_from_depth", "with_step_lengths",
]

POSE_PRIORS = ("none", "two_view", "two_view_rotation", "two_view_heading")


def pose_teacher_loss(T_pred: Tensor, T_teacher: Tensor, valid: Tensor, eps: float = 1e-6) -> Tensor:
    """Mean rotation and translation-direction error of the predicted poses against the teacher's.

    Args:
        T_pred: ``[B, S, 4, 4]`` predicted ``T_target_to_source``.
        T_teacher: ``[B, S, 4, 4]`` the teacher's, same order (its translation's length is ignored).
        valid: ``[B, S]`` bool (or 0/1): which teacher poses to use.

    Returns:
        A scalar in radians (0 when no pair is valid, with a gradient of 0).
    """
    if T_pred.shape != T_teacher.shape or T_pred.shape[-2:] != (4, 4):
        raise ValueError(f"T_pred and T_teacher must both be [B, S, 4, 4], got {tuple(T_pred.shape)}, "
                         f"{tuple(T_teacher.shape)}")
    if tuple(valid.shape) != tuple(T_pred.shape[:2]):
        raise ValueError(f"valid must be [B, S] = {tuple(T_pred.shape[:2])}, got {tuple(valid.shape)}")
    w = valid.to(T_pred.dtype)
    T_teacher = T_teacher.to(T_pred.dtype)
    rot = torch.linalg.matrix_norm(T_pred[..., :3, :3] - T_teacher[..., :3, :3]) / math.sqrt(2.0)
    t_pred = T_pred[..., :3, 3]
    t_teacher = T_teacher[..., :3, 3]
    u_pred = t_pred / (t_pred.norm(dim=-1, keepdim=True) + eps)
    u_teacher = t_teacher / (t_teacher.norm(dim=-1, keepdim=True) + eps)
    direction = (u_pred - u_teacher).norm(dim=-1)
    return ((rot + direction) * w).sum() / w.sum().clamp(min=1.0)


def heading_direction(R: Tensor, eps: float = 1e-12) -> Tensor:
    """``[..., 3]`` unit direction of the translation of a pose with rotation ``R`` ``[..., 3, 3]`` whose
    camera moves along its optical axis on a circular arc: the axis ``(0, 0, 1)`` turned by half of ``R``.

    The same rule holds for ``T_target_to_source`` of a source before or after the target (the inverse of a
    step turns by minus its angle and its translation points the other way), so the sign is left to the
    caller's length. The half rotation is the square root of ``R``'s unit quaternion ``(w, v)``:
    ``(1 + w, v)``, normalised; differentiable for rotations below 180 degrees.
    """
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"R must be [..., 3, 3], got {tuple(R.shape)}")
    trace = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    w = 0.5 * torch.sqrt((1.0 + trace).clamp_min(eps))
    v = torch.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    v = v / (4.0 * w[..., None])
    q = torch.cat([(1.0 + w)[..., None], v], -1)
    qw, qx, qy, qz = (q / q.norm(dim=-1, keepdim=True)).unbind(-1)
    return torch.stack([2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy)], -1)


def pose_on_prior(
    T_net: Tensor, T_prior: Tensor, valid: Tensor, eps: float = 1e-6, rotation_only: bool = False, heading: bool = False
) -> Tensor:
    """The network's pose on top of the two-view one: ``R = R_net R_prior`` and ``t = (t_net . u) u``, with
    ``u`` the prior's unit translation; where the prior is not ``valid`` the network's pose as it is.

    So the network's rotation is a residual on the prior's and its translation only a signed length along
    the prior's direction. Any leading shape (``[B, S]`` in training, ``[N]`` for a sequence's pairs).
    ``rotation_only`` (``objective.pose_prior: two_view_rotation``) keeps the network's whole translation:
    for footage whose two-view directions are worse than the network's own (small, low-texture frames,
    where the five-point direction of a forward motion is ill-conditioned) while its rotations are good.
    ``heading`` (``two_view_heading``) takes ``u`` from the combined rotation instead
    (:func:`heading_direction`): the prior's translation is not used at all.

    Args:
        T_net: ``[..., 4, 4]`` the pose network's ``T_target_to_source``.
        T_prior: ``[..., 4, 4]`` the two-view ``T_target_to_source`` (its translation's length is ignored).
        valid: ``[...]`` bool (or 0/1): where the prior holds.
    """
    if T_net.shape != T_prior.shape or T_net.shape[-2:] != (4, 4):
        raise ValueError(f"T_net and T_prior must have one shape [..., 4, 4], got {tuple(T_net.shape)}, "
                         f"{tuple(T_prior.shape)}")
    if tuple(valid.shape) != tuple(T_net.shape[:-2]):
        raise ValueError(f"valid must be {tuple(T_net.shape[:-2])}, got {tuple(valid.shape)}")
    if rotation_only and heading:
        raise ValueError("pose_on_prior: rotation_only and heading exclude each other")
    T_prior = T_prior.to(T_net.dtype)
    R = T_net[..., :3, :3] @ T_prior[..., :3, :3]
    u = heading_direction(R) if heading else T_prior[..., :3, 3]
    u = u / (u.norm(dim=-1, keepdim=True) + eps)
    t_net = T_net[..., :3, 3]
    length = (t_net * u).sum(dim=-1, keepdim=True)
    on = torch.zeros_like(T_net)
    on[..., :3, :3] = R
    on[..., :3, 3] = t_net if rotation_only else length * u
    on[..., 3, 3] = 1.0
    keep = valid.to(torch.bool)[..., None, None]
    return torch.where(keep, on, T_net)


def apply_pose_prior(T_net: Tensor, T_prior: Tensor, valid: Tensor, prior: str) -> Tensor:
    """:func:`pose_on_prior` for an ``objective.pose_prior`` name (one of ``POSE_PRIORS`` but ``none``):
    the one place that maps a name to what it keeps of the two views."""
    if prior not in POSE_PRIORS or prior == "none":
        raise ValueError(f"prior must be one of {POSE_PRIORS[1:]}, got {prior!r}")
    return pose_on_prior(T_net, T_prior, valid, rotation_only=prior == "two_view_rotation",
                         heading=prior == "two_view_heading")


def _log_ratios(depth: Tensor, uv: Tensor, z: Tensor, valid: Tensor, eps: float) -> tuple[Tensor, Tensor, Tensor]:
    """``r = log D(uv) - log z`` ``[B, N]``, the points used ``[B, N]`` and each image's median of ``r``
    over them ``[B]`` (detached; NaN for an image without points)."""
    if depth.ndim != 4 or depth.shape[1] != 1:
        raise ValueError(f"depth must be [B, 1, H, W], got {tuple(depth.shape)}")
    B = depth.shape[0]
    if uv.shape[0] != B or uv.ndim != 3 or uv.shape[-1] != 2:
        raise ValueError(f"uv must be [B={B}, N, 2], got {tuple(uv.shape)}")
    if tuple(z.shape) != tuple(uv.shape[:2]) or tuple(valid.shape) != tuple(uv.shape[:2]):
        raise ValueError(f"z and valid must be [B, N] = {tuple(uv.shape[:2])}, got {tuple(z.shape)}, "
                         f"{tuple(valid.shape)}")
    grid = (uv.to(depth.dtype) * 2.0 - 1.0)[:, :, None, :]  # [B, N, 1, 2], align_corners=False convention
    at = F.grid_sample(depth, grid, mode="bilinear", padding_mode="border", align_corners=False)[:, 0, :, 0]
    keep = valid.to(torch.bool) & (z > 0)
    r = torch.log(at.clamp_min(eps)) - torch.log(z.to(depth.dtype).clamp_min(eps))
    centre = torch.nanmedian(r.detach().masked_fill(~keep, float("nan")), dim=1).values  # [B]
    return r, keep, centre


def step_length_from_depth(
    depth: Tensor, uv: Tensor, z: Tensor, valid: Tensor, min_points: int = 8, eps: float = 1e-6
) -> Tensor:
    """Each pair's step length in the depth's units: ``exp(median_i (log D(uv_i) - log z_i))`` ``[B]`` over
    its tracks triangulated with a unit baseline (the target :func:`pose_length_loss` teaches); NaN where
    fewer than ``min_points`` points hold.

    Two views fix a step's rotation and direction but not its length; the depth network, one scale over a
    clip, fixes the length of every step, and so how the speed changes (DF-VO's split: Zhan et al., "Visual
    Odometry Revisited: What Should Be Learnt?", ICRA 2020). ``model.pose_length: depth`` scores poses so.

    Args:
        depth, uv, z, valid: as :func:`sparse_depth_loss` (``depth`` ``[B, 1, H, W]`` at any size).
    """
    _, keep, centre = _log_ratios(depth, uv, z, valid, eps)
    ok = keep.sum(dim=1) >= min_points
    return torch.where(ok, centre.exp(), torch.full_like(centre, float("nan")))


def with_step_lengths(T: Tensor, length: Tensor) -> Tensor:
    """``T`` ``[B, 4, 4]`` with each translation scaled to ``length`` ``[B]`` (its direction and sign kept);
    where ``length`` is NaN, or the translation is zero, ``T`` as it is."""
    if T.ndim != 3 or T.shape[1:] != (4, 4) or tuple(length.shape) != (T.shape[0],):
        raise ValueError(f"need T [B, 4, 4] and length [B], got {tuple(T.shape)} and {tuple(length.shape)}")
    t = T[:, :3, 3]
    norm = t.norm(dim=-1)
    use = torch.isfinite(length) & (norm > 0)
    factor = torch.where(use, length.to(T.dtype) / norm.clamp_min(1e-12), torch.ones_like(norm))
    out = T.clone()
    out[:, :3, 3] = t * factor[:, None]
    return out


def pose_length_loss(
    translation: Tensor, depth: Tensor, uv: Tensor, z: Tensor, valid: Tensor, min_points: int = 8,
    eps: float = 1e-6, direction: Tensor | None = None,
) -> Tensor:
    """The step's length in the depth's own units, from the two views' triangulated tracks: per image
    ``| log |t| - median_i (log D(uv_i) - log z_i) |``, the mean over images with ``min_points`` points.

    The tracks of the pair ``t -> t+1`` are triangulated with a unit baseline, so where the predicted depth
    ``D`` is ``s`` times their depth ``z`` the camera moved ``s`` in ``D``'s units. Two views alone fix no
    length; with the depth network's scale, consistent over a clip, they fix every step's, including how
    it changes from one step to the next, which the photometric loss alone left unlearnt on the synthetic
    benchmark's varied drive (a constant length through a stop, docs/results.md). The depth is detached:
    this term teaches the pose, never the depth (the sparse depth term teaches the depth's shape).

    The length ignores the step's sign, so an image whose step points against the two views' ``direction``
    (the tracks lie in front of both cameras only along it) is left out: otherwise, from a random start,
    the term can grow a step backwards that neither the teacher nor the prior then turns round.

    Args:
        translation: ``[B, 3]`` the predicted translation of ``T_{t -> t+1}`` (the source at offset +1).
        depth, uv, z, valid: as :func:`sparse_depth_loss`, the points of the pair ``t -> t+1`` in view ``t``.
        direction: ``[B, 3]`` the two views' translation of that pair (any length), or None.

    Returns:
        A scalar (0 with a gradient of 0 when no image has enough points).
    """
    B = depth.shape[0]
    if tuple(translation.shape) != (B, 3):
        raise ValueError(f"translation must be [B={B}, 3], got {tuple(translation.shape)}")
    if direction is not None and tuple(direction.shape) != (B, 3):
        raise ValueError(f"direction must be [B={B}, 3], got {tuple(direction.shape)}")
    _, keep, centre = _log_ratios(depth.detach(), uv, z, valid, eps)
    use = keep.sum(dim=1) >= min_points
    if direction is not None:
        use = use & ((translation.detach() * direction.to(translation.dtype)).sum(dim=-1) > 0)
    target = centre.nan_to_num(0.0)
    err = (torch.log(translation.norm(dim=-1).clamp_min(eps)) - target).abs()
    return (err * use.to(err.dtype)).sum() / use.sum().clamp(min=1)


def sparse_depth_loss(depth: Tensor, uv: Tensor, z: Tensor, valid: Tensor, eps: float = 1e-6) -> Tensor:
    """Scale-free error of the predicted depth at tracked points: per image the mean of
    ``|r_i - median_j r_j|`` over its valid points, ``r_i = log D(uv_i) - log z_i``; the mean over images with
    at least one valid point.

    Shifting every ``r_i`` by one constant (scaling ``D`` or ``z``) changes nothing, so each frame's unknown
    baseline drops out; the median (a subgradient of 0 for the shift, so detached) and the L1 keep the
    few points a moving car or a bad track puts far off from pulling the rest.

    Args:
        depth: ``[B, 1, H, W]`` predicted depth (> 0).
        uv: ``[B, N, 2]`` the points' positions as fractions of the image's width and height (continuous
            pixels: a pixel centre ``x`` of an image ``W`` wide is at ``(x + 0.5) / W``).
        z: ``[B, N]`` their triangulated depth, any scale per image.
        valid: ``[B, N]`` bool: which points to use.

    Returns:
        A scalar (0 with a gradient of 0 when no point is valid).
    """
    r, keep, centre = _log_ratios(depth, uv, z, valid, eps)
    w = keep.to(depth.dtype)
    count = w.sum(dim=1)
    per_image = ((r - centre.nan_to_num(0.0)[:, None]).abs() * w).sum(dim=1) / count.clamp(min=1.0)  # 0 if none
    return per_image.sum() / (count > 0).sum().clamp(min=1)
