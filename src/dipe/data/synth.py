"""The synthetic driving benchmark on disk (``dipe synth``) as a dataset of :class:`Sample`.

Layout (the format's contract)::

    ROOT/dataset.json                 generator, seed, size, parameters, splits
    ROOT/<split>/<sequence>/image/000000.png   8-bit RGB
                           depth/000000.png    16-bit, metres * 256, 0 = no ground truth (sky)
                           motion/000000.png   8-bit labels: 0 static, 1 same-direction, 2 oncoming, 3 other
                           poses.txt           per frame a row-major 3x4 camera-to-world (KITTI odometry)
                           calib.txt           "P2: fx 0 cx 0 0 fy cy 0 0 0 1 0" (pixels, integer centres)
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image
from torch.utils.data import Dataset

from dipe.data.calib import projection_matrix, read_kitti_calib, read_poses
from dipe.data.ground_truth import read_depth_png  # one reader for the 16-bit metres*256 format
from dipe.data.images import read_image_array
from dipe.data.sample import Sample
from dipe.geometry import intrinsics_from_integer_centres, normalise_intrinsics

__all__ = [
    "DEPTH_SCALE",
    "SynthDataset",
    "read_depth_png",
    "read_motion_png",
    "read_synth_intrinsics",
    "write_depth_png",
]

DEPTH_SCALE = 256.0  # depth PNG value = round(metres * 256)
MAX_DEPTH_VALUE = 65535


def write_depth_png(path: str | Path, depth: np.ndarray) -> None:
    """Depth ``[H, W]`` metres (0 = none) -> 16-bit PNG of ``round(depth * 256)`` clipped to 65535."""
    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim != 2:
        raise ValueError(f"{path}: depth must be [H, W], got shape {depth.shape}")
    if not np.all(np.isfinite(depth)) or (depth < 0).any():
        raise ValueError(f"{path}: depth must be finite and >= 0")
    value = np.clip(np.rint(depth * DEPTH_SCALE), 0, MAX_DEPTH_VALUE).astype(np.uint16)
    Image.fromarray(value).save(path, format="PNG")


def read_motion_png(path: str | Path) -> np.ndarray:
    """8-bit motion-label PNG -> ``[H, W]`` uint8."""
    labels = read_image_array(path, "motion label file")
    if labels.ndim != 2 or labels.dtype != np.uint8:
        raise ValueError(f"{path}: motion PNG must be 8-bit greyscale, got {labels.dtype} {labels.shape}")
    return labels


def read_image_png(path: str | Path) -> np.ndarray:
    """8-bit RGB PNG -> ``[H, W, 3]`` uint8 (errors name the file)."""
    return read_image_array(path, "image file", mode="RGB")


def read_synth_intrinsics(calib_path: str | Path, width: int, height: int) -> torch.Tensor:
    """``calib.txt`` (P2, pixels, integer centres) -> normalised intrinsics ``[3, 3]`` float32."""
    calib = read_kitti_calib(calib_path)
    P = projection_matrix(calib, "P2", calib_path)
    K = torch.from_numpy(P[:, :3].copy())
    K = intrinsics_from_integer_centres(K)
    return normalise_intrinsics(K, width, height).float()


@dataclass(frozen=True)
class _Sequence:
    split: str
    name: str
    path: Path
    n_frames: int
    K_norm: torch.Tensor
    poses: torch.Tensor  # [N, 4, 4] float32
    has_depth: bool
    has_motion: bool

    @property
    def frames(self) -> list[Path]:
        """The frames' files in order (what two-view geometry reads for the pose teacher)."""
        return [self.path / "image" / _frame_name(i) for i in range(self.n_frames)]


def _frame_name(index: int) -> str:
    return f"{index:06d}.png"


