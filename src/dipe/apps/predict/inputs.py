"""What ``dipe predict`` runs on: files, folders and globs -> named inputs; frames read from them.

An input that cannot be read raises :class:`InputError`: the runner reports it by name and skips it.
"""

from __future__ import annotations

import glob
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from dipe.data.video import VIDEO_EXTENSIONS, VideoInfo

__all__ = [
    "IMAGE_EXTENSIONS",
    "VIDEO_EXTENSIONS",
    "InputError",
    "InputItem",
    "VideoInfo",
    "collect_inputs",
    "first_frame",
    "frame_count",
    "frame_size",
    "open_video",
    "read_image",
    "total_frames",
]

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm")
_GLOB_CHARS = set("*?[")


class InputError(Exception):
    """An input that cannot be read: reported by name, then skipped."""


@dataclass(frozen=True)
class InputItem:
    """One thing to run on: an image file (one frame) or a video file (many). ``stem`` names its outputs."""

    path: Path
    kind: str  # "image" or "video"
    stem: str


def _kind(path: Path) -> str:
    return "video" if path.suffix.lower() in VIDEO_EXTENSIONS else "image"


def _known(path: Path) -> bool:
    return path.suffix.lower() in IMAGE_EXTENSIONS + VIDEO_EXTENSIONS


def collect_inputs(inputs: Sequence[str | os.PathLike]) -> list[InputItem]:
    """Files, folders (their images and videos, sorted) and globs -> items, in the order given.

    A named file is always tried (and reported if unreadable); folders and globs contribute only files
    with an image or video extension. A path that does not exist, a glob or folder with nothing to run
    on, and two inputs whose outputs would share a name are errors before any work.
    """
    items: list[InputItem] = []
    for raw in inputs:
        text = os.fspath(raw)
        path = Path(text)
        if path.is_dir():
            found = sorted(p for p in path.iterdir() if p.is_file() and _known(p))
            if not found:
                raise FileNotFoundError(f"no images or videos in folder {path}")
        elif path.is_file():
            found = [path]
        elif _GLOB_CHARS & set(text):
            found = sorted(p for p in map(Path, glob.glob(text, recursive=True)) if p.is_file() and _known(p))
            if not found:
                raise FileNotFoundError(f"no images or videos match {text!r}")
        else:
            raise FileNotFoundError(f"input not found: {path}")
        items += [InputItem(p, _kind(p), p.stem) for p in found]
    if not items:
        raise ValueError("no inputs given")
    seen: dict[str, Path] = {}
    for item in items:
        if item.stem in seen and seen[item.stem] != item.path:
            raise ValueError(
                f"{seen[item.stem]} and {item.path} would write the same outputs ({item.stem}_depth.*): "
                "run them into different --out folders"
            )
        seen[item.stem] = item.path
    videos = {item.stem for item in items if item.kind == "video"}
    for item in items:
        head, _, tail = item.stem.rpartition("_")
        if item.kind == "image" and head in videos and len(tail) == 6 and tail.isdigit():
            raise ValueError(f"{item.path} would overwrite the outputs of frame {tail} of video {head}")
    return list({item.path.resolve(): item for item in items}.values())


def read_image(path: Path) -> np.ndarray:
    """An image file -> RGB ``[H, W, 3]`` uint8, or :class:`InputError`."""
    from PIL import Image

    try:
        with Image.open(path) as img:
            img.load()
            return np.array(img.convert("RGB"))
    except Exception as exc:  # noqa: BLE001 - PIL raises many types for broken files; all mean "unreadable"
        raise InputError(f"not a readable image ({type(exc).__name__}: {exc})") from None


def open_video(path: Path) -> tuple[VideoInfo, Iterator[np.ndarray]]:
    """Frame rate, frame count (when the container says) and an iterator of RGB frames ``[H, W, 3]``:
    the one decoder of :mod:`dipe.data.video`, its errors as :class:`InputError`."""
    try:
        import av  # noqa: F401
    except ImportError:
        av = None
    if av is not None:
        from dipe.data.video import iter_video_frames, probe_video

        def reason(exc: Exception) -> str:
            return str(exc).removeprefix(f"{path}: ")

        try:
            info = probe_video(path)
        except (ValueError, FileNotFoundError) as exc:
            raise InputError(reason(exc)) from None

        def frames() -> Iterator[np.ndarray]:
            try:
                yield from iter_video_frames(path)
            except ValueError as exc:
                raise InputError(reason(exc)) from None

        return info, frames()
    try:  # pragma: no cover - only without PyAV
        import imageio.v3 as iio

        meta = iio.immeta(path)
        info = VideoInfo(float(meta.get("fps", 25.0)), 0, 0, 0)
        return info, (np.asarray(f)[..., :3] for f in iio.imiter(path))
    except Exception as exc:  # noqa: BLE001
        raise InputError(f"not a readable video; install PyAV (pip install av): {exc}") from None


def frame_size(item: InputItem) -> tuple[int, int]:
    """``(width, height)`` of an input's frames, read from the file header."""
    try:
        if item.kind == "video":
            import av

            with av.open(str(item.path)) as container:
                stream = container.streams.video[0]
                return int(stream.width), int(stream.height)
        from PIL import Image

        with Image.open(item.path) as img:
            return img.size
    except Exception as exc:  # noqa: BLE001
        raise ValueError(f"{item.path}: cannot read its size ({type(exc).__name__}: {exc})") from None


def frame_count(item: InputItem) -> int:
    """Frames the container announces (0 when unknown or unreadable: the progress bar then just counts)."""
    try:
        import av

        with av.open(str(item.path)) as container:
            return int(container.streams.video[0].frames or 0)
    except Exception:  # noqa: BLE001 - the real read reports the error
        return 0


def total_frames(items: Sequence[InputItem]) -> int:
    """Frames in all inputs: one per image, the announced count per video (0 when unknown)."""
    return sum(1 if item.kind == "image" else frame_count(item) for item in items)


def first_frame(items: Sequence[InputItem]) -> list[Tensor]:
    """The first readable input's first frame as ``[3, H, W]`` in [0, 1] (a check sample for the runtime
    ``dipe predict`` chooses), or nothing when no input reads: the run then reports each one."""
    for item in items:
        try:
            if item.kind == "image":
                rgb = read_image(item.path)
            else:
                _, frames = open_video(item.path)
                rgb = next(iter(frames), None)
                close = getattr(frames, "close", None)
                if close is not None:
                    close()
                if rgb is None:
                    continue
        except InputError:
            continue
        return [torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float() / 255.0]
    return []
