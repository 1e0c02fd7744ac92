"""Video files as data: decoded once (PyAV) into a frame cache, then read like a frame folder.

``data.root`` is a video file (``.mp4``, ``.mov``, ``.mkv``, ``.avi``, ...) or a folder of them, each
video one sequence. Options (``data.options``):

- ``stride`` (1): keep every ``stride``-th decoded frame.
- ``val_fraction`` (0.1): the last part of each video is the validation split, the first part the
  training split, with a gap of the largest frame offset between them (split by time, never by
  interleaved frames, so no validation frame is a training sample's neighbour). The split is written to
  the run folder (``split.json``).
- ``cache``: the folder for decoded frames; ``dipe train`` defaults to ``video_cache/`` beside the run
  folder (``runs/video_cache``), elsewhere ``runs/video_cache`` in the working folder. One subfolder per
  video and stride, with a ``manifest.json`` holding the video's size, modification time and a hash of
  its first and last MiB: a changed video is decoded again. Decoding writes into a temporary folder that
  is renamed when complete, so a crash mid-decode leaves nothing a later run would trust.
- intrinsics as for frame folders (``intrinsics``, ``calib``, a ``calib.txt`` beside the video), or
  ``fov``: the horizontal field of view in degrees, principal point at the centre, square pixels. None
  given is an error: wrong intrinsics bias depth and pose, so there is no silent default.
- ``min_motion``: drop training samples whose target hardly differs from its neighbours
  (:mod:`dipe.data.measure`, grey levels).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dipe.atomic import atomic_folder, make_folder
from dipe.data.folder import FolderDataset, check_size
from dipe.data.measure import FrameMeasures, Measurer

__all__ = [
    "DEFAULT_CACHE",
    "VIDEO_EXTENSIONS",
    "DecodedVideo",
    "VideoDataset",
    "VideoInfo",
    "decode_video",
    "is_video",
    "iter_video_frames",
    "probe_video",
    "split_ranges",
    "video_files",
]

VIDEO_EXTENSIONS = (".mp4", ".mov", ".mkv", ".avi", ".webm", ".m4v")
DEFAULT_CACHE = Path("runs") / "video_cache"
_MANIFEST = "manifest.json"
_CACHE_VERSION = 1
_HEAD = 1 << 20


def is_video(path: str | Path) -> bool:
    return Path(path).suffix.lower() in VIDEO_EXTENSIONS


def video_files(root: str | Path) -> list[Path]:
    """A video file -> ``[it]``; a folder -> its videos, sorted (empty when it has none)."""
    root = Path(root)
    if root.is_file():
        return [root] if is_video(root) else []
    if root.is_dir():
        return sorted(p for p in root.iterdir() if p.is_file() and is_video(p))
    return []


@dataclass(frozen=True)
class VideoInfo:
    fps: float
    frames: int  # 0: the container does not say
    width: int
    height: int


def _open(path: Path):
    import av

    if not path.is_file():
        raise FileNotFoundError(f"video not found: {path}")
    try:
        container = av.open(str(path))
    except Exception as exc:  # noqa: BLE001 - any failure to open means "not a readable video"
        raise ValueError(f"{path}: not a readable video ({type(exc).__name__}: {exc})") from None
    if not container.streams.video:
        container.close()
        raise ValueError(f"{path}: has no video stream")
    stream = container.streams.video[0]
    if stream.codec_context is None or not stream.width or not stream.height:
        codec = getattr(stream.codec_context, "name", None)
        container.close()
        raise ValueError(f"{path}: unsupported video codec {codec!r} (cannot decode its frames)")
    return container, stream


def probe_video(path: str | Path) -> VideoInfo:
    """Frame rate, announced frame count and size from the container, without decoding frames."""
    container, stream = _open(Path(path))
    try:
        rate = stream.average_rate or stream.guessed_rate
        return VideoInfo(float(rate) if rate else 25.0, int(stream.frames or 0), int(stream.width), int(stream.height))
    finally:
        container.close()


def iter_video_frames(path: str | Path) -> Iterator[np.ndarray]:
    """Decoded RGB frames ``[H, W, 3]`` uint8 in order; an error names the file and the frame."""
    path = Path(path)
    container, stream = _open(path)
    index = 0
    try:
        for frame in container.decode(stream):
            yield frame.to_ndarray(format="rgb24")
            index += 1
    except Exception as exc:  # noqa: BLE001 - PyAV raises many types for broken streams
        raise ValueError(
            f"{path}: decoding failed at frame {index} ({type(exc).__name__}: {exc}); the file may be "
            "truncated or corrupt"
        ) from None
    finally:
        container.close()


def fingerprint(path: Path) -> dict:
    """What identifies a video's content cheaply: size, mtime and a hash of its first and last MiB."""
    st = path.stat()
    h = hashlib.sha256()
    with open(path, "rb") as f:
        h.update(f.read(_HEAD))
        if st.st_size > 2 * _HEAD:
            f.seek(-_HEAD, os.SEEK_END)
            h.update(f.read(_HEAD))
    return {"size": st.st_size, "mtime_ns": st.st_mtime_ns, "sha256_head_tail": h.hexdigest()}


