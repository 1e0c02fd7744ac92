"""Pose evaluation runner: 5-frame snippet ATE (docs/method.md#pose-evaluation) and the full chained trajectory.

``predict_fn(frames [B, F, 3, H, W], offsets) -> T_target_to_source [B, S, 4, 4]`` is the contract of
``dipe.inference.PoseEstimator.predict``: ``frames[:, k]`` is the frame at ``offsets[k]`` (target 0
first), the output has one pose per non-zero offset in that order.

- "pairs": one prediction per consecutive pair ``(i, i+1)`` gives ``T_{i->i+1}``; a snippet chains
  ``snippet - 1`` of them and the trajectory chains all.
- "all" (``num_frames`` F, odd): one prediction per window centred on ``t``. When F equals the snippet
  length, a snippet's poses come straight from its window (SfMLearner); otherwise consecutive poses are
  taken from the window that contains both frames, ``T_{i->i+1} = T_{t->i+1} T_{t->i}^-1``, and chained.

The trajectory is aligned to the ground truth with a Sim(3) (Umeyama); reported are the aligned ATE
(RMSE of positions) and the KITTI segment errors of the aligned trajectory, plus a top-view plot.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from dipe.atomic import make_folder
from dipe.evaluation.metrics import kitti_segment_errors, trajectory_distances, umeyama_alignment
from dipe.evaluation.report import atomic_write_text, markdown_table, write_json
from dipe.evaluation.snippets import _relative, chain_relative_poses, snippet_ates, snippet_windows

__all__ = [
    "PoseReport",
    "check_pose_mode",
    "check_pose_options",
    "chain_relative_poses",
    "depth_of_frames",
    "evaluate_pose",
    "plot_trajectory",
    "poses_on_two_view",
    "reference_snippet_ates",
    "snippet_ates",
    "window_offsets",
]

PosePredictFn = Callable[[Tensor, tuple[int, ...]], Tensor]
DepthFn = Callable[[int], "Tensor | np.ndarray"]  # frame index -> its depth [H, W]


def check_pose_mode(pose_mode: str, num_frames: int, requested: str | None = None) -> None:
    """Fail early and clearly when a pose network cannot run the requested evaluation.

    ``num_frames`` of a "pairs" network is its training snippet length; it always runs on pairs.
    """
    if pose_mode not in ("pairs", "all"):
        raise ValueError(f"unknown pose mode {pose_mode!r} in the checkpoint (expected 'pairs' or 'all')")
    if requested is not None and requested != pose_mode:
        raise ValueError(
            f"the checkpoint's pose network is in {pose_mode!r} mode ({num_frames} frames) but the "
            f"evaluation asked for {requested!r}; evaluate it as {pose_mode!r} or use a "
            f"{requested!r} checkpoint"
        )
    if pose_mode == "all" and (num_frames < 3 or num_frames % 2 == 0):
        raise ValueError(
            f"an 'all' pose network needs an odd number of frames >= 3, the checkpoint says {num_frames}"
        )


def window_offsets(num_frames: int) -> tuple[int, ...]:
    """Offsets of a centred window in Sample order (target first): 5 -> ``(0, -2, -1, 1, 2)``."""
    c = num_frames // 2
    return (0, *[o for o in range(-c, c + 1) if o != 0])


def reference_snippet_ates(gt_poses: np.ndarray, snippet_length: int = 5) -> dict[str, tuple[float, float]]:
    """The snippet ATE (mean, std) of two predictors that look at no image, scored like a network:

    - ``zero motion``: the camera never moves (every snippet position at its start);
    - ``constant velocity``: straight ahead along the camera's z axis at the sequence's mean ground-truth
      speed (the snippet ATE fits one scale per snippet, so only the direction matters).

    A pose network that does not beat constant velocity has learnt no more than "the car drives forward".
    """
    gt_poses = np.asarray(gt_poses, dtype=np.float64)
    N = len(gt_poses)
    if N < snippet_length:
        raise ValueError(f"sequence of {N} frames is shorter than a snippet ({snippet_length})")
    gt_snips = snippet_windows(gt_poses, snippet_length)
    speed = float(np.mean(np.linalg.norm(np.diff(gt_poses[:, :3, 3], axis=0), axis=1))) if N > 1 else 0.0
    still = np.tile(np.eye(4), (snippet_length, 1, 1))
    ahead = still.copy()
    ahead[:, 2, 3] = speed * np.arange(snippet_length)
    out = {}
    for name, snippet in (("zero motion", still), ("constant velocity", ahead)):
        ates = snippet_ates(gt_snips, np.repeat(snippet[None], len(gt_snips), axis=0))
        out[name] = (float(np.mean(ates)), float(np.std(ates)))
    return out


def poses_on_two_view(
    T: np.ndarray, pairs: Sequence, prior: str = "two_view", depth_fn: DepthFn | None = None
) -> np.ndarray:
    """``T_{i->i+1}`` of the network put on each pair's two-view pose (undecided pairs: the network's);
    ``prior`` is the network's ``objective.pose_prior``. With ``depth_fn`` (``i -> depth of frame i``,
    ``[H, W]`` at any size) each decided pair's length is the depth's at its triangulated tracks
    (``model.pose_length: depth``, :func:`dipe.teacher.step_length_from_depth`); a pair with too few points
    keeps the network's."""
    from dipe.teacher import apply_pose_prior, step_length_from_depth, with_step_lengths

    T_prior = torch.from_numpy(np.stack([np.asarray(p.T, dtype=np.float64) for p in pairs]))
    valid = torch.tensor([bool(p.ok) for p in pairs])
    out = apply_pose_prior(torch.from_numpy(T), T_prior, valid, prior)
    if depth_fn is not None:
        from dipe.data.teacher import sparse_points

        lengths = torch.full((len(pairs),), float("nan"), dtype=torch.float64)
        for i, pair in enumerate(pairs):
            if not pair.ok or pair.points is None or not len(pair.points):
                continue
            uv, z, ok = (torch.from_numpy(a)[None] for a in sparse_points(pair, len(pair.points)))
            depth = torch.as_tensor(depth_fn(i), dtype=torch.float64)
            if depth.ndim != 2:
                raise ValueError(f"depth_fn({i}) must give one depth map [H, W], got {tuple(depth.shape)}")
            lengths[i] = step_length_from_depth(depth[None, None], uv, z, ok)[0]
        out = with_step_lengths(out, lengths)
    return out.numpy()


