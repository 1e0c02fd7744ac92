"""``dipe fit CLIP``: one clip in, a fitted model, its evaluation and predictions out, with one HTML report.

The steps, each a library call: the data check (stops here, before any training, when the footage cannot
teach depth; :func:`dipe.apps.check.run_check`); training on the clip (:func:`dipe.training.run.train`,
the last ``data.options.val_fraction`` of the clip held out), by default with classical two-view geometry
as the pose network's prior and teacher (``objective.pose_prior``, ``objective.pose_teacher_weight``) and its
triangulated tracks as a scale-free target for depth (``objective.sparse_depth_weight``);
with ground-truth poses, the pose evaluation beside zero motion, constant velocity and two-view geometry
over the whole clip, its training part and its held-out tail, and the depth on the held-out tail against
points triangulated with those poses (:mod:`dipe.evaluation.triangulated_depth`) beside the row prior of
the training frames' points and one depth for every pixel; predictions (depth video, trajectory beside
the two-view one, a point cloud of the middle frame); ``OUT/report.html``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["FitOptions", "FitResult", "fit_config", "run_fit", "split_pose_table"]

Printer = Callable[[str], None]


@dataclass
class FitOptions:
    """What ``dipe fit`` was asked for (the config keys it sets are in :func:`fit_config`)."""

    clip: Path
    out: Path
    poses: Path | None = None
    steps: int = 300
    minutes: float | None = None
    seed: int = 0
    teacher: float = 1.0  # objective.pose_teacher_weight; 0 = the photometric objective alone
    prior: bool = True  # objective.pose_prior two_view: rotation and direction from two-view geometry
    sparse_depth: float = 0.5  # objective.sparse_depth_weight: depth at the triangulated two-view tracks
    init: str | None = None  # model.init_from: a checkpoint, model folder or published name
    height: int = 96
    width: int = 320
    batch_size: int = 4
    overrides: dict[str, Any] = field(default_factory=dict)


@dataclass
class FitResult:
    ok: bool
    reason: str = ""
    checkpoint: Path | None = None
    report: Path | None = None
    pose: dict[str, Any] | None = None
    depth: dict[str, Any] | None = None  # held-out depth (dipe.evaluation.triangulated_depth.HeldOutDepth)
    train_wall_s: float = 0.0
    steps: int = 0


def fit_config(options: FitOptions):
    """The run config of a fit: the synthetic recipe's objective and schedule on the clip; ``overrides`` win."""
    from dipe.config import load_config

    o = {
        "data.root": str(options.clip),
        # A clip is a video (or a folder holding one): said outright, so that a folder without one or a file of
        # another kind gets the video reader's error, not the synthetic dataset's "dataset.json not found".
        "data.dataset": "video",
        "data.height": options.height,
        "data.width": options.width,
        "data.batch_size": options.batch_size,
        "data.num_workers": 0,
        "trainer.max_steps": options.steps,
        "trainer.max_epochs": 100000,
        "trainer.seed": options.seed,
        "trainer.checkpoint_every_n_steps": 0,
        "log.images_every_n_steps": 0,
        "optim.milestones": [10**9],
        "objective.pose_teacher_weight": float(options.teacher),
        "objective.pose_prior": "two_view" if options.prior else "none",
        # With the prior, each step's length at inference is the depth's at the pair's tracks: on KITTI 07 it
        # halves the snippet error of the network's own lengths (docs/results.md#does-dipe-learn-ego-motion).
        "model.pose_length": "depth" if options.prior else "network",
        "objective.sparse_depth_weight": float(options.sparse_depth),
        "out": str(options.out / "train"),
    }
    if options.prior:
        # With the prior the pose network gives only each step's length. The step-length term trains it against
        # the depth at the pair's tracks, at ten times the paper's translation factor: the recipe every fit
        # figure in docs/results.md was measured with (there: better depth and held-out tail on three seeds).
        o["objective.pose_length_weight"] = 1.0
        o["model.pose_translation_scale"] = 0.1
    if options.minutes is not None:
        total = int(round(options.minutes * 60))
        o["trainer.max_time"] = f"00:{total // 3600:02d}:{total % 3600 // 60:02d}:{total % 60:02d}"
    if options.init:
        o["model.init_from"] = options.init
    o.update(options.overrides)
    return load_config("synth_demo", o)


