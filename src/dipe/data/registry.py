"""Config names of datasets -> their classes, imported lazily so that a missing module fails only when used.

Every class follows one contract:
``Cls(root, split, offsets=(0, -1, 1), height=None, width=None, **specific)``
returning :class:`dipe.data.sample.Sample` items, validating its files on construction. A config may also
name any class as ``"package.module:ClassName"``.
"""

from __future__ import annotations

import importlib
from typing import Any

from torch.utils.data import Dataset

__all__ = [
    "DATASETS",
    "build_dataset",
    "check_dataset_name",
    "dataset_class",
    "dataset_for_root",
    "register_dataset",
]

DATASETS: dict[str, str] = {
    "synth": "dipe.data.synth:SynthDataset",
    "kitti": "dipe.data.kitti:KittiRawDataset",
    "kitti_odom": "dipe.data.kitti_odometry:KittiOdometryDataset",
    "folder": "dipe.data.folder:FolderDataset",
    "video": "dipe.data.video:VideoDataset",
    "cityscapes": "dipe.data.cityscapes:CityscapesDataset",
}
_EXTRA: dict[str, type] = {}


def register_dataset(name: str, cls: type) -> None:
    """Make ``cls`` available under ``name`` in this process (plugins, tests)."""
    _EXTRA[name] = cls


def check_dataset_name(name: str) -> None:
    """Raise ValueError for a name that is neither registered nor ``module:Class`` (no import happens)."""
    if name in DATASETS or name in _EXTRA:
        return
    if ":" in name and all(name.split(":", 1)):
        return
    raise ValueError(
        f"config key 'data.dataset': unknown dataset {name!r}; "
        f"known: {', '.join(sorted({*DATASETS, *_EXTRA}))} "
        "(or 'package.module:ClassName')"
    )


def dataset_class(name: str) -> type:
    """Import and return the class for ``name``."""
    check_dataset_name(name)
    if name in _EXTRA:
        return _EXTRA[name]
    target = DATASETS.get(name, name)
    module_name, cls_name = target.split(":", 1)
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        raise ValueError(
            f"dataset {name!r} needs module {module_name!r}, which is not available: {exc}"
        ) from exc
    try:
        return getattr(module, cls_name)
    except AttributeError:
        raise ValueError(f"dataset {name!r}: module {module_name!r} has no class {cls_name!r}") from None


def dataset_for_root(name: str, root: str) -> str:
    """``"video"`` when ``root`` is a video file or a folder holding videos and no frames, else ``name``:
    a config written for other data (``--config synth_demo``) trains on a video by naming it in
    ``data.root`` alone."""
    from pathlib import Path

    from dipe.data.video import is_video, video_files

    path = Path(root) if root else None
    if path is None or name == "video":
        return name
    if path.is_file() and is_video(path):
        return "video"
    if not path.exists() and is_video(path):
        return "video"  # the video dataset's own error names the missing file
    if path.is_dir() and video_files(path):
        from dipe.data.folder import IMAGE_EXTENSIONS

        has_frames = any(p.suffix.lower() in IMAGE_EXTENSIONS for p in path.iterdir()) or any(
            d.is_dir() and d.name in ("train", "val", "image") for d in path.iterdir()
        )
        return name if has_frames else "video"
    return name


def build_dataset(
    name: str,
    root: str,
    split: str,
    offsets: tuple[int, ...],
    height: int | None,
    width: int | None,
    options: dict[str, Any] | None = None,
) -> Dataset:
    """Construct a dataset by config name; an empty one is an error naming the root and split."""
    if not root:
        raise ValueError(f"config key 'data.root' is empty: where is the {name!r} dataset?")
    cls = dataset_class(name)
    dataset = cls(root, split, offsets=tuple(offsets), height=height, width=width, **(options or {}))
    if len(dataset) == 0:
        raise ValueError(f"dataset {name!r} at {root} has no samples in split {split!r}")
    return dataset
