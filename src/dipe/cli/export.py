"""``dipe export``: the depth network (and on request the pose network) as ONNX or TorchScript."""

from __future__ import annotations

import argparse


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "export",
        help="export the depth (and pose) network to ONNX or TorchScript",
        description="The depth graph takes images [B, 3, H, W] in [0, 1] at the training size (dynamic B) "
        "and returns depth and disparity [B, 1, H, W]. With --pose, the pose graph goes to "
        "<stem>_pose<suffix>: frames [B, F, 3, H, W] in the run's offset order -> T_target_to_source "
        "[B, S, 4, 4]. Each file is checked against PyTorch before it is written.",
    )
    p.add_argument("--checkpoint", required=True, help="a dipe train checkpoint (.ckpt)")
    p.add_argument("--format", default="onnx", choices=["onnx", "torchscript"], help="default onnx")
    p.add_argument("--out", required=True, help="output file, e.g. depth.onnx")
    p.add_argument("--pose", action="store_true", help="also export the pose network")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dipe.export import export_depth

    result = export_depth(args.checkpoint, args.format, args.out, pose=args.pose)
    print(
        f"dipe export: depth -> {result.depth} (max relative difference to PyTorch {result.depth_error:.1e})"
    )
    if result.pose is not None:
        print(
            f"dipe export: pose -> {result.pose} (max relative difference to PyTorch {result.pose_error:.1e})"
        )
    return 0