def depth_of_frames(depth_model, frames: Sequence[Tensor]) -> DepthFn:
    """``i -> depth [H, W]`` of ``frames[i]`` (``[3, H, W]``) from a depth model's ``predict_batch`` (a
    :class:`dipe.inference.DepthEstimator`), on the CPU: the ``depth_fn`` of ``model.pose_length: depth``."""
    device = getattr(depth_model, "device", torch.device("cpu"))

    def depth(i: int) -> Tensor:
        with torch.no_grad():
            return depth_model.predict_batch(frames[i][None].to(device))[0, 0].cpu()

    return depth


class _FrameCache:
    def __init__(self, frames: Sequence[Tensor]) -> None:
        self.frames = frames
        self.get = functools.lru_cache(maxsize=32)(lambda i: frames[i])


def _run(predict_fn: PosePredictFn, clips: list[list[int]], offsets: tuple[int, ...], cache, batch: int):
    out = []
    for k in range(0, len(clips), batch):
        chunk = clips[k : k + batch]
        frames = torch.stack([torch.stack([cache.get(i) for i in clip]) for clip in chunk])
        with torch.no_grad():
            T = predict_fn(frames, offsets)
        S = len(offsets) - 1
        if T.ndim != 4 or tuple(T.shape) != (len(chunk), S, 4, 4):
            raise ValueError(f"pose predict_fn must return [B, {S}, 4, 4], got {tuple(T.shape)}")
        T = T.detach().double().cpu().numpy()
        if not np.all(np.isfinite(T)):
            raise ValueError("pose prediction contains NaN or inf")
        out.append(T)
    return np.concatenate(out) if out else np.zeros((0, len(offsets) - 1, 4, 4))


