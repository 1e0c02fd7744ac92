"""``dipe check DATA``: can this footage teach depth? Thin; see :mod:`dipe.apps.check`."""

from __future__ import annotations

import argparse
from pathlib import Path

from dipe.cli.overrides import accept_overrides, overrides_of


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "check",
        help="can this footage teach depth? motion, static and duplicated frames, exposure, intrinsics",
        description="Measures a video, a folder of videos, a frame folder or a config's dataset from the images "
        "alone and prints a table per sequence and a verdict; writes OUT/check.md, check.json, motion.png and, "
        "from two-view geometry, trajectory.png. Exit status 1 when the data cannot teach depth (a camera that "
        "does not move, a still camera watching traffic, no usable samples). "
        "Data options as for training: --data.options.stride N, --data.options.fov DEG, "
        "--data.options.min_motion M, --data.options.val_fraction F, --data.offsets '[0, -1, 1]'.",
    )
    accept_overrides(p)
    p.add_argument("data", nargs="?", metavar="DATA", help="video file, folder of videos or frames (or --config)")
    p.add_argument("--config", help="a run config whose data to check (its data.root unless DATA is given)")
    p.add_argument("--out", type=Path, help="report folder (default runs/check/<name of DATA>)")
    p.add_argument(
        "--no-geometry", dest="geometry", action="store_false",
        help="skip the two-view geometry (OpenCV) that tells a moving camera from a still one watching traffic",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dipe.cli import UserError

    if args.config is None and args.data is not None and not Path(args.data).exists():
        raise UserError(f"frame folder or video not found: {args.data}")  # before torch is loaded (seconds)

    from dipe.apps.check import run_check
    from dipe.config import load_config

    overrides = overrides_of(args)
    if args.data is not None:
        overrides["data.root"] = args.data
    if args.config is None and args.data is None:
        raise UserError("give DATA (a video, a folder of videos or frames) or --config CONFIG")
    if args.config is None:
        unknown = sorted(k for k in overrides if not k.startswith(("data.options.", "data.offsets", "data.root")))
        if unknown:
            raise UserError(f"without --config only data.root, data.offsets and data.options.* apply, not {unknown}")
        overrides.setdefault("data.dataset", "folder")
    config = load_config(args.config, overrides)
    d = config.data
    given_size = args.config is not None
    out = args.out or Path("runs") / "check" / (Path(d.root).stem or "data")
    report, files = run_check(
        d.root, out, d.dataset, tuple(d.offsets), d.options, d.train_split if args.config else None,
        d.height if given_size else None, d.width if given_size else None, geometry=args.geometry,
    )
    print(report.markdown())
    extra = f", {files['trajectory'].name}" if "trajectory" in files else ""
    print(f"wrote {files['md']}, {files['json'].name}, {files['png'].name}{extra}")
    return 0 if report.ok else 1
