"""Depth of a model trained on a video, on the real KITTI raw sample's frames against their Velodyne depth,
beside the row prior (mean ground-truth depth per image row): the depth half of docs/results.md's
"Your own video" section.

    python bench/video_depth_raw.py --checkpoint runs/kitti07/train/checkpoints/last.ckpt \\
        [--data ../shared/data/kitti_raw_sample] [--data.height 192 --data.width 640] [--out runs/kitti07/depth_raw]

The sample has Velodyne scans for frames 0, 3, ..., 39. The row prior is built from the scans of frames
0-18 and the predictors are scored on frames 21-39 (Garg crop, 1e-3-80 m, per-image median scaling,
the published pixel convention), so the prior never sees the images it is scored on. A third reference is
one depth for every pixel: under median scaling it is the floor a model must beat to show that it tells
near from far. On this sample (trucks alongside) it beats the row prior. Its figures go to
``OUT/constant.json``. With
``--video OUT.mp4`` the script also writes the sample's 40 frames as an mp4 with its calib.txt beside it,
for ``dipe check``.

Given ``--checkpoint`` more than once, the predictor is the models' ensemble
(:class:`dipe.inference.DepthEnsemble`): what their seeds share, without what they disagree on. ``--grey``
feeds the network the frames in grey (luma, repeated to three channels), as a model fitted on a grey clip
such as KITTI 07's camera 0 saw them in training. ``--post-process`` averages each prediction with that of the
flipped image. ``--adapt-bn`` recomputes the depth network's batch-norm statistics from the unscored frames
0-20 before scoring (AdaBN, a test-time adaptation that needs no training).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from fractions import Fraction
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT.parent / "shared" / "data" / "kitti_raw_sample"
DRIVE = "2011_09_26/2011_09_26_drive_sample_sync"
PRIOR_FRAMES = list(range(0, 19, 3))
EVAL_FRAMES = list(range(21, 40, 3))
ADAPT_FRAMES = list(range(0, 21))


def write_video(data: Path, out: Path) -> None:
    import av
    from PIL import Image

    from dipe.data.calib import write_calib
    from dipe.data.ground_truth import read_raw_calib

    frames = sorted((data / DRIVE / "image_02" / "data").glob("*.png"))
    out.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(out), mode="w", format="mp4") as container:
        stream = container.add_stream("libx264", rate=Fraction(10))
        stream.options = {"crf": "12"}
        stream.pix_fmt = "yuv420p"
        with Image.open(frames[0]) as first:
            stream.width, stream.height = first.size[0] - first.size[0] % 2, first.size[1] - first.size[1] % 2
        for path in frames:
            rgb = np.array(Image.open(path).convert("RGB"))[: stream.height, : stream.width]
            for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    K = read_raw_calib(data / "2011_09_26").P_rect[2][:, :3]
    write_calib(out.parent / "calib.txt", K, key="P2")
    print(f"wrote {out} ({len(frames)} frames, {stream.width}x{stream.height}) and {out.parent / 'calib.txt'}")


def add_size_arguments(p: argparse.ArgumentParser) -> None:
    """``--data.height``/``--data.width``, the override syntax ``dipe predict`` takes, for the depth benches."""
    p.add_argument("--data.height", dest="height", type=int, help="the network's input height at inference")
    p.add_argument("--data.width", dest="width", type=int, help="and width (default: the size it was trained at)")


def size_overrides(args: argparse.Namespace) -> dict[str, int]:
    """``--data.height``/``--data.width``, as ``dipe predict`` takes them: the estimator's overrides."""
    return {k: v for k, v in (("data.height", args.height), ("data.width", args.width)) if v is not None}


def grey_input(predict_batch):
    """``predict_batch`` fed ``[B, 3, H, W]`` RGB as its luma, repeated to three channels."""
    import torch

    from dipe.two_view import LUMA

    weights = torch.tensor(LUMA).view(1, 3, 1, 1)

    def of_grey(images):
        return predict_batch((images * weights).sum(dim=1, keepdim=True).expand(-1, 3, -1, -1))
    return of_grey


