"""The public inference API: :class:`DepthEstimator` and :class:`PoseEstimator` around trained networks.

They hide the resizing and conversions callers would otherwise repeat: the networks work at the
training size (or an overridden one); inputs and outputs stay at the caller's size.

    >>> from PIL import Image
    >>> from dipe import DepthEstimator
    >>> estimator = DepthEstimator.from_checkpoint("runs/demo/train/checkpoints/last.ckpt")
    >>> prediction = estimator.predict(Image.open("frame.png"))   # .depth, .disparity: [H, W] numpy

Loading never runs code from the file: a model folder's weights are safetensors, a checkpoint is read
with ``torch.load(weights_only=True)`` (:mod:`dipe.models.checkpoint`), and the config is plain YAML or
plain data inside the checkpoint.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from dipe.config import RunConfig
from dipe.data.folder import resize_image
from dipe.geometry import disp_to_depth
from dipe.inference.checkpoint import load_checkpoint, resolve_device
from dipe.inference.images import DepthPrediction, predict_images
from dipe.inference.sequence import sequence_poses

__all__ = ["DepthEstimator", "PoseEstimator", "needs_two_view"]

_E = TypeVar("_E", bound="_Estimator")


class _Estimator:
    """What both estimators share: a device, the run config and the network's input size."""

    _part = 0  # which network of load_checkpoint's (config, depth_net, pose_net) this one wraps

    def __init__(self, config: RunConfig, device: str | torch.device) -> None:
        self.device = resolve_device(device)
        self.config = config
        self.height = config.data.height
        self.width = config.data.width

    @classmethod
    def from_checkpoint(
        cls: type[_E],
        path: str | os.PathLike,
        device: str | torch.device = "auto",
        overrides: Mapping[str, Any] | None = None,
    ) -> _E:
        """The estimator of a trained model on disk (or of a published model's name).

        The file is read without running anything in it: a ``dipe train`` checkpoint with
        ``torch.load(weights_only=True)`` (tensors and plain data only; a file that names code is
        refused), a model folder's ``model.safetensors`` with safetensors. The weights are loaded into
        networks built from the config stored with them, so no separate config file is needed.

        Args:
            path: a ``dipe train`` checkpoint (``runs/NAME/train/checkpoints/last.ckpt``), a model folder
                (``model.safetensors`` + ``config.yaml``, as ``dipe export --format safetensors`` writes it), or a
                published model's name such as ``"monodepth2/mono_640x192"`` (``dipe models`` lists them;
                downloaded and cached on first use). A path that exists wins over a name.
            device: ``"auto"`` (CUDA when available, else the CPU), ``"cpu"``, ``"cuda"``, ``"cuda:1"``
                or a :class:`torch.device`.
            overrides: dotted config keys to change, only those of
                :data:`dipe.inference.INFERENCE_OVERRIDES`: the input size (``{"data.height": 320,
                "data.width": 1024}`` runs the network at 1024x320) and the depth range
                (``objective.min_depth``/``max_depth``). Anything else is fixed by the weights.

        Returns:
            A :class:`DepthEstimator` or :class:`PoseEstimator`, whichever class it is called on, in eval
            mode on ``device``.

        Raises:
            FileNotFoundError: ``path`` does not exist and is not a published model's name.
            ValueError: the file is not a dipe checkpoint or model folder, holds anything but weights and
                plain data, or an override names another key (the message names the file or key).
        """
        loaded = load_checkpoint(path, overrides)
        return cls(loaded[cls._part], loaded[0], device)

    @classmethod
    def from_pretrained(
        cls: type[_E],
        folder: str | os.PathLike,
        device: str | torch.device = "auto",
        overrides: Mapping[str, Any] | None = None,
    ) -> _E:
        """The estimator of a shared model: a model folder or a published model's name.

        A model folder is what a trained model is shared as (:mod:`dipe.models.model_folder`):
        ``model.safetensors`` (the weights; safetensors holds tensors only, so reading it runs no code) and
        ``config.yaml`` (plain YAML), with a ``README.md`` card. A published model's name such as
        ``"monodepth2/mono_640x192"`` (``dipe models`` lists them) is downloaded, checked against its
        published checksum and converted into such a folder in the cache on first use.

        Args:
            folder: the model folder, or a published model's name. A folder that exists wins over a name.
            device: ``"auto"`` (CUDA when available, else the CPU), ``"cpu"``, ``"cuda"``, ``"cuda:1"``
                or a :class:`torch.device`.
            overrides: as in :meth:`from_checkpoint`: only the input size and the depth range.

        Returns:
            A :class:`DepthEstimator` or :class:`PoseEstimator`, whichever class it is called on.

        Raises:
            NotADirectoryError: ``folder`` is neither a directory nor a published model's name (a
                checkpoint file goes to :meth:`from_checkpoint`).
        """
        from dipe.models.zoo import is_model_name

        if not Path(folder).is_dir() and not is_model_name(folder):
            raise NotADirectoryError(f"a model folder is a directory with model.safetensors: {folder}")
        return cls.from_checkpoint(folder, device, overrides)


