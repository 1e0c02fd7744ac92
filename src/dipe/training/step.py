"""The training step in one place: a batch -> networks -> view synthesis -> the DiPE objective.

Everything the loss needs happens here and nowhere else (the Lightning module, the tests and the
benchmarks all call :func:`compute_losses`): the networks see the colour-jittered frames
(``batch.network_frames``), the objective compares the un-jittered ones, and the image pyramid is built
on the batch's device.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from dipe.data.sample import Batch
from dipe.geometry import disp_to_depth
from dipe.objective import ObjectiveConfig, ObjectiveOutput, dipe_objective, image_pyramid
from dipe.teacher import apply_pose_prior, pose_length_loss, pose_teacher_loss, sparse_depth_loss

__all__ = ["StepOutput", "compute_losses"]


@dataclass
class StepOutput:
    """What one step produced.

    Attributes:
        loss: the scalar objective (Eq. 13), with gradients.
        objective: its breakdown per scale, masks and warped views (detached).
        disps: the depth network's sigmoid outputs ``[B, 1, H/2^r, W/2^r]`` per scale.
        T_target_to_source: ``[B, S, 4, 4]`` in the order of ``batch.source_offsets``.
        teacher_loss: the pose teacher's term before its weight (:func:`dipe.teacher.pose_teacher_loss`),
            detached; None when the teacher is off or the batch carries no teacher poses.
        sparse_depth_loss: the sparse depth term before its weight (:func:`dipe.teacher.sparse_depth_loss`),
            detached; None when it is off or the batch carries no points.
        pose_length_loss: the step-length term before its weight (:func:`dipe.teacher.pose_length_loss`),
            detached; None when it is off, the batch carries no points or has no source at offset +1.
    """

    loss: Tensor
    objective: ObjectiveOutput
    disps: list[Tensor]
    T_target_to_source: Tensor
    teacher_loss: Tensor | None = None
    sparse_depth_loss: Tensor | None = None
    pose_length_loss: Tensor | None = None


def compute_losses(
    batch: Batch,
    depth_net: nn.Module,
    pose_net: nn.Module,
    config: ObjectiveConfig,
    objective_fn: Callable[..., ObjectiveOutput] = dipe_objective,
) -> StepOutput:
    """Forward both networks on ``batch`` (already on its device) and evaluate the objective.

    ``batch.frames``: ``[B, F, 3, H, W]`` in the order of ``batch.offsets`` (target included).
    ``objective_fn`` is :func:`dipe.objective.dipe_objective` or a compiled version of it.
    """
    target_index = batch.target_index
    network_frames = batch.network_frames
    disps = depth_net(network_frames[:, target_index])
    pose = pose_net(network_frames, batch.offsets)
    # The objective runs in float32 even under mixed precision: sampling coordinates, SSIM and the
    # mask statistics lose too much in bfloat16.
    with torch.autocast(device_type=batch.frames.device.type, enabled=False):
        disps32 = [d.float() for d in disps]
        T = pose.T_target_to_source.float()
        if config.pose_prior != "none" and batch.teacher_T is not None:
            T = apply_pose_prior(T, batch.teacher_T, batch.teacher_valid, config.pose_prior)
        pyramid = image_pyramid(batch.frames.float(), config.num_scales)
        objective = objective_fn(pyramid, batch.offsets, disps32, T, batch.K_norm.float(), config)
        loss, teacher = objective.loss, None
        if config.pose_teacher_weight > 0 and batch.teacher_T is not None:
            teacher = pose_teacher_loss(T, batch.teacher_T, batch.teacher_valid)
            loss = loss + config.pose_teacher_weight * teacher
            teacher = teacher.detach()
        sparse = length = None
        if batch.sparse_uv is not None and (config.sparse_depth_weight > 0 or config.pose_length_weight > 0):
            _, depth = disp_to_depth(disps32[0], config.min_depth, config.max_depth)
            if config.sparse_depth_weight > 0:
                sparse = sparse_depth_loss(depth, batch.sparse_uv, batch.sparse_depth, batch.sparse_valid)
                loss = loss + config.sparse_depth_weight * sparse
                sparse = sparse.detach()
            sources = list(batch.source_offsets)
            if config.pose_length_weight > 0 and 1 in sources:  # the points are those of the pair t -> t+1
                k = sources.index(1)
                t_next = T[:, k, :3, 3]
                # The points come from the same decided pair as the teacher's pose (TwoViewTeacher).
                direction = None if batch.teacher_T is None else batch.teacher_T[:, k, :3, 3]
                length = pose_length_loss(t_next, depth, batch.sparse_uv, batch.sparse_depth, batch.sparse_valid,
                                          direction=direction)
                loss = loss + config.pose_length_weight * length
                length = length.detach()
    return StepOutput(loss=loss, objective=objective, disps=disps32, T_target_to_source=T, teacher_loss=teacher,
                      sparse_depth_loss=sparse, pose_length_loss=length)
