"""A folder of your own video frames (and the synthetic benchmark's layout), plus the frame-loading
helpers that every on-disk dataset in this package shares.

Layouts accepted by :class:`FolderDataset` (``root`` or ``root/split``):

- frames directly in the folder: one sequence;
- subfolders of frames: one sequence per subfolder (sorted by name);
- per sequence, frames may sit in an ``image/`` subfolder beside optional ``depth/`` (uint16 PNG,
  metres * 256, 0 = none), ``motion/`` (uint8 labels), ``poses.txt`` (KITTI odometry format) and
  ``calib.txt``: the synthetic benchmark's format, ``OUT/<split>/<seq>/{image,depth,motion}/``.

Intrinsics, first found wins: ``intrinsics=(fx, fy, cx, cy)``; ``calib=`` a ``calib.txt``; ``fov=`` a
horizontal field of view in degrees (principal point at the centre, square pixels: for footage without
calibration; the assumed values are in ``notes``, printed in the run summary); a ``calib.txt`` in the
sequence folder; one in ``root``. None of them is an error: there is no silent default.
``(fx, fy, cx, cy)`` are pixels in the OpenCV/KITTI convention (integer pixel centres) unless all four
are <= 2, in which case they are read as already normalised (``fx/W, fy/H, cx/W, cy/H``, continuous
pixels, as ``Sample.K_norm``).

``min_motion=`` drops samples whose target hardly differs from its neighbours (:mod:`dipe.data.measure`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image, UnidentifiedImageError
from torch import Tensor
from torch.utils.data import Dataset

from dipe.data.calib import projection_matrix, read_kitti_calib, read_poses
from dipe.data.images import read_image_array
from dipe.data.sample import Sample
from dipe.geometry import intrinsics_from_integer_centres, normalise_intrinsics

__all__ = [
    "IMAGE_EXTENSIONS",
    "FolderDataset",
    "K_norm_from_pixels",
    "K_norm_from_projection",
    "NoIntrinsicsError",
    "check_size",
    "fov_intrinsics",
    "load_frames",
    "load_rgb",
    "parse_intrinsics",
    "read_calib_K",
    "resize_image",
]

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")


# --------------------------------------------------------------------------------------------------
# Frame loading shared by all datasets
# --------------------------------------------------------------------------------------------------


def load_rgb(path: str | Path) -> Tensor:
    """An image file -> ``[3, H, W]`` float RGB in [0, 1]; greyscale is repeated to three channels."""
    rgb = read_image_array(path, "image", mode="RGB")
    return torch.from_numpy(rgb).permute(2, 0, 1).float().div_(255.0)


def image_size(path: str | Path) -> tuple[int, int]:
    """``(width, height)`` of an image file without decoding it."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"image not found: {path}")
    try:
        with Image.open(path) as im:
            return im.size
    except (UnidentifiedImageError, OSError) as exc:
        raise ValueError(f"cannot read image {path}: {exc}") from None


def resize_image(image: Tensor, height: int, width: int) -> Tensor:
    """``[..., C, H, W]`` -> ``[..., C, height, width]``, bilinear with antialiasing (no-op at same size)."""
    if tuple(image.shape[-2:]) == (height, width):
        return image
    lead = image.shape[:-3]
    flat = image.reshape(-1, *image.shape[-3:])
    out = F.interpolate(flat, size=(height, width), mode="bilinear", align_corners=False, antialias=True)
    return out.reshape(*lead, *out.shape[-3:]).clamp_(0.0, 1.0)


def load_frames(paths: Sequence[Path], height: int | None = None, width: int | None = None) -> Tensor:
    """Load frames into ``[F, 3, H, W]``, resized when ``height``/``width`` are given (one size for all)."""
    frames = [load_rgb(p) for p in paths]
    if height is not None and width is not None:
        frames = [resize_image(f, height, width) for f in frames]
    sizes = {tuple(f.shape[-2:]) for f in frames}
    if len(sizes) > 1:
        raise ValueError(
            f"frames of different sizes {sorted(sizes)} in one sample: {[str(p) for p in paths]}"
        )
    return torch.stack(frames)


def check_size(height: int | None, width: int | None) -> None:
    """A dataset's output size: both given (positive integers) or neither (the files' own size)."""
    if (height is None) != (width is None):
        raise ValueError(f"give both height and width or neither, got height={height}, width={width}")
    for name, v in (("height", height), ("width", width)):
        if v is not None and (int(v) != v or v <= 0):
            raise ValueError(f"{name} must be a positive integer, got {v!r}")


