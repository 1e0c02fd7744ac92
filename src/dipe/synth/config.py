"""What a synthetic benchmark is made of: one dataclass, validated before any work starts."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any

__all__ = ["EGO_MOTIONS", "MAX_TRAFFIC", "SPLITS", "SynthConfig", "max_traffic", "oncoming_interval", "parse_size"]

SPLITS = ("train", "val", "test")
# How the camera drives (see SynthConfig.ego_motion).
EGO_MOTIONS = ("varied", "straight", "parked")

# Normalised KITTI-like intrinsics (fx/W, fy/H at 1242x375: 0.58, 1.92), principal point at the centre.
KITTI_FX_NORM = 0.58
KITTI_FY_NORM = 1.92

_PRESETS: dict[str, dict[str, Any]] = {
    # For unit tests: a few frames at a size a network can still take (multiples of 32).
    "tiny": dict(
        width=128,
        height=64,
        train_sequences=1,
        val_sequences=1,
        test_sequences=1,
        train_frames=6,
        val_frames=4,
        test_frames=4,
    ),
    # What `dipe demo` trains on for minutes on a laptop CPU.
    "demo": dict(
        width=320,
        height=96,
        train_sequences=8,
        val_sequences=1,
        test_sequences=2,
        train_frames=100,
        val_frames=40,
        test_frames=40,
    ),
    # A real benchmark: 20k training frames at the paper's resolution.
    "full": dict(
        width=640,
        height=192,
        train_sequences=100,
        val_sequences=10,
        test_sequences=10,
        train_frames=200,
        val_frames=100,
        test_frames=100,
    ),
}


@dataclass(frozen=True)
class SynthConfig:
    """Every parameter of a generated benchmark (all of it is saved in ``dataset.json``).

    Attributes:
        seed: master seed; each sequence draws from ``(seed, split, index)``, so one sequence does not
            depend on how many others are generated.
        width, height: image size in pixels.
        train_sequences, val_sequences, test_sequences: sequences per split (0 = split not written).
        train_frames, val_frames, test_frames: frames per sequence of each split.
        oncoming_fraction: planned fraction of frames that show an oncoming car 5-40 m ahead.
        lead_car_probability: chance that a sequence has a same-direction car ahead in the ego lane.
        crossing_rate: expected crossing cars per 100 frames (label 3).
        curvature: 0 = straight roads only; 1 = gentle curves (heading up to about 8 degrees) for a
            ``straight`` drive, bends of 17-68 degrees for a ``varied`` one (their heading rates scale).
        speed: ego speed in metres per frame: the mean of a ``straight`` drive, the unit of a
            ``varied`` one's speeds (whose mean is about 0.85 x ``speed``).
        supersample: colour samples per pixel along each axis (anti-aliasing); depth and labels are
            taken at pixel centres regardless.
        fx_norm, fy_norm: normalised focal lengths (principal point at the image centre).
        camera_height: metres above the road surface.
        traffic: density of moving cars, a multiplier on the expected number of cars of every motion
            class (same-direction, oncoming, crossing): 1 = the benchmark as it always was (the same
            bytes), 0 = no moving cars, 4 = four times as many (about a tenth of the pixels). At most
            :func:`max_traffic` (denser, cars in the oncoming lane would overlap).
        ego_motion: how the camera drives. ``"straight"`` (the default, and what every ``dataset.json``
            written without this key was): along the road at ``speed`` +-15% with a slight wobble, the
            same random draws and bytes as always. ``"varied"`` (the ``demo`` and ``full`` presets):
            a winding road (bends of about 35-65 m radius at ``curvature`` 1, heading within 34
            degrees), cruising at 0.5-1.5 x ``speed`` with braking, accelerating and stops of 3-6
            frames, and lane changes and back (:mod:`dipe.synth.motion`); its draws come from a
            generator of their own. ``"parked"``: the camera stands in its lane and never moves while
            the traffic passes; footage nothing can be learnt from, which ``dipe check`` must refuse.
            Any other value is an error.
    """

    seed: int = 0
    width: int = 320
    height: int = 96
    train_sequences: int = 8
    val_sequences: int = 1
    test_sequences: int = 2
    train_frames: int = 100
    val_frames: int = 40
    test_frames: int = 40
    oncoming_fraction: float = 0.4
    lead_car_probability: float = 0.6
    crossing_rate: float = 0.5
    curvature: float = 1.0
    speed: float = 1.0
    supersample: int = 2
    fx_norm: float = KITTI_FX_NORM
    fy_norm: float = KITTI_FY_NORM
    camera_height: float = 1.65
    traffic: float = 1.0
    ego_motion: str = "straight"

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> SynthConfig:
        """``"tiny"`` (tests), ``"demo"`` (laptop demo, 320x96) or ``"full"`` (20k frames at 640x192)."""
        if name not in _PRESETS:
            raise ValueError(f"unknown synth preset {name!r}; choose one of {', '.join(_PRESETS)}")
        config = cls(**{**_PRESETS[name], **overrides})
        config.validate()
        return config

    @staticmethod
    def preset_names() -> tuple[str, ...]:
        return tuple(_PRESETS)

    def with_(self, **changes: Any) -> SynthConfig:
        config = replace(self, **changes)
        config.validate()
        return config

    def sequences(self, split: str) -> int:
        return int(getattr(self, f"{split}_sequences"))

    def frames(self, split: str) -> int:
        return int(getattr(self, f"{split}_frames"))

    @property
    def total_frames(self) -> int:
        return sum(self.sequences(s) * self.frames(s) for s in SPLITS)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> SynthConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown synth config keys: {', '.join(unknown)}")
        config = cls(**values)
        config.validate()
        return config

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first impossible value."""
        for name in ("seed", "width", "height", "supersample"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"synth {name} must be an integer, got {value!r}")
        if self.seed < 0:
            raise ValueError(f"synth seed must be >= 0, got {self.seed}")
        if not (16 <= self.width <= 8192 and 16 <= self.height <= 8192):
            raise ValueError(f"impossible image size {self.width}x{self.height}: width and height must be in 16..8192")
        if self.width * self.height * self.supersample**2 > 64_000_000:
            raise ValueError(
                f"image size {self.width}x{self.height} with supersample {self.supersample} is too large to render"
            )
        if not 1 <= self.supersample <= 8:
            raise ValueError(f"synth supersample must be in 1..8, got {self.supersample}")
        for split in SPLITS:
            for key in (f"{split}_sequences", f"{split}_frames"):
                value = getattr(self, key)
                if isinstance(value, bool) or not isinstance(value, int):
                    raise ValueError(f"synth {key} must be an integer, got {value!r}")
                if value < 0:
                    raise ValueError(f"synth {key} must be >= 0, got {value}")
            if self.sequences(split) > 0 and self.frames(split) < 2:
                raise ValueError(
                    f"synth {split}_frames must be >= 2 (frames need neighbours), got {self.frames(split)}"
                )
            if self.sequences(split) > 9999:
                raise ValueError(f"synth {split}_sequences must be <= 9999, got {self.sequences(split)}")
            if self.frames(split) > 999_999:
                raise ValueError(f"synth {split}_frames must be <= 999999, got {self.frames(split)}")
        if self.total_frames == 0:
            raise ValueError("synth config generates no frames: every split has 0 sequences or 0 frames")
        for name, lo, hi in (
            ("oncoming_fraction", 0.0, 1.0),
            ("lead_car_probability", 0.0, 1.0),
            ("crossing_rate", 0.0, 20.0),
            ("curvature", 0.0, 3.0),
            ("speed", 0.1, 3.0),
            ("fx_norm", 0.05, 20.0),
            ("fy_norm", 0.05, 20.0),
            ("camera_height", 0.5, 5.0),
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not lo <= float(value) <= hi:
                raise ValueError(f"synth {name} must be a number in [{lo}, {hi}], got {value!r}")
        if not isinstance(self.ego_motion, str) or self.ego_motion not in EGO_MOTIONS:
            raise ValueError(f"synth ego_motion must be one of {', '.join(EGO_MOTIONS)}, got {self.ego_motion!r}")
        value = self.traffic
        if isinstance(value, bool) or not isinstance(value, int | float) or not 0.0 <= float(value) <= MAX_TRAFFIC:
            raise ValueError(
                f"synth traffic must be a number in [0, {MAX_TRAFFIC:g}] (1 = the standard benchmark, 0 = no "
                f"moving cars), got {value!r}"
            )
        limit = max_traffic(self.oncoming_fraction)
        if value > limit:
            raise ValueError(
                f"synth traffic {value:g} is too dense for oncoming_fraction {self.oncoming_fraction:g}: an oncoming "
                f"car would start every {oncoming_interval(self.oncoming_fraction) / value:.1f} frames, closer than "
                f"{MIN_ONCOMING_INTERVAL:g} frames, and the cars in the oncoming lane would overlap each other; "
                f"at most {limit:.2f} at this fraction"
            )


MAX_TRAFFIC = 10.0
# Frames between two oncoming cars (at ~2 m/frame closing speed, about 10 m apart) below which a traffic
# plan cannot keep the cars in the oncoming lane from running into each other.
MIN_ONCOMING_INTERVAL = 5.0
ONCOMING_DURATION = 18.0  # frames an oncoming car closing at ~2 m/frame spends 5-40 m ahead


def oncoming_interval(fraction: float) -> float:
    """Mean frames between two oncoming cars at traffic 1 for ``oncoming_fraction`` (inf when 0).

    The plan of :func:`dipe.synth.scene.build_scene`: a car every ``duration + gap`` frames, the gap
    drawn in ``[0.6, 1.4] * mean_gap``; when the fraction asks for no gap, ``duration * [0.5, 0.9]``.
    """
    if fraction <= 0:
        return float("inf")
    target = min(1.0, 1.12 * fraction)
    mean_gap = ONCOMING_DURATION * (1 - target) / target
    return ONCOMING_DURATION + mean_gap if mean_gap > 0 else ONCOMING_DURATION * 0.7


def max_traffic(oncoming_fraction: float) -> float:
    """The densest ``traffic`` whose oncoming cars still fit in their lane (``MAX_TRAFFIC`` at most)."""
    return min(MAX_TRAFFIC, oncoming_interval(oncoming_fraction) / MIN_ONCOMING_INTERVAL)


def parse_size(text: str) -> tuple[int, int]:
    """``"640x192"`` -> ``(640, 192)`` (width, height); errors name the text."""
    parts = text.lower().replace(" ", "").split("x")
    if len(parts) != 2 or not all(p.isdigit() for p in parts):
        raise ValueError(f"size must look like WIDTHxHEIGHT (e.g. 640x192), got {text!r}")
    return int(parts[0]), int(parts[1])
