"""Depth evaluation runner: docs/method.md#depth-evaluation over any dataset that yields ``Sample.depth``.

Why this file is long: options, per-image scoring, per-class pooling, the report and the runner are one
protocol, and reading them together is how it is checked against the paper's.

Per image: the prediction (made at the network's size) is resized to the ground-truth size (in
disparity, bilinear, as the release does), valid pixels are ``min_depth < gt < max_depth`` inside the
crop, the prediction is multiplied by ``fixed_scale`` and then by ``median(gt)/median(pred)`` (unless
median scaling is off), clamped to ``[min_depth, max_depth]`` and scored. Image metrics are averaged
over images.

Any method's predictions can be scored instead of a network's: ``pred_disps`` ``[N, h, w]`` holds one
disparity map per sample (``depth = 1 / disparity``, at any size; Monodepth2's saved ``pred_disps``
format), and ``keep_disps=True`` returns ours in the same format (``DepthReport.pred_disps``), so that
scoring a saved set reproduces the direct evaluation exactly.

Per pixel class (motion labels of the synthetic benchmark, or the KITTI Eigen moving-object labels),
each image's error on that class's pixels is averaged over images weighted by its number of valid
pixels of that class, and the scale comes from the image's background (label 0) pixels, as the DiPE
authors did; it falls back to all valid pixels when an image has no background.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from dipe.atomic import make_folder
from dipe.data.sample import Sample
from dipe.evaluation.metrics import (
    DEPTH_METRICS,
    compute_scale,
    depth_metrics,
    eigen_crop_mask,
    garg_crop_mask,
)
from dipe.evaluation.report import atomic_write_text, markdown_table, write_csv, write_json

__all__ = [
    "KITTI_MOTION_CLASSES",
    "SYNTH_MOTION_CLASSES",
    "ClassResult",
    "DepthOptions",
    "DepthReport",
    "ImageResult",
    "PixelClass",
    "combine_classes",
    "evaluate_depth",
    "evaluate_image",
]

DepthPredictFn = Callable[[Tensor], Tensor]


@dataclass(frozen=True)
class PixelClass:
    """A named set of label values whose pixels are scored together."""

    name: str
    labels: tuple[int, ...]


SYNTH_MOTION_CLASSES = (
    PixelClass("static", (0,)),
    PixelClass("same_direction", (1,)),
    PixelClass("oncoming", (2,)),
)

# ../shared/data/kitti_eigen_motion_labels: 0 background, 1 similar direction, 2 dissimilar (oncoming),
# 3 slow-moving, 4 pedestrian, 5 cyclist.
KITTI_MOTION_CLASSES = (
    PixelClass("background", (0,)),
    PixelClass("objects", (1, 2, 3, 4, 5)),
    PixelClass("same_direction", (1,)),
    PixelClass("oncoming", (2,)),
    PixelClass("slow", (3,)),
    PixelClass("pedestrian", (4,)),
    PixelClass("cyclist", (5,)),
)


@dataclass
class DepthOptions:
    """The evaluation protocol; defaults: docs/method.md#depth-evaluation (Garg crop, 1e-3..80 m, median scaling)."""

    crop: str = "garg"  # "garg" | "eigen" | "none"
    min_depth: float = 1e-3
    max_depth: float = 80.0  # 50.0 for the "cap 50 m" variant
    median_scaling: bool = True
    fixed_scale: float = 1.0
    post_process: bool = False  # average with the prediction of the flipped image (in disparity)
    batch_size: int = 8
    ground_truth: str = ""  # where the ground truth came from and its pixel convention, for the report

    def __post_init__(self) -> None:
        if self.crop not in ("garg", "eigen", "none"):
            raise ValueError(f"crop must be 'garg', 'eigen' or 'none', got {self.crop!r}")
        if not (0 < self.min_depth < self.max_depth and np.isfinite(self.max_depth)):  # an inf cap caps nothing
            raise ValueError(
                f"need 0 < min_depth < max_depth < inf, got {self.min_depth}, {self.max_depth} "
                "(for no practical cap give a large number, e.g. 1000)"
            )
        if not (np.isfinite(self.fixed_scale) and self.fixed_scale > 0):
            raise ValueError(f"fixed_scale must be a positive number, got {self.fixed_scale}")
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {self.batch_size}")


@dataclass
class ClassResult:
    """Pixel-weighted metrics of one pixel class: ``pixels`` valid pixels over ``images`` images."""

    metrics: dict[str, float]
    pixels: int
    images: int


@dataclass
class ImageResult:
    name: str
    scale: float
    pixels: int
    metrics: dict[str, float]
    classes: dict[str, ClassResult] = field(default_factory=dict)


