"""Training augmentation of a whole :class:`~dipe.data.Sample` (docs/method.md#training-recipe).

- Colour jitter (p = 0.5): brightness, contrast, saturation 0.2, hue 0.1, with ONE set of parameters for
  every frame of the sample, so the photometric error between frames is not changed by it. The result goes
  to ``frames_aug``, which only the networks see; the losses compare the un-jittered ``frames``.
- Horizontal flip (p = 0.5) of every frame, the depth and motion maps, the principal point
  (``cx' = 1 - cx``) and the poses (mirrored through the camera's y-z plane).
- Zoom (off by default, ``data.crop_prob``): one window of every frame, each side between
  ``1 / crop_scale`` and all of the image's, at a random place, resized back to the input size, with the
  intrinsics it implies. A crop is a change of intrinsics only, so the poses and the teacher's poses stay;
  sparse points outside it are dropped. It varies how large things look and where the horizon lies, which a
  single clip never does.

Randomness comes from an explicit generator. :class:`AugmentedDataset` seeds it from
``(seed, epoch, index)``, so a sample's augmentation does not depend on worker processes or on how
far a resumed run has got: an interrupted and an uninterrupted run see the same data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset
from torchvision.transforms.v2 import functional as TF

from dipe.data.sample import Sample
from dipe.geometry import crop_intrinsics, flip_intrinsics

__all__ = [
    "AugmentedDataset",
    "CropBox",
    "DrawKey",
    "JitterParams",
    "apply_jitter",
    "augment_sample",
    "crop_sample",
    "draw_crop",
    "draw_jitter",
    "flip_sample",
]


@dataclass(frozen=True)
class JitterParams:
    """One colour jitter: factors (1 = unchanged), hue shift in turns, and the order the four ops run in."""

    brightness: float = 1.0
    contrast: float = 1.0
    saturation: float = 1.0
    hue: float = 0.0
    order: tuple[int, ...] = (0, 1, 2, 3)


def _uniform(generator: torch.Generator, low: float, high: float) -> float:
    return float(low + (high - low) * torch.rand((), generator=generator))


def draw_jitter(
    generator: torch.Generator,
    brightness: float = 0.2,
    contrast: float = 0.2,
    saturation: float = 0.2,
    hue: float = 0.1,
) -> JitterParams:
    """Draw factors uniformly in ``[1 - x, 1 + x]`` (hue in ``[-hue, hue]``) and a random order of the ops."""
    order = tuple(int(i) for i in torch.randperm(4, generator=generator))
    return JitterParams(
        brightness=_uniform(generator, 1 - brightness, 1 + brightness),
        contrast=_uniform(generator, 1 - contrast, 1 + contrast),
        saturation=_uniform(generator, 1 - saturation, 1 + saturation),
        hue=_uniform(generator, -hue, hue),
        order=order,
    )


def apply_jitter(frames: Tensor, params: JitterParams) -> Tensor:
    """Apply one jitter to all frames ``[F, 3, H, W]`` in [0, 1] -> ``[F, 3, H, W]`` in [0, 1].

    Contrast uses each frame's own mean grey level (torchvision's definition), as jittering the frames
    one by one with shared factors would.
    """
    out = frames
    for op in params.order:
        if op == 0 and params.brightness != 1.0:
            out = TF.adjust_brightness(out, params.brightness)
        elif op == 1 and params.contrast != 1.0:
            out = TF.adjust_contrast(out, params.contrast)
        elif op == 2 and params.saturation != 1.0:
            out = TF.adjust_saturation(out, params.saturation)
        elif op == 3 and params.hue != 0.0:
            out = TF.adjust_hue(out, params.hue)
    return out.clamp(0.0, 1.0)


_MIRROR = torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0], dtype=torch.float64))


def flip_sample(sample: Sample) -> Sample:
    """Mirror a sample left-right: frames, ``frames_aug``, depth, motion, ``cx``, the poses and the
    two-view teacher's poses.

    Poses ``P`` (camera-to-world ``[F, 4, 4]``) become ``S P S`` with ``S = diag(-1, 1, 1, 1)``: the mirrored
    world seen by mirrored cameras, so relative motions stay rigid and consistent with the images. The
    teacher's relative poses ``T`` (measured on the unmirrored frames) become ``S T S`` for the same reason:
    left unmirrored, a flipped sample's prior would turn the wrong way. Sparse depth points move to
    ``1 - u``.
    """

    def hflip(x: Tensor | None) -> Tensor | None:
        return None if x is None else x.flip(-1)

    def mirror(T: Tensor | None) -> Tensor | None:
        if T is None:
            return None
        S = _MIRROR.to(T.dtype)
        return S @ T @ S

    uv = sample.sparse_uv
    if uv is not None:
        uv = torch.stack([1.0 - uv[..., 0], uv[..., 1]], dim=-1)
    return sample.with_(
        frames=hflip(sample.frames),
        frames_aug=hflip(sample.frames_aug),
        depth=hflip(sample.depth),
        motion=hflip(sample.motion),
        K_norm=flip_intrinsics(sample.K_norm),
        poses=mirror(sample.poses),
        teacher_T=mirror(sample.teacher_T),
        sparse_uv=uv,
    )


@dataclass(frozen=True)
class CropBox:
    """A crop in whole pixels of a ``height`` x ``width`` image: rows ``top:top+h``, columns ``left:left+w``."""

    top: int
    left: int
    h: int
    w: int
    height: int
    width: int

    def __post_init__(self) -> None:
        if not (0 <= self.top and 0 <= self.left and 1 <= self.h and 1 <= self.w
                and self.top + self.h <= self.height and self.left + self.w <= self.width):
            raise ValueError(f"crop {self} does not lie inside a {self.height}x{self.width} image")


def draw_crop(generator: torch.Generator, height: int, width: int, max_scale: float) -> CropBox:
    """A window with both sides ``1/s`` of the image's, ``s`` uniform in ``[1, max_scale]``, placed uniformly.

    Three draws, whatever the outcome.
    """
    s = _uniform(generator, 1.0, float(max_scale))
    u_top = float(torch.rand((), generator=generator))
    u_left = float(torch.rand((), generator=generator))
    h = max(1, min(height, round(height / s)))
    w = max(1, min(width, round(width / s)))
    top = min(height - h, int(u_top * (height - h + 1)))
    left = min(width - w, int(u_left * (width - w + 1)))
    return CropBox(top, left, h, w, height, width)


def crop_sample(sample: Sample, box: CropBox) -> Sample:
    """Crop every frame (and ``frames_aug``) to ``box`` and resize back; intrinsics and sparse points follow.

    The resize samples pixel centres (``align_corners=False``), so the intrinsics are exactly
    :func:`dipe.geometry.crop_intrinsics` of the window's fractions, and sparse points move by the same
    map ``u -> (u - left/W) / (w/W)``. Depth and motion maps, which may have another size, are
    cut at the same fractions with nearest-neighbour resizing, so their values are never blended. Sparse
    points that fall outside the window are marked invalid.
    """
    H, W = sample.frames.shape[-2:]
    if (box.height, box.width) != (H, W):
        raise ValueError(f"crop {box} is for a {box.height}x{box.width} image, the sample {sample.name!r} is {H}x{W}")
    if (box.h, box.w) == (H, W):
        return sample

    def frames(x: Tensor | None) -> Tensor | None:
        return None if x is None else TF.resized_crop(x, box.top, box.left, box.h, box.w, [H, W], antialias=True)

    def label(x: Tensor | None) -> Tensor | None:
        if x is None:
            return None
        h, w = x.shape[-2:]
        top, left = round(box.top * h / H), round(box.left * w / W)
        ch, cw = max(1, round(box.h * h / H)), max(1, round(box.w * w / W))
        return TF.resized_crop(x, top, left, min(ch, h - top), min(cw, w - left), [h, w],
                               interpolation=TF.InterpolationMode.NEAREST_EXACT)

    x0, y0, sx, sy = box.left / W, box.top / H, box.w / W, box.h / H
    uv, valid = sample.sparse_uv, sample.sparse_valid
    if uv is not None:
        uv = torch.stack([(uv[..., 0] - x0) / sx, (uv[..., 1] - y0) / sy], dim=-1)
        inside = ((uv >= 0) & (uv <= 1)).all(dim=-1)
        valid = inside if valid is None else valid & inside
        uv = uv.clamp(0.0, 1.0)
    return sample.with_(
        frames=frames(sample.frames),
        frames_aug=frames(sample.frames_aug),
        depth=label(sample.depth),
        motion=label(sample.motion),
        K_norm=crop_intrinsics(sample.K_norm, x0, y0, sx, sy),
        sparse_uv=uv,
        sparse_valid=valid,
    )


def augment_sample(
    sample: Sample,
    generator: torch.Generator,
    jitter_prob: float = 0.5,
    flip_prob: float = 0.5,
    crop_prob: float = 0.0,
    crop_scale: float = 1.25,
) -> Sample:
    """Jitter (into ``frames_aug``), flip and zoom with the given probabilities.

    ``frames_aug`` is always set (equal to ``frames`` when not jittered) so that every sample of a batch
    has it. The same number of random draws is made whatever happens, so one seed gives one outcome; the
    zoom's draws come after the others and only when ``crop_prob > 0``, so runs without it draw as before.
    """
    u_jitter = float(torch.rand((), generator=generator))
    u_flip = float(torch.rand((), generator=generator))
    params = draw_jitter(generator)
    frames_aug = apply_jitter(sample.frames, params) if u_jitter < jitter_prob else sample.frames
    out = sample.with_(frames_aug=frames_aug)
    if u_flip < flip_prob:
        out = flip_sample(out)
    if crop_prob > 0:
        u_crop = float(torch.rand((), generator=generator))
        H, W = sample.frames.shape[-2:]
        box = draw_crop(generator, H, W, crop_scale)
        if u_crop < crop_prob:
            out = crop_sample(out, box)
    return out


@dataclass(frozen=True)
class DrawKey:
    """What a training sampler yields: the sample's index and its epoch (they seed augmentation)."""

    index: int
    epoch: int = 0


