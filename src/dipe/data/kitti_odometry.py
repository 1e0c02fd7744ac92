"""KITTI odometry in the benchmark's layout.

```
ROOT/sequences/07/image_2/000000.png   colour left (camera=2, intrinsics P2); image_3 for side r
ROOT/sequences/07/image_0/000000.png   greyscale left (camera=0, intrinsics P0), repeated to RGB
ROOT/sequences/07/calib.txt            P0..P3
ROOT/poses/07.txt                      camera-0-to-world per frame (sequences 00-10 only)
```

Samples come from a split file of ``sequence frame side`` lines (``9 123 l``) or from whole
sequences (``split="09"`` or ``sequences=[9, 10]``: every frame whose offsets all exist). Ground-truth
poses are those of camera 0; for camera 2/3 they are moved to that camera with the baseline encoded
in ``P2``/``P3`` (``t = K^-1 P[:, 3]``), so that they describe the camera whose frames are returned.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset

from dipe.data.calib import projection_matrix, read_kitti_calib, read_poses
from dipe.data.folder import K_norm_from_projection, check_size, image_size, load_frames
from dipe.data.sample import Sample
from dipe.data.splits import read_split, resolve_split

__all__ = ["KittiOdometryDataset", "OdometryFrame", "camera_offset"]


@dataclass(frozen=True)
class OdometryFrame:
    """One target frame: sequence number, frame index, camera index (0-3)."""

    sequence: int
    frame: int
    camera: int


def camera_offset(P: np.ndarray) -> np.ndarray:
    """Camera-c-to-camera-0 transform ``[4, 4]`` of a rectified ``P_c = K [I | t]`` (pure translation)."""
    t = np.linalg.solve(P[:, :3], P[:, 3])
    T = np.eye(4)
    T[:3, 3] = -t  # a point x0 in camera 0 is x0 + t in camera c
    return T


class KittiOdometryDataset(Dataset):
    """KITTI odometry frames yielding :class:`~dipe.data.Sample` with ``poses`` when ``poses/NN.txt`` exists."""

    def __init__(
        self,
        root: str | Path,
        split: str | Path | None = None,
        offsets: Sequence[int] = (0, -1, 1),
        height: int | None = None,
        width: int | None = None,
        camera: int = 2,
        sequences: Sequence[int | str] | None = None,
        splits_dir: str | Path | None = None,
    ) -> None:
        check_size(height, width)
        self.root = Path(root)
        if not (self.root / "sequences").is_dir():
            raise FileNotFoundError(f"KITTI odometry folder not found: {self.root / 'sequences'}")
        if camera not in (0, 2):
            raise ValueError(f"camera must be 2 (colour) or 0 (greyscale), got {camera!r}")
        self.offsets = tuple(int(o) for o in offsets)
        if self.offsets.count(0) != 1:
            raise ValueError(f"offsets {self.offsets} must contain the target 0 exactly once")
        self.height, self.width, self.camera = height, width, camera
        if split is not None and sequences is None and re.fullmatch(r"\d{1,2}", str(split)):
            sequences, split = [int(split)], None
        self._calib: dict[int, dict[int, np.ndarray]] = {}
        self._poses: dict[int, np.ndarray | None] = {}
        if sequences is not None:
            self.frames = self._whole_sequences([int(s) for s in sequences])
            where = f"sequences {list(sequences)}"
        elif split is not None:
            self.split_path = resolve_split(split, splits_dir)
            self.frames = []
            for e in read_split(self.split_path):
                try:
                    seq = int(e.folder)
                except ValueError:
                    raise ValueError(f"{self.split_path}: sequence {e.folder!r} is not a number") from None
                self.frames.append(OdometryFrame(seq, e.frame, camera + (1 if e.side == "r" else 0)))
            where = str(self.split_path)
        else:
            raise ValueError("give a split (file or name), a sequence number, or sequences=[...]")
        if not self.frames:
            raise ValueError(f"no samples in {where} with all offsets {self.offsets}")
        self._validate(where)

    def _image_dir(self, seq: int, cam: int) -> Path:
        return self.root / "sequences" / f"{seq:02d}" / f"image_{cam}"

    def image_path(self, seq: int, frame: int, cam: int) -> Path:
        return self._image_dir(seq, cam) / f"{frame:06d}.png"

    def _whole_sequences(self, sequences: list[int]) -> list[OdometryFrame]:
        out = []
        lo, hi = min(self.offsets), max(self.offsets)
        for seq in sequences:
            d = self._image_dir(seq, self.camera)
            if not d.is_dir():
                raise FileNotFoundError(f"frame folder not found: {d}")
            n = len(list(d.glob("*.png")))
            if n < hi - lo + 1:  # name the folder, not only the sequence number
                raise ValueError(
                    f"{d}: {n} PNG frames, fewer than the {hi - lo + 1} one sample with offsets {self.offsets} needs"
                )
            out += [OdometryFrame(seq, i, self.camera) for i in range(-lo, n - hi)]
        return out

    def projection(self, seq: int, cam: int) -> np.ndarray:
        if seq not in self._calib:
            path = self.root / "sequences" / f"{seq:02d}" / "calib.txt"
            calib = read_kitti_calib(path)
            self._calib[seq] = {
                c: projection_matrix(calib, f"P{c}", path) for c in range(4) if f"P{c}" in calib
            }
            if not self._calib[seq]:
                raise ValueError(f"{path}: no P0..P3 projection matrices")
        if cam not in self._calib[seq]:
            raise ValueError(f"{self.root / 'sequences' / f'{seq:02d}' / 'calib.txt'}: no P{cam}")
        return self._calib[seq][cam]

    def ground_truth_poses(self, seq: int) -> np.ndarray | None:
        """Camera-0-to-world poses ``[N, 4, 4]`` of a sequence, or None when the file is absent."""
        if seq not in self._poses:
            path = self.root / "poses" / f"{seq:02d}.txt"
            self._poses[seq] = read_poses(path) if path.is_file() else None
        return self._poses[seq]

    def camera_poses(self, seq: int, cam: int) -> np.ndarray | None:
        """Camera-c-to-world poses of a sequence (camera 0's moved by the rig offset)."""
        poses = self.ground_truth_poses(seq)
        if poses is None or cam == 0:
            return poses
        return poses @ camera_offset(self.projection(seq, cam))

    def _validate(self, where: str) -> None:
        sizes: dict[int, tuple[int, int]] = {}
        for f in self.frames:
            self.projection(f.sequence, f.camera)
            for o in self.offsets:
                path = self.image_path(f.sequence, f.frame + o, f.camera)
                if f.frame + o < 0 or not path.is_file():
                    raise FileNotFoundError(f"frame not found: {path} (offset {o:+d} of {where})")
            poses = self.ground_truth_poses(f.sequence)
            if poses is not None and f.frame + max(self.offsets) >= len(poses):
                raise ValueError(
                    f"{self.root / 'poses' / f'{f.sequence:02d}.txt'} has {len(poses)} poses, "
                    f"frame {f.frame + max(self.offsets)} needs more"
                )
            if f.sequence not in sizes:
                sizes[f.sequence] = image_size(self.image_path(f.sequence, f.frame, f.camera))

    def __len__(self) -> int:
        return len(self.frames)

    def K_norm(self, index: int) -> Tensor:
        f = self.frames[index]
        W, H = image_size(self.image_path(f.sequence, f.frame, f.camera))
        return K_norm_from_projection(self.projection(f.sequence, f.camera), W, H)

    def __getitem__(self, index: int) -> Sample:
        f = self.frames[index]
        paths = [self.image_path(f.sequence, f.frame + o, f.camera) for o in self.offsets]
        frames = load_frames(paths, self.height, self.width)
        poses = self.camera_poses(f.sequence, f.camera)
        pose_t = None
        if poses is not None:
            pose_t = torch.from_numpy(poses[[f.frame + o for o in self.offsets]]).float()
        return Sample(
            frames=frames,
            offsets=self.offsets,
            K_norm=self.K_norm(index),
            poses=pose_t,
            name=f"{f.sequence:02d}/image_{f.camera}/{f.frame:06d}",
        )
