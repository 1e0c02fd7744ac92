"""Photometric error (Eq. 3) and edge-aware smoothness (Eq. 4): pure tensor functions.

Every function accepts any number of leading dimensions before ``[C, H, W]``, so the errors of all
source views ``[B, S, 3, H, W]`` are computed in one call.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["SSIM_C1", "SSIM_C2", "dssim", "photometric_error", "smoothness_loss"]

SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2


def _flatten(x: Tensor) -> tuple[Tensor, tuple[int, ...]]:
    lead = tuple(x.shape[:-3])
    return x.reshape(-1, *x.shape[-3:]), lead


def _broadcast(a: Tensor, b: Tensor, names: tuple[str, str]) -> tuple[Tensor, Tensor]:
    if a.ndim < 3 or b.ndim < 3:
        raise ValueError(f"{names[0]} and {names[1]} must be [..., C, H, W], got {tuple(a.shape)} and {tuple(b.shape)}")
    try:
        shape = torch.broadcast_shapes(a.shape, b.shape)
    except RuntimeError as exc:
        raise ValueError(
            f"{names[0]} {tuple(a.shape)} and {names[1]} {tuple(b.shape)} do not have matching shapes"
        ) from exc
    return a.expand(shape), b.expand(shape)


def dssim(a: Tensor, b: Tensor) -> Tensor:
    """Structural dissimilarity ``clamp((1 - SSIM(a, b)) / 2, 0, 1)`` per channel and pixel.

    SSIM over 3x3 windows (mean filter) with reflection padding, ``C1 = 0.01^2``, ``C2 = 0.03^2``.
    Shapes: ``a``, ``b`` broadcastable ``[..., C, H, W]`` -> ``[..., C, H, W]``.
    """
    a, b = _broadcast(a, b, ("a", "b"))
    x, lead = _flatten(a)
    y, _ = _flatten(b)
    x = F.pad(x, (1, 1, 1, 1), mode="reflect")
    y = F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x = F.avg_pool2d(x, 3, 1)
    mu_y = F.avg_pool2d(y, 3, 1)
    sigma_x = F.avg_pool2d(x * x, 3, 1) - mu_x * mu_x
    sigma_y = F.avg_pool2d(y * y, 3, 1) - mu_y * mu_y
    sigma_xy = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    numerator = (2 * mu_x * mu_y + SSIM_C1) * (2 * sigma_xy + SSIM_C2)
    denominator = (mu_x * mu_x + mu_y * mu_y + SSIM_C1) * (sigma_x + sigma_y + SSIM_C2)
    out = torch.clamp((1 - numerator / denominator) / 2, 0.0, 1.0)
    return out.reshape(*lead, *out.shape[-3:])


def photometric_error(pred: Tensor, target: Tensor, alpha: float = 0.85) -> Tensor:
    """``PE = alpha * (1 - SSIM)/2 + (1 - alpha) * |pred - target|``, averaged over channels.

    Shapes: ``pred``, ``target`` broadcastable ``[..., C, H, W]`` (e.g. ``[B, S, 3, H, W]`` against
    ``[B, 1, 3, H, W]``) -> ``[..., 1, H, W]``.
    """
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must be in [0, 1], got {alpha}")
    pred, target = _broadcast(pred, target, ("pred", "target"))
    l1 = (pred - target).abs().mean(dim=-3, keepdim=True)
    if alpha == 0.0:
        return l1
    return alpha * dssim(pred, target).mean(dim=-3, keepdim=True) + (1.0 - alpha) * l1


def smoothness_loss(disp: Tensor, image: Tensor) -> Tensor:
    """Edge-aware smoothness (Eq. 4) on mean-normalised disparity ``d* = d / mean(d)`` (mean per image).

    ``mean(|dx d*| exp(-|dx I|)) + mean(|dy d*| exp(-|dy I|))``, image gradients averaged over channels.
    Shapes: ``disp [B, 1, H, W]`` (the sigmoid output), ``image [B, C, H, W]`` at the same resolution -> scalar.
    """
    if disp.ndim != 4 or disp.shape[1] != 1:
        raise ValueError(f"disp must be [B, 1, H, W], got {tuple(disp.shape)}")
    if image.ndim != 4 or image.shape[0] != disp.shape[0] or image.shape[-2:] != disp.shape[-2:]:
        raise ValueError(f"image must be [B, C, H, W] matching disp {tuple(disp.shape)}, got {tuple(image.shape)}")
    norm = disp / (disp.mean(dim=(2, 3), keepdim=True) + 1e-7)
    grad_disp_x = (norm[..., :, :-1] - norm[..., :, 1:]).abs()
    grad_disp_y = (norm[..., :-1, :] - norm[..., 1:, :]).abs()
    grad_img_x = (image[..., :, :-1] - image[..., :, 1:]).abs().mean(dim=1, keepdim=True)
    grad_img_y = (image[..., :-1, :] - image[..., 1:, :]).abs().mean(dim=1, keepdim=True)
    return (grad_disp_x * torch.exp(-grad_img_x)).mean() + (grad_disp_y * torch.exp(-grad_img_y)).mean()
