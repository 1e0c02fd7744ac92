"""Procedural textures, fixed in the world: a surface point has one colour whatever the camera does
(brightness constancy on static surfaces), apart from a footprint-dependent fade of detail finer than
a pixel, which is what a real lens and sensor do too and keeps the renders free of aliasing.

All functions take flat float32 arrays of surface coordinates in metres and return ``[N]`` or ``[N, 3]``.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

TILE = 256  # texels per side of the periodic noise tile


def _smooth(x: np.ndarray) -> np.ndarray:
    return x * x * (3.0 - 2.0 * x)


@lru_cache(maxsize=32)
def noise_tile(seed: int = 7) -> np.ndarray:
    """A periodic ``[TILE, TILE]`` float32 multi-octave value-noise tile in [0, 1] (fixed texture library)."""
    rng = np.random.default_rng(seed)
    x = (np.arange(TILE) + 0.5) / TILE
    out = np.zeros((TILE, TILE), dtype=np.float64)
    total = 0.0
    for octave, cells in enumerate((4, 8, 16, 32, 64, 128)):
        grid = rng.random((cells, cells))
        p = x * cells
        i0 = np.floor(p).astype(int) % cells
        i1 = (i0 + 1) % cells
        f = _smooth(p - np.floor(p))
        rows = grid[i0] * (1 - f)[:, None] + grid[i1] * f[:, None]
        layer = rows[:, i0] * (1 - f)[None, :] + rows[:, i1] * f[None, :]
        amp = 0.6**octave
        out += amp * layer
        total += amp
    out /= total
    out = (out - out.min()) / (out.max() - out.min())
    return out.astype(np.float32)


def _lookup(tile: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear, periodic lookup; ``u``, ``v`` in texels (float32 keeps it fast)."""
    fu = np.floor(u)
    fv = np.floor(v)
    au = u - fu
    av = v - fv
    iu = fu.astype(np.int32) & (TILE - 1)
    iv = (fv.astype(np.int32) & (TILE - 1)) * TILE
    iu1 = (iu + 1) & (TILE - 1)
    iv1 = (iv + TILE) & (TILE * TILE - 1)
    flat = tile.reshape(-1)
    top = flat[iv + iu]
    top += (flat[iv + iu1] - top) * au
    bottom = flat[iv1 + iu]
    bottom += (flat[iv1 + iu1] - bottom) * au
    top += (bottom - top) * av
    return top


def fbm(
    u: np.ndarray, v: np.ndarray, footprint: np.ndarray, scale: float, octaves: int = 3, seed: int = 7
) -> np.ndarray:
    """Multi-scale noise in [0, 1] around 0.5; ``scale`` metres per tile at the coarsest lookup, each
    further lookup 4x finer. Lookups whose texels are smaller than the footprint fade to their mean."""
    tile = noise_tile(seed)
    out = np.zeros_like(u, dtype=np.float32)
    amp_total = 0.0
    s = scale
    for k in range(octaves):
        texel = s / TILE
        weight = np.clip(2.0 - footprint * np.float32(0.5 / texel), 0.0, 1.0, dtype=np.float32)
        # rotate each octave's coordinates a little so tiles do not line up
        c, sn = np.cos(0.6 * k + 0.3), np.sin(0.6 * k + 0.3)
        uu = (u * np.float32(c / texel) - v * np.float32(sn / texel)) + np.float32(37.0 * k)
        vv = (u * np.float32(sn / texel) + v * np.float32(c / texel)) + np.float32(11.0 * k)
        amp = 0.55**k
        out += amp * weight * (_lookup(tile, uu, vv) - 0.5)
        amp_total += amp
    return 0.5 + out / amp_total * 1.6


def box_mask(x: np.ndarray, period: float, width: float, footprint: np.ndarray | None = None) -> np.ndarray:
    """1 inside bands of ``width`` repeating every ``period`` (centred at multiples of ``period``),
    softened by the footprint so that thin lines fade instead of flickering."""
    d = np.abs(x - period * np.round(x / period))
    edge = 0.5 * width
    if footprint is None:
        return (d <= edge).astype(np.float32)
    soft = np.maximum(footprint * 0.5, 1e-4)
    return np.clip((edge - d) / soft + 0.5, 0.0, 1.0).astype(np.float32)


def band(x: np.ndarray, lo: float, hi: float, footprint: np.ndarray | None = None) -> np.ndarray:
    """1 where ``lo <= x <= hi`` (soft edges of the footprint)."""
    if footprint is None:
        return ((x >= lo) & (x <= hi)).astype(np.float32)
    soft = np.maximum(footprint * 0.5, 1e-4)
    return (np.clip((x - lo) / soft + 0.5, 0, 1) * np.clip((hi - x) / soft + 0.5, 0, 1)).astype(np.float32)


def mix(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Per-row linear blend of colours ``[N, 3]`` (or broadcastable) by ``t [N]``."""
    t = t[:, None]
    return a * (1 - t) + b * t
