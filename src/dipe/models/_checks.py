"""Input checks shared by the networks: shapes always, values unless switched off or exporting."""

from __future__ import annotations

import torch
from torch import Tensor

from dipe.geometry import check_finite

STRIDE = 32  # the encoder downsamples five times; the decoder's skip connections need exact halving


def _checking_values() -> bool:
    """False while tracing, compiling or exporting: a data-dependent ``bool()`` breaks the graph."""
    if torch.jit.is_tracing() or torch.jit.is_scripting():
        return False
    if torch.compiler.is_compiling():
        return False
    return not torch.onnx.is_in_onnx_export()


def check_images(
    name: str, x: Tensor, channels: int, layout: str, values: bool = True, min_size: int = STRIDE
) -> None:
    """Raise ``ValueError`` naming ``name`` unless ``x`` is ``layout`` with ``channels`` at dim -3,
    H and W multiples of 32 and at least ``min_size``, and (when ``values``) finite.

    ``layout`` is the expected shape in words, e.g. ``"[B, 3, H, W]"``; its length fixes ``x.ndim``.
    """
    if torch.jit.is_tracing():
        return  # traced sizes are tensors: each comparison would warn; the trace fixes the shape anyway
    ndim = len(layout.strip("[]").split(","))
    if not isinstance(x, Tensor):
        raise ValueError(f"{name} must be a tensor {layout}, got {type(x).__name__}")
    if x.ndim != ndim or x.shape[-3] != channels:
        raise ValueError(f"{name} must have shape {layout} with {channels} channels, got {tuple(x.shape)}")
    H, W = x.shape[-2:]
    if H % STRIDE or W % STRIDE or H < min_size or W < min_size:
        raise ValueError(
            f"{name}: height and width must be multiples of {STRIDE} and at least {min_size}, "
            f"got H={H}, W={W} (shape {tuple(x.shape)})"
        )
    if not x.is_floating_point():
        raise ValueError(f"{name} must be a float tensor in [0, 1], got dtype {x.dtype}")
    if values and _checking_values():
        check_finite(name, x)