class DepthEstimator(_Estimator):
    """Depth of images at any size from a trained depth network.

    Usually made by :meth:`from_pretrained` or :meth:`from_checkpoint`; the constructor wraps networks
    already in memory. Images are resized to the network's input size (``height`` x ``width``, the
    training size unless overridden) and the depth is resized back to each image's own size. Depth from
    one camera is up to an unknown scale: multiply by a known distance, or median-scale it against ground
    truth, as the evaluation does.

    Args:
        depth_net: the depth network (:class:`dipe.models.DepthNet`, or any module that maps
            ``[B, 3, height, width]`` images in [0, 1] to a list of sigmoid disparities, scale 0 first).
        config: the run config it was trained with: ``data.height``/``data.width`` give the input size,
            ``objective.min_depth``/``max_depth`` the disparity-to-depth range.
        device: ``"auto"`` (CUDA when available, else the CPU), ``"cpu"``, ``"cuda"``, ``"cuda:1"`` or a
            :class:`torch.device`.

    Attributes:
        device: the :class:`torch.device` the network runs on.
        config: the run config (:class:`dipe.config.RunConfig`) the network was trained with, after any
            ``overrides``.
        height: the network's input height in pixels (``data.height``): every image is resized to it.
        width: the network's input width in pixels (``data.width``).
        depth_net: the network, moved to ``device`` and in eval mode.
        min_depth: the nearest depth a disparity maps to (``objective.min_depth``).
        max_depth: the farthest (``objective.max_depth``).
    """

    _part = 1

    def __init__(self, depth_net: nn.Module, config: RunConfig, device: str | torch.device = "auto") -> None:
        super().__init__(config, device)
        self.depth_net = depth_net.to(self.device).eval()
        self.min_depth = config.objective.min_depth
        self.max_depth = config.objective.max_depth

    @torch.no_grad()
    def predict_disp(self, images: Tensor) -> Tensor:
        """The network's own output for a batch, at the network's input size.

        Args:
            images: ``[B, 3, H, W]`` RGB in [0, 1], any ``H``, ``W`` (resized to ``height`` x ``width``), on
                any device.

        Returns:
            The sigmoid disparity of scale 0, ``[B, 1, height, width]`` in (0, 1), on :attr:`device`.

        Raises:
            ValueError: ``images`` is not ``[B, 3, H, W]``.
        """
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"images must be [B, 3, H, W], got {tuple(images.shape)}")
        x = resize_image(images.to(self.device, torch.float32), self.height, self.width)
        return self.depth_net(x)[0]

    @torch.no_grad()
    def predict_batch(self, images: Tensor) -> Tensor:
        """Depth of a batch of same-size images, at their own size.

        Args:
            images: ``[B, 3, H, W]`` RGB in [0, 1].

        Returns:
            Depth ``[B, 1, H, W]`` in ``[min_depth, max_depth]``, up to the unknown scale of monocular
            training: the disparity is resized (bilinear) to ``H`` x ``W`` before it becomes depth.
        """
        H, W = images.shape[-2:]
        disp = self.predict_disp(images)
        if tuple(disp.shape[-2:]) != (H, W):
            disp = F.interpolate(disp, size=(H, W), mode="bilinear", align_corners=False)
        _, depth = disp_to_depth(disp, self.min_depth, self.max_depth)
        return depth

    def predict(self, image: Any, batch_size: int = 8) -> DepthPrediction | list[DepthPrediction]:
        """Depth and disparity of images in any common form, each at its own size.

        Args:
            image: a PIL image; a numpy array ``[H, W]``, ``[H, W, 3]`` or ``[B, H, W, 3]`` (integers 0-255 or
                floats in [0, 1]);
                a tensor ``[3, H, W]`` or ``[B, 3, H, W]`` in [0, 1]; or a list of any of these, of
                different sizes (:func:`dipe.inference.to_image_batch`).
            batch_size: how many images go through the network at once.

        Returns:
            A :class:`dipe.inference.DepthPrediction` (``.depth`` and ``.disparity``, float32 numpy,
            ``[H, W]`` for one image or ``[B, H, W]`` for a batch), or a list of them for a list.
        """
        return predict_images(self, image, batch_size)


