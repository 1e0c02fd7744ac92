"""KITTI raw in its original layout, driven by a split file of ``folder frame side`` lines.

```
ROOT/2011_09_26/calib_cam_to_cam.txt, calib_velo_to_cam.txt
ROOT/2011_09_26/2011_09_26_drive_0002_sync/image_02/data/0000000069.png   (side l; image_03 for r)
ROOT/2011_09_26/2011_09_26_drive_0002_sync/velodyne_points/data/0000000069.bin
```

Intrinsics are calibrated per recording day: ``P_rect_02`` / ``P_rect_03`` of that day's
``calib_cam_to_cam.txt``, converted from integer pixel centres and normalised by ``S_rect_0c`` (the
original image size), so resizing leaves ``K_norm`` unchanged. Ground-truth depth (optional) stays at
the native resolution: ``depth="velodyne"`` projects the scan into the sample's camera,
``depth="improved"`` reads the depth benchmark's ``proj_depth/groundtruth/image_0c/<frame>.png``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch
from torch import Tensor
from torch.utils.data import Dataset

from dipe.data.folder import K_norm_from_projection, check_size, image_size, load_frames
from dipe.data.ground_truth import (
    KittiRawCalib,
    check_velodyne_size,
    project_velodyne,
    read_depth_png,
    read_raw_calib,
    read_velodyne,
    velodyne_path,
)
from dipe.data.sample import Sample
from dipe.data.splits import SplitEntry, read_split, resolve_split

__all__ = ["SIDE_TO_CAMERA", "KittiRawDataset", "improved_depth_path", "kitti_image_path"]

SIDE_TO_CAMERA = {"l": 2, "r": 3}


def kitti_image_path(root: Path, folder: str, frame: int, camera: int, ext: str) -> Path:
    return root / folder / f"image_0{camera}" / "data" / f"{frame:010d}.{ext}"


def improved_depth_path(
    root: Path, folder: str, frame: int, camera: int, improved_root: Path | None = None
) -> Path:
    """Where the improved ground truth of one frame lives: beside the raw drive, or under ``improved_root``
    in the depth benchmark's layout (``<split>/<drive>/proj_depth/groundtruth/image_0c/``)."""
    rel = Path("proj_depth") / "groundtruth" / f"image_0{camera}" / f"{frame:010d}.png"
    drive = folder.split("/")[-1]
    candidates = [root / folder / rel]
    if improved_root is not None:
        candidates += [improved_root / drive / rel] + [
            improved_root / s / drive / rel for s in ("train", "val")
        ]
    for c in candidates:
        if c.is_file():
            return c
    return candidates[-1] if improved_root is not None else candidates[0]