def adapt_batch_norm(estimator, images) -> int:
    """Replace the depth network's batch-norm running statistics by those of ``images`` ``[N, 3, H, W]``
    (one pass in training mode, a plain average); returns how many layers changed."""
    import torch

    layers = [m for m in estimator.depth_net.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    for m in layers:
        m.reset_running_stats()
        m.momentum = None  # cumulative average: over one pass, exactly these images' statistics
    estimator.depth_net.train()
    with torch.no_grad():
        estimator.predict_disp(images)
    estimator.depth_net.eval()
    return len(layers)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, action="append",
                   help="repeatable: several checkpoints are scored as their ensemble")
    p.add_argument("--grey", action="store_true", help="predict from the frames in grey, repeated to RGB")
    p.add_argument("--post-process", action="store_true",
                   help="average with the flipped image's prediction, as dipe evaluate depth --post-process")
    p.add_argument("--adapt-bn", action="store_true",
                   help="batch-norm statistics from the unscored frames 0-20 (AdaBN) before scoring")
    p.add_argument("--data", type=Path, default=SAMPLE)
    add_size_arguments(p)
    p.add_argument("--out", type=Path, default=ROOT / "runs" / "kitti07" / "depth_raw")
    p.add_argument("--video", type=Path, help="also write the sample's frames as this mp4 (+ calib.txt)")
    args = p.parse_args(argv)
    if args.video is not None:
        write_video(args.data, args.video)
    if args.checkpoint is None:
        return 0

    import torch

    from dipe.data.kitti import KittiRawDataset
    from dipe.data.splits import SplitEntry, write_split
    from dipe.evaluation.depth import DEPTH_METRICS, DepthOptions, evaluate_depth
    from dipe.evaluation.row_prior import row_depth_prior
    from dipe.inference import DepthEnsemble, DepthEstimator

    try:
        members = [DepthEstimator.from_checkpoint(c, device="cpu", overrides=size_overrides(args))
                   for c in args.checkpoint]
        estimator = members[0] if len(members) == 1 else DepthEnsemble(members)
    except ValueError as e:  # a size the encoder cannot take, members of two sizes: one line, no traceback
        p.error(str(e))
    predict = grey_input(estimator.predict_batch) if args.grey else estimator.predict_batch
    with tempfile.TemporaryDirectory() as tmp:
        def dataset(frames: list[int], name: str, depth: str | None = "velodyne") -> KittiRawDataset:
            split = Path(tmp) / f"{name}.txt"
            write_split(split, [SplitEntry(DRIVE, f, "l") for f in frames])
            return KittiRawDataset(
                args.data, split, offsets=(0,), height=estimator.height, width=estimator.width,
                depth=depth, legacy_minus_one=True,
            )

        if args.adapt_bn:
            adapt_set = dataset(ADAPT_FRAMES, "adapt", depth=None)  # scans only every third frame
            images = torch.stack([adapt_set[i].frames[0] for i in range(len(adapt_set))])
            for m in members:
                n = adapt_batch_norm(m, images)
            print(f"batch-norm statistics of {n} layers from frames {ADAPT_FRAMES[0]}-{ADAPT_FRAMES[-1]}")
        prior_set = dataset(PRIOR_FRAMES, "prior")
        prior = row_depth_prior(prior_set[i].depth for i in range(len(prior_set)))
        options = DepthOptions(
            post_process=args.post_process,
            ground_truth="KITTI raw sample Velodyne scans of frames 21-39 in camera 2, published pixel convention; "
            "row prior from the scans of frames 0-18"
        )
        eval_set = dataset(EVAL_FRAMES, "eval")
        report = evaluate_depth(predict, eval_set, options, reference_prior=prior, out_dir=args.out)
        constant = evaluate_depth(lambda images: torch.ones_like(images[:, :1]), eval_set, options)
    print(report.markdown().rstrip("\n"))
    print("| reference: one depth for every pixel | " + " | ".join(f"{constant.metrics[k]:.3f}" for k in DEPTH_METRICS)
          + " |")
    (args.out / "constant.json").write_text(json.dumps(constant.metrics, indent=1) + "\n")
    print(f"wrote {args.out}/metrics.json, metrics.md, per_image.csv, constant.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