def _ranges(n: int, val_fraction: float, gap: int) -> dict[str, range]:
    from dipe.data.video import split_ranges

    r = split_ranges(n, val_fraction, gap)
    return {"all frames": r["all"], "training frames": r["train"], "held-out tail": r["val"]}


def split_pose_table(report, gt: np.ndarray, pairs, ranges: dict[str, range], L: int = 5) -> list[dict]:
    """Snippet ATE of the network and the three references over each frame range (snippets inside it)."""
    from dipe.evaluation.pose import reference_snippet_ates
    from dipe.evaluation.two_view_reference import TWO_VIEW, two_view_snippet_ates

    rows = []
    for name, r in ranges.items():
        if len(r) < L:
            continue
        ks = list(range(r.start, r.stop - L + 1))
        refs = reference_snippet_ates(gt[r.start : r.stop], L)
        row = {
            "frames": f"{name} ({r.start}-{r.stop - 1}, {len(ks)} snippets)",
            "network": (float(np.mean(report.ates[ks])), float(np.std(report.ates[ks]))),
            "zero motion": refs["zero motion"],
            "constant velocity": refs["constant velocity"],
        }
        if pairs is not None:
            tv = two_view_snippet_ates(gt[r.start : r.stop], pairs[r.start : r.stop - 1], L)
            row[TWO_VIEW] = (tv.mean, tv.std)
        rows.append(row)
    return rows


def _whole_clip(options: FitOptions, config):
    """The clip's every frame at the network size (its cached frames stay at their own size), read once
    for both the pose evaluation and the predictions."""
    from dipe.data.video import VideoDataset

    opts = {k: v for k, v in config.data.options.items() if k in ("stride", "cache", "intrinsics", "calib", "fov")}
    return VideoDataset(options.clip, "all", offsets=(0,), height=config.data.height, width=config.data.width, **opts)


def _check_pose_count(options: FitOptions, config, poses: np.ndarray) -> None:
    """Too few poses for the clip is an error before training, not after it: the check has decoded the
    clip, so its frame count is the cache's manifest. The poses are the first video's, as the evaluation's."""
    from dipe.data.calib import poses_of_frames
    from dipe.data.video import decode_video, video_files

    first = video_files(options.clip)[0]  # the check has found at least one
    decoded = decode_video(first, config.data.options.get("cache"), config.data.options.get("stride", 1))
    poses_of_frames(poses, decoded.indices, options.poses, "the clip")


def _evaluate_pose(checkpoint: Path, poses: np.ndarray, config, ds, out: Path, printer: Printer):
    from dipe.data.folder import image_size
    from dipe.data.frames import TargetFrames
    from dipe.evaluation.pose import depth_of_frames, evaluate_pose
    from dipe.evaluation.two_view_reference import K_pixels_from_norm, two_view_pairs
    from dipe.inference import DepthEstimator, PoseEstimator, lengths_from_depth, needs_two_view

    seq, decoded = ds.sequences[0], ds.videos[0]
    gt = poses[decoded.indices]
    printer("fit: two-view geometry of the clip (the classical reference)")
    pairs = two_view_pairs(seq.frames, K_pixels_from_norm(seq.K_norm, *image_size(seq.frames[0])), printer=printer)
    est = PoseEstimator.from_checkpoint(checkpoint)
    frames = TargetFrames(ds)
    depth_fn = None
    if lengths_from_depth(est):
        depth_fn = depth_of_frames(DepthEstimator.from_checkpoint(checkpoint), frames)
    report = evaluate_pose(
        est.predict, frames, gt, mode=est.pose_mode,
        num_frames=est.num_frames if est.pose_mode == "all" else 2, out_dir=out, two_view=pairs,
        pose_prior=pairs if needs_two_view(est) else None, prior=est.pose_prior, depth_fn=depth_fn,
    )
    gap = max(abs(o) for o in config.data.offsets)
    ranges = _ranges(len(gt), float(config.data.options.get("val_fraction", 0.1)), gap)
    return report, split_pose_table(report, gt, pairs, ranges), gt, ranges


