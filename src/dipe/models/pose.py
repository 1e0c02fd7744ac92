"""Pose network: ResNet encoder on stacked frames + a small conv decoder regressing 6-DoF motion.

Two input modes (docs/method.md#networks): ``"pairs"`` predicts each source's motion from the target and that
source stacked in temporal order, then inverts past sources so that the output is always
``T_target_to_source``; ``"all"`` stacks every frame in temporal order and predicts one motion per
source directly as target -> source.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from dipe.geometry import pose_vec_to_matrix
from dipe.models._checks import check_images
from dipe.models.encoder import ResnetEncoder

__all__ = ["POSE_MODES", "POSE_SCALE", "PoseDecoder", "PoseNet", "PoseOutput"]

POSE_MODES = ("pairs", "all")
POSE_SCALE = 0.01  # keeps the initial motions near identity, so early warps stay inside the image


@dataclass
class PoseOutput:
    """Predicted motions, one per source view, in the order of the non-zero entries of ``offsets``.

    Attributes:
        axisangle: ``[B, S, 3]`` rotation of ``T_target_to_source`` (axis-angle).
        translation: ``[B, S, 3]`` translation of ``T_target_to_source``.
        T_target_to_source: ``[B, S, 4, 4]``, maps target-camera points into source camera ``s``.
        source_offsets: the offset of each of the S sources, e.g. ``(-1, 1)``.
    """

    axisangle: Tensor
    translation: Tensor
    T_target_to_source: Tensor
    source_offsets: tuple[int, ...] = ()


class PoseDecoder(nn.Module):
    """Stride-32 features ``[N, C, h, w]`` -> ``[N, num_outputs, 6]``: axis-angle * 0.01 and translation *
    ``translation_scale`` (0.01 too by default, the paper's)."""

    def __init__(
        self, in_channels: int, num_outputs: int = 1, width: int = 256, translation_scale: float = POSE_SCALE
    ) -> None:
        super().__init__()
        if num_outputs < 1:
            raise ValueError(f"num_outputs must be >= 1, got {num_outputs}")
        if not (translation_scale > 0 and math.isfinite(translation_scale)):
            raise ValueError(f"translation_scale must be a finite number > 0, got {translation_scale!r}")
        self.num_outputs = num_outputs
        self.translation_scale = float(translation_scale)
        self.squeeze = nn.Conv2d(in_channels, width, kernel_size=1)
        self.convs = nn.Sequential(
            nn.ReLU(inplace=True),
            nn.Conv2d(width, width, kernel_size=3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(width, width, kernel_size=3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(width, 6 * num_outputs, kernel_size=1),
        )

    def forward(self, feature: Tensor) -> Tensor:
        out = self.convs(self.squeeze(feature)).mean(dim=(2, 3)).reshape(-1, self.num_outputs, 6)
        if self.translation_scale == POSE_SCALE:
            return POSE_SCALE * out
        return torch.cat([POSE_SCALE * out[..., :3], self.translation_scale * out[..., 3:]], dim=-1)


class PoseNet(nn.Module):
    """Ego-motion between the target and each source frame.

    Args:
        mode: ``"pairs"`` (default; one 6-channel pass per source) or ``"all"`` (one ``3F``-channel pass).
        num_frames: frames per sample including the target; fixes the input width in ``"all"`` mode
            (``"pairs"`` accepts any number).
        num_layers: ResNet depth of the encoder.
        pretrained: ImageNet weights, see :func:`dipe.models.load_imagenet_weights`; the first conv's
            kernel is repeated per stacked image and divided by their number.
        validate: check inputs (shapes, offsets, finiteness); ``net.validate = False`` skips the
            finiteness check's device sync in a training loop.
        input_downsample: frames are average-pooled by this factor before the encoder (1: none, the
            paper's; ``model.pose_downsample``). Motion is a global quantity; 2 makes the encoder 4x cheaper.
        translation_scale: the decoder's factor on the translation (``model.pose_translation_scale``; 0.01,
            the paper's, as on the rotation). It sets how large the first steps are against the depth
            range, and so which units a from-scratch depth network settles in (a median-scaling factor of
            20-100 on the synthetic benchmark); docs/results.md#ego-motion-on-the-varied-drive measures it.
    """

    def __init__(
        self,
        mode: str = "pairs",
        num_frames: int = 3,
        num_layers: int = 18,
        pretrained: bool | str | os.PathLike | None = "auto",
        validate: bool = True,
        input_downsample: int = 1,
        translation_scale: float = POSE_SCALE,
    ) -> None:
        super().__init__()
        if mode not in POSE_MODES:
            raise ValueError(f"pose mode must be one of {POSE_MODES}, got {mode!r}")
        if isinstance(input_downsample, bool) or not isinstance(input_downsample, int) or input_downsample < 1:
            raise ValueError(f"input_downsample must be an integer >= 1, got {input_downsample!r}")
        self.input_downsample = input_downsample
        if num_frames < 2:
            raise ValueError(f"num_frames must be >= 2 (a target and a source), got {num_frames}")
        self.mode = mode
        self.num_frames = num_frames
        self.num_layers = num_layers
        self.validate = validate
        self.num_input_images = 2 if mode == "pairs" else num_frames
        self.encoder = ResnetEncoder(
            num_layers, num_input_images=self.num_input_images, pretrained=pretrained
        )
        self.decoder = PoseDecoder(
            self.encoder.channels[-1], num_outputs=1 if mode == "pairs" else num_frames - 1,
            translation_scale=translation_scale,
        )

    @property
    def pretrained_source(self) -> str:
        """Where the encoder's initial weights came from, ``"file:..."``, ``"torch-cache:..."`` or ``"scratch"``."""
        return self.encoder.pretrained_source

    def predict(self, stacked: Tensor) -> Tensor:
        """Raw network output: ``[N, 3n, H, W]`` frames stacked in temporal order -> ``[N, outputs, 6]``.

        No inversion and no reordering: in ``"pairs"`` mode this is the motion from the earlier to the
        later frame of the pair.
        """
        f = self.input_downsample
        if f > 1:  # ceil_mode: a last partial window is averaged over the pixels it has
            stacked = torch.nn.functional.avg_pool2d(stacked, f, ceil_mode=True, count_include_pad=False)
        return self.decoder(self.encoder(stacked)[-1])

    def forward(self, frames: Tensor, offsets: tuple[int, ...]) -> PoseOutput:
        """``frames [B, F, 3, H, W]`` in the order of ``offsets`` (one of them 0) -> :class:`PoseOutput`.

        In ``"pairs"`` mode all pairs go through the encoder as one batch of ``S*B``; in training mode
        batch normalisation therefore sees the statistics of all pairs together.
        """
        offsets = self._check(frames, offsets)
        t_index = offsets.index(0)
        sources = [(i, s) for i, s in enumerate(offsets) if s != 0]
        B = frames.shape[0]
        if self.mode == "pairs":
            target = frames[:, t_index]
            pairs = [
                torch.cat([frames[:, i], target] if s < 0 else [target, frames[:, i]], dim=1)
                for i, s in sources
            ]
            raw = self.predict(torch.cat(pairs, dim=0)).reshape(len(sources), B, 6).transpose(0, 1)
            invert = [s < 0 for _, s in sources]
        else:
            temporal = sorted(range(len(offsets)), key=lambda i: offsets[i])
            stacked = torch.cat([frames[:, i] for i in temporal], dim=1)
            slots = sorted(s for s in offsets if s != 0)  # decoder output j = j-th source in time
            raw = self.predict(stacked)[:, [slots.index(s) for _, s in sources]]
            invert = [False] * len(sources)
        return _to_output(raw, invert, tuple(s for _, s in sources))

    def _check(self, frames: Tensor, offsets: tuple[int, ...]) -> tuple[int, ...]:
        check_images("frames", frames, 3, "[B, F, 3, H, W]", values=self.validate)
        try:
            offsets = tuple(int(o) for o in offsets)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"offsets must be a tuple of ints, got {offsets!r}") from exc
        if torch.jit.is_tracing():
            return offsets  # see check_images: no shape comparisons on traced sizes
        F = frames.shape[1]
        if len(offsets) != F:
            raise ValueError(f"{len(offsets)} offsets {offsets} for frames of shape {tuple(frames.shape)}")
        if offsets.count(0) != 1 or len(set(offsets)) != len(offsets):
            raise ValueError(f"offsets {offsets} must be distinct and contain the target 0 exactly once")
        if self.mode == "all" and F != self.num_frames:
            raise ValueError(
                f"pose mode 'all' was built for {self.num_frames} frames, got frames {tuple(frames.shape)}"
            )
        return offsets


def _to_output(raw: Tensor, invert: list[bool], source_offsets: tuple[int, ...]) -> PoseOutput:
    """``raw [B, S, 6]`` -> :class:`PoseOutput`, inverting the sources flagged in ``invert``.

    The matrices are built in float32 even under autocast: the rotation and the inversion are small
    and precision-sensitive (bfloat16 would put errors of ~1e-2 into R^T R).
    """
    with torch.autocast(device_type=raw.device.type, enabled=False):
        raw = raw.float() if raw.dtype in (torch.float16, torch.bfloat16) else raw
        Ts, axisangles, translations = [], [], []
        for j, inv in enumerate(invert):
            T = pose_vec_to_matrix(raw[:, j, :3], raw[:, j, 3:], invert=inv)
            Ts.append(T)
            axisangles.append(-raw[:, j, :3] if inv else raw[:, j, :3])  # R(-a) = R(a)^T exactly
            translations.append(T[:, :3, 3])
        return PoseOutput(
            axisangle=torch.stack(axisangles, dim=1),
            translation=torch.stack(translations, dim=1),
            T_target_to_source=torch.stack(Ts, dim=1),
            source_offsets=source_offsets,
        )
