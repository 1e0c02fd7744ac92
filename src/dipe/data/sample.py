"""The one record every dataset yields, and its batched form.

A ``Sample`` holds the frames of one training example in the fixed order of ``offsets`` (e.g.
``(0, -1, 1)``: target first), normalised intrinsics and whatever ground truth the source has. The
image pyramid is *not* built here: training builds it on the device from the full-resolution batch.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace

import torch
from torch import Tensor


@dataclass
class Sample:
    """One example.

    Attributes:
        frames: ``[F, 3, H, W]`` float RGB in [0, 1], in the order of ``offsets``.
        offsets: frame offsets relative to the target, e.g. ``(0, -1, 1)``; contains 0 exactly once.
        K_norm: ``[3, 3]`` intrinsics normalised by width/height (continuous pixels, see ``dipe.geometry``).
        depth: ``[1, H, W]`` ground-truth depth of the target in metres, 0 = none; optional. May have a
            different size from ``frames`` (e.g. KITTI ground truth at the native resolution).
        poses: ``[F, 4, 4]`` camera-to-world pose of each frame, in ``offsets`` order; optional.
        motion: ``[1, H, W]`` uint8 motion labels of the target (0 static, 1 same-direction, 2 oncoming,
            3 other mover); optional.
        name: where the sample came from (``"split/sequence/000042"``), for reports and errors.
        frames_aug: ``[F, 3, H, W]`` colour-jittered copy of ``frames`` fed to the networks only (the
            losses use ``frames``); None without augmentation. Set by ``dipe.data.augment``.
        teacher_T: ``[S, 4, 4]`` classical two-view ``T_target_to_source`` of each source view (offsets'
            order without the target; unit translation), for the pose teacher; optional. Set by
            :class:`dipe.data.teacher.TwoViewTeacher`.
        teacher_valid: ``[S]`` bool: which of ``teacher_T`` the geometry decided.
        sparse_uv: ``[N, 2]`` tracked points of the target as fractions of its width and height, for the
            sparse depth term (:func:`dipe.teacher.sparse_depth_loss`); optional, set by
            :class:`dipe.data.teacher.TwoViewTeacher` with ``sparse_depth`` (``[N]``, their triangulated
            depth up to scale) and ``sparse_valid`` (``[N]`` bool: the points are padded to one count).
    """

    frames: Tensor
    offsets: tuple[int, ...]
    K_norm: Tensor
    depth: Tensor | None = None
    poses: Tensor | None = None
    motion: Tensor | None = None
    name: str = ""
    frames_aug: Tensor | None = None
    teacher_T: Tensor | None = None
    teacher_valid: Tensor | None = None
    sparse_uv: Tensor | None = None
    sparse_depth: Tensor | None = None
    sparse_valid: Tensor | None = None

    def __post_init__(self) -> None:
        self.offsets = tuple(int(o) for o in self.offsets)
        if self.frames.ndim != 4 or self.frames.shape[1] != 3:
            raise ValueError(f"Sample {self.name!r}: frames must be [F, 3, H, W], got {tuple(self.frames.shape)}")
        if len(self.offsets) != self.frames.shape[0]:
            raise ValueError(
                f"Sample {self.name!r}: {len(self.offsets)} offsets {self.offsets} for {self.frames.shape[0]} frames"
            )
        if self.offsets.count(0) != 1:
            raise ValueError(f"Sample {self.name!r}: offsets {self.offsets} must contain the target 0 exactly once")
        if tuple(self.K_norm.shape) != (3, 3):
            raise ValueError(f"Sample {self.name!r}: K_norm must be [3, 3], got {tuple(self.K_norm.shape)}")

    @property
    def target_index(self) -> int:
        return self.offsets.index(0)

    @property
    def target(self) -> Tensor:
        return self.frames[self.target_index]

    def with_(self, **changes) -> Sample:
        return replace(self, **changes)


@dataclass
class Batch:
    """A collated batch of samples with the same offsets.

    Attributes:
        frames: ``[B, F, 3, H, W]`` float RGB in [0, 1], in the order of ``offsets``.
        offsets: the frame offsets every sample of the batch shares, e.g. ``(0, -1, 1)``.
        K_norm: ``[B, 3, 3]`` normalised intrinsics.
        depth: ``[B, 1, H', W']`` ground-truth depth of the targets (0 = none), or None.
        poses: ``[B, F, 4, 4]`` camera-to-world poses, or None.
        motion: ``[B, 1, H', W']`` uint8 motion labels of the targets, or None.
        names: the samples' names, in batch order.
        frames_aug: the colour-jittered frames fed to the networks (losses use ``frames``); None when no
            augmentation was applied, in which case the networks see ``frames``.
    """

    frames: Tensor
    offsets: tuple[int, ...]
    K_norm: Tensor
    depth: Tensor | None = None
    poses: Tensor | None = None
    motion: Tensor | None = None
    names: list[str] = field(default_factory=list)
    frames_aug: Tensor | None = None
    teacher_T: Tensor | None = None  # [B, S, 4, 4]
    teacher_valid: Tensor | None = None  # [B, S] bool
    sparse_uv: Tensor | None = None  # [B, N, 2]
    sparse_depth: Tensor | None = None  # [B, N]
    sparse_valid: Tensor | None = None  # [B, N] bool

    @property
    def target_index(self) -> int:
        return self.offsets.index(0)

    @property
    def source_offsets(self) -> tuple[int, ...]:
        return tuple(o for o in self.offsets if o != 0)

    @property
    def network_frames(self) -> Tensor:
        return self.frames if self.frames_aug is None else self.frames_aug

    def __len__(self) -> int:
        return self.frames.shape[0]

    def to(self, device, non_blocking: bool = False) -> Batch:
        def move(x):
            return x.to(device, non_blocking=non_blocking) if isinstance(x, Tensor) else x

        return Batch(**{f.name: move(getattr(self, f.name)) for f in fields(self)})

    def pin_memory(self) -> Batch:
        def pin(x):
            return x.pin_memory() if isinstance(x, Tensor) else x

        return Batch(**{f.name: pin(getattr(self, f.name)) for f in fields(self)})


def _stack_optional(values: list[Tensor | None], what: str) -> Tensor | None:
    present = [v is not None for v in values]
    if not any(present):
        return None
    if not all(present):
        raise ValueError(f"cannot batch samples where only some have {what}")
    return torch.stack(values)  # type: ignore[arg-type]


def collate(samples: list[Sample]) -> Batch:
    """Stack samples into a :class:`Batch` (usable as a DataLoader ``collate_fn``)."""
    if not samples:
        raise ValueError("cannot collate an empty list of samples")
    offsets = samples[0].offsets
    for s in samples:
        if s.offsets != offsets:
            raise ValueError(f"samples with different offsets in one batch: {offsets} and {s.offsets} ({s.name})")
    aug = [getattr(s, "frames_aug", None) for s in samples]
    return Batch(
        frames=torch.stack([s.frames for s in samples]),
        offsets=offsets,
        K_norm=torch.stack([s.K_norm for s in samples]),
        depth=_stack_optional([s.depth for s in samples], "depth"),
        poses=_stack_optional([s.poses for s in samples], "poses"),
        motion=_stack_optional([s.motion for s in samples], "motion"),
        names=[s.name for s in samples],
        frames_aug=_stack_optional(aug, "augmented frames"),
        teacher_T=_stack_optional([s.teacher_T for s in samples], "teacher poses"),
        teacher_valid=_stack_optional([s.teacher_valid for s in samples], "teacher poses"),
        sparse_uv=_stack_optional([s.sparse_uv for s in samples], "sparse depth"),
        sparse_depth=_stack_optional([s.sparse_depth for s in samples], "sparse depth"),
        sparse_valid=_stack_optional([s.sparse_valid for s in samples], "sparse depth"),
    )
