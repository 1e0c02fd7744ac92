"""``dipe export``: a safetensors model folder, or the depth (and pose) network as ONNX or TorchScript."""

from __future__ import annotations

import argparse
from pathlib import Path

from dipe.cli.overrides import INFERENCE_OVERRIDES_HELP, accept_overrides, overrides_of


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "export",
        help="export a model folder (safetensors) or the depth (and pose) network to ONNX or TorchScript",
        description="--format safetensors writes a model folder OUT/ (model.safetensors with both networks, "
        "config.yaml, README.md model card) that loads without unpickling. The depth graph takes images"
        " [B, 3, H, W] in [0, 1] at the training size (dynamic B) "
        "and returns depth and disparity [B, 1, H, W]. With --pose, the pose graph goes to "
        "<stem>_pose<suffix>: frames [B, F, 3, H, W] in the run's offset order -> T_target_to_source "
        "[B, S, 4, 4]. Each file is checked against PyTorch before it is written. Config overrides of the "
        f"checkpoint's model: {INFERENCE_OVERRIDES_HELP} (e.g. --data.height 320 --data.width 1024 exports "
        "the graphs at that input size; a model folder then records that size).",
    )
    accept_overrides(p)
    p.add_argument(
        "--checkpoint", "--model", dest="checkpoint", required=True,
        help="a dipe train checkpoint (.ckpt), a model folder or a published model's name (`dipe models`)",
    )
    p.add_argument(
        "--format", default="onnx", choices=["onnx", "torchscript", "safetensors"], help="default onnx"
    )
    p.add_argument("--out", required=True, help="output file, e.g. depth.onnx; for safetensors a new folder")
    p.add_argument("--pose", action="store_true", help="also export the pose network (onnx, torchscript)")
    p.add_argument("--metrics", default=None, help="safetensors: a `dipe evaluate` metrics.json for the card")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dipe.apps.export import export_depth, export_model_folder
    from dipe.inference import check_inference_overrides

    overrides = check_inference_overrides(overrides_of(args))
    suffix = Path(args.out).suffix.lower()
    if args.format == "safetensors" and args.pose:
        raise ValueError("--pose is for onnx and torchscript; a safetensors model folder always holds both networks")
    wanted = {"onnx": (".onnx",), "torchscript": (".pt", ".pth", ".ts", ".torchscript")}.get(args.format)
    if wanted and suffix not in wanted:  # a file named for one format holding another misleads whoever opens it
        raise ValueError(f"--out {args.out}: name the {args.format} file with {' or '.join(wanted)}")
    if args.format == "safetensors":
        folder = export_model_folder(args.checkpoint, args.out, metrics=args.metrics, overrides=overrides)
        print(f"dipe export: model folder -> {folder} (model.safetensors, config.yaml, README.md)")
        return 0
    if args.metrics is not None:
        raise ValueError("--metrics is for --format safetensors (the model card)")

    result = export_depth(args.checkpoint, args.format, args.out, pose=args.pose, overrides=overrides)
    print(
        f"dipe export: depth -> {result.depth} (max relative difference to PyTorch {result.depth_error:.1e})"
    )
    if result.pose is not None:
        print(
            f"dipe export: pose -> {result.pose} (max relative difference to PyTorch {result.pose_error:.1e})"
        )
    return 0