def _held_out_depth(checkpoint: Path, seq, gt: np.ndarray, ranges: dict[str, range], printer: Printer):
    """The fitted depth on the held-out tail at points triangulated with the ground-truth poses, or None
    (with a line saying why) when the tail is too short or OpenCV is missing."""
    import torch
    from PIL import Image

    from dipe.data.folder import image_size
    from dipe.evaluation.triangulated_depth import held_out_depth
    from dipe.evaluation.two_view_reference import K_pixels_from_norm
    from dipe.inference import DepthEstimator
    from dipe.two_view import TwoViewUnavailable

    est = DepthEstimator.from_checkpoint(checkpoint)

    def depth_map(t: int) -> np.ndarray:
        with Image.open(seq.frames[t]) as im:
            rgb = np.asarray(im.convert("RGB"), np.float32) / 255.0
        return est.predict_batch(torch.from_numpy(rgb).permute(2, 0, 1)[None])[0, 0].cpu().numpy()

    printer("fit: depth on the held-out tail against points triangulated with the ground-truth poses")
    K = K_pixels_from_norm(seq.K_norm, *image_size(seq.frames[0]))
    try:
        held = held_out_depth({"fitted depth network": depth_map}, seq.frames, K, gt,
                              ranges["held-out tail"], ranges["training frames"])
    except (ValueError, TwoViewUnavailable) as exc:
        printer(f"fit: held-out depth skipped: {exc}")
        return None
    return asdict(held)