def K_norm_from_pixels(fx: float, fy: float, cx: float, cy: float, width: int, height: int) -> Tensor:
    """Integer-centre pixel intrinsics of a ``width x height`` image -> ``K_norm [3, 3]`` (continuous)."""
    values = np.array([fx, fy, cx, cy], dtype=np.float64)
    if not np.all(np.isfinite(values)) or fx <= 0 or fy <= 0:
        raise ValueError(f"invalid intrinsics fx={fx}, fy={fy}, cx={cx}, cy={cy} (need finite, fx, fy > 0)")
    K = torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=torch.float64)
    return normalise_intrinsics(intrinsics_from_integer_centres(K), width, height).float()


def K_norm_from_projection(P: np.ndarray, width: int, height: int) -> Tensor:
    """A rectified 3x4 projection matrix (``P_rect_02``, ``P2``; integer pixel centres) -> ``K_norm``."""
    return K_norm_from_pixels(P[0, 0], P[1, 1], P[0, 2], P[1, 2], width, height)


def fov_intrinsics(fov: float, width: int, height: int) -> tuple[float, float, float, float]:
    """A horizontal field of view (degrees) -> pixel ``(fx, fy, cx, cy)`` of a ``width x height`` image:
    ``fx = fy = (W / 2) / tan(fov / 2)``, the principal point at the centre (integer pixel centres:
    ``cx = (W - 1) / 2``), i.e. normalised ``fx / W = 0.5 / tan(fov / 2)``, ``cx / W = 0.5``."""
    ok = isinstance(fov, (int, float)) and not isinstance(fov, bool) and math.isfinite(fov)
    if not ok or not 0.0 < float(fov) < 180.0:
        raise ValueError(f"data.options.fov must be a horizontal field of view in degrees inside (0, 180), got {fov!r}")
    fx = (width / 2.0) / math.tan(math.radians(float(fov)) / 2.0)
    return fx, fx, (width - 1) / 2.0, (height - 1) / 2.0


def parse_intrinsics(value: str | Sequence[float]) -> tuple[float, float, float, float]:
    """``"fx,fy,cx,cy"`` or a 4-sequence -> floats; a clear error otherwise."""
    parts = value.split(",") if isinstance(value, str) else list(value)
    try:
        out = tuple(float(v) for v in parts)
    except (TypeError, ValueError):
        raise ValueError(f"intrinsics must be four numbers fx,fy,cx,cy, got {value!r}") from None
    if len(out) != 4 or not all(np.isfinite(out)) or out[0] <= 0 or out[1] <= 0:
        raise ValueError(f"intrinsics must be four finite numbers fx,fy,cx,cy with fx, fy > 0, got {value!r}")
    return out  # type: ignore[return-value]


def read_calib_K(path: str | Path) -> np.ndarray:
    """The 3x3 pixel ``K`` of a ``calib.txt``: ``P2``, else ``P0``, else a ``K`` line of 9 numbers."""
    path = Path(path)
    calib = read_kitti_calib(path)
    for key in ("P2", "P0", "P_rect_02"):
        if key in calib:
            return projection_matrix(calib, key, path)[:, :3]
    if "K" in calib:
        if calib["K"].size != 9:
            raise ValueError(f"{path}: K must have 9 numbers, got {calib['K'].size}")
        K = calib["K"].reshape(3, 3)
        if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"{path}: K is not a valid camera matrix: {K.tolist()}")
        return K
    raise ValueError(f"{path}: no intrinsics found (expected a P2, P0 or K line; has {sorted(calib)})")


# --------------------------------------------------------------------------------------------------
# FolderDataset
# --------------------------------------------------------------------------------------------------


@dataclass
class _Sequence:
    name: str
    folder: Path
    frames: list[Path]
    K_norm: Tensor
    depth_dir: Path | None
    motion_dir: Path | None
    poses: np.ndarray | None


def _images_in(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS)


class NoIntrinsicsError(FileNotFoundError):
    """Footage without intrinsics: callers that can do without them (the check, the pose evaluation of a video)
    catch this and go on with a placeholder."""


def _same_size_frames(paths: Sequence[Path]):
    """A sequence's frames as RGB arrays, failing at the first whose size differs from the first frame's: the
    measures compare neighbours pixel by pixel (a sample's own loader finds it only when it reaches it)."""
    first = None
    for path in paths:
        frame = read_image_array(path, "image", mode="RGB")
        if first is None:
            first = (path, frame.shape)
        elif frame.shape != first[1]:
            (h, w), (h0, w0) = frame.shape[:2], first[1][:2]
            raise ValueError(f"{path}: {w}x{h}, but {first[0]} is {w0}x{h0}: one sequence's frames share one size")
        yield frame


