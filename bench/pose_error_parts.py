"""What part of a pose result's error is its rotation, its direction of travel or its step lengths: the
estimate's parts mixed with the ground truth's, each mix scored in the 5-frame snippet ATE
(:mod:`dipe.evaluation.pose_parts`).

    python bench/pose_error_parts.py POSE_DIR [POSE_DIR ...]

A POSE_DIR is what a pose evaluation writes (``dipe evaluate pose --out``, a demo run's ``eval/pose/SEQ``,
a fit's ``pose``): it holds ``trajectory_pred.kitti.txt`` and ``trajectory_gt.kitti.txt``. Prints, per
folder, the per-step median errors and one table row per mix.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dirs", nargs="+", type=Path, metavar="POSE_DIR")
    p.add_argument("--snippet", type=int, default=5, help="snippet length (default 5, the paper's)")
    args = p.parse_args(argv)

    from dipe.evaluation.pose_parts import pose_error_parts
    from dipe.evaluation.report import markdown_table
    from dipe.evaluation.trajectory_io import read_kitti_poses

    for d in args.dirs:
        files = [d / "trajectory_pred.kitti.txt", d / "trajectory_gt.kitti.txt"]
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            print(f"pose_error_parts: {', '.join(missing)} not found (a pose evaluation's folder?)", file=sys.stderr)
            return 2
        parts = pose_error_parts(read_kitti_poses(files[0]), read_kitti_poses(files[1]), args.snippet)
        print(f"## {d}\n")
        print(f"Per step, median: rotation {parts.rotation_error_deg:.3f} deg off, direction of travel "
              f"{parts.direction_error_deg:.2f} deg off; step lengths' correlation with the truth's "
              f"{parts.length_correlation:.3f}.\n")
        header = ["rotation", "direction", "length", f"ATE, {args.snippet}-frame snippets (m)"]
        print(markdown_table(header, parts.rows()))
        print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