class KittiRawDataset(Dataset):
    """KITTI raw frames of a split, each yielding a :class:`~dipe.data.Sample` (see the module docstring)."""

    def __init__(
        self,
        root: str | Path,
        split: str | Path | None = None,
        offsets: Sequence[int] = (0, -1, 1),
        height: int | None = None,
        width: int | None = None,
        split_file: str | Path | None = None,
        side_map: dict[str, int] | None = None,
        image_ext: str | None = None,
        splits_dir: str | Path | None = None,
        depth: str | None = None,
        improved_root: str | Path | None = None,
        legacy_minus_one: bool = False,
    ) -> None:
        check_size(height, width)
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"KITTI raw folder not found: {self.root}")
        self.offsets = tuple(int(o) for o in offsets)
        if self.offsets.count(0) != 1:
            raise ValueError(f"offsets {self.offsets} must contain the target 0 exactly once")
        if depth not in (None, "velodyne", "improved"):
            raise ValueError(f"depth must be None, 'velodyne' or 'improved', got {depth!r}")
        self.height, self.width, self.depth_source = height, width, depth
        self.side_map = dict(side_map) if side_map is not None else dict(SIDE_TO_CAMERA)
        self.improved_root = Path(improved_root) if improved_root is not None else None
        self.legacy_minus_one = legacy_minus_one
        if split_file is None and split is None:
            raise ValueError("give a split (a split file's path or name) or split_file")
        self.split_path = Path(split_file) if split_file is not None else resolve_split(split, splits_dir)
        self.entries: list[SplitEntry] = read_split(self.split_path)
        if not self.entries:
            raise ValueError(f"{self.split_path}: the split is empty")
        self._calib: dict[str, KittiRawCalib] = {}
        self.image_ext = image_ext.lstrip(".") if image_ext else self._detect_ext()
        self._validate()

    # -- construction-time checks ------------------------------------------------------------------

    def _camera(self, e: SplitEntry, lineno: int) -> int:
        side = e.side or "l"
        if side not in self.side_map:
            raise ValueError(f"{self.split_path}:{lineno}: side {side!r} not in side_map {self.side_map}")
        return self.side_map[side]

    def _detect_ext(self) -> str:
        e = self.entries[0]
        cam = self._camera(e, 1)
        for ext in ("png", "jpg"):
            if kitti_image_path(self.root, e.folder, e.frame, cam, ext).is_file():
                return ext
        raise FileNotFoundError(
            f"frame not found: {kitti_image_path(self.root, e.folder, e.frame, cam, 'png')} (nor .jpg), "
            f"named by {self.split_path}:1"
        )

    def calib(self, folder: str) -> KittiRawCalib:
        date = folder.split("/")[0]
        if date not in self._calib:
            self._calib[date] = read_raw_calib(self.root / date, velodyne=self.depth_source == "velodyne")
        return self._calib[date]

    def _validate(self) -> None:
        for lineno, e in enumerate(self.entries, 1):
            cam = self._camera(e, lineno)
            calib = self.calib(e.folder)
            if cam not in calib.P_rect:
                raise ValueError(
                    f"{calib.path}: no P_rect_0{cam} for side {e.side!r} ({self.split_path}:{lineno})"
                )
            for o in self.offsets:
                path = kitti_image_path(self.root, e.folder, e.frame + o, cam, self.image_ext)
                if e.frame + o < 0 or not path.is_file():
                    raise FileNotFoundError(
                        f"frame not found: {path} (offset {o:+d} of {self.split_path}:{lineno})"
                    )
            if self.depth_source == "velodyne":
                scan = velodyne_path(self.root, e.folder, e.frame)
                try:
                    check_velodyne_size(scan)
                except (FileNotFoundError, ValueError) as err:
                    raise type(err)(f"{err} ({self.split_path}:{lineno})") from None
            elif self.depth_source == "improved":
                png = improved_depth_path(self.root, e.folder, e.frame, cam, self.improved_root)
                if not png.is_file():
                    raise FileNotFoundError(
                        f"improved ground truth not found: {png} ({self.split_path}:{lineno})"
                    )
        # One image per calibration day: a size that disagrees with S_rect means a wrong calibration.
        seen = set()
        for lineno, e in enumerate(self.entries, 1):
            cam = self._camera(e, lineno)
            date = e.folder.split("/")[0]
            if (date, cam) in seen:
                continue
            seen.add((date, cam))
            path = kitti_image_path(self.root, e.folder, e.frame, cam, self.image_ext)
            size = image_size(path)
            calib = self.calib(e.folder)
            if size != calib.image_size[cam]:
                raise ValueError(
                    f"{path} is {size[0]}x{size[1]} but {calib.path} says S_rect_0{cam} = "
                    f"{calib.image_size[cam][0]}x{calib.image_size[cam][1]}"
                )

    # -- Dataset -------------------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self.entries)

    def K_norm(self, index: int) -> Tensor:
        e = self.entries[index]
        cam = self._camera(e, index + 1)
        calib = self.calib(e.folder)
        W, H = calib.image_size[cam]
        return K_norm_from_projection(calib.P_rect[cam], W, H)

    def ground_truth(self, index: int) -> Tensor | None:
        """``[1, H, W]`` depth at the native resolution, or None when no source was asked for."""
        e = self.entries[index]
        cam = self._camera(e, index + 1)
        if self.depth_source == "velodyne":
            calib = self.calib(e.folder)
            W, H = calib.image_size[cam]
            scan = read_velodyne(velodyne_path(self.root, e.folder, e.frame))
            depth = project_velodyne(scan, calib.velo_to_image(cam), W, H, self.legacy_minus_one)
            return torch.from_numpy(depth)[None]
        if self.depth_source == "improved":
            png = improved_depth_path(self.root, e.folder, e.frame, cam, self.improved_root)
            depth = read_depth_png(png)
            W, H = self.calib(e.folder).image_size[cam]
            if depth.shape != (H, W):  # scored as it is, it would be resized onto another image's geometry
                raise ValueError(
                    f"{png}: ground truth is {depth.shape[1]}x{depth.shape[0]}, the calibration's image "
                    f"{W}x{H}; is it from another drive or camera?"
                )
            return torch.from_numpy(depth)[None]
        return None

    def __getitem__(self, index: int) -> Sample:
        e = self.entries[index]
        cam = self._camera(e, index + 1)
        paths = [
            kitti_image_path(self.root, e.folder, e.frame + o, cam, self.image_ext) for o in self.offsets
        ]
        frames = load_frames(paths, self.height, self.width)
        return Sample(
            frames=frames,
            offsets=self.offsets,
            K_norm=self.K_norm(index),
            depth=self.ground_truth(index),
            name=f"{e.folder} {e.frame:010d} {e.side or 'l'}",
        )
