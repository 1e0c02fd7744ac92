"""Small videos written with PyAV for the video and data-check tests: a textured image sliding sideways
(a camera that moves), one image repeated (a camera that does not), and variants with a brightness step
or duplicated frames. Near-lossless H.264, so that the measured numbers are those of the frames."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from test_train_fixtures import _texture

av = pytest.importorskip("av", reason="video tests need PyAV: pip install av")

HEIGHT, WIDTH = 64, 96


def write_video(path: Path, frames, fps: int = 10) -> Path:
    """RGB uint8 frames ``[H, W, 3]`` (even sizes) -> an mp4 at ``fps`` (H.264, crf 0: lossless luma)."""
    frames = list(frames)
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), mode="w", format="mp4") as container:
        stream = container.add_stream("libx264", rate=Fraction(fps))
        stream.options = {"crf": "0", "preset": "ultrafast"}
        stream.pix_fmt = "yuv444p"
        stream.height, stream.width = frames[0].shape[:2]
        for rgb in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return path


def moving_frames(n: int, shift: int = 2, height: int = HEIGHT, width: int = WIDTH, seed: int = 0) -> list[np.ndarray]:
    """``n`` windows of one texture, each ``shift`` pixels right of the previous: a camera panning sideways."""
    tex = (_texture(height, width + shift * n + 1, seed) * 255).round().astype(np.uint8)
    return [tex[:, i * shift : i * shift + width] for i in range(n)]


def static_frames(n: int, height: int = HEIGHT, width: int = WIDTH) -> list[np.ndarray]:
    """One image ``n`` times: a camera that does not move."""
    return moving_frames(1, height=height, width=width) * n


def brighter(frame: np.ndarray, step: int) -> np.ndarray:
    return np.clip(frame.astype(np.int16) + step, 0, 255).astype(np.uint8)