@dataclass
class DepthReport:
    metrics: dict[str, float]
    images: list[ImageResult]
    classes: dict[str, ClassResult]
    reference: dict[str, float] | None
    options: DepthOptions
    skipped: list[str]
    pred_disps: np.ndarray | None = None  # [N, h, w] float32 (depth = 1/disparity), with keep_disps=True

    @property
    def scale_median(self) -> float:
        return float(np.median([r.scale for r in self.images])) if self.images else float("nan")

    @property
    def scale_std(self) -> float:
        """Spread of the per-image scales relative to their median (as the release prints it)."""
        s = np.array([r.scale for r in self.images])
        return float(np.std(s / np.median(s))) if len(s) else float("nan")

    def to_dict(self) -> dict:
        out: dict = dict(self.metrics)
        for name, c in self.classes.items():
            out[name] = dict(c.metrics, pixels=c.pixels, images=c.images)
        if self.reference is not None:
            out["reference_row_mean"] = dict(self.reference)
        out["num_images"] = len(self.images)
        out["skipped_images"] = self.skipped
        out["scale_median"] = self.scale_median
        out["scale_std"] = self.scale_std
        out["options"] = asdict(self.options)
        return out

    def markdown(self) -> str:
        header = ["", *DEPTH_METRICS]
        rows = [["all", *[self.metrics[k] for k in DEPTH_METRICS]]]
        rows += [
            [f"{n} ({c.pixels} px)", *[c.metrics[k] for k in DEPTH_METRICS]] for n, c in self.classes.items()
        ]
        if self.reference is not None:
            rows.append(
                ["reference: mean training depth per row", *[self.reference[k] for k in DEPTH_METRICS]]
            )
        o = self.options
        scaling = "median scaling" if o.median_scaling else "no median scaling"
        text = (
            f"Depth evaluation on {len(self.images)} images: {o.crop} crop, "
            f"{o.min_depth:g}..{o.max_depth:g} m, {scaling}"
            f"{f', fixed scale {o.fixed_scale:g}' if o.fixed_scale != 1 else ''}"
            f"{', flip post-processing' if o.post_process else ''}.\n\n"
        )
        if o.ground_truth:
            text += f"Ground truth: {o.ground_truth}.\n\n"
        return text + markdown_table(header, rows)

    def write(self, out_dir: str | Path) -> None:
        """``metrics.json``, ``metrics.md`` and ``per_image.csv`` (each written atomically)."""
        out = Path(out_dir)
        make_folder(out)
        write_json(out / "metrics.json", self.to_dict())
        atomic_write_text(out / "metrics.md", self.markdown())
        write_csv(
            out / "per_image.csv",
            ["name", "scale", "pixels", *DEPTH_METRICS],
            [
                [r.name, f"{r.scale:.6g}", r.pixels, *[f"{r.metrics[k]:.6g}" for k in DEPTH_METRICS]]
                for r in self.images
            ],
        )


def _valid_mask(gt: np.ndarray, options: DepthOptions) -> np.ndarray:
    mask = (gt > options.min_depth) & (gt < options.max_depth)
    H, W = gt.shape
    if options.crop == "garg":
        mask &= garg_crop_mask(H, W)
    elif options.crop == "eigen":
        mask &= eigen_crop_mask(H, W)
    return mask


def evaluate_image(
    gt: np.ndarray,
    pred: np.ndarray,
    options: DepthOptions,
    labels: np.ndarray | None = None,
    classes: Sequence[PixelClass] = (),
    name: str = "",
) -> ImageResult | None:
    """Score one image: ``gt``, ``pred`` ``[H, W]`` depth at the ground-truth size; ``labels`` ``[H, W]``.

    Returns None when the image has no valid ground-truth pixel.
    """
    if gt.shape != pred.shape:
        raise ValueError(f"{name}: prediction {pred.shape} and ground truth {gt.shape} differ in size")
    if labels is not None and labels.shape != gt.shape:
        raise ValueError(f"{name}: labels {labels.shape} and ground truth {gt.shape} differ in size")
    if not np.all(np.isfinite(pred)):
        raise ValueError(f"{name}: prediction contains NaN or inf")
    mask = _valid_mask(gt, options)
    if not mask.any():
        return None
    pred = pred * options.fixed_scale
    scale = compute_scale(gt[mask], pred[mask]) if options.median_scaling else 1.0
    scaled = np.clip(pred * scale, options.min_depth, options.max_depth)
    result = ImageResult(name, scale, int(mask.sum()), depth_metrics(gt[mask], scaled[mask]))
    if labels is not None and classes:
        background = mask & (labels == 0)
        class_scale = scale
        if options.median_scaling and background.any():
            class_scale = compute_scale(gt[background], pred[background])
        class_pred = np.clip(pred * class_scale, options.min_depth, options.max_depth)
        for c in classes:
            m = mask & np.isin(labels, c.labels)
            n = int(m.sum())
            result.classes[c.name] = ClassResult(depth_metrics(gt[m], class_pred[m]), n, int(n > 0))
    return result