@dataclass
class PoseReport:
    mode: str
    num_frames: int
    snippet_length: int
    ate_mean: float
    ate_std: float
    snippets: int
    trajectory_ate: float  # RMSE of Sim(3)-aligned positions, metres
    trajectory_scale: float
    trajectory_length: float
    t_err: float  # KITTI segment translation error, %
    r_err: float  # KITTI segment rotation error, deg / 100 m
    segments: int
    ates: np.ndarray
    pred_poses: np.ndarray  # aligned camera-to-world of the ground truth's first frame
    gt_poses: np.ndarray
    pred_poses_unaligned: np.ndarray | None = None  # the chained estimate, camera-to-first-camera
    references: dict | None = None  # snippet ATE (mean, std) of zero motion, constant velocity, two-view
    two_view: dict | None = None  # the two-view reference's coverage (TwoViewScore.to_dict), when scored
    ate_on_two_view_snippets: float | None = None  # this network's ATE over the snippets two-view scored

    FILES = (
        "trajectory_pred.kitti.txt",
        "trajectory_gt.kitti.txt",
        "trajectory_pred.tum.txt",
        "trajectory_gt.tum.txt",
    )

    def to_dict(self) -> dict:
        d = asdict(self)
        for k in ("ates", "pred_poses", "gt_poses", "pred_poses_unaligned"):
            d.pop(k)
        return d

    def markdown(self) -> str:
        rows = [
            [f"ATE, {self.snippet_length}-frame snippets (m)", f"{self.ate_mean:.4f} ± {self.ate_std:.4f}"],
            ["snippets", self.snippets],
            ["trajectory ATE after Sim(3) alignment (m)", self.trajectory_ate],
            ["trajectory length (m)", self.trajectory_length],
            ["KITTI translation error (%)", self.t_err],
            ["KITTI rotation error (deg/100 m)", self.r_err],
            ["KITTI segments (100-800 m)", self.segments],
        ]
        for name, (mean, std) in (self.references or {}).items():
            rows.append([f"reference: {name}, ATE {self.snippet_length}-frame snippets (m)", f"{mean:.4f} ± {std:.4f}"])
        head = f"Pose evaluation, {self.mode!r} pose network ({self.num_frames} frames).\n\n"
        text = head + markdown_table(["metric", "value"], rows)
        return text + (f"\n{self.two_view_note()}\n" if self.two_view else "")

    def two_view_note(self) -> str:
        """The two-view reference's coverage, and the network on the same snippets when they differ."""
        if not self.two_view:
            return ""
        from dipe.evaluation.two_view_reference import TwoViewScore

        tv = self.two_view
        note = TwoViewScore(tv["mean"], tv["std"], tv["snippets"], tv["total"], [tuple(f) for f in tv["failed_pairs"]])
        text = note.note()
        if tv["snippets"] < tv["total"] and self.ate_on_two_view_snippets is not None:
            text += f"; on those snippets the network's ATE is {self.ate_on_two_view_snippets:.4f} m"
        return text

    def write(self, out_dir: str | Path, plot: bool = True) -> None:
        out = Path(out_dir)
        make_folder(out)
        write_json(out / "metrics.json", self.to_dict())
        atomic_write_text(out / "metrics.md", self.markdown())
        lines = [" ".join(f"{v:.9e}" for v in T[:3, :4].reshape(-1)) for T in self.pred_poses]
        atomic_write_text(out / "trajectory_pred_aligned.txt", "\n".join(lines) + "\n")
        if self.pred_poses_unaligned is not None:
            # For other tools (evo, the KITTI devkit): the estimate before any alignment and the ground
            # truth, both camera-to-first-camera; `evo_ape kitti trajectory_gt.kitti.txt
            # trajectory_pred.kitti.txt -as` aligns with Sim(3) as we do and gives trajectory_ate.
            from dipe.evaluation.trajectory_io import write_kitti_poses, write_tum_poses

            write_kitti_poses(out / self.FILES[0], self.pred_poses_unaligned)
            write_kitti_poses(out / self.FILES[1], self.gt_poses)
            write_tum_poses(out / self.FILES[2], self.pred_poses_unaligned)
            write_tum_poses(out / self.FILES[3], self.gt_poses)
        np.savetxt(out / ".ates.tmp", self.ates, fmt="%.9f")
        Path(out / ".ates.tmp").replace(out / "snippet_ates.txt")
        if plot:
            plot_trajectory(self.gt_poses, self.pred_poses, out / "trajectory.png")


