"""Camera geometry of view synthesis (Eq. 1-2): pure tensor functions, no state.

Conventions (pinned by tests):

- Camera frame: x right, y down, z forward; depth is z.
- Pixel coordinates are *continuous*: pixel ``(i, j)`` covers ``[i, i+1) x [j, j+1)`` and its centre is
  at ``(i + 0.5, j + 0.5)``. This is the convention of ``grid_sample(align_corners=False)``, so with an
  identity pose the synthesised image equals the source exactly, and normalising, scaling to a pyramid
  level (``cx * W_r``) and flipping (``cx' = 1 - cx``) are exact, not off by half a pixel.
- Calibration files (KITTI ``P_rect``, ``calib.txt``) use integer pixel centres (OpenCV). Readers convert
  with :func:`intrinsics_from_integer_centres` and writers with :func:`intrinsics_to_integer_centres`.
- ``K`` is in pixels of the resolution it is used at; ``K_norm`` is normalised by width and height
  (``fx/W, cx/W, fy/H, cy/H``).
- ``T_target_to_source`` maps points from the target camera frame into the source camera frame.

Nothing here runs once per step on the host: no tensor is built from Python lists (each would be a
host-to-device copy on a GPU) and no general matrix inverse is taken (pinhole intrinsics have a
closed-form inverse, :func:`invert_intrinsics`); tests pin both.

Why this file is long: every function of the method's geometry is here with its full Args/Returns
(shapes and conventions), because the API reference is built from these docstrings and the paper's
Eq. 1-2 are read against them in one place.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = [
    "axis_angle_to_matrix",
    "backproject",
    "check_finite",
    "disp_to_depth",
    "depth_to_disp",
    "crop_intrinsics",
    "flip_intrinsics",
    "intrinsics_from_integer_centres",
    "intrinsics_pyramid",
    "intrinsics_to_integer_centres",
    "invert_intrinsics",
    "invert_pose",
    "normalise_intrinsics",
    "pixel_grid",
    "pixels_to_grid",
    "pose_vec_to_matrix",
    "project",
    "scale_intrinsics",
    "warp",
]


def check_finite(name: str, tensor: Tensor) -> None:
    """Raise ``ValueError`` naming ``name`` when ``tensor`` holds NaN or infinity (one host sync).

    Args:
        name: what the tensor is, for the message (``"depth"``, ``"K"``).
        tensor: any tensor.

    Raises:
        ValueError: naming ``name``, how many values are not finite, and the shape.
    """
    if not bool(torch.isfinite(tensor).all()):
        bad = int((~torch.isfinite(tensor)).sum())
        raise ValueError(f"{name} contains {bad} non-finite values (NaN or inf); shape {tuple(tensor.shape)}")


def _expect(name: str, tensor: Tensor, ndim: int, what: str) -> None:
    if not isinstance(tensor, Tensor):
        raise ValueError(f"{name} must be a tensor {what}, got {type(tensor).__name__}")
    if tensor.ndim != ndim:
        raise ValueError(f"{name} must have shape {what}, got {tuple(tensor.shape)}")


# --------------------------------------------------------------------------------------------------
# Depth and disparity
# --------------------------------------------------------------------------------------------------


def disp_to_depth(disp: Tensor, min_depth: float = 0.1, max_depth: float = 100.0) -> tuple[Tensor, Tensor]:
    """Map the network's sigmoid output in [0, 1] to (scaled disparity, depth) within [min_depth, max_depth].

    ``scaled = 1/max_depth + (1/min_depth - 1/max_depth) * disp``, ``depth = 1/scaled``: a disparity of 0 is
    ``max_depth``, 1 is ``min_depth``.

    Args:
        disp: sigmoid disparity of any shape (``[B, 1, H, W]`` from the depth network), values in [0, 1].
        min_depth: the nearest depth, > 0 (``objective.min_depth``).
        max_depth: the farthest depth, > ``min_depth`` (``objective.max_depth``).

    Returns:
        ``(scaled_disp, depth)``, both of ``disp``'s shape.

    Raises:
        ValueError: unless ``0 < min_depth < max_depth``.
    """
    if not 0 < min_depth < max_depth:
        raise ValueError(f"need 0 < min_depth < max_depth, got min_depth={min_depth}, max_depth={max_depth}")
    min_disp = 1.0 / max_depth
    max_disp = 1.0 / min_depth
    scaled_disp = min_disp + (max_disp - min_disp) * disp
    return scaled_disp, 1.0 / scaled_disp


def depth_to_disp(depth: Tensor, min_depth: float = 0.1, max_depth: float = 100.0) -> Tensor:
    """Inverse of :func:`disp_to_depth`: the sigmoid output that gives ``depth`` (clamped to the range).

    Args:
        depth: depth of any shape; values outside ``[min_depth, max_depth]`` are clamped into it.
        min_depth: the nearest depth, > 0.
        max_depth: the farthest depth.

    Returns:
        The sigmoid disparity in [0, 1], of ``depth``'s shape.
    """
    min_disp = 1.0 / max_depth
    max_disp = 1.0 / min_depth
    scaled = 1.0 / depth.clamp(min_depth, max_depth)
    return (scaled - min_disp) / (max_disp - min_disp)


# --------------------------------------------------------------------------------------------------
# Poses
# --------------------------------------------------------------------------------------------------


def axis_angle_to_matrix(axisangle: Tensor) -> Tensor:
    """Rodrigues' formula: axis-angle ``[..., 3]`` (direction = axis, norm = angle) -> rotation ``[..., 3, 3]``.

    Uses the series of sin(x)/x and (1-cos x)/x^2 near zero so that the map and its gradient are exact
    and finite at the identity.

    Args:
        axisangle: ``[..., 3]``; the vector's direction is the rotation axis, its norm the angle in radians.

    Returns:
        Rotation matrices ``[..., 3, 3]``, same dtype and device.

    Raises:
        ValueError: the last dimension is not 3.
    """
    if axisangle.shape[-1] != 3:
        raise ValueError(f"axisangle must have shape [..., 3], got {tuple(axisangle.shape)}")
    theta2 = (axisangle * axisangle).sum(-1, keepdim=True)[..., None]  # [..., 1, 1]
    small = theta2 < 1e-8
    safe2 = torch.where(small, torch.ones_like(theta2), theta2)
    theta = safe2.sqrt()
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / safe2)
    x, y, z = axisangle.unbind(-1)
    zero = torch.zeros_like(x)
    skew = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(*axisangle.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=axisangle.dtype, device=axisangle.device).expand_as(skew)
    return eye + a * skew + b * (skew @ skew)


def invert_pose(T: Tensor) -> Tensor:
    """Exact inverse of rigid transforms ``[..., 4, 4]``: ``[R | t]^-1 = [R^T | -R^T t]``.

    Args:
        T: rigid transforms ``[..., 4, 4]`` (a rotation and a translation; the last row ``(0, 0, 0, 1)``).

    Returns:
        The inverses, ``[..., 4, 4]``. No general matrix inverse: exact for rotations, and cheap.
    """
    R = T[..., :3, :3]
    t = T[..., :3, 3:]
    Rt = R.transpose(-1, -2)
    out = torch.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3:] = -Rt @ t
    out[..., 3, 3] = 1.0
    return out


def pose_vec_to_matrix(axisangle: Tensor, translation: Tensor, invert: bool = False) -> Tensor:
    """Axis-angle ``[B, 3]`` and translation ``[B, 3]`` -> ``T = [R(a) | t]`` as ``[B, 4, 4]``.

    Args:
        axisangle: ``[B, 3]`` (or ``[B, 1, 3]``, the layout of some pose decoders): axis times angle in
            radians (:func:`axis_angle_to_matrix`).
        translation: ``[B, 3]`` (or ``[B, 1, 3]``).
        invert: return the exact inverse (:func:`invert_pose`). The pose network uses it for past source
            frames (``s < 0``), whose prediction is made in temporal order, so that the result is always
            ``T_target_to_source``.

    Returns:
        Rigid transforms ``[B, 4, 4]``.

    Raises:
        ValueError: the shapes are not ``[B, 3]`` (or ``[B, 1, 3]``) for both.
    """
    axisangle = axisangle.reshape(axisangle.shape[0], 3) if axisangle.ndim == 3 else axisangle
    translation = translation.reshape(translation.shape[0], 3) if translation.ndim == 3 else translation
    _expect("axisangle", axisangle, 2, "[B, 3]")
    _expect("translation", translation, 2, "[B, 3]")
    if axisangle.shape != translation.shape or axisangle.shape[-1] != 3:
        raise ValueError(
            f"axisangle and translation must both be [B, 3], got {tuple(axisangle.shape)} "
            f"and {tuple(translation.shape)}"
        )
    B = axisangle.shape[0]
    T = torch.eye(4, dtype=axisangle.dtype, device=axisangle.device).repeat(B, 1, 1)
    T[:, :3, :3] = axis_angle_to_matrix(axisangle)
    T[:, :3, 3] = translation
    return invert_pose(T) if invert else T


# --------------------------------------------------------------------------------------------------
# Intrinsics
# --------------------------------------------------------------------------------------------------


def _scale_rows(K: Tensor, sx: float, sy: float) -> Tensor:
    """Row 0 of ``K [..., 3, 3]`` times ``sx``, row 1 times ``sy`` (Python scalars: no host-to-device copy)."""
    return torch.cat([K[..., :1, :] * sx, K[..., 1:2, :] * sy, K[..., 2:, :]], dim=-2)


def normalise_intrinsics(K: Tensor, width: int, height: int) -> Tensor:
    """Pixels -> normalised: row 0 divided by ``width``, row 1 by ``height``.

    Args:
        K: pixel intrinsics ``[..., 3, 3]`` of an image ``width`` x ``height`` pixels.
        width: the image width in pixels.
        height: the image height in pixels.

    Returns:
        ``K_norm [..., 3, 3]`` (``fx/W``, ``cx/W``, ``fy/H``, ``cy/H``), valid at every resolution.
    """
    return _scale_rows(K, 1.0 / width, 1.0 / height)


def scale_intrinsics(K_norm: Tensor, width: int, height: int) -> Tensor:
    """Normalised -> pixels at resolution ``width x height`` (any pyramid level).

    Args:
        K_norm: normalised intrinsics ``[..., 3, 3]``.
        width: the target resolution's width in pixels.
        height: its height in pixels.

    Returns:
        Pixel intrinsics ``[..., 3, 3]`` at that resolution.
    """
    return _scale_rows(K_norm, float(width), float(height))


def invert_intrinsics(K: Tensor) -> Tensor:
    """Closed-form inverse of pinhole intrinsics ``[..., 3, 3]`` (upper triangular, ``K[2] = (0, 0, 1)``).

    ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]^-1 = [[1/fx, -s/(fx fy), (s cy - cx fy)/(fx fy)],
    [0, 1/fy, -cy/fy], [0, 0, 1]]``: elementwise work on the device, where ``torch.linalg.inv`` runs a
    batched LU factorisation (and, on CUDA, checks its result on the host).

    Args:
        K: pixel intrinsics ``[..., 3, 3]``, skew allowed, ``fx`` and ``fy`` non-zero.

    Returns:
        ``K^-1`` ``[..., 3, 3]``.
    """
    fx, s, cx = K[..., 0, 0], K[..., 0, 1], K[..., 0, 2]
    fy, cy = K[..., 1, 1], K[..., 1, 2]
    inv_fx, inv_fy = 1.0 / fx, 1.0 / fy
    zero = torch.zeros_like(fx)
    one = torch.ones_like(fx)
    rows = [
        inv_fx, -s * inv_fx * inv_fy, (s * cy - cx * fy) * inv_fx * inv_fy,
        zero, inv_fy, -cy * inv_fy,
        zero, zero, one,
    ]  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(*K.shape[:-2], 3, 3)


def intrinsics_pyramid(K_norm: Tensor, width: int, height: int, num_scales: int = 4) -> list[Tensor]:
    """Pixel intrinsics for scales r = 0..num_scales-1 (resolution ``W/2^r x H/2^r``).

    Args:
        K_norm: normalised intrinsics ``[B, 3, 3]``.
        width: the full-resolution width ``W`` in pixels.
        height: the full-resolution height ``H``.
        num_scales: how many levels.

    Returns:
        A list of ``num_scales`` pixel intrinsics ``[B, 3, 3]``, level 0 first.
    """
    return [scale_intrinsics(K_norm, width >> r, height >> r) for r in range(num_scales)]


def flip_intrinsics(K_norm: Tensor) -> Tensor:
    """Normalised intrinsics after a horizontal image flip: ``cx' = 1 - cx`` (exact, continuous pixels).

    Args:
        K_norm: normalised intrinsics ``[..., 3, 3]``.

    Returns:
        A new ``[..., 3, 3]`` tensor; the input is unchanged.
    """
    out = K_norm.clone()
    out[..., 0, 2] = 1.0 - K_norm[..., 0, 2]
    return out


def crop_intrinsics(K_norm: Tensor, left: float, top: float, width: float, height: float) -> Tensor:
    """Normalised intrinsics of a window of the image, resized to any size (exact, continuous pixels).

    The window's ``left``, ``top``, ``width`` and ``height`` are fractions of the image's. It maps ``u`` to
    ``(u - left) / width``, so ``fx' = fx / width`` and ``cx' = (cx - left) / width``, likewise in ``y``.

    Returns:
        A new ``[..., 3, 3]`` tensor; the input is unchanged.
    """
    out = K_norm.clone()
    out[..., 0, 0] = K_norm[..., 0, 0] / width
    out[..., 0, 2] = (K_norm[..., 0, 2] - left) / width
    out[..., 1, 1] = K_norm[..., 1, 1] / height
    out[..., 1, 2] = (K_norm[..., 1, 2] - top) / height
    return out


def intrinsics_from_integer_centres(K: Tensor) -> Tensor:
    """Calibration-file intrinsics (pixel centres at integers) -> this module's continuous pixels (+0.5).

    Args:
        K: pixel intrinsics ``[..., 3, 3]`` as KITTI's ``P_rect`` or a ``calib.txt`` give them (OpenCV).

    Returns:
        ``[..., 3, 3]`` with ``cx`` and ``cy`` moved by +0.5.
    """
    out = K.clone()
    out[..., 0, 2] = K[..., 0, 2] + 0.5
    out[..., 1, 2] = K[..., 1, 2] + 0.5
    return out


def intrinsics_to_integer_centres(K: Tensor) -> Tensor:
    """Inverse of :func:`intrinsics_from_integer_centres`, for writing calibration files.

    Args:
        K: pixel intrinsics ``[..., 3, 3]`` in this module's continuous convention.

    Returns:
        ``[..., 3, 3]`` with ``cx`` and ``cy`` moved by -0.5.
    """
    out = K.clone()
    out[..., 0, 2] = K[..., 0, 2] - 0.5
    out[..., 1, 2] = K[..., 1, 2] - 0.5
    return out


# --------------------------------------------------------------------------------------------------
# Back-projection, projection, warping
# --------------------------------------------------------------------------------------------------


def pixel_grid(height: int, width: int, device=None, dtype=torch.float32) -> Tensor:
    """Homogeneous pixel centres ``[3, H*W]`` in row-major order: ``(i + 0.5, j + 0.5, 1)``.

    Args:
        height: rows ``H``.
        width: columns ``W``.
        device: where to build it (None: the default device).
        dtype: its floating-point type.

    Returns:
        ``[3, H*W]``: x (column) coordinates, y (row) coordinates, ones.
    """
    v, u = torch.meshgrid(
        torch.arange(height, device=device, dtype=dtype) + 0.5,
        torch.arange(width, device=device, dtype=dtype) + 0.5,
        indexing="ij",
    )
    return torch.stack([u.reshape(-1), v.reshape(-1), torch.ones_like(u).reshape(-1)], dim=0)


def backproject(depth: Tensor, inv_K: Tensor) -> Tensor:
    """Back-project every pixel to a 3D point in the camera frame: ``D(p) K^-1 p``.

    Args:
        depth: depth ``[B, 1, H, W]`` (z, not distance along the ray).
        inv_K: inverse pixel intrinsics ``[B, 3, 3]`` at this resolution (:func:`invert_intrinsics`).

    Returns:
        Camera points ``[B, 3, H*W]``, pixels in row-major order.

    Raises:
        ValueError: ``depth`` is not 4-dimensional.
    """
    _expect("depth", depth, 4, "[B, 1, H, W]")
    B, _, H, W = depth.shape
    pix = pixel_grid(H, W, device=depth.device, dtype=depth.dtype)
    rays = inv_K.to(depth.dtype) @ pix  # [B, 3, H*W]
    return rays * depth.reshape(B, 1, H * W)


def project(points: Tensor, K: Tensor, T: Tensor | None = None, eps: float = 1e-6) -> Tensor:
    """Project camera points into pixels, after moving them by ``T``: ``K (R X + t)``, divided by z.

    Points at or behind the camera (z <= eps) are divided by ``eps`` instead, which throws them far
    outside the image, so the in-image mask drops them.

    Args:
        points: camera points ``[B, 3, N]``.
        K: pixel intrinsics ``[B, 3, 3]`` of the camera they are projected into.
        T: rigid transforms ``[B, 4, 4]`` applied first (e.g. ``T_target_to_source``); None: none.
        eps: the smallest depth divided by.

    Returns:
        Pixel coordinates ``[B, 2, N]`` (x, y) in the continuous convention.
    """
    if T is None:
        cam = K @ points
    else:  # K (R p + t) = (K R) p + K t: the rotation folded into K, one 3x3 product per point
        cam = (K @ T[:, :3, :3]) @ points + K @ T[:, :3, 3:]
    z = cam[:, 2:3]
    z = torch.where(z > eps, z, torch.full_like(z, eps))
    return cam[:, :2] / z


def pixels_to_grid(pixels: Tensor, height: int, width: int) -> Tensor:
    """Pixels (continuous convention) -> ``grid_sample`` coordinates (``align_corners=False``).

    Args:
        pixels: ``[B, 2, H*W]`` (x, y), one per pixel of an ``H`` x ``W`` image, row-major.
        height: ``H``.
        width: ``W``.

    Returns:
        ``[B, H, W, 2]``: the image spans [-1, 1]; a point outside the image is outside that range.
    """
    B = pixels.shape[0]
    grid = torch.stack([pixels[:, 0] * (2.0 / width), pixels[:, 1] * (2.0 / height)], dim=1) - 1.0
    return grid.reshape(B, 2, height, width).permute(0, 2, 3, 1)


def warp(
    source: Tensor,
    depth: Tensor,
    T_target_to_source: Tensor,
    K: Tensor,
    validate: bool = True,
) -> tuple[Tensor, Tensor]:
    """Synthesise the target view from ``source`` (Eq. 1-2): ``I_s< K T D(p_t) K^-1 p_t >``.

    Args:
        source: source image ``[B, C, H, W]``.
        depth: target depth ``[B, 1, H, W]`` (same H, W), in the units of the translation.
        T_target_to_source: ``[B, 4, 4]``, from the target camera to the source camera.
        K: pixel intrinsics of this resolution ``[B, 3, 3]`` (the same camera for both views).
        validate: check shapes and finiteness (the finiteness check syncs with the device once).

    Returns:
        ``(warped [B, C, H, W], grid [B, H, W, 2])``: the source sampled bilinearly (border padding) at
        ``grid``, the ``grid_sample`` coordinates where each target pixel lands in the source
        (:func:`dipe.masks.in_image_mask` reads them). A NaN or infinite coordinate gives NaN in ``warped``,
        so a broken pose or depth shows in the loss.

    Raises:
        ValueError: with ``validate``, a shape that does not fit or a non-finite input, naming it.
    """
    if validate:
        _expect("source", source, 4, "[B, C, H, W]")
        _expect("depth", depth, 4, "[B, 1, H, W]")
        _expect("T_target_to_source", T_target_to_source, 3, "[B, 4, 4]")
        _expect("K", K, 3, "[B, 3, 3]")
        B, _, H, W = source.shape
        if depth.shape != (B, 1, H, W):
            raise ValueError(
                f"depth must have shape [B, 1, H, W] = {(B, 1, H, W)} to match source {tuple(source.shape)}, "
                f"got {tuple(depth.shape)}"
            )
        if T_target_to_source.shape != (B, 4, 4):
            raise ValueError(f"T_target_to_source must have shape {(B, 4, 4)}, got {tuple(T_target_to_source.shape)}")
        if K.shape != (B, 3, 3):
            raise ValueError(f"K must have shape {(B, 3, 3)}, got {tuple(K.shape)}")
        for name, t in (("source", source), ("depth", depth), ("T_target_to_source", T_target_to_source), ("K", K)):
            check_finite(name, t)
    _, _, H, W = depth.shape
    K = K.to(depth.dtype)
    T = T_target_to_source.to(depth.dtype)
    points = backproject(depth, invert_intrinsics(K))  # D K^-1 p in the target camera
    pixels = project(points, K, T)  # K (R X + t) in the source camera
    grid = pixels_to_grid(pixels, H, W)
    # A NaN/inf coordinate is undefined behaviour in grid_sample's CPU backward (it crashed the process),
    # and training checks the loss only every trainer.finite_check_every_n_steps: sample at finite
    # coordinates, then add (grid - safe) = exactly 0 where the grid is finite (same values, same
    # gradients) and NaN/inf where it is not, so a broken pose or depth still shows in the loss.
    safe = torch.nan_to_num(grid, nan=0.0, posinf=2.0, neginf=-2.0)
    warped = F.grid_sample(source, safe.to(source.dtype), mode="bilinear", padding_mode="border", align_corners=False)
    warped = warped + (grid - safe).sum(-1).to(warped.dtype)[:, None]
    return warped, grid
