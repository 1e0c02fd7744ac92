"""The evaluation stage: one trained run on the benchmark's test split (depth overall and per motion
class, the row-prior reference scored the same way, pose per test sequence, the picture grid)."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dipe.evaluation.depth import SYNTH_MOTION_CLASSES, DepthReport

__all__ = ["RunEvaluation", "evaluate_run"]

Printer = Callable[[str], None]
ROW_PRIOR_EVERY = 4  # the reference's training depth: every 4th frame is plenty for a per-row mean
SNIPPET = 5  # the paper's ATE snippets


@dataclass
class RunEvaluation:
    """What the evaluation of one checkpoint found (everything the report and the ablation table use).

    ``depth`` is the runner's report; ``reference`` the row-prior reference predictor scored the same
    way (overall and per class); ``pose`` one summary per test sequence; ``grid`` the picture rows.
    """

    depth: DepthReport
    reference: dict[str, dict[str, float]]
    pose: list[dict[str, Any]]
    grid: list[Any]
    eval_dir: Path
    wall_s: float

    @property
    def abs_rel_per_image(self) -> dict[str, float]:
        return {r.name: r.metrics["abs_rel"] for r in self.depth.images}

    def pose_references(self) -> dict[str, float]:
        """Each pose reference's snippet ATE, averaged over the test sequences like the network's."""
        names = {n for p in self.pose for n in (p.get("references") or {})}
        out = {}
        for name in sorted(names):
            values = [p["references"][name][0] for p in self.pose if name in (p.get("references") or {})]
            out[name] = float(np.nanmean(values)) if values and not np.all(np.isnan(values)) else float("nan")
        return out

    def summary(self) -> dict[str, Any]:
        d = self.depth
        classes = {n: dict(c.metrics, pixels=c.pixels, images=c.images) for n, c in d.classes.items()}
        ates = [p["ate_mean"] for p in self.pose]
        return {
            "depth": {"all": dict(d.metrics), **classes, "num_images": len(d.images)},
            "reference_row_prior": self.reference,
            "pose": {
                "sequences": self.pose,
                "ate_mean": float(np.mean(ates)) if ates else float("nan"),
                "trajectory_ate_mean": float(np.mean([p["trajectory_ate"] for p in self.pose]))
                if self.pose
                else float("nan"),
                "references": self.pose_references(),
            },
            "eval_wall_s": self.wall_s,
        }


def _progress(iterable, total: int, desc: str, enabled: bool):
    """A tqdm bar over ``iterable`` on a terminal (``disable=None``); elsewhere the bare iterable."""
    if not enabled:
        return iterable
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, unit="img", dynamic_ncols=True, file=sys.stderr, disable=None)


_TWO_VIEW_CACHE: dict[tuple[str, int], Any] = {}


def _two_view(seq: Any, width: int, height: int, printer: Printer):
    """The two-view reference's pairs of a test sequence at the benchmark's native size, computed once
    per process (an ablation evaluates many runs on the same frames)."""
    from dipe.evaluation.two_view_reference import K_pixels_from_norm, two_view_pairs

    key = (str(seq.path), int(seq.n_frames))
    if key not in _TWO_VIEW_CACHE:
        images = [seq.path / "image" / f"{i:06d}.png" for i in range(seq.n_frames)]
        _TWO_VIEW_CACHE[key] = two_view_pairs(images, K_pixels_from_norm(seq.K_norm, width, height), printer=printer)
    return _TWO_VIEW_CACHE[key]


def evaluate_run(
    checkpoint: Path,
    data_root: Path,
    eval_dir: Path,
    device: str = "cpu",
    max_images: int = 0,
    grid_rows: int = 4,
    progress: bool = True,
    printer: Printer = print,
    overrides: dict[str, Any] | None = None,
) -> RunEvaluation:
    """Depth (overall, per motion class, with the row-prior reference) and pose (per test sequence)
    of ``checkpoint`` on the benchmark's test split; writes the runners' reports under ``eval_dir``.
    ``overrides``: :data:`dipe.inference.checkpoint.INFERENCE_OVERRIDES` keys, e.g. ``model.pose_length``."""
    from dipe.apps.pipeline.grid import grid_rows as make_grid
    from dipe.data.frames import TargetFrames
    from dipe.data.synth import SynthDataset
    from dipe.evaluation.depth import DepthOptions, evaluate_depth
    from dipe.evaluation.pose import depth_of_frames, evaluate_pose
    from dipe.evaluation.row_prior import score_row_prior, synth_row_prior
    from dipe.inference import DepthEstimator, PoseEstimator, lengths_from_depth, load_checkpoint, needs_two_view
    from dipe.training.data import fixed_subset

    t0 = time.perf_counter()
    config, depth_net, pose_net = load_checkpoint(checkpoint, overrides)
    dev = torch.device(device)
    depth_est = DepthEstimator(depth_net, config, dev)
    pose_est = PoseEstimator(pose_net, config, dev)
    d = config.data
    test = SynthDataset(data_root, "test", offsets=(0,), height=d.height, width=d.width)
    prior = synth_row_prior(data_root, "train", every=ROW_PRIOR_EVERY)
    subset = fixed_subset(test, max_images)
    options = DepthOptions(max_depth=d.eval_max_depth)
    gts: list[np.ndarray] = []
    labels: list[np.ndarray | None] = []

    def samples():
        for s in _progress((subset[i] for i in range(len(subset))), len(subset), "eval depth", progress):
            gts.append(s.depth[0].numpy().astype(np.float64))
            labels.append(None if s.motion is None else s.motion[0].numpy())
            yield s

    depth = evaluate_depth(
        depth_est.predict_batch,
        samples(),
        options,
        classes=SYNTH_MOTION_CLASSES,
        reference_prior=prior,
        out_dir=eval_dir / "depth",
    )
    reference = score_row_prior(gts, labels, prior, options, SYNTH_MOTION_CLASSES)

    pose = []
    on_prior = needs_two_view(pose_est)  # a network trained on two-view geometry corrects it at test time too
    num_frames = 2 if config.model.pose_mode == "pairs" else len(d.offsets)
    for seq in test.sequences:
        frames = TargetFrames(
            SynthDataset(data_root, "test", offsets=(0,), height=d.height, width=d.width, sequences=[seq.name])
        )
        if len(frames) < max(SNIPPET, num_frames):
            printer(f"eval: sequence {seq.name} has {len(frames)} frames, too few for 5-frame snippets; skipped")
            continue
        two_view = _two_view(seq, test.native_width, test.native_height, printer)
        if on_prior and two_view is None:
            raise RuntimeError(
                f"{checkpoint}: this pose network was trained on two-view geometry (objective.pose_prior: "
                f"{pose_est.pose_prior}) and needs it to give poses: pip install opencv-python-headless"
            )
        report = evaluate_pose(
            pose_est.predict,
            frames,
            seq.poses.double().numpy(),
            mode=config.model.pose_mode,
            num_frames=num_frames,
            out_dir=eval_dir / "pose" / seq.name,
            two_view=two_view,
            pose_prior=two_view if on_prior else None,
            prior=pose_est.pose_prior if on_prior else "two_view",
            depth_fn=depth_of_frames(depth_est, frames) if lengths_from_depth(pose_est) else None,
        )
        pose.append({"sequence": seq.name, **report.to_dict()})
    grid = make_grid(config, depth_net.to(dev), pose_net.to(dev), Path(data_root), dev, grid_rows)
    return RunEvaluation(depth, reference, pose, grid, eval_dir, time.perf_counter() - t0)