def plot_trajectory(gt_poses: np.ndarray, pred_poses: np.ndarray, path: str | Path, title: str = "") -> None:
    """Top view (x right, z forward) of ground truth against the aligned prediction, as a PNG
    (:func:`dipe.visual.plot_top_view`, the one trajectory plot)."""
    from dipe.visual import plot_top_view

    plot_top_view(path, [("ground truth", gt_poses, "k-"), ("prediction (Sim(3)-aligned)", pred_poses, "r--")], title)


def check_pose_options(snippet_length: int, batch_size: int) -> None:
    """A snippet is at least two frames (one step to align) and a batch at least one pair: checked before any
    model is loaded (``dipe evaluate pose``), not where the first snippet is cut."""
    if not isinstance(snippet_length, int) or snippet_length < 2:
        raise ValueError(f"snippet length must be an integer >= 2 (frames per snippet), got {snippet_length!r}")
    if not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch size must be an integer >= 1, got {batch_size!r}")


def evaluate_pose(
    predict_fn: PosePredictFn,
    frames: Sequence[Tensor],
    gt_poses: np.ndarray,
    mode: str = "pairs",
    num_frames: int = 2,
    snippet_length: int = 5,
    batch_size: int = 8,
    out_dir: str | Path | None = None,
    plot: bool = True,
    two_view: Sequence | None = None,
    pose_prior: Sequence | None = None,
    prior: str = "two_view",
    depth_fn: DepthFn | None = None,
) -> PoseReport:
    """Evaluate a pose network on one sequence, beside zero motion, constant velocity and (when
    ``two_view`` is given) classical two-view geometry.

    Args:
        frames: the sequence's frames at the network size, ``frames[i]`` ``[3, H, W]`` (loaded lazily).
        gt_poses: camera-to-world ``[N, 4, 4]``, one per frame.
        mode, num_frames: the pose network's ("pairs", 2) or ("all", 3 | 5).
        two_view: :class:`dipe.two_view.PairGeometry` of each pair ``(i, i+1)`` (``N - 1``), from
            :func:`dipe.evaluation.two_view_reference.two_view_pairs`; ``None`` leaves the reference out.
        pose_prior: the same pairs for a network trained with ``objective.pose_prior: two_view`` ("pairs"
            mode): its poses are put on them (:func:`dipe.teacher.pose_on_prior`) before anything is scored.
        prior: that network's ``objective.pose_prior`` (``two_view``, ``two_view_rotation``, ``two_view_heading``).
        depth_fn: with ``pose_prior``, each step's length from the depth of its first frame
            (``model.pose_length: depth``; see :func:`poses_on_two_view`).
    """
    check_pose_mode(mode, num_frames)
    check_pose_options(snippet_length, batch_size)
    gt_poses = np.asarray(gt_poses, dtype=np.float64)
    N = len(frames)
    if pose_prior is not None and (mode != "pairs" or len(pose_prior) != N - 1):
        raise ValueError(f"pose_prior needs a 'pairs' network and one pair geometry per neighbouring pair "
                         f"({N - 1}); got mode {mode!r} and {len(pose_prior)}")
    if gt_poses.shape != (N, 4, 4):
        raise ValueError(f"need one ground-truth pose [4, 4] per frame: {N} frames, poses {gt_poses.shape}")
    if N < max(snippet_length, num_frames):
        raise ValueError(f"sequence of {N} frames is shorter than a snippet ({snippet_length}) or window")
    cache = _FrameCache(frames)
    gt_snips = snippet_windows(gt_poses, snippet_length)

    if mode == "pairs":
        T = _run(predict_fn, [[i, i + 1] for i in range(N - 1)], (0, 1), cache, batch_size)[:, 0]
        if pose_prior is not None:
            T = poses_on_two_view(T, pose_prior, prior, depth_fn)
        traj = chain_relative_poses(T)
        pred_snips = snippet_windows(traj, snippet_length)
    else:
        offsets = window_offsets(num_frames)
        c = num_frames // 2
        centres = list(range(c, N - c))
        W = _run(predict_fn, [[t + o for o in offsets] for t in centres], offsets, cache, batch_size)

        # T_{t->t+o} of window w, with the identity for o = 0.
        def T_of(w: int, o: int) -> np.ndarray:
            return np.eye(4) if o == 0 else W[w, offsets[1:].index(o)]

        T_next = []
        for i in range(N - 1):
            t = min(max(i, c), N - 1 - c)
            w = t - c
            T_next.append(T_of(w, i + 1 - t) @ np.linalg.inv(T_of(w, i - t)))
        traj = chain_relative_poses(np.stack(T_next))
        if snippet_length == num_frames:
            # Window poses directly: camera s-to-target = T_{t->s}^-1, in temporal order.
            order = list(range(-c, c + 1))
            pred_snips = np.stack(
                [np.stack([np.linalg.inv(T_of(w, o)) for o in order]) for w in range(len(centres))]
            )
            gt_snips = np.stack([gt_poses[t - c : t + c + 1] for t in centres])
        else:
            pred_snips = snippet_windows(traj, snippet_length)

    ates = snippet_ates(gt_snips, pred_snips)
    gt_rel = _relative(gt_poses)
    S = umeyama_alignment(traj[:, :3, 3], gt_rel[:, :3, 3], with_scale=True)
    scale = float(np.cbrt(np.linalg.det(S[:3, :3])))
    R_align = S[:3, :3] / scale
    aligned = traj.copy()
    aligned[:, :3, :3] = R_align @ traj[:, :3, :3]
    aligned[:, :3, 3] = (S[:3, :3] @ traj[:, :3, 3].T).T + S[:3, 3]
    rmse = float(np.sqrt(np.mean(np.sum((aligned[:, :3, 3] - gt_rel[:, :3, 3]) ** 2, axis=1))))
    seg = kitti_segment_errors(gt_rel, aligned)
    references = reference_snippet_ates(gt_poses, snippet_length)
    tv_dict, ate_on_tv = None, None
    if two_view is not None:
        from dipe.evaluation.two_view_reference import TWO_VIEW, two_view_snippet_ates

        tv = two_view_snippet_ates(gt_poses, two_view, snippet_length)
        references[TWO_VIEW] = (tv.mean, tv.std)
        tv_dict = tv.to_dict()
        if len(ates) == len(tv.kept) and tv.snippets:
            ate_on_tv = float(np.mean(ates[tv.kept]))
    report = PoseReport(
        mode=mode,
        num_frames=num_frames,
        snippet_length=snippet_length,
        ate_mean=float(np.mean(ates)),
        ate_std=float(np.std(ates)),
        snippets=len(ates),
        trajectory_ate=rmse,
        trajectory_scale=scale,
        trajectory_length=float(trajectory_distances(gt_rel)[-1]),
        t_err=float(seg["t_err"]),
        r_err=float(seg["r_err"]),
        segments=int(seg["segments"]),
        ates=ates,
        pred_poses=aligned,
        gt_poses=gt_rel,
        pred_poses_unaligned=traj,
        references=references,
        two_view=tv_dict,
        ate_on_two_view_snippets=ate_on_tv,
    )
    if out_dir is not None:
        report.write(out_dir, plot=plot)
    return report
