"""The four masks of DiPE (Eq. 5-7 and 9-11; their product is Eq. 12), over a source-view dimension ``[B, S, 1, H, W]``.

All return ``bool`` tensors computed without gradient: masks select pixels, they are never trained.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["auto_mask", "in_image_mask", "min_reprojection_mask", "outlier_mask", "outlier_mask_over_kept"]


def _expect_views(name: str, t: Tensor) -> None:
    if t.ndim != 5 or t.shape[2] != 1:
        raise ValueError(f"{name} must have shape [B, S, 1, H, W], got {tuple(t.shape)}")


@torch.no_grad()
def outlier_mask(errors: Tensor, lower: float = 1.0, upper: float = 0.5) -> Tensor:
    """DiPE's outlier mask (Eq. 5-7): keep ``mu - lower*sigma < PE_s < mu + upper*sigma``.

    ``mu`` and ``sigma`` (unbiased) are taken per training sample over all pixels of all its source views,
    so samples in one batch never affect each other. ``lower`` and ``upper`` are both non-negative
    multiples of ``sigma`` (the public release's signed "low ratio" is a trap this avoids).

    Shapes: ``errors [B, S, 1, H, W]`` -> ``bool [B, S, 1, H, W]``.
    """
    _expect_views("errors", errors)
    if lower < 0 or upper < 0:
        raise ValueError(
            f"outlier thresholds are non-negative multiples of sigma (band mu - l*sigma .. mu + u*sigma); "
            f"got lower={lower}, upper={upper}"
        )
    flat = errors.detach().reshape(errors.shape[0], -1).float()
    mu = flat.mean(dim=1)
    sigma = flat.std(dim=1, unbiased=True)
    lo = (mu - lower * sigma).view(-1, 1, 1, 1, 1)
    hi = (mu + upper * sigma).view(-1, 1, 1, 1, 1)
    e = errors.detach().float()
    return (e > lo) & (e < hi)


@torch.no_grad()
def outlier_mask_over_kept(errors: Tensor, keep: Tensor, lower: float = 1.0, upper: float = 0.5) -> Tensor:
    """A variant of the outlier mask (not the paper's): ``mu`` and ``sigma`` over the pixels the other
    masks keep (``keep``, e.g. their product), per training sample over all its source views; the band
    ``mu - lower*sigma < PE_s < mu + upper*sigma`` is then applied to every pixel.

    Why: the paper's statistics include pixels that the in-image, auto- and minimum-reprojection masks
    drop anyway (out-of-view borders, static frames, occlusions), whose large or tiny errors widen
    ``sigma`` and shift ``mu``; over the kept pixels the band measures only what the loss would see. A
    sample with fewer than 2 kept pixels falls back to all its pixels.

    Shapes: ``errors [B, S, 1, H, W]``, ``keep bool [B, S, 1, H, W]`` -> ``bool [B, S, 1, H, W]``.
    """
    _expect_views("errors", errors)
    if keep.shape != errors.shape:
        raise ValueError(f"keep must have the shape of errors {tuple(errors.shape)}, got {tuple(keep.shape)}")
    if lower < 0 or upper < 0:
        raise ValueError(
            f"outlier thresholds are non-negative multiples of sigma (band mu - l*sigma .. mu + u*sigma); "
            f"got lower={lower}, upper={upper}"
        )
    e = errors.detach().float()
    flat = e.reshape(e.shape[0], -1)
    w = keep.reshape(keep.shape[0], -1).to(flat.dtype)
    n = w.sum(dim=1)
    few = n < 2
    w = torch.where(few[:, None], torch.ones_like(w), w)
    n = w.sum(dim=1)
    mu = (flat * w).sum(dim=1) / n
    sigma = (((flat - mu[:, None]) ** 2 * w).sum(dim=1) / (n - 1)).sqrt()
    lo = (mu - lower * sigma).view(-1, 1, 1, 1, 1)
    hi = (mu + upper * sigma).view(-1, 1, 1, 1, 1)
    return (e > lo) & (e < hi)


@torch.no_grad()
def in_image_mask(grid: Tensor) -> Tensor:
    """Principled mask (Eq. 9): the projection ``p_s`` falls inside the source image.

    ``grid`` holds ``grid_sample`` coordinates (``align_corners=False``), so the image spans [-1, 1].
    Shapes: ``grid [B, S, H, W, 2]`` -> ``bool [B, S, 1, H, W]`` (or ``[B, H, W, 2]`` -> ``[B, 1, H, W]``).
    """
    if grid.shape[-1] != 2 or grid.ndim not in (4, 5):
        raise ValueError(f"grid must have shape [B, S, H, W, 2] or [B, H, W, 2], got {tuple(grid.shape)}")
    inside = (grid.detach().abs() <= 1.0).all(dim=-1)
    return inside.unsqueeze(-3)


@torch.no_grad()
def auto_mask(errors: Tensor, identity_errors: Tensor) -> Tensor:
    """Auto-mask (Eq. 10): keep pixels where the warped source matches better than the unwarped one,
    ``PE(I_t, I_{s->t}) < PE(I_t, I_s)``, per source view.

    Shapes: ``errors``, ``identity_errors [B, S, 1, H, W]`` -> ``bool [B, S, 1, H, W]``.
    """
    _expect_views("errors", errors)
    if identity_errors.shape != errors.shape:
        raise ValueError(f"identity_errors must match errors {tuple(errors.shape)}, got {tuple(identity_errors.shape)}")
    return errors.detach() < identity_errors.detach()


@torch.no_grad()
def min_reprojection_mask(errors: Tensor) -> Tensor:
    """Minimum reprojection (Eq. 11): keep, per pixel, the source view(s) with the least error.

    Shapes: ``errors [B, S, 1, H, W]`` -> ``bool [B, S, 1, H, W]`` (ties keep every minimal view).
    """
    _expect_views("errors", errors)
    e = errors.detach()
    return e <= e.min(dim=1, keepdim=True).values
