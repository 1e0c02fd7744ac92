"""``dipe fit CLIP [--poses GT]``: check, fit, evaluate, predict and report one clip. Thin; see
:mod:`dipe.apps.fit`."""

from __future__ import annotations

import argparse
from pathlib import Path

from dipe.cli.overrides import accept_overrides, overrides_of


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "fit",
        help="fit depth and ego-motion to one clip: check, train, evaluate, predict, report",
        description="Checks the clip (stops before training when it cannot teach depth, e.g. a still camera), "
        "trains on it with classical two-view geometry as the pose network's teacher, evaluates the pose "
        "beside zero motion, constant velocity and two-view geometry when --poses is given (whole clip, "
        "training part and held-out tail) and the held-out tail's depth at points triangulated with those "
        "poses, writes predictions (depth video, trajectory beside two-view "
        "geometry's, a point cloud) and OUT/report.html. Intrinsics as for training: a calib.txt beside the "
        "clip, --data.options.intrinsics '[fx, fy, cx, cy]' or --data.options.fov DEGREES. Other keys of the "
        "synth_demo config as --section.key value. Training prints its speed and expected end.",
        epilog="Exit status: 0 when the report is written; 1 when the check finds the clip unusable (nothing "
        "is trained); 2 for a bad argument.",
    )
    accept_overrides(p)
    p.add_argument("clip", type=Path, metavar="CLIP", help="a video file (.mp4, .mov, .mkv, .avi)")
    p.add_argument("--poses", type=Path, help="ground-truth camera-to-world poses, KITTI format, one line per frame")
    p.add_argument("--out", type=Path, help="report folder (default runs/fit/<name of CLIP>)")
    p.add_argument("--steps", type=int, default=300, help="optimiser steps (default 300)")
    p.add_argument("--minutes", type=float, help="an optional time cap on training, set-up included")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--teacher", type=float, default=1.0,
        help="weight of the two-view pose teacher (objective.pose_teacher_weight; 0 = photometric loss alone)",
    )
    p.add_argument(
        "--prior", action=argparse.BooleanOptionalAction, default=True,
        help="take each pair's rotation and direction from two-view geometry and learn the step's length and a "
        "rotation correction (objective.pose_prior two_view; not DiPE), the length trained against the depth at "
        "the tracks (objective.pose_length_weight 1.0, model.pose_translation_scale 0.1); --no-prior: the "
        "network's own pose",
    )
    p.add_argument(
        "--sparse-depth", type=float, default=0.5, metavar="W",
        help="weight of the sparse depth term: the depth's scale-free error at the clip's triangulated two-view "
        "tracks (objective.sparse_depth_weight; not DiPE; default 0.5; 0 = off)",
    )
    p.add_argument("--init", help="start from a checkpoint, a model folder or a published model (model.init_from)")
    p.add_argument("--height", type=int, default=96)
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--batch-size", type=int, default=4)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dipe.cli import UserError

    if args.steps < 1:
        raise UserError(f"--steps must be at least 1, got {args.steps}")
    if not args.sparse_depth >= 0:  # also NaN
        raise UserError(f"--sparse-depth must be a weight >= 0, got {args.sparse_depth}")
    if args.minutes is not None and not 0 < args.minutes < 10**6:  # also NaN and inf
        raise UserError(f"--minutes must be a positive number of minutes, got {args.minutes}")
    # The paths before torch is loaded (seconds); the library checks them again for its own callers.
    if not args.clip.exists():
        raise UserError(f"video not found: {args.clip}")
    if args.poses is not None and not args.poses.is_file():
        raise UserError(f"pose file not found: {args.poses}")
    out = args.out or Path("runs") / "fit" / (args.clip.stem or "clip")

    from dipe.apps.fit import FitOptions, run_fit

    options = FitOptions(
        clip=args.clip, out=out, poses=args.poses, steps=args.steps, minutes=args.minutes, seed=args.seed,
        teacher=args.teacher, prior=args.prior, sparse_depth=args.sparse_depth, init=args.init, height=args.height,
        width=args.width, batch_size=args.batch_size,
        overrides=overrides_of(args),
    )
    result = run_fit(options)
    if not result.ok:
        print(f"dipe fit: stopped before training: {result.reason}")
        return 1
    return 0