def combine_classes(images: list[ImageResult], classes: Sequence[PixelClass]) -> dict[str, ClassResult]:
    """Per-class metrics over many images: each image's class metrics weighted by its pixels of that class
    (an image without the class does not count; NaN when no image has it)."""
    out = {}
    for c in classes:
        rows = [r.classes[c.name] for r in images if c.name in r.classes and r.classes[c.name].pixels > 0]
        pixels = sum(r.pixels for r in rows)
        if pixels == 0:
            metrics = dict.fromkeys(DEPTH_METRICS, float("nan"))
        else:
            w = np.array([r.pixels for r in rows], dtype=np.float64)
            metrics = {
                k: float(np.sum(w * np.array([r.metrics[k] for r in rows])) / w.sum()) for k in DEPTH_METRICS
            }
        out[c.name] = ClassResult(metrics, pixels, len(rows))
    return out


def _mean_metrics(images: list[ImageResult]) -> dict[str, float]:
    if not images:
        return dict.fromkeys(DEPTH_METRICS, float("nan"))
    return {k: float(np.mean([r.metrics[k] for r in images])) for k in DEPTH_METRICS}


def _predict(predict_fn: DepthPredictFn, images: Tensor, post_process: bool) -> Tensor:
    """``[B, 3, H, W]`` -> disparity ``[B, 1, H, W]`` (1/depth), optionally averaged with the flipped pass."""
    with torch.no_grad():
        depth = predict_fn(images)
        if depth.ndim != 4 or depth.shape[0] != images.shape[0] or depth.shape[1] != 1:
            raise ValueError(f"predict_fn must return depth [B, 1, H, W], got {tuple(depth.shape)}")
        disp = 1.0 / depth.float().clamp_min(1e-6)
        if post_process:
            flipped = 1.0 / predict_fn(images.flip(-1)).float().clamp_min(1e-6)
            disp = 0.5 * (disp + flipped.flip(-1))
    return disp


def _to_gt_size(disp: Tensor, height: int, width: int) -> np.ndarray:
    """Disparity ``[1, h, w]`` -> depth ``[H, W]`` at the ground-truth size."""
    if tuple(disp.shape[-2:]) != (height, width):
        disp = F.interpolate(disp[None], size=(height, width), mode="bilinear", align_corners=False)[0]
    return (1.0 / disp[0].clamp_min(1e-6)).cpu().numpy().astype(np.float64)


