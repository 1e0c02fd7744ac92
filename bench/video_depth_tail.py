"""Depth of a model fitted on the KITTI 07 clip, on the clip's own held-out frames: the question "did the
fit learn the depth of its street?", beside the raw sample's "does it carry to another street?"
(bench/video_depth_raw.py).

    python bench/video_depth_tail.py --checkpoint runs/fit07_s0/train/checkpoints/last.ckpt \\
        [--data ../shared/data/kitti_odom_sample] [--data.height 192 --data.width 640] [--out runs/fit07_s0/depth_tail]

The odometry sample has no depth sensor, so the ground truth is points triangulated with the ground-truth
poses, which no fit sees (:mod:`dipe.evaluation.triangulated_depth`, tracks over 5 frames). The lowest
points lie 1.5-1.6 m below the camera, the road for a camera mounted at 1.65 m.

Scored frames: 144-154 (tracked to 149-159), in the tail that ``dipe fit`` holds out; frames 0-142 train
it. Each predictor's depth is median-scaled per image at the points. AbsRel, RMSE log and delta < 1.25
are taken over the points of all scored frames. References: one depth for every pixel, the row prior
(mean triangulated depth per image row, from the same kind of points on training frames 0-137) and, with
``--untrained``, the network before training. With ``--ensemble``, the checkpoints' ensemble
(:class:`dipe.inference.DepthEnsemble`) is scored beside them.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from video_depth_raw import add_size_arguments, size_overrides  # noqa: E402

SAMPLE = ROOT.parent / "shared" / "data" / "kitti_odom_sample"
TAIL = range(144, 160)  # the held-out tail; tracks start at 144-154
PRIOR_FRAMES = range(0, 143)  # the training frames; tracks start at 0-137


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, action="append", required=True, help="repeatable")
    p.add_argument("--data", type=Path, default=SAMPLE)
    add_size_arguments(p)
    p.add_argument("--out", type=Path, help="write depth_tail.json here")
    p.add_argument("--untrained", action="store_true",
                   help="also score the first checkpoint's network with its parameters reset (seed 0)")
    p.add_argument("--ensemble", action="store_true", help="also score the checkpoints' ensemble")
    args = p.parse_args(argv)

    import torch

    from dipe.data.calib import projection_matrix, read_kitti_calib, read_poses
    from dipe.evaluation.triangulated_depth import held_out_depth
    from dipe.inference import DepthEnsemble, DepthEstimator
    from dipe.two_view import read_grey

    seq = args.data / "sequences" / "07"
    K = projection_matrix(read_kitti_calib(seq / "calib.txt"), "P0", seq / "calib.txt")[:, :3]
    poses = read_poses(args.data / "poses" / "07.txt")
    frames = sorted((seq / "image_0").glob("*.png"))[:160]
    size = size_overrides(args)
    try:
        estimators = {str(c): DepthEstimator.from_checkpoint(c, device="cpu", overrides=size) for c in args.checkpoint}
    except ValueError as e:  # a size the encoder cannot take: one line, no traceback
        p.error(str(e))
    if args.ensemble:
        estimators["ensemble"] = DepthEnsemble(list(estimators.values()))
    if args.untrained:
        torch.manual_seed(0)
        untrained = DepthEstimator.from_checkpoint(args.checkpoint[0], device="cpu", overrides=size)
        for module in untrained.depth_net.modules():
            if hasattr(module, "reset_parameters"):
                module.reset_parameters()
        estimators["untrained network"] = untrained

    def depth_map(est):
        def of_frame(t: int) -> np.ndarray:
            grey = read_grey(frames[t])
            rgb = torch.from_numpy(np.repeat(grey[None, None], 3, axis=1).astype(np.float32) / 255.0)
            return est.predict_batch(rgb)[0, 0].numpy()
        return of_frame

    result = held_out_depth({n: depth_map(e) for n, e in estimators.items()}, frames, K, poses, TAIL, PRIOR_FRAMES)
    print(f"frames {result.frames[0]}-{result.frames[-1]} of KITTI 07, {result.points} triangulated points")
    print("| predictor | abs_rel | rmse_log | a1 |\n| --- | --- | --- | --- |")
    for name, r in result.results.items():
        print(f"| {name} | {r['abs_rel']:.3f} | {r['rmse_log']:.3f} | {r['a1']:.3f} |")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "depth_tail.json").write_text(
            json.dumps({"points": result.points, "results": result.results}, indent=1) + "\n"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