def _predict(checkpoint: Path, options: FitOptions, ds, out: Path) -> Any:
    from dipe.apps.predict import predict_inputs
    from dipe.inference import DepthEstimator, PoseEstimator

    K_norm = ds.sequences[0].K_norm.numpy()
    depth, pose = DepthEstimator.from_checkpoint(checkpoint), PoseEstimator.from_checkpoint(checkpoint)
    report = predict_inputs(depth, [options.clip], out, K_norm=K_norm, pose_model=pose, progress=False)
    middle = ds.sequences[0].frames[len(ds.sequences[0].frames) // 2]
    predict_inputs(depth, [middle], out / "pointcloud", K_norm=K_norm, pointcloud=True, progress=False)
    return report


def _cell(v) -> str:
    return "n/a" if v is None or v[0] != v[0] else f"{v[0]:.4f} ± {v[1]:.4f}"


def _write_report(options: FitOptions, check, result: FitResult, rows, predict, out: Path) -> Path:
    import shutil

    from dipe.evaluation.two_view_reference import POSE_REFERENCES
    from dipe.report import Figure, Report, Section, Table, write_report

    sections = [Section("Data check", [check.summary_line()])]
    lead = f"{options.clip}: {result.steps} steps in {result.train_wall_s / 60:.1f} min"
    if rows:
        names = ["network", *POSE_REFERENCES]
        table = Table(
            ["frames", "fitted pose network", *POSE_REFERENCES],
            [[r["frames"], *[_cell(r.get(n)) for n in names]] for r in rows],
            caption="5-frame snippet ATE (m), one scale fitted per snippet, mean ± sd over the snippets.",
        )
        blocks: list[Any] = [table]
        if (out / "pose" / "trajectory.png").is_file():
            blocks.append(Figure("pose/trajectory.png", "Ground truth and the fitted network's path, Sim(3)-aligned."))
        sections.append(Section("Ego-motion against the ground truth", blocks))
    if result.depth:
        d = result.depth
        sections.append(Section("Depth on the held-out frames", [Table(
            ["predictor", "AbsRel", "RMSE log", "delta < 1.25"],
            [[n, f"{r['abs_rel']:.3f}", f"{r['rmse_log']:.3f}", f"{r['a1']:.3f}"] for n, r in d["results"].items()],
            caption=f"Frames {d['frames'][0]}-{d['frames'][-1]}, {d['points']} points triangulated with the "
            "ground-truth poses; each prediction median-scaled per frame.",
        )]))
    if predict is not None and predict.videos:
        v = predict.videos[0]
        blocks = []
        if v.trajectory_png is not None and v.trajectory_png.is_file():
            shutil.copy(v.trajectory_png, out / "trajectory_two_view.png")
            blocks.append(Figure("trajectory_two_view.png", "The network's path beside two-view geometry's."))
        if v.side_by_side is not None:
            blocks.append(f"Depth video: predict/{v.side_by_side.name}; point cloud: predict/pointcloud/.")
        sections.append(Section("Predictions", blocks))
    report = Report(f"dipe fit: {Path(options.clip).name}", lead, sections)
    return write_report(report, out)[1]


def run_fit(options: FitOptions, printer: Printer = print) -> FitResult:
    """Check, fit, evaluate, predict and report (see the module docstring)."""
    from dipe.apps.check import run_check
    from dipe.data.calib import read_poses
    from dipe.training.init_from import check_init_checkpoint
    from dipe.training.run import train

    out = Path(options.out)
    poses = read_poses(options.poses) if options.poses is not None else None  # a bad file fails before decoding
    config = fit_config(options)  # a bad option fails here, before the check's decoding
    if config.model.init_from:  # so does a bad or mismatched start (training reads it again, cheaply)
        check_init_checkpoint(config)
    printer(f"fit: checking {options.clip}")
    check, _ = run_check(options.clip, out / "check", config.data.dataset, tuple(config.data.offsets),
                         config.data.options)
    printer(check.summary_line())
    if not check.ok:
        reason = next((f.message for f in check.findings if f.level == "error"), check.verdict_text())
        return FitResult(False, reason)
    if poses is not None:
        _check_pose_count(options, config, poses)
    t0 = time.perf_counter()
    trained = train(config, printer=printer)
    result = FitResult(True, checkpoint=trained.last_checkpoint, train_wall_s=time.perf_counter() - t0,
                       steps=trained.global_step)
    rows: list[dict] = []
    clip = _whole_clip(options, config)
    if options.poses is not None:
        report, rows, gt, ranges = _evaluate_pose(trained.last_checkpoint, poses, config, clip, out / "pose", printer)
        result.pose = {"rows": rows, "two_view": report.two_view}
        for r in rows:
            printer("fit: " + r["frames"] + ": " + ", ".join(f"{k} {_cell(v)}" for k, v in r.items() if k != "frames"))
        result.depth = _held_out_depth(trained.last_checkpoint, clip.sequences[0], gt, ranges, printer)
        for name, r in (result.depth or {}).get("results", {}).items():
            printer(f"fit: held-out depth, {name}: AbsRel {r['abs_rel']:.3f}")
    printer("fit: predictions (depth video, trajectory, point cloud)")
    predict = _predict(trained.last_checkpoint, options, clip, out / "predict")
    result.report = _write_report(options, check, result, rows, predict, out)
    from dipe.atomic import atomic_write_text

    summary = {"clip": str(options.clip), "steps": result.steps, "train_wall_s": result.train_wall_s,
               "teacher": options.teacher, "prior": options.prior,
               "sparse_depth": options.sparse_depth, "seed": options.seed, "init": options.init,
               "pose": rows, "depth_held_out": result.depth}
    atomic_write_text(out / "fit.json", json.dumps(summary, indent=1, default=list) + "\n")
    printer(f"fit: wrote {result.report}")
    return result