@dataclass
class DecodedVideo:
    """A video's cached frames at a stride: ``frames[i]`` is decoded frame ``indices[i]``."""

    source: Path
    folder: Path
    frames: list[Path]
    indices: list[int]
    fps: float
    width: int
    height: int
    stride: int
    measures: FrameMeasures
    reused: bool


def _cache_folder(path: Path, cache: Path, stride: int) -> Path:
    key = hashlib.sha1(f"{path.resolve()}|{stride}".encode()).hexdigest()[:10]
    stem = "".join(c if c.isalnum() or c in "-_" else "_" for c in path.stem)[:40]
    return cache / f"{stem}-{key}-stride{stride}"


def _load_manifest(folder: Path, path: Path, stride: int) -> DecodedVideo | None:
    try:
        m = json.loads((folder / _MANIFEST).read_text())
        if m.get("version") != _CACHE_VERSION or m.get("stride") != stride:
            return None
        if m.get("fingerprint") != fingerprint(path):
            return None
        frames = [folder / f"{i:06d}.png" for i in m["indices"]]
        if not all(f.is_file() for f in frames):
            return None
        return DecodedVideo(
            path, folder, frames, list(m["indices"]), float(m["fps"]), int(m["width"]), int(m["height"]),
            stride, FrameMeasures.from_dict(m["measures"]), reused=True,
        )
    except (OSError, ValueError, KeyError, TypeError):
        return None


def decode_video(path: str | Path, cache: str | Path | None = None, stride: int = 1) -> DecodedVideo:
    """Decode ``path`` at ``stride`` into ``cache`` (PNG frames + manifest), or reuse a valid cache.

    The frames are written into a temporary folder beside the final one and renamed only when every frame
    and the manifest are written, so an interrupted decode is never mistaken for a complete one. Processes
    that ask for the same video at once take turns under a lock file in ``cache``; a valid cache is reused
    without it, so a read-only cache works.
    """
    path = Path(path)
    stride = check_stride(stride)
    info = probe_video(path)
    cache = Path(cache) if cache is not None else DEFAULT_CACHE
    folder = _cache_folder(path, cache, stride)
    found = _load_manifest(folder, path, stride) if folder.is_dir() else None
    if found is not None:
        return found
    make_folder(cache)
    from filelock import FileLock

    # Processes decoding the same video at once (fits of several seeds) take turns: without the lock the
    # second removed the first's unfinished folder as stale. The one that waited reuses the finished frames.
    with FileLock(str(cache / f".{folder.name}.lock")):
        found = _load_manifest(folder, path, stride) if folder.is_dir() else None
        if found is not None:
            return found
        return _decode_into(path, folder, stride, info)


def _decode_into(path: Path, folder: Path, stride: int, info: VideoInfo) -> DecodedVideo:
    """Decode under the cache's lock: what an interrupted decode left is removed, then the frames are
    written into a temporary folder that becomes ``folder`` when complete."""
    from PIL import Image

    for stale in folder.parent.glob(f".{folder.name}.*.tmp"):
        shutil.rmtree(stale, ignore_errors=True)
    print_fp = fingerprint(path)
    with atomic_folder(folder) as tmp:
        measurer = Measurer()
        indices: list[int] = []
        for i, rgb in enumerate(iter_video_frames(path)):
            if i % stride:
                continue
            if rgb.shape[:2] != (info.height, info.width):
                raise ValueError(f"{path}: frame {i} is {rgb.shape[1]}x{rgb.shape[0]}, the stream says "
                                 f"{info.width}x{info.height}")
            Image.fromarray(rgb).save(tmp / f"{i:06d}.png", compress_level=1)
            measurer.add(rgb)
            indices.append(i)
        if not indices:
            raise ValueError(f"{path}: the video has no frames")
        manifest = {
            "version": _CACHE_VERSION,
            "source": str(path.resolve()),
            "fingerprint": print_fp,
            "stride": stride,
            "fps": info.fps,
            "width": info.width,
            "height": info.height,
            "indices": indices,
            "measures": measurer.result().to_dict(),
        }
        (tmp / _MANIFEST).write_text(json.dumps(manifest))
    decoded = _load_manifest(folder, path, stride)
    if decoded is None:  # the video changed while it was decoded
        raise ValueError(f"{path}: the file changed while it was being decoded; run again")
    decoded.reused = False
    return decoded


def check_stride(stride) -> int:
    if isinstance(stride, bool) or not isinstance(stride, (int, float)) or int(stride) != stride or stride < 1:
        raise ValueError(f"data.options.stride must be an integer >= 1, got {stride!r}")
    return int(stride)


def check_val_fraction(val_fraction) -> float:
    ok = isinstance(val_fraction, (int, float)) and not isinstance(val_fraction, bool)
    if not ok or not 0.0 <= float(val_fraction) < 1.0:
        raise ValueError(f"data.options.val_fraction must be in [0, 1), got {val_fraction!r}")
    return float(val_fraction)