class FolderDataset(Dataset):
    """Frames of one or more video sequences from plain folders (see the module docstring for layouts)."""

    def __init__(
        self,
        root: str | Path,
        split: str | None = None,
        offsets: Sequence[int] = (0, -1, 1),
        height: int | None = None,
        width: int | None = None,
        intrinsics: Sequence[float] | str | None = None,
        calib: str | Path | None = None,
        fov: float | None = None,
        min_motion: float | None = None,
    ) -> None:
        check_size(height, width)
        self._init_offsets(offsets)
        self.height, self.width = height, width
        base = Path(root)
        if not base.is_dir():
            raise FileNotFoundError(f"frame folder not found: {base}")
        if split is not None:
            base = base / split
            if not base.is_dir():
                raise FileNotFoundError(f"split folder not found: {base}")
        self.root = base
        self._check_intrinsic_options(intrinsics, calib, fov)

        seq_dirs = (
            [base]
            if self._frame_dir(base) is not None
            else sorted(d for d in base.iterdir() if d.is_dir() and self._frame_dir(d) is not None)
        )
        if not seq_dirs:
            raise FileNotFoundError(f"no frames ({', '.join(IMAGE_EXTENSIONS)}) in {base} or its subfolders")
        for seq_dir in seq_dirs:
            frame_dir = self._frame_dir(seq_dir)
            assert frame_dir is not None
            frames = _images_in(frame_dir)
            W, H = image_size(frames[0])
            K_norm = self._intrinsics(self._intr, calib, seq_dir, base, W, H, fov=fov)
            depth_dir = seq_dir / "depth" if (seq_dir / "depth").is_dir() else None
            motion_dir = seq_dir / "motion" if (seq_dir / "motion").is_dir() else None
            poses = read_poses(seq_dir / "poses.txt") if (seq_dir / "poses.txt").is_file() else None
            if poses is not None and len(poses) != len(frames):
                raise ValueError(f"{seq_dir / 'poses.txt'}: {len(poses)} poses for {len(frames)} frames")
            name = seq_dir.name if seq_dir != base else base.name
            self._add_sequence(name, seq_dir, frames, K_norm, depth_dir, motion_dir, poses)
        if not self.index:
            raise ValueError(f"{base}: no frame has all of the offsets {self.offsets} inside its sequence")
        if min_motion is not None:
            self._filter_static(min_motion, [self.sequence_measures(s) for s in range(len(self.sequences))])

    # -- construction steps shared with dipe.data.video.VideoDataset --------------------------------

    def _init_offsets(self, offsets: Sequence[int]) -> None:
        self.offsets = tuple(int(o) for o in offsets)
        if self.offsets.count(0) != 1:
            raise ValueError(f"offsets {self.offsets} must contain the target 0 exactly once")
        self.sequences: list[_Sequence] = []
        self.index: list[tuple[int, int]] = []  # (sequence, frame) of each sample
        self.notes: list[str] = []  # what the run summary should say about the data (assumed intrinsics)
        self.static_samples = 0  # samples dropped by min_motion
        self.min_motion: float | None = None
        self._measures: dict[int, object] = {}

    def _check_intrinsic_options(self, intrinsics, calib, fov) -> None:
        self._intr = parse_intrinsics(intrinsics) if intrinsics is not None else None
        if calib is not None and not Path(calib).is_file():
            raise FileNotFoundError(f"calibration file not found: {calib}")
        if fov is not None:
            fov_intrinsics(fov, 2, 2)  # the range check, before any file is read
            if intrinsics is not None or calib is not None:
                raise ValueError(f"data.options.fov {fov!r} and intrinsics/calib both given: choose one")

    def _add_sequence(self, name, folder, frames, K_norm, depth_dir=None, motion_dir=None, poses=None) -> None:
        lo, hi = min(self.offsets), max(self.offsets)
        s = len(self.sequences)
        self.sequences.append(_Sequence(name, folder, frames, K_norm, depth_dir, motion_dir, poses))
        self.index += [(s, i) for i in range(-lo, len(frames) - hi)]

    def sequence_measures(self, s: int):
        """:class:`dipe.data.measure.FrameMeasures` of sequence ``s`` (its frames read once, then kept)."""
        if s not in self._measures:
            from dipe.data.measure import measure_frames

            self._measures[s] = measure_frames(_same_size_frames(self.sequences[s].frames))
        return self._measures[s]

    def _filter_static(self, min_motion, measures: list) -> None:
        """Keep the samples whose target moves at least ``min_motion`` from its neighbours."""
        if min_motion is None:
            return
        ok = isinstance(min_motion, (int, float)) and not isinstance(min_motion, bool) and min_motion >= 0
        if not ok or not math.isfinite(min_motion):
            raise ValueError(f"data.options.min_motion must be a number >= 0 (grey levels), got {min_motion!r}")
        from dipe.data.measure import sample_motion

        self.min_motion = float(min_motion)
        kept: list[tuple[int, int]] = []
        for s, m in enumerate(measures):
            targets = np.array([t for q, t in self.index if q == s], dtype=np.int64)
            if len(targets) == 0:
                continue
            motion = sample_motion(m.motion, targets, self.offsets)
            kept += [(s, int(t)) for t, v in zip(targets, motion, strict=True) if v >= min_motion]
        self.static_samples = len(self.index) - len(kept)
        if not kept:
            everything = np.concatenate([m.motion for m in measures]) if measures else np.zeros(0)
            median = float(np.median(everything)) if everything.size else 0.0
            raise ValueError(
                f"{self.root}: all {len(self.index)} samples move less than data.options.min_motion "
                f"{min_motion} grey levels (median motion between neighbours {median:.2f}): no usable samples"
            )
        self.index = kept

    @staticmethod
    def _frame_dir(folder: Path) -> Path | None:
        if (folder / "image").is_dir() and _images_in(folder / "image"):
            return folder / "image"
        return folder if _images_in(folder) else None

    def _intrinsics(self, intr, calib, seq_dir: Path, base: Path, W: int, H: int, fov=None, what=None) -> Tensor:
        if intr is not None:
            if max(intr) <= 2.0:
                fx, fy, cx, cy = intr
                return torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=torch.float32)
            return K_norm_from_pixels(*intr, W, H)
        if fov is not None:
            fx, fy, cx, cy = fov_intrinsics(fov, W, H)
            note = (
                f"intrinsics assumed from data.options.fov {fov} deg: fx={fx:.1f}, fy={fy:.1f}, cx={cx:.1f}, "
                f"cy={cy:.1f} (pixels of the {W}x{H} frames); wrong intrinsics bias depth and pose"
            )
            if note not in self.notes:
                self.notes.append(note)
            return K_norm_from_pixels(fx, fy, cx, cy, W, H)
        for path in ([Path(calib)] if calib is not None else []) + [
            seq_dir / "calib.txt",
            base / "calib.txt",
        ]:
            if path.is_file():
                K = read_calib_K(path)
                return K_norm_from_pixels(K[0, 0], K[1, 1], K[0, 2], K[1, 2], W, H)
        raise NoIntrinsicsError(
            f"no intrinsics for {what or seq_dir}: give --intrinsics fx,fy,cx,cy (pixels; data.options.intrinsics "
            f"in a config), a calib.txt, or data.options.fov DEGREES (horizontal field of view) for footage without "
            f"calibration (looked for {seq_dir / 'calib.txt'}"
            + (f" and {base / 'calib.txt'})" if base != seq_dir else ")")
        )

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> Sample:
        s, t = self.index[i]
        seq = self.sequences[s]
        frames = load_frames([seq.frames[t + o] for o in self.offsets], self.height, self.width)
        stem = seq.frames[t].stem
        depth = motion = poses = None
        if seq.depth_dir is not None:
            from dipe.data.ground_truth import read_depth_png

            depth = torch.from_numpy(read_depth_png(seq.depth_dir / f"{stem}.png"))[None]
        if seq.motion_dir is not None:
            motion = _read_labels(seq.motion_dir / f"{stem}.png")
        if seq.poses is not None:
            poses = torch.from_numpy(seq.poses[[t + o for o in self.offsets]]).float()
        return Sample(
            frames, self.offsets, seq.K_norm.clone(), depth, poses, motion, name=f"{seq.name}/{stem}"
        )


def _read_labels(path: Path) -> Tensor:
    """An 8-bit label PNG -> ``[1, H, W]`` uint8."""
    labels = read_image_array(path, "label image")
    if labels.ndim != 2:
        raise ValueError(f"label image {path} must be single-channel, got shape {labels.shape}")
    return torch.from_numpy(labels.astype(np.uint8))[None]
