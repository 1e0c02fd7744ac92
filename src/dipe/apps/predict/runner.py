"""The run of ``dipe predict``: frames in batches through the depth model, outputs per frame and video.

Images are final as soon as they are written. A video's outputs collect in a hidden folder and are moved
out together when the video is done, so a video that fails leaves nothing behind.
"""

from __future__ import annotations

import math
import os
import shutil
import sys
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from dipe.apps.predict.camera import check_K_norm
from dipe.apps.predict.inputs import InputError, InputItem, collect_inputs, frame_count, open_video, read_image
from dipe.apps.predict.outputs import VideoWriter, save_npy, save_png, write_trajectory
from dipe.apps.predict.pointcloud import depth_to_points, read_ply, write_ply
from dipe.apps.predict.report import FailedInput, FrameResult, PredictReport, VideoResult
from dipe.atomic import make_folder
from dipe.data.check_geometry import reduce_frame
from dipe.data.folder import resize_image
from dipe.inference import DepthModel, infer_disparities, lengths_from_depth, relative_poses
from dipe.visual import colorize_disparity

__all__ = ["check_predict_options", "predict_inputs"]


@dataclass
class _Pending:
    """A decoded frame waiting for its batch."""

    name: str
    source: str
    rgb: np.ndarray


class _Runner:
    def __init__(
        self,
        model: DepthModel,
        out: Path,
        batch_size: int,
        camera_height: float | None,
        K_norm: np.ndarray,
        pointcloud: bool,
        report: PredictReport,
        bar: Any,
        warn: Callable[[str], None],
    ) -> None:
        self.model, self.out, self.batch_size = model, out, batch_size
        self.camera_height, self.K_norm, self.pointcloud = camera_height, K_norm, pointcloud
        self.report, self.bar, self.warn = report, bar, warn

    def depths(self, frames: list[_Pending]) -> list[Tensor]:
        tensors = [torch.from_numpy(f.rgb).permute(2, 0, 1).float() / 255.0 for f in frames]
        return infer_disparities(self.model, tensors, self.batch_size)

    def K(self, height: int, width: int) -> np.ndarray:
        """The inputs' intrinsics in pixels of a ``width x height`` frame."""
        return self.K_norm * np.array([[width], [height], [1.0]])

    def scale_of(self, disp: Tensor) -> float:
        from dipe.scale import camera_height_scale

        scale, _ = camera_height_scale(1.0 / disp.numpy(), self.K(*disp.shape), self.camera_height)
        return scale

    def write_frame(self, folder: Path, final: Path, f: _Pending, disp: Tensor, scale: float) -> FrameResult:
        png, npy = folder / f"{f.name}_depth.png", folder / f"{f.name}_depth.npy"
        depth = scale / disp.numpy()
        save_png(png, colorize_disparity(disp.numpy()))
        save_npy(npy, depth)
        result = FrameResult(f.name, f.source, depth_npy=final / npy.name, depth_png=final / png.name, scale=scale)
        if self.pointcloud:
            ply = folder / f"{f.name}_points.ply"
            write_ply(ply, depth_to_points(depth, self.K(*depth.shape)), f.rgb.reshape(-1, 3))
            result.pointcloud = final / ply.name
        return result

    # -- images: each frame is final as soon as it is written ------------------------------------

    def images(self, items: list[InputItem]) -> None:
        for start in range(0, len(items), self.batch_size):
            batch: list[_Pending] = []
            for item in items[start : start + self.batch_size]:
                try:
                    batch.append(_Pending(item.stem, str(item.path), read_image(item.path)))
                except InputError as exc:
                    self.fail(item.path, str(exc))
                    self.bar.update(1)
            if not batch:
                continue
            for f, disp in zip(batch, self.depths(batch), strict=True):
                scale = 1.0
                if self.camera_height is not None:
                    try:
                        scale = self.scale_of(disp)
                    except ValueError as exc:
                        self.fail(f.source, f"no metric scale: {exc}")
                        self.bar.update(1)
                        continue
                self.report.frames.append(self.write_frame(self.out, self.out, f, disp, scale))
                self.bar.update(1)

    # -- videos: frames collect in a hidden folder, moved out together when the video is done -----

    def video(self, item: InputItem, pose_model: Any | None, side_by_side: bool) -> None:
        stage = Path(tempfile.mkdtemp(prefix=f".{item.stem}.", suffix=".tmp", dir=self.out))
        try:
            self._video(item, stage, pose_model, side_by_side)
        except InputError as exc:
            self.fail(item.path, str(exc))
        finally:
            shutil.rmtree(stage, ignore_errors=True)

    def _video(self, item: InputItem, stage: Path, pose_model: Any | None, side_by_side: bool) -> None:
        info, frames = open_video(item.path)
        writer = VideoWriter(stage / f"{item.stem}_side_by_side.mp4", info.fps) if side_by_side else None
        results: list[FrameResult] = []
        scales: list[float] = []
        pose_frames: list[Tensor] = []
        greys: list[np.ndarray] = []  # reduced grey copies for the two-view reference path
        pose_size = (
            getattr(pose_model, "height", self.model.height),
            getattr(pose_model, "width", self.model.width),
        )
        pending: list[_Pending] = []
        index = 0
        # model.pose_length: depth (a pose network on a prior): each step's length from the depth of its
        # first frame, kept at the pose network's size.
        pose_depths: list[Tensor] | None = [] if lengths_from_depth(pose_model) else None

        def flush() -> None:
            for f, disp in zip(pending, self.depths(pending), strict=True):
                if self.camera_height is not None:
                    try:
                        scales.append(self.scale_of(disp))
                    except ValueError:
                        pass  # this frame has no usable road; the video's median scale comes from the others
                results.append(self.write_frame(stage, self.out, f, disp, 1.0))
                if writer is not None:
                    writer.write(np.concatenate([f.rgb, colorize_disparity(disp.numpy())], axis=1))
                if pose_model is not None:
                    x = torch.from_numpy(f.rgb).permute(2, 0, 1)[None].float() / 255.0
                    pose_frames.append((resize_image(x, *pose_size)[0] * 255).round().to(torch.uint8))
                    greys.append(reduce_frame(f.rgb)[0])
                    if pose_depths is not None:
                        small = F.interpolate(disp.float()[None, None], size=pose_size, mode="bilinear",
                                              align_corners=False)[0, 0]
                        pose_depths.append(1.0 / small.clamp_min(1e-6))
                self.bar.update(1)
            pending.clear()

        try:
            for rgb in frames:
                pending.append(_Pending(f"{item.stem}_{index:06d}", f"{item.path}#{index}", rgb))
                index += 1
                if len(pending) == self.batch_size:
                    flush()
            if pending:
                flush()
        finally:
            if writer is not None:
                writer.close()
        if index == 0:
            raise InputError("video has no frames")

        scale = 1.0
        if self.camera_height is not None:
            if not scales:
                raise InputError("no frame shows a road plane to fit the camera height to")
            # One scale for the whole video: per-frame fits are noisier than the motion between frames,
            # and one factor keeps the depth and the trajectory consistent over time.
            scale = float(np.median(scales))
            for r in results:
                npy = stage / r.depth_npy.name
                save_npy(npy, np.load(npy) * scale)
                if r.pointcloud is not None:  # points scale with depth
                    ply = stage / r.pointcloud.name
                    points, colours = read_ply(ply)
                    write_ply(ply, points * scale, colours)
                r.scale = scale
        video = VideoResult(
            str(item.path), index, self.out / f"{item.stem}_side_by_side.mp4" if writer else None, scale=scale
        )
        if pose_model is not None and index >= 2:
            from dipe.evaluation.pose import chain_relative_poses

            try:
                T_next = relative_poses(pose_model, pose_frames, self.batch_size)
            except ValueError as exc:  # a video shorter than the pose network's window
                raise InputError(str(exc)) from None
            pairs = self.two_view_pairs(greys)
            from dipe.inference import needs_two_view

            if needs_two_view(pose_model):
                from dipe.evaluation.pose import poses_on_two_view

                if pairs is None:
                    raise InputError("this pose network corrects two-view geometry (objective.pose_prior) "
                                     "and needs OpenCV: pip install opencv-python-headless")
                depth_fn = pose_depths.__getitem__ if pose_depths is not None else None
                T_next = poses_on_two_view(T_next, pairs, pose_model.pose_prior, depth_fn)
            poses = chain_relative_poses(T_next)
            poses[:, :3, 3] *= scale
            reference = self.two_view_path(pairs, poses)
            files = write_trajectory(
                stage, item.stem, poses, info.fps, metric=self.camera_height is not None, reference=reference
            )
            video.poses = self.out / files["kitti"].name
            video.poses_tum = self.out / files["tum"].name
            video.trajectory_png = self.out / files["png"].name
        elif pose_model is not None:
            self.warn(f"{item.path}: one frame only, no trajectory")
        for path in sorted(stage.iterdir()):
            if not path.name.startswith("."):
                os.replace(path, self.out / path.name)
        self.report.frames += results
        self.report.videos.append(video)

    def two_view_pairs(self, greys: list[np.ndarray]) -> list | None:
        """Two-view geometry of each neighbouring pair of the frames; None without OpenCV (one line says so)."""
        from dipe.two_view import K_pixels_from_norm, TwoViewUnavailable, sequence_geometry

        if len(greys) < 2:
            return None
        h, w = greys[0].shape
        try:
            return sequence_geometry(greys, K_pixels_from_norm(self.K_norm, w, h))
        except TwoViewUnavailable as exc:
            self.warn(str(exc))
            return None

    def two_view_path(self, pairs: list | None, poses: np.ndarray) -> np.ndarray | None:
        """The classical two-view camera path, for the trajectory picture: each pair's unit step scaled to
        the learnt path's mean step (two views fix no length)."""
        from dipe.evaluation.pose import chain_relative_poses
        from dipe.two_view import chain_pairs

        if pairs is None:
            return None
        steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
        return chain_relative_poses(chain_pairs(pairs, np.full(len(pairs), float(np.mean(steps)))))

    def fail(self, path: str | Path, reason: str) -> None:
        self.report.failed.append(FailedInput(str(path), reason))
        self.warn(f"{path}: {reason} (skipped)")


