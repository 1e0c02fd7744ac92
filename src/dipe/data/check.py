"""Can this footage teach depth? What can be measured about a dataset before training, per sequence.

``dipe check`` prints it and writes it to a file; ``dipe train`` runs it on folder and video data before
the first step and prints :meth:`DataCheck.summary_line`. The measurements are :mod:`dipe.data.measure`'s
(grey levels of a 160-pixel-wide greyscale copy); the rules that turn them into findings are here, each
finding naming what to fix:

- the camera does not move: more than ``90%`` of neighbouring frames change less than
  ``STATIC_MOTION`` (noise): an error, the footage cannot teach depth;
- many near-static frames (``> 30%`` below ``NEAR_STATIC_MOTION``): set ``data.options.min_motion``;
- duplicated frames, exposure jumps (``> EXPOSURE_JUMP`` grey levels of mean brightness);
- intrinsics unknown, or implying a horizontal field of view outside 30-150 degrees;
- fewer than 100 training samples, or none at all (an error).

Why this file is long: the findings' rules, the report they fill and the three sources that feed them
(videos decoded on the fly, folder and video datasets, any dataset's samples) are one contract, read
together when a threshold changes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dipe.data.check_geometry import GeometryCheck, geometry_check, geometry_findings, reduce_frame
from dipe.data.measure import (
    DUPLICATE_DIFF,
    EXPOSURE_JUMP,
    NEAR_STATIC_MOTION,
    STATIC_MOTION,
    FrameMeasures,
    measure_frames,
    sample_motion,
)
from dipe.two_view import scale_K_pixels

__all__ = [
    "DataCheck",
    "Finding",
    "SequenceCheck",
    "check_data",
    "check_dataset",
    "check_samples",
    "check_videos",
    "sequence_check",
]

FOV_RANGE = (30.0, 150.0)
STATIC_SHARE_ERROR = 0.9
NEAR_STATIC_SHARE_WARNING = 0.3
FEW_SAMPLES = 100


@dataclass
class Finding:
    level: str  # "warning" or "error"
    message: str


@dataclass
class SequenceCheck:
    """The measurements of one sequence and what they mean for training."""

    name: str
    source: str
    frames: int
    width: int
    height: int
    fps: float | None
    stride: int
    motion_median: float  # grey levels between neighbours
    static_share: float  # of neighbouring pairs: motion < STATIC_MOTION
    near_static_share: float  # motion < NEAR_STATIC_MOTION
    duplicates: int
    exposure_jumps: int
    max_exposure_change: float
    brightness: float  # mean grey level
    intrinsics: tuple[float, float, float, float] | None  # fx, fy, cx, cy in pixels of the frames
    intrinsics_source: str
    fov_deg: float | None
    samples: int  # training samples with every offset inside the sequence
    usable_samples: int  # of those, moving at least the threshold
    threshold: float  # min_motion, or STATIC_MOTION when none is set
    measures: FrameMeasures | None = None
    findings: list[Finding] = field(default_factory=list)
    geometry: GeometryCheck | None = None  # two-view geometry of neighbouring frames (dipe check)

    def to_dict(self) -> dict:
        skip = ("measures", "findings", "geometry")
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k not in skip}
        d["findings"] = [f.__dict__ for f in self.findings]
        if self.geometry is not None:
            d["geometry"] = self.geometry.to_dict()
        if self.measures is not None:
            d["measures"] = self.measures.to_dict()
        return d


@dataclass
class DataCheck:
    source: str
    sequences: list[SequenceCheck]
    min_motion: float | None = None

    @property
    def findings(self) -> list[Finding]:
        return [f for s in self.sequences for f in s.findings]

    @property
    def usable_samples(self) -> int:
        return sum(s.usable_samples for s in self.sequences)

    @property
    def verdict(self) -> str:
        """``"ok"``, ``"warnings"`` (trainable, but read them) or ``"unusable"`` (cannot teach depth)."""
        if self.usable_samples == 0 or all(any(f.level == "error" for f in s.findings) for s in self.sequences):
            return "unusable"
        return "warnings" if self.findings else "ok"

    @property
    def ok(self) -> bool:
        return self.verdict != "unusable"

    def verdict_text(self) -> str:
        if self.verdict == "ok":
            return "OK: the footage moves, and nothing was found that would stop it teaching depth."
        if self.verdict == "warnings":
            return "Trainable, with warnings: fix what they name for a better model."
        return "Unusable: this footage cannot teach depth as it is (the errors say why)."

    def summary_line(self) -> str:
        frames = sum(s.frames for s in self.sequences)
        static = sum(s.static_share * max(s.frames - 1, 0) for s in self.sequences)
        pairs = sum(max(s.frames - 1, 0) for s in self.sequences)
        worst = next((f.message for f in self.findings if f.level == "error"), None) or next(
            (f.message for f in self.findings), None
        )
        line = (
            f"data check: {self.verdict}; {len(self.sequences)} sequence(s), {frames} frames, "
            f"{100 * static / max(pairs, 1):.0f}% static, {self.usable_samples} usable samples"
        )
        return line + (f"; {worst}" if worst else "")

    def markdown(self) -> str:
        lines = [f"# dipe check: {self.source}", ""]
        header = (
            "| sequence | frames | size | fps | motion (median) | static | near-static | duplicates | "
            "exposure jumps | intrinsics | h. FOV | samples | usable |"
        )
        lines += [header, "|" + " --- |" * 13]
        for s in self.sequences:
            intr = (
                "unknown" if s.intrinsics is None
                else f"{s.intrinsics_source}: fx {s.intrinsics[0]:.1f}, fy {s.intrinsics[1]:.1f}"
            )
            lines.append(
                f"| {s.name} | {s.frames} (stride {s.stride}) | {s.width}x{s.height} | "
                f"{'-' if s.fps is None else f'{s.fps:.2f}'} | {s.motion_median:.2f} | {100 * s.static_share:.0f}% | "
                f"{100 * s.near_static_share:.0f}% | {s.duplicates} | {s.exposure_jumps} "
                f"(max {s.max_exposure_change:.1f}) | {intr} | "
                f"{'-' if s.fov_deg is None else f'{s.fov_deg:.1f} deg'} | {s.samples} | {s.usable_samples} |"
            )
        lines += [
            "",
            f"Motion: mean absolute grey-level change between neighbouring frames (160 px wide greyscale, each "
            f"frame's mean removed); static < {STATIC_MOTION}, near-static < {NEAR_STATIC_MOTION}; duplicates: "
            f"change < {DUPLICATE_DIFF}; exposure jump: mean brightness change > {EXPOSURE_JUMP} grey levels. "
            f"Usable samples move at least {self.threshold_text()}.",
            "",
        ]
        geo = [s for s in self.sequences if s.geometry is not None]
        if geo:
            lines += [
                "Two-view geometry of neighbouring frames (KLT tracks, five-point MAGSAC++; "
                "docs/method.md#pose-evaluation):",
                "",
                "| sequence | pairs | decided | camera still | rotation only | undecided | inlier share | "
                "rotation (deg/pair) | parallax (median px) | intrinsics |",
                "|" + " --- |" * 10,
            ]
            for s in geo:
                g = s.geometry
                lines.append(
                    f"| {s.name} | {g.pairs} | {g.decided} | {g.still} ({100 * g.still_share:.0f}%) | "
                    f"{g.rotation_only} | {g.undecided} | {g.inlier_share:.2f} | {g.rotation_deg:.2f} | "
                    f"{g.parallax_px:.2f} | {g.intrinsics} |"
                )
            lines.append("")
        for s in self.sequences:
            for f in s.findings:
                lines.append(f"- {f.level.upper()} ({s.name}): {f.message}")
        lines += ["", f"**Verdict: {self.verdict_text()}**", ""]
        return "\n".join(lines)

    def threshold_text(self) -> str:
        if self.min_motion is not None:
            return f"data.options.min_motion = {self.min_motion} grey levels"
        return f"{STATIC_MOTION} grey level (no data.options.min_motion set)"

    def to_dict(self) -> dict:
        return {
            "source": self.source,
            "verdict": self.verdict,
            "usable_samples": self.usable_samples,
            "min_motion": self.min_motion,
            "sequences": [s.to_dict() for s in self.sequences],
        }


def horizontal_fov(fx: float, width: int) -> float:
    """Degrees of horizontal view implied by ``fx`` pixels over ``width`` pixels."""
    return math.degrees(2.0 * math.atan(width / (2.0 * fx)))


def sequence_check(
    name: str,
    source: str,
    measures: FrameMeasures,
    width: int,
    height: int,
    offsets: Sequence[int],
    targets: np.ndarray,
    intrinsics: tuple[float, float, float, float] | None,
    intrinsics_source: str = "",
    fps: float | None = None,
    stride: int = 1,
    min_motion: float | None = None,
    geometry: GeometryCheck | None = None,
) -> SequenceCheck:
    """One sequence's :class:`SequenceCheck`; ``targets`` are the training samples' target frames
    (indices into ``measures``)."""
    n = len(measures)
    m = measures.motion
    threshold = STATIC_MOTION if min_motion is None else float(min_motion)
    moving = sample_motion(m, targets, tuple(offsets)) >= threshold if len(targets) else np.zeros(0, bool)
    fov = horizontal_fov(intrinsics[0], width) if intrinsics is not None else None
    check = SequenceCheck(
        name=name,
        source=source,
        frames=n,
        width=width,
        height=height,
        fps=fps,
        stride=stride,
        motion_median=float(np.median(m)) if m.size else 0.0,
        static_share=float(np.mean(m < STATIC_MOTION)) if m.size else 1.0,
        near_static_share=float(np.mean(m < NEAR_STATIC_MOTION)) if m.size else 1.0,
        duplicates=int(np.sum(measures.difference < DUPLICATE_DIFF)),
        exposure_jumps=int(np.sum(np.abs(measures.exposure) > EXPOSURE_JUMP)),
        max_exposure_change=float(np.max(np.abs(measures.exposure))) if measures.exposure.size else 0.0,
        brightness=float(np.mean(measures.brightness)) if n else 0.0,
        intrinsics=None if intrinsics is None else tuple(float(v) for v in intrinsics),
        intrinsics_source=intrinsics_source if intrinsics is not None else "unknown",
        fov_deg=fov,
        samples=int(len(targets)),
        usable_samples=int(np.sum(moving)),
        threshold=threshold,
        measures=measures,
        geometry=geometry,
    )
    check.findings = _findings(check, offsets, min_motion)
    return check


def _findings(s: SequenceCheck, offsets: Sequence[int], min_motion: float | None) -> list[Finding]:
    out: list[Finding] = []
    pairs = max(s.frames - 1, 0)
    span = max(offsets) - min(offsets) + 1
    if s.frames < span:
        need = f"the frame offsets {list(offsets)} need ({span})"
        out.append(Finding("error", f"{s.frames} frames are fewer than {need}"))
    if pairs and s.static_share > STATIC_SHARE_ERROR:
        out.append(Finding(
            "error",
            f"the camera does not move: {100 * s.static_share:.0f}% of neighbouring frames differ by less than "
            f"{STATIC_MOTION} grey level (noise only); depth from video needs a camera that translates "
            "through the scene (drive or walk; do not only pan or stand still)",
        ))
    elif pairs and s.near_static_share > NEAR_STATIC_SHARE_WARNING:
        out.append(Finding(
            "warning",
            f"{100 * s.near_static_share:.0f}% of frames hardly move (< {NEAR_STATIC_MOTION} grey levels): set "
            f"data.options.min_motion {NEAR_STATIC_MOTION} to drop them, as Monodepth2 dropped KITTI's static "
            "frames, or a larger data.options.stride for a wider baseline",
        ))
    if s.geometry is not None:
        out += [Finding(level, message) for level, message in geometry_findings(s.geometry, s.static_share)]
    if s.duplicates and s.static_share <= STATIC_SHARE_ERROR:
        out.append(Finding(
            "warning",
            f"{s.duplicates} duplicated frames (the same image twice: frame-rate conversion or a stalled "
            "camera): set data.options.min_motion or a data.options.stride that skips them",
        ))
    if s.exposure_jumps:
        out.append(Finding(
            "warning",
            f"{s.exposure_jumps} brightness jumps between neighbours (up to {s.max_exposure_change:.1f} grey levels "
            f"of mean brightness, > {EXPOSURE_JUMP}): the photometric loss assumes constant brightness; lock "
            "the camera's exposure and white balance when recording",
        ))
    if s.intrinsics is None:
        out.append(Finding(
            "warning",
            "intrinsics unknown: give a calib.txt, data.options.intrinsics [fx, fy, cx, cy] (pixels), or "
            "data.options.fov DEGREES (the horizontal field of view; a phone's main camera is about 65-75); "
            "dipe train refuses to guess",
        ))
    elif s.fov_deg is not None and not FOV_RANGE[0] <= s.fov_deg <= FOV_RANGE[1]:
        out.append(Finding(
            "warning",
            f"the intrinsics imply a horizontal field of view of {s.fov_deg:.1f} degrees (fx {s.intrinsics[0]:.1f} "
            f"pixels for {s.width} pixels), outside the plausible {FOV_RANGE[0]:.0f}-{FOV_RANGE[1]:.0f}: are they in "
            "pixels of these frames, not normalised or of another resolution?",
        ))
    elif s.intrinsics is not None:
        ratio = s.intrinsics[1] / s.intrinsics[0]
        if not 0.5 <= ratio <= 2.0:
            out.append(Finding("warning", f"fy/fx = {ratio:.2f}: pixels are rarely that far from square; check fy"))
    if s.frames >= span:
        if s.usable_samples == 0:
            why = "samples" if s.samples == 0 else f"of {s.samples} samples move at least {s.threshold} grey levels"
            out.append(Finding("error", f"no usable training samples ({why})"))
        elif s.usable_samples < FEW_SAMPLES:
            out.append(Finding(
                "warning",
                f"only {s.usable_samples} usable training samples: expect a model that memorises this clip; "
                "record more (thousands of frames)",
            ))
    return out


# --------------------------------------------------------------------------------------------------
# Sources
# --------------------------------------------------------------------------------------------------


def _pixels(K_norm, width: int, height: int) -> tuple[float, float, float, float]:
    """``K_norm`` (continuous pixels) -> integer-centre pixel ``(fx, fy, cx, cy)`` of the frames."""
    K = np.asarray(K_norm, dtype=np.float64)
    return (K[0, 0] * width, K[1, 1] * height, K[0, 2] * width - 0.5, K[1, 2] * height - 0.5)


def _train_targets(n: int, offsets: Sequence[int]) -> np.ndarray:
    return np.arange(-min(offsets), n - max(offsets), dtype=np.int64)


def check_dataset(
    dataset, min_motion: float | None = None, source: str | None = None, geometry: bool = False
) -> DataCheck:
    """Check a :class:`dipe.data.folder.FolderDataset` or :class:`dipe.data.video.VideoDataset` (one of
    its splits) from its sequences' measures; what ``dipe train`` calls before the first step (without
    ``geometry``, the two-view check of :mod:`dipe.data.check_geometry`, which ``dipe check`` adds)."""
    if min_motion is None:
        min_motion = getattr(dataset, "min_motion", None)
    offsets = dataset.offsets
    checks = []
    videos = getattr(dataset, "videos", None)
    for s, seq in enumerate(dataset.sequences):
        measures = dataset.sequence_measures(s)
        if videos is not None:
            v = videos[s]
            width, height, fps, stride, src = v.width, v.height, v.fps, v.stride, str(v.source)
        else:
            from dipe.data.folder import image_size

            (width, height), fps, stride, src = image_size(seq.frames[0]), None, 1, str(seq.folder)
        known = not getattr(dataset, "_unknown_intrinsics", False)
        intr = _pixels(seq.K_norm, width, height) if known else None
        how = "assumed from fov" if any("data.options.fov" in n for n in dataset.notes) else "given"
        geo = None
        if geometry:
            from dipe.two_view import read_grey

            K = None if intr is None else np.array([[intr[0], 0, intr[2]], [0, intr[1], intr[3]], [0, 0, 1.0]])
            geo = geometry_check((read_grey(p) for p in seq.frames), K, how)
        checks.append(sequence_check(
            seq.name, src, measures, width, height, offsets, _train_targets(len(measures), offsets),
            intr, how, fps=fps, stride=stride, min_motion=min_motion, geometry=geo,
        ))
    return DataCheck(source or str(dataset.root), checks, min_motion)


def check_videos(
    root: str | Path,
    offsets: Sequence[int] = (0, -1, 1),
    stride: int = 1,
    val_fraction: float = 0.1,
    intrinsics=None,
    calib=None,
    fov: float | None = None,
    min_motion: float | None = None,
    geometry: bool = True,
) -> DataCheck:
    """Check a video file or a folder of videos by decoding each once (nothing is cached or written);
    ``geometry`` adds the two-view check on reduced copies of the frames kept while decoding."""
    from dipe.data.folder import K_norm_from_pixels, fov_intrinsics, parse_intrinsics, read_calib_K
    from dipe.data.video import (
        VIDEO_EXTENSIONS,
        check_stride,
        check_val_fraction,
        iter_video_frames,
        probe_video,
        split_ranges,
    )
    from dipe.data.video import video_files as list_videos

    stride, val_fraction = check_stride(stride), check_val_fraction(val_fraction)
    root = Path(root)
    videos = list_videos(root)
    if not videos:
        if not root.exists():
            raise FileNotFoundError(f"video not found: {root}")
        if root.is_dir():
            raise FileNotFoundError(f"no video ({', '.join(VIDEO_EXTENSIONS)}) at {root}")
        raise ValueError(f"{root}: not a video file (extensions {', '.join(VIDEO_EXTENSIONS)})")
    if fov is not None:
        fov_intrinsics(fov, 2, 2)
    gap = max(abs(o) for o in offsets)
    checks = []
    for video in videos:
        info = probe_video(video)
        W, H = info.width, info.height
        intr, how = None, ""
        if intrinsics is not None:
            intr, how = parse_intrinsics(intrinsics), "data.options.intrinsics"
            if max(intr) <= 2.0:
                intr = _pixels(np.array([[intr[0], 0, intr[2]], [0, intr[1], intr[3]], [0, 0, 1]]), W, H)
        elif fov is not None:
            intr, how = fov_intrinsics(fov, W, H), "assumed from fov"
        else:
            for path in [Path(calib)] if calib is not None else [video.parent / "calib.txt"]:
                if path.is_file():
                    K = read_calib_K(path)
                    intr, how = (K[0, 0], K[1, 1], K[0, 2], K[1, 2]), path.name
                elif calib is not None:
                    raise FileNotFoundError(f"calibration file not found: {path}")
        if intr is not None:
            K_norm_from_pixels(*intr, W, H)  # the same validation as training
        kept: list[np.ndarray] = []

        def frames(video=video, kept=kept):
            for i, f in enumerate(iter_video_frames(video)):
                if i % stride == 0:
                    if geometry:
                        kept.append(reduce_frame(f)[0])
                    yield f

        measures = measure_frames(frames())
        geo = None
        if geometry:
            K = None
            if intr is not None:  # the kept copies are reduced already: K goes with them
                K = np.array([[intr[0], 0, intr[2]], [0, intr[1], intr[3]], [0, 0, 1.0]])
                K = scale_K_pixels(K, kept[0].shape[1] / W if kept else 1.0)
            geo = geometry_check(kept, K, how or "given")
        n = len(measures)
        train = split_ranges(n, val_fraction, gap)["train"]
        targets = _train_targets(len(train), offsets) + train.start
        checks.append(sequence_check(
            video.stem, str(video), measures, W, H, offsets, targets, intr, how,
            fps=info.fps, stride=stride, min_motion=min_motion, geometry=geo,
        ))
    return DataCheck(str(root), checks, min_motion)


def check_samples(dataset, max_samples: int = 400, source: str = "") -> DataCheck:
    """Check any dataset from its samples (KITTI, Cityscapes, synth): up to ``max_samples`` evenly spaced
    samples, each measured between its target and its nearest source frames, grouped by sequence."""
    from dipe.data.measure import small_grey

    n = len(dataset)
    idx = np.unique(np.linspace(0, n - 1, min(n, max_samples)).round().astype(int)) if n else []
    groups: dict[str, dict] = {}
    width = height = 0
    for i in idx:
        sample = dataset[int(i)]
        frames = (sample.frames.clamp(0, 1) * 255).round().byte().permute(0, 2, 3, 1).numpy()
        height, width = frames.shape[1:3]
        offsets = list(sample.offsets)
        t = offsets.index(0)
        near = sorted((o for o in offsets if o != 0), key=abs)[:2]
        g = small_grey(frames[t])
        seq = sample.name.rsplit("/", 1)[0] if "/" in sample.name else "all"
        d = groups.setdefault(seq, {"motion": [], "exposure": [], "difference": [], "brightness": [], "K": None})
        motions, exposures, diffs = [], [], []
        for o in near:
            h = small_grey(frames[offsets.index(o)])
            motions.append(float(np.mean(np.abs((g - g.mean()) - (h - h.mean())))))
            exposures.append(float(h.mean() - g.mean()))
            diffs.append(float(np.mean(np.abs(g - h))))
        d["motion"].append(min(motions))
        d["exposure"].append(max(exposures, key=abs))
        d["difference"].append(min(diffs))
        d["brightness"].append(float(g.mean()))
        d["K"] = sample.K_norm.numpy()
    checks = []
    for name, d in groups.items():
        measures = FrameMeasures(*(np.asarray(d[k], dtype=np.float64) for k in (
            "brightness", "motion", "exposure", "difference"
        )))
        # Each entry is one sample (its own target and sources): sample i's motion is motion[i].
        k = len(d["motion"])
        measures.brightness = np.append(measures.brightness, measures.brightness[-1:])
        check = sequence_check(
            name, source, measures, width, height, (0, 1), np.arange(k), _pixels(d["K"], width, height),
            "the dataset's calibration",
        )
        check.frames = k  # the samples measured (each a target with its own neighbours), not frames in a row
        check.findings = _findings(check, (0, 1), None)
        checks.append(check)
    return DataCheck(source or "dataset", checks)


def check_data(
    root: str | Path,
    dataset: str | None = None,
    offsets: Sequence[int] = (0, -1, 1),
    options: dict | None = None,
    split: str | None = None,
    height: int | None = None,
    width: int | None = None,
    geometry: bool = True,
) -> DataCheck:
    """``dipe check DATA``: a video, a folder of videos, a frame folder, or any registered dataset;
    ``geometry``: the two-view check of video and frame-folder footage (:mod:`dipe.data.check_geometry`)."""
    from dipe.data.registry import build_dataset, dataset_for_root

    options = dict(options or {})
    name = dataset_for_root(dataset or "folder", str(root))
    if name == "video":
        keys = ("stride", "val_fraction", "intrinsics", "calib", "fov", "min_motion")
        unknown = sorted(set(options) - set(keys) - {"cache"})
        if unknown:
            raise ValueError(f"data.options {unknown} are not options of video data (known: {', '.join(keys)})")
        return check_videos(root, offsets, **{k: v for k, v in options.items() if k in keys}, geometry=geometry)
    if name == "folder":
        from dipe.data.folder import FolderDataset, NoIntrinsicsError

        base = Path(root)
        if base.is_file():
            from dipe.data.video import VIDEO_EXTENSIONS

            raise ValueError(f"{base}: neither a frame folder nor a video file ({', '.join(VIDEO_EXTENSIONS)})")
        if not base.is_dir():
            raise FileNotFoundError(f"frame folder or video not found: {base}")
        if split is None and (base / "train").is_dir():
            split = "train"
        try:
            ds = FolderDataset(base, split, offsets=offsets, **options)
        except NoIntrinsicsError:
            ds = FolderDataset(base, split, offsets=offsets, intrinsics=(1.0, 1.0, 0.5, 0.5),
                               **{k: v for k, v in options.items() if k not in ("fov", "intrinsics", "calib")})
            ds._unknown_intrinsics = True
        return check_dataset(ds, source=str(root), geometry=geometry)
    ds = build_dataset(name, str(root), split or "train", tuple(offsets), height, width, options)
    if hasattr(ds, "sequence_measures"):
        return check_dataset(ds, source=str(root))
    return check_samples(ds, source=f"{name} at {root}")