def split_ranges(n: int, val_fraction: float, gap: int) -> dict[str, range]:
    """Frame ranges of a sequence of ``n`` frames: ``val`` the last ``round(n * val_fraction)`` frames,
    ``train`` everything before them except a ``gap`` of frames, ``all`` the whole sequence."""
    n_val = int(round(n * val_fraction))
    if n_val == 0:
        return {"train": range(0, n), "val": range(n, n), "all": range(0, n)}
    return {"train": range(0, max(0, n - n_val - gap)), "val": range(n - n_val, n), "all": range(0, n)}


_SPLITS = {"train": "train", "val": "val", "all": "all", "": "all", None: "all"}


class VideoDataset(FolderDataset):
    """Frames of one or more videos (see the module docstring), sampled as :class:`~dipe.data.folder.FolderDataset`."""

    def __init__(
        self,
        root: str | Path,
        split: str | None = None,
        offsets: Sequence[int] = (0, -1, 1),
        height: int | None = None,
        width: int | None = None,
        stride: int = 1,
        val_fraction: float = 0.1,
        cache: str | Path | None = None,
        intrinsics: Sequence[float] | str | None = None,
        calib: str | Path | None = None,
        fov: float | None = None,
        min_motion: float | None = None,
    ) -> None:
        check_size(height, width)
        self._init_offsets(offsets)
        self.height, self.width = height, width
        root = Path(root)
        try:  # an impossible option is one line naming the data and the value
            stride = check_stride(stride)
            val_fraction = check_val_fraction(val_fraction)
            self._check_intrinsic_options(intrinsics, calib, fov)
        except ValueError as exc:
            raise ValueError(f"{root}: {exc}") from None
        if not root.exists():
            raise FileNotFoundError(f"video not found: {root}")
        videos = video_files(root)
        if not videos:
            raise FileNotFoundError(
                f"no video ({', '.join(VIDEO_EXTENSIONS)}) at {root}" if root.is_dir()
                else f"{root}: not a video file (extensions {', '.join(VIDEO_EXTENSIONS)})"
            )
        if split not in _SPLITS:
            raise ValueError(f"{root}: video data has the splits 'train', 'val' and 'all', not {split!r}")
        part = _SPLITS[split]
        self.root = root
        self.split = part
        self.stride, self.val_fraction = stride, val_fraction
        self.gap = max(abs(o) for o in self.offsets)
        self.cache = Path(cache) if cache is not None else DEFAULT_CACHE
        # Headers first: a folder mixing sizes, or an unreadable file, fails before any decoding.
        infos = [(v, probe_video(v)) for v in videos]
        sizes = {(i.width, i.height) for _, i in infos}
        if len(sizes) > 1:
            listing = ", ".join(f"{v.name} {i.width}x{i.height}" for v, i in infos)
            raise ValueError(f"{root}: videos of different sizes in one dataset ({listing}); give one size per folder")
        self.videos: list[DecodedVideo] = []
        self.parts: list[range] = []
        for video in videos:
            decoded = decode_video(video, self.cache, stride)
            ranges = split_ranges(len(decoded.frames), val_fraction, self.gap)
            if part == "val" and val_fraction == 0:
                raise ValueError(
                    f"{video}: data.options.val_fraction is 0, so there is no validation part; "
                    "set data.val_split '' to train without validation"
                )
            frames = decoded.frames[ranges[part].start : ranges[part].stop]
            span = max(self.offsets) - min(self.offsets) + 1
            if len(frames) < span:
                raise ValueError(
                    f"{video}: {len(frames)} frames in its {part} part ({len(decoded.frames)} at stride {stride}, "
                    f"val_fraction {val_fraction}) are fewer than the frame offsets {list(self.offsets)} need ({span})"
                )
            K_norm = self._intrinsics(self._intr, calib, video.parent, video.parent, decoded.width, decoded.height,
                                      fov=fov, what=str(video))
            self._add_sequence(video.stem, decoded.folder, frames, K_norm)
            self.videos.append(decoded)
            self.parts.append(ranges[part])
        self._filter_static(min_motion, [self.sequence_measures(s) for s in range(len(self.videos))])

    def sequence_measures(self, s: int) -> FrameMeasures:
        v, p = self.videos[s], self.parts[s]
        return v.measures.slice(p.start, p.stop)

    def split_record(self) -> dict:
        """Which decoded frames of each video are training and which validation (written to the run)."""
        out = []
        for v in self.videos:
            ranges = split_ranges(len(v.frames), self.val_fraction, self.gap)

            def span(r: range, v=v) -> list[int] | None:
                return [v.indices[r.start], v.indices[r.stop - 1]] if len(r) else None

            out.append({
                "video": str(v.source),
                "decoded_frames": len(v.frames),
                "stride": self.stride,
                "train_frames": span(ranges["train"]),
                "val_frames": span(ranges["val"]),
                "gap_frames": self.gap if len(ranges["val"]) else 0,
                "cache": str(v.folder),
            })
        return {"split": "by time: the last val_fraction of each video is validation", "val_fraction":
                self.val_fraction, "offsets": list(self.offsets), "videos": out}
