"""``dipe predict``: depth maps (PNG + npy) for images, folders, globs and videos; camera paths of videos."""

from __future__ import annotations

import argparse

from dipe.cli.overrides import INFERENCE_OVERRIDES_HELP, accept_overrides, overrides_of


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "predict",
        help="run a trained model over images, folders, globs or videos",
        description="Per frame, writes OUT/<stem>_depth.png (magma colour map of the disparity, 5th-95th "
        "percentile) and OUT/<stem>_depth.npy (float32 depth at the input size); with --pointcloud also "
        "OUT/<stem>_points.ply. Videos also give <video>_side_by_side.mp4 and, with --trajectory, the "
        "chained, unaligned camera path: <video>_poses.txt (KITTI), <video>_poses_tum.txt (TUM) and "
        "<video>_trajectory.png. Unreadable inputs are reported and skipped (exit status 1). Config "
        f"overrides of the checkpoint's model: {INFERENCE_OVERRIDES_HELP} "
        "(e.g. --data.height 320 --data.width 1024 runs the network at that size).",
    )
    accept_overrides(p)
    p.add_argument(
        "inputs", nargs="+", metavar="INPUT", help="image or video files, folders, or glob patterns"
    )
    p.add_argument(
        "--checkpoint",
        "--model",
        dest="checkpoint",
        help="a dipe train checkpoint (.ckpt), a model folder, or a published model's name such as "
        "monodepth2/mono_640x192 (downloaded and cached on first use; `dipe models` lists them)",
    )
    p.add_argument(
        "--onnx", help="run the depth network from this `dipe export` ONNX file (onnxruntime, CPU)"
    )
    p.add_argument(
        "--backend",
        choices=("auto", "pytorch", "onnx"),
        default="auto",
        help="runtime of the depth network with --checkpoint: auto (default) runs ONNX Runtime on the CPU when "
        "onnxruntime is installed and there are enough frames to repay the 2-3 s export (about 1.5x faster), "
        "after checking its depth against PyTorch's on the first frame (relative difference <= 1e-4); "
        "otherwise PyTorch",
    )
    p.add_argument("--out", required=True, help="output folder (created)")
    p.add_argument("--batch-size", type=int, default=8, help="frames per network call (default 8)")
    p.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:1 ... (default auto)")
    p.add_argument(
        "--camera-height",
        type=float,
        metavar="H",
        help="metres above the road: fit the road plane, make depth metric (per image; median over a video)",
    )
    p.add_argument(
        "--intrinsics",
        type=float,
        nargs=4,
        metavar=("FX", "FY", "CX", "CY"),
        help="camera intrinsics in pixels of the input frames (integer pixel centres, as OpenCV and KITTI "
        "calib files), for --camera-height and --pointcloud; default KITTI-like fx = 0.58 W, fy = 1.92 H, "
        "centred. Four values all <= 2 are read as normalised (fx/W, fy/H, cx/W, cy/H), as before.",
    )
    p.add_argument("--calib", help="KITTI calibration file (pixels of the input frames), instead of --intrinsics")
    p.add_argument("--calib-key", default="P2", help="matrix to read from --calib (default P2)")
    p.add_argument("--trajectory", action="store_true", help="videos: camera path from the pose network")
    p.add_argument(
        "--pointcloud",
        action="store_true",
        help="also write <stem>_points.ply per frame (coloured points in the camera frame, depth's unit)",
    )
    p.add_argument("--no-video", action="store_true", help="videos: no side-by-side mp4")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from dipe.apps.predict import (
        K_norm_from_calib,
        K_norm_from_intrinsics,
        check_predict_options,
        collect_inputs,
        frame_size,
        predict_inputs,
    )
    from dipe.cli import UserError
    from dipe.inference import check_inference_overrides, resolve_device

    resolve_device(args.device)  # a bad name or a missing GPU fails now, not after the model has loaded
    if not args.checkpoint and not args.onnx:
        raise UserError("give --checkpoint CKPT, --model NAME (`dipe models` lists them) or --onnx FILE")
    if args.trajectory and not args.checkpoint:
        raise UserError("--trajectory needs the pose network: give --checkpoint")
    if args.intrinsics and args.calib:
        raise UserError("give --intrinsics or --calib, not both")
    overrides = check_inference_overrides(overrides_of(args))
    if overrides and args.onnx:
        raise UserError(f"--{next(iter(overrides))}: an ONNX graph has a fixed input size; give --checkpoint")
    items = collect_inputs(args.inputs)  # bad paths and options fail here, before any model is loaded
    check_predict_options(args.batch_size, args.camera_height, args.out)
    K_norm = None
    if args.intrinsics or args.calib:
        size = frame_size(items[0])
        for item in items[1:]:
            if frame_size(item) != size:
                raise UserError(
                    f"pixel intrinsics describe one frame size: {item.path} is {'x'.join(map(str, frame_size(item)))}, "
                    f"{items[0].path} is {size[0]}x{size[1]}; run them separately"
                )
        if args.intrinsics:
            K_norm = K_norm_from_intrinsics(args.intrinsics, *size)
        else:
            K_norm = K_norm_from_calib(args.calib, *size, key=args.calib_key)

    if args.onnx:
        from dipe.inference.onnx import OnnxDepthEstimator

        model = OnnxDepthEstimator(args.onnx)
    else:
        from dipe.apps.predict import choose_backend, first_frame, total_frames
        from dipe.inference import DepthEstimator

        estimator = DepthEstimator.from_checkpoint(args.checkpoint, device=args.device, overrides=overrides)
        choice = choose_backend(
            estimator, args.backend, frames=total_frames(items), sample=first_frame(items), warn=print
        )
        model = choice.model
        print(f"depth network: {choice.name} ({choice.reason})")
    pose_model = None
    if args.trajectory:
        from dipe.inference import PoseEstimator

        pose_model = PoseEstimator.from_checkpoint(args.checkpoint, device=args.device, overrides=overrides)

    report = predict_inputs(
        model,
        [str(i.path) for i in items],
        args.out,
        batch_size=args.batch_size,
        camera_height=args.camera_height,
        K_norm=K_norm,
        pose_model=pose_model,
        side_by_side=not args.no_video,
        progress=not args.no_progress,
        pointcloud=args.pointcloud,
    )
    scale = ""
    if args.camera_height is not None and report.frames:
        scales = [f.scale for f in report.frames]
        scale = f"; metric scale x{np.median(scales):.4g} (median, range {min(scales):.4g}-{max(scales):.4g})"
    print(
        f"dipe predict: {len(report.frames)} frames ({len(report.videos)} videos) in {args.out}{scale}"
        + (f"; {len(report.failed)} inputs failed" if report.failed else "")
    )
    return 0 if report.ok else 1
