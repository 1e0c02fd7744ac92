"""What can be measured about footage from its images alone, frame pair by frame pair: the numbers that
``dipe check`` reports and ``data.options.min_motion`` filters on.

Every frame is first reduced to a small greyscale image, ``WORK_WIDTH`` pixels wide (box-filtered, the
height by the frame's aspect; smaller frames keep their size), in grey levels 0-255. Between
neighbouring frames ``a`` and ``b``:

- ``motion``: the mean absolute difference of the two small images after each has had its own mean
  brightness removed, in grey levels (0-255). A camera that does not move gives the sensor and codec
  noise (below ``STATIC_MOTION`` = 1 grey level); a car driving at town speed on KITTI at 10 Hz gives
  about 10 to 30. An exposure change alone does not count as motion (the means are removed first); a
  camera that only rotates does count (images alone cannot tell rotation from translation cheaply).
- ``exposure``: the change of the mean brightness, ``mean(b) - mean(a)``, in grey levels;
  ``|exposure| > EXPOSURE_JUMP`` breaks the photometric loss's brightness-constancy assumption.
- ``duplicate``: ``mean |a - b| < DUPLICATE_DIFF`` on the raw small images: the same frame twice
  (frame-rate conversion, a stalled camera).

``data.options.min_motion`` keeps a training sample only when the motion between its target and each
of its nearest source frames is at least that many grey levels (``min_motion: 2`` drops parked spells).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from dipe.two_view import LUMA

__all__ = [
    "DUPLICATE_DIFF",
    "EXPOSURE_JUMP",
    "NEAR_STATIC_MOTION",
    "STATIC_MOTION",
    "WORK_WIDTH",
    "FrameMeasures",
    "Measurer",
    "measure_frames",
    "sample_motion",
    "small_grey",
]

WORK_WIDTH = 160
STATIC_MOTION = 1.0  # grey levels: below this the camera did not move (noise only)
NEAR_STATIC_MOTION = 2.5  # grey levels: below this, too little parallax to learn from
DUPLICATE_DIFF = 0.1  # grey levels: the same frame twice
EXPOSURE_JUMP = 8.0  # grey levels of mean brightness between neighbours


def small_grey(rgb: np.ndarray, width: int = WORK_WIDTH) -> np.ndarray:
    """``[H, W, 3]`` or ``[H, W]`` uint8 -> ``[h, width]`` float32 grey levels, box-filtered."""
    from PIL import Image

    rgb = np.asarray(rgb)
    if rgb.ndim == 3:
        rgb = rgb[..., :3].astype(np.float32) @ np.array(LUMA, dtype=np.float32)
    grey = rgb.astype(np.float32)
    H, W = grey.shape
    width = min(width, W)
    height = max(1, round(H * width / W))
    if (H, W) == (height, width):
        return grey
    return np.asarray(Image.fromarray(grey, mode="F").resize((width, height), Image.BOX), dtype=np.float32)


@dataclass
class FrameMeasures:
    """Per frame ``brightness [N]``; per neighbouring pair ``(i, i+1)``: ``motion``, ``exposure`` and
    ``difference`` ``[N-1]`` (grey levels, see the module docstring)."""

    brightness: np.ndarray
    motion: np.ndarray
    exposure: np.ndarray
    difference: np.ndarray

    def to_dict(self) -> dict:
        return {k: [round(float(v), 4) for v in getattr(self, k)] for k in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, d: dict) -> FrameMeasures:
        return cls(**{k: np.asarray(d[k], dtype=np.float64) for k in cls.__dataclass_fields__})

    def __len__(self) -> int:
        return len(self.brightness)

    def slice(self, start: int, stop: int) -> FrameMeasures:
        """The measures of frames ``start .. stop-1`` (and the pairs between them)."""
        return FrameMeasures(
            self.brightness[start:stop],
            self.motion[start : max(start, stop - 1)],
            self.exposure[start : max(start, stop - 1)],
            self.difference[start : max(start, stop - 1)],
        )


class Measurer:
    """Feeds frames one at a time (a decoder's loop) and collects :class:`FrameMeasures`."""

    def __init__(self) -> None:
        self.prev: np.ndarray | None = None
        self.brightness: list[float] = []
        self.motion: list[float] = []
        self.exposure: list[float] = []
        self.difference: list[float] = []

    def add(self, rgb: np.ndarray) -> None:
        g = small_grey(rgb)
        m = float(g.mean())
        if self.prev is not None:
            p, pm = self.prev, self.brightness[-1]
            self.motion.append(float(np.mean(np.abs((g - m) - (p - pm)))))
            self.exposure.append(m - pm)
            self.difference.append(float(np.mean(np.abs(g - p))))
        self.prev = g
        self.brightness.append(m)

    def result(self) -> FrameMeasures:
        return FrameMeasures(*(np.asarray(x, dtype=np.float64) for x in (
            self.brightness, self.motion, self.exposure, self.difference
        )))


def measure_frames(frames: Iterable[np.ndarray]) -> FrameMeasures:
    """Measure a sequence of RGB (or grey) uint8 frames in order."""
    m = Measurer()
    for f in frames:
        m.add(f)
    return m.result()


def sample_motion(motion: np.ndarray, targets: np.ndarray, offsets: tuple[int, ...]) -> np.ndarray:
    """The motion of each target frame to its nearest source frames: ``min`` over the source offsets'
    signs of the neighbouring-pair motion (``motion[t-1]`` before, ``motion[t]`` after), ``[len(targets)]``."""
    motion = np.asarray(motion, dtype=np.float64)
    targets = np.asarray(targets, dtype=np.int64)
    sides = []
    if any(o < 0 for o in offsets):
        sides.append(motion[np.clip(targets - 1, 0, max(len(motion) - 1, 0))])
    if any(o > 0 for o in offsets):
        sides.append(motion[np.clip(targets, 0, max(len(motion) - 1, 0))])
    if not sides or len(motion) == 0:
        return np.zeros(len(targets))
    return np.min(np.stack(sides), axis=0)