def evaluate_depth(
    predict_fn: DepthPredictFn | None,
    samples: Iterable[Sample],
    options: DepthOptions | None = None,
    classes: Sequence[PixelClass] | None = None,
    labels_fn: Callable[[int], np.ndarray] | None = None,
    reference_prior: np.ndarray | None = None,
    out_dir: str | Path | None = None,
    pred_disps: np.ndarray | None = None,
    keep_disps: bool = False,
) -> DepthReport:
    """Evaluate ``predict_fn`` (``images [B, 3, H, W]`` in [0, 1] -> depth ``[B, 1, H, W]``) on samples.

    Each sample's target frame is fed at the size the dataset produced (the network's); its ``depth``
    is the ground truth. Pixel classes come from ``labels_fn(index)`` when given, else from
    ``Sample.motion`` (``classes`` defaults to the synthetic benchmark's when a sample has motion).
    ``reference_prior`` ``[H]`` adds the row-mean reference predictor. Writes the report to ``out_dir``.

    ``pred_disps`` ``[N, h, w]`` (one per sample, ``depth = 1/disparity``) replaces ``predict_fn``
    (which may then be None); ``keep_disps`` returns the disparities scored in ``report.pred_disps``.
    """
    options = options or DepthOptions()
    if pred_disps is not None:
        pred_disps = _check_pred_disps(pred_disps, samples, options)
    elif predict_fn is None:
        raise ValueError("evaluate_depth needs predict_fn or pred_disps")
    kept: list[np.ndarray] = []
    images: list[ImageResult] = []
    reference: list[ImageResult] = []
    skipped: list[str] = []
    pending: list[tuple[int, Sample]] = []

    def flush() -> None:
        if not pending:
            return
        if pred_disps is not None:
            if pending[-1][0] >= len(pred_disps):
                raise ValueError(
                    f"predicted disparities: expected one map per image, got {len(pred_disps)} for a split "
                    f"of more than {len(pred_disps)} images"
                )
            disp = [torch.from_numpy(np.array(pred_disps[index], dtype=np.float32))[None] for index, _ in pending]
        else:
            disp = _predict(predict_fn, torch.stack([s.target for _, s in pending]), options.post_process)
        for (index, s), d in zip(pending, disp, strict=True):
            if keep_disps:
                kept.append(d[0].cpu().numpy().astype(np.float32))
            gt = s.depth.squeeze(0).cpu().numpy().astype(np.float64)
            pred = _to_gt_size(d, *gt.shape)
            labels = labels_fn(index) if labels_fn is not None else None
            if labels is None and s.motion is not None:
                labels = s.motion.squeeze(0).cpu().numpy()
            cls = classes if classes is not None else (SYNTH_MOTION_CLASSES if labels is not None else ())
            name = s.name or str(index)
            r = evaluate_image(gt, pred, options, labels, cls, name)
            if r is None:
                skipped.append(name)
                continue
            images.append(r)
            if reference_prior is not None:
                prior = np.asarray(reference_prior, dtype=np.float64)
                H, W = gt.shape
                rows = np.interp((np.arange(H) + 0.5) * len(prior) / H - 0.5, np.arange(len(prior)), prior)
                ref = evaluate_image(gt, np.repeat(rows[:, None], W, axis=1), options, name=name)
                if ref is not None:
                    reference.append(ref)
        pending.clear()

    n_seen = 0
    for index, s in enumerate(samples):
        n_seen = index + 1
        if s.depth is None:
            raise ValueError(f"sample {s.name or index} has no ground-truth depth to evaluate against")
        if pending and (len(pending) >= options.batch_size or pending[0][1].target.shape != s.target.shape):
            flush()
        pending.append((index, s))
    flush()
    if pred_disps is not None and n_seen != len(pred_disps):
        raise ValueError(f"predicted disparities: expected {n_seen} maps (one per image), got {len(pred_disps)}")
    if not images:
        raise ValueError(f"no image had valid ground truth ({len(skipped)} skipped)")
    used_classes = classes if classes is not None else (SYNTH_MOTION_CLASSES if images[0].classes else ())
    report = DepthReport(
        metrics=_mean_metrics(images),
        images=images,
        classes=combine_classes(images, used_classes),
        reference=_mean_metrics(reference) if reference_prior is not None else None,
        options=options,
        skipped=skipped,
    )
    if keep_disps:
        if len({k.shape for k in kept}) > 1:
            raise ValueError(f"predictions differ in size ({sorted({k.shape for k in kept})}): cannot stack them")
        report.pred_disps = np.stack(kept)
    if out_dir is not None:
        report.write(out_dir)
    return report


def _check_pred_disps(pred_disps: np.ndarray, samples: Iterable[Sample], options: DepthOptions) -> np.ndarray:
    """Saved disparities must be ``[N, h, w]`` with one map per sample; errors say expected vs got."""
    if options.post_process:
        raise ValueError("post-processing needs the network; saved predictions are scored as they are")
    if not isinstance(pred_disps, np.ndarray) or pred_disps.ndim != 3:
        shape = getattr(pred_disps, "shape", type(pred_disps).__name__)
        raise ValueError(f"predicted disparities: expected an array [N, H, W], got shape {shape}")
    if not np.issubdtype(pred_disps.dtype, np.floating):
        raise ValueError(f"predicted disparities: expected float values, got dtype {pred_disps.dtype}")
    for i in range(len(pred_disps)):  # map by map (a memory-mapped file stays on disk), before any ground truth
        if not np.all(np.isfinite(pred_disps[i])):
            raise ValueError(f"predicted disparities: map {i} contains NaN or inf")
        if not np.any(pred_disps[i] > 0):  # every pixel "far": an unfilled array, not a prediction
            raise ValueError(f"predicted disparities: map {i} is all zero (no depth anywhere)")
        negative = int(np.count_nonzero(pred_disps[i] < 0))
        if negative:  # depth = 1/disparity: a negative one is no depth (zero stays "far", clamped to max_depth)
            raise ValueError(
                f"predicted disparities: map {i} has {negative} negative values (depth = 1/disparity needs "
                f"disparities >= 0; is this a depth or log-depth map?)"
            )
    try:
        count = len(samples)  # type: ignore[arg-type]
    except TypeError:
        count = None
    if count is not None and count != len(pred_disps):
        raise ValueError(
            f"predicted disparities: expected {count} maps (one per image of the split), got {len(pred_disps)}"
        )
    return pred_disps
