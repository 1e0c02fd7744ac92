"""The DiPE objective (Eq. 13): view synthesis at every scale, masked photometric error, smoothness.

``L = 1/|R| * sum_r [ eta * w_r * sum_s sum(M_s * P_s) / (sum(M_s) + 1e-7) + lambda * e^r * L_es^r ]``

The three multi-scale schemes of the paper are one option (``ObjectiveConfig.multiscale``):

- ``weighted`` (DiPE): scale r warps the scale-r source with the scale-r depth and intrinsics, compares
  with the scale-r target, and is weighted ``w_r = f^r``.
- ``full_resolution`` (Monodepth2): each scale's disparity is upsampled to full resolution, warping and
  comparison happen there, weight 1.
- ``plain``: native resolution like ``weighted``, weight 1.

Why this file is long: Eq. 12-13 and every switch of them (ObjectiveConfig, documented field by
field for the API reference) are one contract, read together when the objective changes.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import Tensor
from torch.utils.checkpoint import checkpoint

from dipe.geometry import disp_to_depth, scale_intrinsics, warp
from dipe.masks import auto_mask, in_image_mask, min_reprojection_mask, outlier_mask, outlier_mask_over_kept
from dipe.photometric import photometric_error, smoothness_loss
from dipe.teacher import POSE_PRIORS

__all__ = [
    "MULTISCALE_MODES",
    "MASK_NAMES",
    "ObjectiveConfig",
    "ObjectiveOutput",
    "ScaleTerms",
    "dipe_objective",
    "final_mask",
    "image_pyramid",
    "masked_mean",
    "scale_weight",
    "smoothness_scale_weight",
]

#: The values of :attr:`ObjectiveConfig.multiscale`.
MULTISCALE_MODES = ("weighted", "full_resolution", "plain")
NORMALISATIONS = ("batch", "sample")
#: The masks' names in the order they are combined, the keys of ``ScaleTerms.masks`` and ``mask_fractions``.
MASK_NAMES = ("outlier", "in_image", "auto", "min_reprojection")
OUTLIER_STATISTICS = ("all", "kept")
NORMALISER_EPS = 1e-7


@dataclass
class ObjectiveConfig:
    """Every switch of the objective (Eq. 12-13). Defaults are the paper's (docs/method.md#multi-scale-objective).

    The config key of each field is ``objective.<field>`` (``--objective.outlier_mask false`` on the command
    line). Values are checked on construction (:meth:`validate`): a bad one is a ``ValueError`` naming the key.

    Attributes:
        outlier_mask: DiPE's outlier mask (Eq. 5-7, :func:`dipe.masks.outlier_mask`) on or off. Default True.
        outlier_lower: ``l`` of the band ``mu - l*sigma < PE < mu + u*sigma``: how many standard deviations
            below the mean an error may lie and still be kept; a float >= 0. Default 1.0.
        outlier_upper: ``u``, the same above the mean; a float >= 0. Default 0.5.
        outlier_statistics: where ``mu`` and ``sigma`` come from: ``"all"`` (every pixel of the sample's
            source views, the paper) or ``"kept"`` (only the pixels the other enabled masks keep,
            :func:`dipe.masks.outlier_mask_over_kept`; not the paper). Default ``"all"``.
        in_image_mask: keep a pixel only where it projects inside the source image (Eq. 9,
            :func:`dipe.masks.in_image_mask`). Default True.
        auto_mask: Monodepth2's auto-mask (Eq. 10, :func:`dipe.masks.auto_mask`): keep a pixel only where the
            warped source explains the target better than the unwarped one. Default True.
        min_reprojection: Monodepth2's per-pixel minimum over the source views (Eq. 11,
            :func:`dipe.masks.min_reprojection_mask`). Default True.
        multiscale: how the scales are compared: ``"weighted"`` (DiPE: each scale at its own resolution,
            weight ``f^r``), ``"full_resolution"`` (Monodepth2: every disparity upsampled to the full
            resolution, weight 1) or ``"plain"`` (own resolution, weight 1). Default ``"weighted"``.
        scale_factor: ``f`` of the weight ``w_r = f^r`` in ``"weighted"`` mode (Eq. 8); a float >= 0.
            Default 0.25.
        photometric_weight: ``eta``, the photometric term's weight; a float >= 0. Default 1.0.
        smoothness_weight: ``lambda``, the edge-aware smoothness term's weight at scale 0; a float >= 0.
            Default 1e-3.
        smoothness_factor: ``e``: the smoothness weight of scale ``r`` is ``lambda * e^r``; a float >= 0.
            Default 0.5.
        normalisation: how masked sums are divided by the kept pixels (:func:`masked_mean`): ``"batch"``
            (over the whole batch, the release's reading) or ``"sample"`` (per sample, then the mean).
            Default ``"batch"``.
        ssim_weight: ``alpha`` of Eq. 3, the SSIM share of the photometric error (the rest is L1); a float
            in [0, 1]. Default 0.85.
        num_scales: how many scales the objective uses, 1 to 6; the depth network outputs as many.
            Default 4.
        min_depth: the depth a sigmoid disparity of 1 maps to (:func:`dipe.geometry.disp_to_depth`), in
            the units of the translation; 0 < ``min_depth`` < ``max_depth``. Default 0.1.
        max_depth: the depth a disparity of 0 maps to. Default 100.0.
        recompute_errors: not a switch of the method (values and gradients are identical): recompute the
            photometric error's intermediates in the backward pass instead of storing them, which cuts the
            loss's memory by about 3x for some extra time. Default False.
        pose_teacher_weight: not DiPE: the weight of the classical two-view pose teacher
            (:func:`dipe.teacher.pose_teacher_loss`, radians) added by the training step when the batch
            carries teacher poses (frame-folder and video data get them from two-view geometry when this
            is above 0); a float >= 0. Default 0.0 (off, the paper).
        pose_prior: not DiPE: ``"two_view"`` takes each pair's rotation and translation direction from
            classical two-view geometry and leaves the pose network a residual rotation and the
            translation's length (:func:`dipe.teacher.pose_on_prior`); frame-folder and video data only,
            and evaluating such a model needs the same geometry (``dipe fit`` and ``dipe evaluate pose``
            supply it). ``"two_view_rotation"``: the rotation only, the network keeps its whole translation
            (for footage whose two-view directions are poor, docs/results.md). ``"two_view_heading"``: the
            rotation, and the translation along the optical axis turned by half of it (a camera mounted
            along a car's direction of travel, :func:`dipe.teacher.heading_direction`); the network gives
            the length. ``"none"`` (default, the paper): the network's pose as it is.
        sparse_depth_weight: not DiPE: the weight of the sparse depth term
            (:func:`dipe.teacher.sparse_depth_loss`: the full-resolution depth's scale-free log error at the
            target's triangulated two-view tracks) added by the training step; frame-folder and video data
            get the points from two-view geometry when this is above 0; a float >= 0. Default 0.0 (off).
        pose_length_weight: not DiPE: the weight of the step-length term (:func:`dipe.teacher.pose_length_loss`:
            the length of the step ``t -> t+1`` against the predicted depth's ratio to the pair's triangulated
            tracks); needs the same points and a source at offset +1; a float >= 0. Default 0.0 (off).
    """

    outlier_mask: bool = True
    outlier_lower: float = 1.0  # l
    outlier_upper: float = 0.5  # u
    # Where mu and sigma of the outlier band come from: "all" pixels of the sample (the paper), or "kept":
    # only the pixels the other enabled masks keep (dipe.masks.outlier_mask_over_kept; not the paper).
    outlier_statistics: str = "all"
    in_image_mask: bool = True
    auto_mask: bool = True
    min_reprojection: bool = True
    multiscale: str = "weighted"
    scale_factor: float = 0.25  # f
    photometric_weight: float = 1.0  # eta
    smoothness_weight: float = 1e-3  # lambda
    smoothness_factor: float = 0.5  # e
    normalisation: str = "batch"
    ssim_weight: float = 0.85  # alpha of Eq. 3
    num_scales: int = 4
    min_depth: float = 0.1
    max_depth: float = 100.0
    # Not a switch of the method (values and gradients are identical): recompute the photometric error's
    # intermediates in backward instead of storing them, which cuts the loss's memory by about 3x.
    recompute_errors: bool = False
    pose_teacher_weight: float = 0.0
    pose_prior: str = "none"
    sparse_depth_weight: float = 0.0
    pose_length_weight: float = 0.0

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise one ``ValueError`` naming the key (``objective.<field>``) when a value is out of its range."""
        if self.multiscale not in MULTISCALE_MODES:
            raise ValueError(f"objective.multiscale must be one of {MULTISCALE_MODES}, got {self.multiscale!r}")
        if self.normalisation not in NORMALISATIONS:
            raise ValueError(f"objective.normalisation must be one of {NORMALISATIONS}, got {self.normalisation!r}")
        if self.outlier_lower < 0 or self.outlier_upper < 0:
            raise ValueError(
                f"objective.outlier_lower/upper must be >= 0 (band mu - l*sigma .. mu + u*sigma), "
                f"got {self.outlier_lower}, {self.outlier_upper}"
            )
        if self.pose_prior not in POSE_PRIORS:
            raise ValueError(f"objective.pose_prior must be one of {POSE_PRIORS}, got {self.pose_prior!r}")
        if self.outlier_statistics not in OUTLIER_STATISTICS:
            raise ValueError(
                f"objective.outlier_statistics must be one of {OUTLIER_STATISTICS}, got {self.outlier_statistics!r}"
            )
        if not 1 <= self.num_scales <= 6:
            raise ValueError(f"objective.num_scales must be in 1..6, got {self.num_scales}")
        if not 0.0 <= self.ssim_weight <= 1.0:
            raise ValueError(f"objective.ssim_weight must be in [0, 1], got {self.ssim_weight}")
        if not 0 < self.min_depth < self.max_depth:
            raise ValueError(
                f"need 0 < objective.min_depth < objective.max_depth, got {self.min_depth}, {self.max_depth}"
            )
        for name in ("scale_factor", "photometric_weight", "smoothness_weight", "smoothness_factor",
                     "pose_teacher_weight", "sparse_depth_weight",
                     "pose_length_weight"):
            if getattr(self, name) < 0:
                raise ValueError(f"objective.{name} must be >= 0, got {getattr(self, name)}")

    @property
    def enabled_masks(self) -> tuple[str, ...]:
        """The names (:data:`MASK_NAMES`) of the masks switched on, in their fixed order."""
        flags = (self.outlier_mask, self.in_image_mask, self.auto_mask, self.min_reprojection)
        return tuple(name for name, on in zip(MASK_NAMES, flags, strict=False) if on)


@dataclass
class ScaleTerms:
    """What one scale computed, detached, for logging and inspection.

    ``(h, w)`` is the resolution the loss was computed at (full resolution in ``full_resolution`` mode).

    Attributes:
        scale: the scale ``r`` (0: full resolution).
        errors: the photometric error of each warped source, ``[B, S, 1, h, w]``.
        warped: the sources warped into the target view, ``[B, S, 3, h, w]``.
        masks: mask name (:data:`MASK_NAMES` of the enabled masks, and ``"final"``) -> ``bool [B, S, 1, h, w]``.
        identity_errors: the unwarped sources' errors ``[B, S, 1, h, w]`` (the auto-mask's reference), or
            None without the auto-mask.
    """

    scale: int
    errors: Tensor
    warped: Tensor
    masks: dict[str, Tensor]
    identity_errors: Tensor | None = None


@dataclass
class ObjectiveOutput:
    """The total loss and its breakdown: ``loss = mean_r(eta * scale_weights[r] * photometric[r] +
    smoothness_weights[r] * smoothness[r])``.

    Attributes:
        loss: the scalar objective, with gradients.
        photometric: per scale ``r``, the masked photometric term before its weight (a scalar tensor).
        smoothness: per scale, the smoothness term before its weight.
        scale_weights: per scale, ``w_r`` (:func:`scale_weight`).
        smoothness_weights: per scale, ``lambda * e^r`` (:func:`smoothness_scale_weight`).
        mask_fractions: mask name -> per scale, the fraction of pixels it keeps (``"final"``: all masks).
        scales: per scale, what it computed (:class:`ScaleTerms`).
    """

    loss: Tensor
    photometric: list[Tensor]
    smoothness: list[Tensor]
    scale_weights: list[float]
    smoothness_weights: list[float]
    mask_fractions: dict[str, list[Tensor]] = field(default_factory=dict)
    scales: list[ScaleTerms] = field(default_factory=list)


def scale_weight(r: int, config: ObjectiveConfig) -> float:
    """Weight of the photometric term of scale r: ``f^r`` in ``weighted`` mode (Eq. 8), else 1."""
    return float(config.scale_factor**r) if config.multiscale == "weighted" else 1.0


def smoothness_scale_weight(r: int, config: ObjectiveConfig) -> float:
    """Weight of the smoothness term of scale r: ``lambda * e^r``."""
    return float(config.smoothness_weight * config.smoothness_factor**r)


def image_pyramid(frames: Tensor, num_scales: int = 4) -> list[Tensor]:
    """Pyramid of ``frames [B, F, 3, H, W]`` by repeated 2x2 averaging, built once per batch on its device.

    Returns ``[frames, frames/2, ...]``; level r is ``[B, F, 3, H/2^r, W/2^r]`` (H, W divisible by 2^(R-1)).
    """
    if frames.ndim != 5:
        raise ValueError(f"frames must be [B, F, 3, H, W], got {tuple(frames.shape)}")
    B, Fr, C, H, W = frames.shape
    if H % (1 << (num_scales - 1)) or W % (1 << (num_scales - 1)):
        raise ValueError(f"frames size {W}x{H} must be divisible by {1 << (num_scales - 1)} for {num_scales} scales")
    levels = [frames]
    x = frames.reshape(B * Fr, C, H, W)
    for _ in range(1, num_scales):
        x = F.avg_pool2d(x, 2)
        levels.append(x.reshape(B, Fr, C, *x.shape[-2:]))
    return levels


def masked_mean(errors: Tensor, mask: Tensor, normalisation: str = "batch") -> Tensor:
    """``sum_s sum(M_s * P_s) / (sum(M_s) + 1e-7)`` for ``errors``, ``mask [B, S, 1, H, W]``.

    ``batch``: the sums run over the whole batch (the release's reading); ``sample``: per sample, then the
    mean over samples.
    """
    m = mask.to(errors.dtype)
    if normalisation == "batch":
        dims = (0, 2, 3, 4)
        return ((errors * m).sum(dim=dims) / (m.sum(dim=dims) + NORMALISER_EPS)).sum()
    dims = (2, 3, 4)
    return ((errors * m).sum(dim=dims) / (m.sum(dim=dims) + NORMALISER_EPS)).sum(dim=1).mean()


def final_mask(masks: Iterable[Tensor], like: Tensor) -> Tensor:
    """The final mask ``M_s = M_ol * M_p * M_a * M_mr`` (Eq. 12): the AND of the given (enabled) masks.

    All True (shape and device of ``like``) when no mask is given. The objective and the mask diagnostics
    (``dipe.evaluation.mask_diagnostics``) both call this, so their final masks cannot differ.
    """
    final = torch.ones_like(like, dtype=torch.bool)
    for m in masks:
        final = final & m
    return final


def _check_inputs(images, offsets, disps, T, K_norm, config) -> None:
    R = config.num_scales
    if len(images) < R or len(disps) < R:
        raise ValueError(f"need {R} scales of images and disps, got {len(images)} and {len(disps)}")
    offsets = tuple(offsets)
    if offsets.count(0) != 1 or len(offsets) < 2:
        raise ValueError(f"offsets must contain the target 0 once and at least one source, got {offsets}")
    B, Fr = images[0].shape[:2]
    S = Fr - 1
    if len(offsets) != Fr:
        raise ValueError(f"{len(offsets)} offsets {offsets} for images with {Fr} frames {tuple(images[0].shape)}")
    if T.shape != (B, S, 4, 4):
        raise ValueError(f"T_target_to_source must be [B, S, 4, 4] = {(B, S, 4, 4)}, got {tuple(T.shape)}")
    if K_norm.shape != (B, 3, 3):
        raise ValueError(f"K_norm must be [B, 3, 3] = {(B, 3, 3)}, got {tuple(K_norm.shape)}")
    for r in range(R):
        h, w = images[r].shape[-2:]
        if images[r].shape[:3] != (B, Fr, 3):
            raise ValueError(f"images[{r}] must be [B, F, 3, h, w] with B={B}, F={Fr}, got {tuple(images[r].shape)}")
        if disps[r].shape != (B, 1, h, w):
            raise ValueError(
                f"disps[{r}] must be [B, 1, h, w] = {(B, 1, h, w)} to match images[{r}], got {tuple(disps[r].shape)}"
            )


def _synthesise(sources: Tensor, depth: Tensor, T: Tensor, K: Tensor) -> tuple[Tensor, Tensor]:
    """Warp all source views in one call: ``sources [B, S, 3, h, w]`` -> ``(warped [B,S,3,h,w], grid [B,S,h,w,2])``."""
    B, S, C, h, w = sources.shape
    warped, grid = warp(
        sources.reshape(B * S, C, h, w),
        depth[:, None].expand(B, S, 1, h, w).reshape(B * S, 1, h, w),
        T.reshape(B * S, 4, 4),
        K[:, None].expand(B, S, 3, 3).reshape(B * S, 3, 3),
        validate=False,
    )
    return warped.reshape(B, S, C, h, w), grid.reshape(B, S, h, w, 2)


def dipe_objective(
    images: list[Tensor],
    offsets: tuple[int, ...],
    disps: list[Tensor],
    T_target_to_source: Tensor,
    K_norm: Tensor,
    config: ObjectiveConfig | None = None,
) -> ObjectiveOutput:
    """The DiPE objective (Eq. 13) over all scales and all source views at once.

    For each scale ``r`` the sources are warped into the target view with the scale's depth and the
    poses, the photometric error is masked by the enabled masks (their AND, Eq. 12) and averaged over the
    kept pixels, and the edge-aware smoothness of the disparity is added:
    ``L = 1/R * sum_r [eta * w_r * sum_s masked_mean(PE_s) + lambda * e^r * L_es^r]``.

    Args:
        images: pyramid of the un-jittered frames, ``images[r]`` is ``[B, F, 3, H/2^r, W/2^r]`` in [0, 1], in
            the order of ``offsets`` (:func:`image_pyramid` builds it); at least ``config.num_scales``
            levels. ``F`` frames: the target and ``S = F - 1`` sources.
        offsets: the frame offset of each of the ``F`` frames, e.g. ``(0, -1, 1)``: exactly one ``0`` (the
            target); the sources are the non-zero ones, in this order.
        disps: the depth network's sigmoid disparities, ``disps[r]`` is ``[B, 1, H/2^r, W/2^r]`` in (0, 1);
            at least ``config.num_scales`` of them.
        T_target_to_source: ``[B, S, 4, 4]`` rigid transforms from the target camera to each source
            camera, in the order of the sources in ``offsets``.
        K_norm: intrinsics normalised by the image size (``fx/W``, ``fy/H``, ``cx/W``, ``cy/H``),
            ``[B, 3, 3]``; scaled to each level's size inside.
        config: the switches (:class:`ObjectiveConfig`); None: the paper's defaults.

    Returns:
        An :class:`ObjectiveOutput`: ``loss`` (a scalar with gradients), the photometric and smoothness
        terms per scale, their weights, the kept fraction of each mask per scale, and per scale the
        detached errors, warped views and masks (:class:`ScaleTerms`).

    Raises:
        ValueError: a shape or the offsets do not fit together (the message names the argument and the
            shape expected).
    """
    config = config or ObjectiveConfig()
    offsets = tuple(int(o) for o in offsets)
    _check_inputs(images, offsets, disps, T_target_to_source, K_norm, config)
    target_index = offsets.index(0)
    source_index = [i for i, o in enumerate(offsets) if o != 0]
    full_res = config.multiscale == "full_resolution"
    H, W = images[0].shape[-2:]
    T = T_target_to_source

    photometric: list[Tensor] = []
    smoothness: list[Tensor] = []
    scales: list[ScaleTerms] = []
    fractions: dict[str, list[Tensor]] = {name: [] for name in (*config.enabled_masks, "final")}
    identity_cache: dict[int, Tensor] = {}
    total = images[0].new_zeros(())
    scale_weights = [scale_weight(r, config) for r in range(config.num_scales)]
    smooth_weights = [smoothness_scale_weight(r, config) for r in range(config.num_scales)]

    for r in range(config.num_scales):
        disp = disps[r]
        level = 0 if full_res else r
        frames = images[level]
        h, w = frames.shape[-2:]
        if full_res and r > 0:
            disp = F.interpolate(disp, size=(H, W), mode="bilinear", align_corners=False)
        _, depth = disp_to_depth(disp, config.min_depth, config.max_depth)
        target = frames[:, target_index]
        sources = frames[:, source_index]
        K = scale_intrinsics(K_norm, w, h)
        warped, grid = _synthesise(sources, depth, T, K)
        if config.recompute_errors and torch.is_grad_enabled():
            # Keep only the inputs of Eq. 3 for backward and recompute SSIM's intermediates there.
            errors = checkpoint(photometric_error, warped, target[:, None], config.ssim_weight, use_reentrant=False)
        else:
            errors = photometric_error(warped, target[:, None], config.ssim_weight)  # [B, S, 1, h, w]

        others: dict[str, Tensor] = {}
        identity = None
        if config.in_image_mask:
            others["in_image"] = in_image_mask(grid)
        if config.auto_mask:
            if level not in identity_cache:  # unwarped errors depend only on the resolution: once per level
                identity_cache[level] = photometric_error(sources, target[:, None], config.ssim_weight).detach()
            identity = identity_cache[level]
            others["auto"] = auto_mask(errors, identity)
        if config.min_reprojection:
            others["min_reprojection"] = min_reprojection_mask(errors)
        masks: dict[str, Tensor] = {}
        if config.outlier_mask and config.outlier_statistics == "kept":
            kept = final_mask(others.values(), errors)
            masks["outlier"] = outlier_mask_over_kept(errors, kept, config.outlier_lower, config.outlier_upper)
        elif config.outlier_mask:
            masks["outlier"] = outlier_mask(errors, config.outlier_lower, config.outlier_upper)
        masks.update(others)
        final = final_mask(masks.values(), errors)
        masks["final"] = final
        for name, m in masks.items():
            fractions[name].append(m.float().mean())

        pe = masked_mean(errors, final, config.normalisation)
        es = smoothness_loss(disps[r], images[r][:, target_index])
        photometric.append(pe)
        smoothness.append(es)
        total = total + config.photometric_weight * scale_weights[r] * pe + smooth_weights[r] * es
        scales.append(
            ScaleTerms(scale=r, errors=errors.detach(), warped=warped.detach(), masks=masks, identity_errors=identity)
        )

    return ObjectiveOutput(
        loss=total / config.num_scales,
        photometric=photometric,
        smoothness=smoothness,
        scale_weights=scale_weights,
        smoothness_weights=smooth_weights,
        mask_fractions=fractions,
        scales=scales,
    )