class SynthDataset(Dataset):
    """Samples of the synthetic benchmark: target frame ``t`` with neighbours ``t + o`` for ``o`` in
    ``offsets``, for every ``t`` whose neighbours all lie inside its sequence.

    Args:
        root: folder written by ``dipe synth`` (has ``dataset.json``).
        split: ``train``, ``val`` or ``test``.
        offsets: frame offsets, target first by convention, e.g. ``(0, -1, 1)``.
        height, width: resize frames to this size (both or neither); ground truth stays native.
        sequences: restrict to these sequence names.
    """

    def __init__(
        self,
        root: str | Path,
        split: str,
        offsets: tuple[int, ...] = (0, -1, 1),
        height: int | None = None,
        width: int | None = None,
        sequences: list[str] | tuple[str, ...] | None = None,
    ) -> None:
        self.root = Path(root)
        self.split = split
        self.offsets = tuple(int(o) for o in offsets)
        if self.offsets.count(0) != 1:
            raise ValueError(f"offsets {self.offsets} must contain the target 0 exactly once")
        if (height is None) != (width is None):
            raise ValueError(f"give both height and width or neither, got height={height}, width={width}")
        if height is not None and (int(height) <= 0 or int(width) <= 0):
            raise ValueError(f"height and width must be positive, got {height}x{width}")
        self.height = None if height is None else int(height)
        self.width = None if width is None else int(width)
        meta_path = self.root / "dataset.json"
        if not self.root.is_dir():
            raise FileNotFoundError(f"synthetic dataset folder not found: {self.root}")
        if not meta_path.is_file():
            raise FileNotFoundError(
                f"{meta_path} not found: not a dipe synth dataset, or its generation did not finish"
            )
        try:
            self.meta = json.loads(meta_path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{meta_path}: not valid JSON: {exc}") from exc
        splits = self.meta.get("splits", {})
        if split not in splits:
            raise ValueError(f"{meta_path}: no split {split!r} (has {sorted(splits)})")
        names = list(splits[split])
        if sequences is not None:
            missing = [s for s in sequences if s not in names]
            if missing:
                raise ValueError(f"{meta_path}: split {split!r} has no sequence {missing[0]!r} (has {names})")
            names = [s for s in names if s in set(sequences)]
        if not names:
            raise ValueError(f"{meta_path}: split {split!r} has no sequences")
        self.native_width = int(self.meta["width"])
        self.native_height = int(self.meta["height"])
        self.sequences = [self._load_sequence(name) for name in names]
        lo, hi = min(self.offsets), max(self.offsets)
        self._index: list[tuple[int, int]] = [
            (si, t) for si, seq in enumerate(self.sequences) for t in range(-lo, seq.n_frames - hi)
        ]

    def _load_sequence(self, name: str) -> _Sequence:
        path = self.root / self.split / name
        if not path.is_dir():
            raise FileNotFoundError(f"sequence folder not found: {path}")
        poses = read_poses(path / "poses.txt")
        n = len(poses)
        if n == 0:
            raise ValueError(f"{path / 'poses.txt'}: no poses")
        image_dir = path / "image"
        if not image_dir.is_dir():
            raise FileNotFoundError(f"image folder not found: {image_dir}")
        present = set(p.name for p in image_dir.iterdir())
        for i in range(n):
            if _frame_name(i) not in present:
                raise FileNotFoundError(f"missing frame {image_dir / _frame_name(i)} (poses.txt has {n} frames)")
        if len(present) != n:
            raise ValueError(f"{image_dir}: {len(present)} images but {path / 'poses.txt'} has {n} poses")
        flags = {}
        for kind in ("depth", "motion"):
            folder = path / kind
            flags[kind] = folder.is_dir()
            if flags[kind]:
                have = set(p.name for p in folder.iterdir())
                for i in range(n):
                    if _frame_name(i) not in have:
                        raise FileNotFoundError(f"missing {kind} file {folder / _frame_name(i)}")
        K_norm = read_synth_intrinsics(path / "calib.txt", self.native_width, self.native_height)
        return _Sequence(
            self.split,
            name,
            path,
            n,
            K_norm,
            torch.from_numpy(poses).float(),
            flags["depth"],
            flags["motion"],
        )

    @property
    def index(self) -> list[tuple[int, int]]:
        """``(sequence, target frame)`` of each sample, as :class:`dipe.data.folder.FolderDataset` has it."""
        return self._index

    def __len__(self) -> int:
        return len(self._index)

    def _frame(self, seq: _Sequence, t: int) -> torch.Tensor:
        path = seq.path / "image" / _frame_name(t)
        image = read_image_png(path)
        if image.shape[:2] != (self.native_height, self.native_width):
            raise ValueError(
                f"{path}: image is {image.shape[1]}x{image.shape[0]}, dataset.json says "
                f"{self.native_width}x{self.native_height}"
            )
        return torch.from_numpy(image).permute(2, 0, 1).float() / 255.0

    def __getitem__(self, index: int) -> Sample:
        if not 0 <= index < len(self._index):
            raise IndexError(f"index {index} out of range for {len(self._index)} samples")
        si, t = self._index[index]
        seq = self.sequences[si]
        frames = torch.stack([self._frame(seq, t + o) for o in self.offsets])
        if self.height is not None and (self.height, self.width) != (self.native_height, self.native_width):
            frames = F.interpolate(
                frames, size=(self.height, self.width), mode="bilinear", align_corners=False, antialias=True
            ).clamp(0, 1)
        depth = motion = None
        if seq.has_depth:
            depth = torch.from_numpy(read_depth_png(seq.path / "depth" / _frame_name(t)))[None]
        if seq.has_motion:
            motion = torch.from_numpy(read_motion_png(seq.path / "motion" / _frame_name(t)))[None]
        poses = seq.poses[[t + o for o in self.offsets]]
        return Sample(
            frames=frames,
            offsets=self.offsets,
            K_norm=seq.K_norm.clone(),
            depth=depth,
            poses=poses,
            motion=motion,
            name=f"{self.split}/{seq.name}/{t:06d}",
        )
