"""``dipe kitti splits|export-gt``: fetch the split lists, export Velodyne ground truth for a split."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers) -> None:
    parser = subparsers.add_parser("kitti", help="KITTI helpers: split lists and ground truth")
    sub = parser.add_subparsers(dest="kitti_command", metavar="ACTION", required=True)

    p = sub.add_parser("splits", help="download the KITTI split lists (checksummed) into a folder")
    p.add_argument("--out", required=True, type=Path, help="folder to put the split lists in")
    p.add_argument("--base-url", default=None, help="where to download from (default: the DiPE release)")
    p.set_defaults(func=_splits)

    p = sub.add_parser("export-gt", help="project the Velodyne scans of a split into camera 2, into one .npz")
    p.add_argument("--data", required=True, type=Path, help="KITTI raw root (holding the date folders)")
    p.add_argument("--split", required=True, help="split file, or a split name in --splits-dir")
    p.add_argument("--splits-dir", type=Path, default=None, help="folder of split files")
    p.add_argument("--out", required=True, type=Path, help="output .npz")
    p.add_argument(
        "--legacy-minus-one",
        action="store_true",
        help="shift by one pixel as the KITTI devkit / Monodepth2 do (for comparing with published numbers)",
    )
    p.set_defaults(func=_export_gt)


def _splits(args: argparse.Namespace) -> int:
    from dipe.cli import UserError
    from dipe.data.splits import SPLITS_URL, SplitsUnavailableError, fetch_splits

    try:
        paths = fetch_splits(args.out, base_url=args.base_url or SPLITS_URL)
    except SplitsUnavailableError as exc:
        raise UserError(str(exc)) from None
    print(f"{len(paths)} split files verified in {args.out}")
    return 0


def _export_gt(args: argparse.Namespace) -> int:
    from dipe.data.ground_truth import export_ground_truth
    from dipe.data.splits import read_split, resolve_split

    if args.out.suffix != ".npz":
        raise ValueError(f"--out must end in .npz, got {args.out}")
    entries = read_split(resolve_split(args.split, args.splits_dir))
    items = export_ground_truth(args.data, entries, args.out, legacy_minus_one=args.legacy_minus_one)
    points = sum(int((i.depth > 0).sum()) for i in items)
    print(f"wrote {args.out}: {len(items)} images, {points / max(len(items), 1):.0f} depth pixels per image")
    return 0