def check_predict_options(batch_size: int, camera_height: float | None, out: str | os.PathLike) -> None:
    """The options :func:`predict_inputs` takes, checked on their own so that ``dipe predict`` can refuse a
    bad one before it loads a model (seconds, or a download)."""
    if batch_size < 1:
        raise ValueError(f"batch size must be >= 1, got {batch_size}")
    if camera_height is not None and not (math.isfinite(camera_height) and camera_height > 0):
        raise ValueError(f"camera height must be a positive number of metres, got {camera_height}")
    if not str(out).strip():
        raise ValueError("the output folder is empty: give --out FOLDER (predictions would land in the current one)")
    if Path(out).exists() and not Path(out).is_dir():
        raise NotADirectoryError(f"output path exists and is not a folder: {out}")


def predict_inputs(
    model: DepthModel,
    inputs: Sequence[str | os.PathLike],
    out: str | os.PathLike,
    batch_size: int = 8,
    camera_height: float | None = None,
    K_norm: np.ndarray | None = None,
    pose_model: Any | None = None,
    side_by_side: bool = True,
    progress: bool = True,
    warn: Callable[[str], None] | None = None,
    pointcloud: bool = False,
) -> PredictReport:
    """Run ``model`` over images, folders, globs and videos, writing depth PNG and npy per frame.

    Args:
        model: a :class:`dipe.inference.DepthModel` (``DepthEstimator`` or ``OnnxDepthEstimator``).
        inputs: paths, folders or glob patterns (see :func:`collect_inputs`).
        out: output folder (created).
        batch_size: frames per network call.
        camera_height: metres; when given, depth is made metric by :func:`dipe.scale.camera_height_scale`,
            per frame for images and with the median over frames for a video.
        K_norm: normalised intrinsics ``[3, 3]`` of the inputs, for that fit and the point clouds
            (default: :func:`default_K_norm`).
        pose_model: a ``PoseEstimator``; when given, videos also get their camera path.
        side_by_side: write ``<video>_side_by_side.mp4`` for videos.
        warn: where to report skipped inputs (default: stderr).
        pointcloud: also write ``<stem>_points.ply`` per frame (coloured points in the camera frame).

    Returns:
        A :class:`PredictReport`; inputs that could not be read are in ``failed``, not raised.
    """
    check_predict_options(batch_size, camera_height, out)
    K_norm = check_K_norm(K_norm)
    items = collect_inputs(inputs)
    out = Path(out)
    created = not out.exists()
    make_folder(out)
    warn = warn or (lambda msg: print(msg, file=sys.stderr))
    if any(i.kind == "video" for i in items) and side_by_side:
        try:
            import av  # noqa: F401
        except ImportError as exc:
            raise ValueError(
                "writing side-by-side videos needs PyAV: pip install av (or --no-video)"
            ) from exc

    total = sum(1 for i in items if i.kind == "image") + sum(frame_count(i) for i in items if i.kind == "video")
    from tqdm import tqdm

    report = PredictReport()
    with tqdm(
        total=total or None,
        unit="frame",
        desc="dipe predict",
        disable=not progress,
        dynamic_ncols=True,
        file=sys.stderr,
    ) as bar:
        runner = _Runner(model, out, batch_size, camera_height, K_norm, pointcloud, report, bar, warn)
        images = [i for i in items if i.kind == "image"]
        if images:
            runner.images(images)
        for item in items:
            if item.kind == "video":
                runner.video(item, pose_model, side_by_side)
    if created and not any(out.iterdir()):  # every input failed: no empty folder that looks like a result
        out.rmdir()
    return report