class PoseEstimator(_Estimator):
    """Relative camera motion between frames from a trained pose network.

    Usually made by :meth:`from_pretrained` or :meth:`from_checkpoint`. Poses are 4x4 rigid transforms
    ``T_target_to_source``: they map a point in the target camera's frame into a source camera's frame.
    Translations are up to the same unknown scale as the depth.

    Args:
        pose_net: the pose network (:class:`dipe.models.PoseNet`, or a module that takes
            ``([B, F, 3, height, width], offsets)`` and returns an object with ``T_target_to_source``).
        config: the run config it was trained with: the input size, ``model.pose_mode`` and
            ``data.offsets`` (the frame offsets of a snippet, the target ``0`` among them).
        device: ``"auto"`` (CUDA when available, else the CPU), ``"cpu"``, ``"cuda"``, ``"cuda:1"`` or a
            :class:`torch.device`.

    Attributes:
        device: the :class:`torch.device` the network runs on.
        config: the run config (:class:`dipe.config.RunConfig`) the network was trained with.
        height: the network's input height in pixels (``data.height``): every frame is resized to it.
        width: the network's input width in pixels (``data.width``).
        pose_net: the network, moved to ``device`` and in eval mode.
        pose_mode: ``"pairs"`` (one pass per target-source pair) or ``"all"`` (all frames in one pass).
        offsets: the training snippet's frame offsets, e.g. ``(0, -1, 1)``.
        num_frames: frames per snippet (``len(offsets)``); an ``"all"`` network needs exactly this many.
    """

    _part = 2

    def __init__(self, pose_net: nn.Module, config: RunConfig, device: str | torch.device = "auto") -> None:
        super().__init__(config, device)
        self.pose_net = pose_net.to(self.device).eval()
        self.pose_mode = config.model.pose_mode
        self.num_frames = len(config.data.offsets)
        self.offsets = tuple(config.data.offsets)
        # not "none": the network's poses are corrections to two-view geometry's, which the caller supplies
        # (dipe.evaluation.pose.evaluate_pose(pose_prior=...)); alone they are not a camera motion
        self.pose_prior = config.objective.pose_prior

    @torch.no_grad()
    def predict(self, frames: Tensor, offsets: tuple[int, ...] | None = None) -> Tensor:
        """Poses of each source frame of a batch of snippets, relative to the snippet's target frame.

        Args:
            frames: ``[B, F, 3, H, W]`` RGB in [0, 1], in the order of ``offsets`` (resized to the network's
                input size).
            offsets: the frame offset of each of the ``F`` frames, exactly one of them ``0`` (the target);
                None: the training snippet's (:attr:`offsets`). A ``"pairs"`` network takes any offsets.

        Returns:
            ``T_target_to_source`` ``[B, S, 4, 4]`` (``S = F - 1``), the sources in the order they appear in
            ``offsets``, on :attr:`device`.

        Raises:
            ValueError: ``frames`` is not ``[B, F, 3, H, W]``, or an ``"all"`` network gets another number of
                frames than it was trained on.
        """
        offsets = self.offsets if offsets is None else tuple(int(o) for o in offsets)
        if frames.ndim != 5 or frames.shape[2] != 3:
            raise ValueError(f"frames must be [B, F, 3, H, W], got {tuple(frames.shape)}")
        if self.pose_mode == "all" and frames.shape[1] != self.num_frames:
            raise ValueError(
                f"this pose network ('all' mode) takes {self.num_frames} frames, got {frames.shape[1]}"
            )
        x = resize_image(frames.to(self.device, torch.float32), self.height, self.width)
        return self.pose_net(x, offsets).T_target_to_source

    def predict_sequence(self, images: Any, batch_size: int = 8) -> np.ndarray:
        """The motion between each pair of consecutive frames of a sequence.

        Args:
            images: ``N >= 2`` consecutive frames, each a PIL image, numpy array or tensor, any size.
            batch_size: how many pairs go through the network at once.

        Returns:
            ``T_{t -> t+1}`` ``[N-1, 4, 4]`` float64 numpy: each maps points of camera ``t`` into camera
            ``t+1``. :func:`dipe.evaluation.pose.chain_relative_poses` chains them into camera-to-first-camera
            poses.
        """
        return sequence_poses(self, images, batch_size)


def needs_two_view(pose_model: object) -> bool:
    """Whether a pose model's outputs are corrections to two-view geometry (``objective.pose_prior``
    ``two_view`` or ``two_view_rotation``) that the caller must put on the pairs' geometry; an ONNX or
    stand-in model never is."""
    return getattr(pose_model, "pose_prior", "none") != "none"


def lengths_from_depth(pose_model: object) -> bool:
    """Whether a pose model's steps take their length from the depth at the pairs' tracks
    (``model.pose_length: depth``, which only applies where a prior holds, :func:`needs_two_view`)."""
    config = getattr(pose_model, "config", None)
    return needs_two_view(pose_model) and config is not None and config.model.pose_length == "depth"