class AugmentedDataset(Dataset):
    """Wrap a dataset of :class:`~dipe.data.Sample` with :func:`augment_sample`, seeded by ``(seed, epoch, index)``.

    Accepts plain integer indices (epoch 0) or :class:`DrawKey`. Runs in the worker processes.
    """

    def __init__(
        self,
        dataset: Dataset,
        jitter_prob: float = 0.5,
        flip_prob: float = 0.5,
        seed: int = 0,
        crop_prob: float = 0.0,
        crop_scale: float = 1.25,
    ) -> None:
        self.dataset = dataset
        self.jitter_prob = float(jitter_prob)
        self.flip_prob = float(flip_prob)
        self.crop_prob = float(crop_prob)
        self.crop_scale = float(crop_scale)
        self.seed = int(seed)

    def __len__(self) -> int:
        return len(self.dataset)  # type: ignore[arg-type]

    def __getitem__(self, key: int | DrawKey) -> Sample:
        key = key if isinstance(key, DrawKey) else DrawKey(int(key), 0)
        sample = self.dataset[key.index]
        state = np.random.SeedSequence([self.seed, key.epoch, key.index]).generate_state(2, dtype=np.uint32)
        generator = torch.Generator().manual_seed(int(state[0]) << 32 | int(state[1]))
        return augment_sample(
            sample, generator, self.jitter_prob, self.flip_prob, self.crop_prob, self.crop_scale
        )
