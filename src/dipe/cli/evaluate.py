"""``dipe evaluate depth|pose``: thin wrappers over :mod:`dipe.evaluation.depth` and ``.pose``."""

from __future__ import annotations

import argparse
from pathlib import Path

from dipe.cli.evaluate_pose import run_pose
from dipe.cli.overrides import INFERENCE_OVERRIDES_HELP, accept_overrides, overrides_of

_OVERRIDES_TEXT = (
    f"Config overrides of the checkpoint's model: {INFERENCE_OVERRIDES_HELP} (e.g. --data.height 320 "
    "--data.width 1024 evaluates the network at that input size)."
)


def register(subparsers) -> None:
    parser = subparsers.add_parser("evaluate", help="evaluate depth or pose on a benchmark")
    sub = parser.add_subparsers(dest="evaluate_command", metavar="TASK", required=True)

    p = sub.add_parser(
        "depth",
        help="depth metrics (docs/method.md#depth-evaluation); metrics.json, metrics.md, per_image.csv",
        description=_OVERRIDES_TEXT,
    )
    accept_overrides(p)
    p.add_argument(
        "--checkpoint", "--model", dest="checkpoint", type=Path,
        help="a dipe train checkpoint, a model folder or a published model's name (`dipe models`)",
    )
    p.add_argument(
        "--pred-disps",
        type=Path,
        default=None,
        help="score saved predictions instead of a network: .npy [N, H, W] disparities (depth = 1/disp), one "
        "per split image in split order (Monodepth2's saved format)",
    )
    p.add_argument(
        "--save-pred-disps", type=Path, default=None, help="write the scored disparities as .npy [N, H, W]"
    )
    p.add_argument("--dataset", required=True, choices=["kitti", "synth", "folder"])
    p.add_argument("--data", required=True, type=Path, help="dataset root")
    p.add_argument(
        "--split", default=None, help="kitti: split file or name (eigen); synth/folder: split folder"
    )
    p.add_argument("--splits-dir", type=Path, default=None, help="folder of KITTI split files")
    p.add_argument("--out", required=True, type=Path)
    p.add_argument(
        "--gt", type=Path, default=None, help="kitti: ground truth exported by `dipe kitti export-gt`"
    )
    p.add_argument("--improved-gt", action="store_true", help="kitti: use the depth benchmark's improved GT")
    p.add_argument(
        "--gt-convention",
        choices=["published", "corrected"],
        default=None,
        help="kitti Velodyne GT: 'published' (default; the KITTI devkit's and Monodepth2's projection, one "
        "pixel up-left, as the paper's tables used) or 'corrected' (the projection's own pixel)",
    )
    p.add_argument("--eigen-crop", action="store_true", help="Eigen's crop instead of Garg's")
    p.add_argument("--no-crop", action="store_true", help="no crop at all")
    p.add_argument(
        "--cap", type=float, default=80.0, help="maximum depth in metres (80; 50 for the 50 m cap)"
    )
    p.add_argument("--no-median-scaling", action="store_true")
    p.add_argument(
        "--fixed-scale", type=float, default=1.0, help="multiply predictions (e.g. 5.4 for stereo)"
    )
    p.add_argument("--post-process", action="store_true", help="average with the flipped image's prediction")
    p.add_argument("--motion-labels", type=Path, default=None, help="kitti eigen: moving-object label folder")
    p.add_argument("--intrinsics", default=None, help="folder: fx,fy,cx,cy in pixels")
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--device", default="auto")
    p.set_defaults(func=_depth)

    p = sub.add_parser(
        "pose",
        help="snippet ATE and full-trajectory errors on one sequence; the unaligned estimate and the ground "
        "truth as KITTI and TUM trajectory files",
        description=_OVERRIDES_TEXT,
    )
    accept_overrides(p)
    p.add_argument(
        "--checkpoint", "--model", dest="checkpoint", required=True, type=Path,
        help="a dipe train checkpoint, a model folder or a published model's name (`dipe models`)",
    )
    p.add_argument(
        "--dataset", default=None, choices=["kitti_odom", "synth", "video"],
        help="default: video when --data is a video file, else required",
    )
    p.add_argument("--data", required=True, type=Path, help="dataset root, or a video file (with --poses)")
    p.add_argument("--sequence", help="kitti_odom: 09 or 10; synth: the sequence folder name")
    p.add_argument(
        "--poses", type=Path, help="video: ground-truth camera-to-world poses, KITTI format, one line per frame"
    )
    p.add_argument("--stride", type=int, default=1, help="video: every N-th frame (the poses are of every frame)")
    p.add_argument("--cache", type=Path, default=None, help="video: decoded-frame cache (default runs/video_cache)")
    p.add_argument("--split", default="test", help="synth: split folder (default test)")
    p.add_argument("--camera", type=int, default=2, choices=[0, 2], help="kitti_odom: 2 colour, 0 greyscale")
    p.add_argument(
        "--pose-mode", choices=["pairs", "all"], default=None, help="refuse a checkpoint of another mode"
    )
    p.add_argument("--snippet", type=int, default=5, help="snippet length for the ATE (5)")
    p.add_argument(
        "--no-two-view", dest="two_view", action="store_false",
        help="leave out the classical two-view reference (OpenCV; about 0.2 s per full-size KITTI frame)",
    )
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--device", default="auto")
    p.set_defaults(func=run_pose)


def _options(args: argparse.Namespace):
    from dipe.evaluation.depth import DepthOptions

    if args.eigen_crop and args.no_crop:
        raise ValueError("--eigen-crop and --no-crop exclude each other")
    return DepthOptions(
        crop="eigen" if args.eigen_crop else "none" if args.no_crop else "garg",
        max_depth=args.cap,
        median_scaling=not args.no_median_scaling,
        fixed_scale=args.fixed_scale,
        post_process=args.post_process,
        batch_size=args.batch_size,
    )


def _with_exported_gt(dataset, gt_path: Path):
    """Yield the dataset's samples with depth from an exported ``.npz`` (checked to match the split)."""
    import torch

    from dipe.data.ground_truth import load_ground_truth

    items = load_ground_truth(gt_path)
    if len(items) != len(dataset):
        raise ValueError(f"{gt_path} holds {len(items)} images but the split has {len(dataset)}")
    for i, e in enumerate(dataset.entries):
        expected = f"{e.folder} {e.frame:010d}"
        if items[i].name != expected:
            raise ValueError(f"{gt_path}: image {i} is {items[i].name!r}, the split says {expected!r}")

    class _Joined:
        def __len__(self):
            return len(dataset)

        def __iter__(self):
            for i in range(len(dataset)):
                yield dataset[i].with_(depth=torch.from_numpy(items[i].depth)[None])

    return _Joined()


def _synth_row_prior(root: Path):
    """Mean training depth per image row, from the synthetic benchmark's ``train/*/depth/*.png``."""
    from dipe.evaluation.row_prior import synth_row_prior

    return synth_row_prior(root, "train")


_GT_TEXT = {
    "published": "KITTI Velodyne scans projected into camera 2, published pixel convention (KITTI devkit and "
    "Monodepth2: one pixel up-left; the paper's tables use it); --gt-convention corrected for the projection's "
    "own pixel",
    "corrected": "KITTI Velodyne scans projected into camera 2, corrected pixel convention (the projection's own "
    "pixel; not comparable with published tables); --gt-convention published for the tables' convention",
}


def _load_pred_disps(path: Path):
    import numpy as np

    if not path.is_file():
        raise FileNotFoundError(f"--pred-disps file not found: {path}")
    try:
        disps = np.load(path, allow_pickle=False, mmap_mode="r")
    except (ValueError, OSError) as exc:
        raise ValueError(f"{path}: not a .npy array of disparities ({exc})") from None
    if not isinstance(disps, np.ndarray):  # an .npz archive: name what it holds rather than "shape None"
        names = ", ".join(disps.files) or "no arrays"
        disps.close()
        raise ValueError(
            f"{path}: an .npz archive ({names}); expected one .npy array of disparities [N, H, W] (numpy.save)"
        )
    if disps.ndim != 3:
        raise ValueError(f"{path}: expected disparities [N, H, W], got shape {disps.shape}")
    return disps


def _save_pred_disps(path: Path, disps) -> None:
    import numpy as np

    from dipe.atomic import atomic_write

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.save(f, disps.astype(np.float32))

    atomic_write(path, write)


def _depth(args: argparse.Namespace) -> int:
    options = _options(args)
    from dipe.evaluation.depth import KITTI_MOTION_CLASSES, evaluate_depth
    from dipe.evaluation.motion_labels import motion_label_loader
    from dipe.inference import DepthEstimator, check_inference_overrides, resolve_device

    resolve_device(args.device)  # a bad name or a missing GPU fails now, not after the model has loaded
    overrides = check_inference_overrides(overrides_of(args))
    if args.out.exists() and not args.out.is_dir():
        raise NotADirectoryError(f"--out must be a folder: {args.out}")
    if (save := args.save_pred_disps) and (save.is_dir() or (save.parent.exists() and not save.parent.is_dir())):
        raise ValueError(f"--save-pred-disps must name a file in a folder, got {save}")  # written after the evaluation
    if (args.checkpoint is None) == (args.pred_disps is None):
        raise ValueError("give --checkpoint (a network to run) or --pred-disps (saved predictions), one of them")
    if overrides and args.pred_disps is not None:
        raise ValueError(
            f"--{next(iter(overrides))}: saved --pred-disps have their own size; overrides need --checkpoint"
        )
    if args.gt is not None and args.improved_gt:
        raise ValueError("give --gt FILE or --improved-gt, not both (each names the ground truth)")
    if args.dataset != "kitti" and (args.gt is not None or args.improved_gt):
        raise ValueError(f"--gt and --improved-gt are KITTI ground truth; {args.dataset} data has its own depth maps")
    if args.gt_convention is not None and (args.dataset != "kitti" or args.gt or args.improved_gt):
        raise ValueError("--gt-convention is for KITTI Velodyne ground truth (not --gt, --improved-gt, synth, folder)")
    pred_disps = estimator = None
    if args.pred_disps is not None:
        pred_disps = _load_pred_disps(args.pred_disps)
        height, width = int(pred_disps.shape[1]), int(pred_disps.shape[2])
    else:
        estimator = DepthEstimator.from_checkpoint(args.checkpoint, device=args.device, overrides=overrides)
        height, width = estimator.height, estimator.width
    prior = labels_fn = classes = None
    if args.dataset == "kitti":
        from dipe.data.kitti import KittiRawDataset

        if args.split is None:
            raise ValueError("--split is required for kitti (e.g. eigen, or a split file)")
        depth = None if args.gt else "improved" if args.improved_gt else "velodyne"
        convention = args.gt_convention or "published"
        if args.gt:
            options.ground_truth = (
                f"exported file {args.gt} (its pixel convention is the one chosen at export; "
                "`dipe kitti export-gt --legacy-minus-one` gives the published one)"
            )
        elif args.improved_gt:
            options.ground_truth = "the KITTI depth benchmark's improved ground truth (proj_depth/groundtruth)"
        else:
            options.ground_truth = _GT_TEXT[convention]
        dataset = KittiRawDataset(
            args.data,
            args.split,
            offsets=(0,),
            height=height,
            width=width,
            splits_dir=args.splits_dir,
            depth=depth,
            legacy_minus_one=depth == "velodyne" and convention == "published",
        )
        samples = _with_exported_gt(dataset, args.gt) if args.gt else dataset
        if args.motion_labels is not None:
            labels_fn = motion_label_loader(args.motion_labels, len(dataset))
            classes = KITTI_MOTION_CLASSES
    else:
        if args.motion_labels is not None:
            raise ValueError("--motion-labels is for --dataset kitti (the synthetic benchmark has its own)")
        split = args.split or "test"
        options.ground_truth = f"the {args.dataset} dataset's depth maps"
        if args.dataset == "synth":
            try:
                from dipe.data.synth import SynthDataset
            except ImportError as exc:
                raise ValueError(f"the synthetic dataset is not available in this install ({exc})") from None
            prior = _synth_row_prior(args.data)
            samples = SynthDataset(args.data, split, offsets=(0,), height=height, width=width)
        else:
            from dipe.data.folder import FolderDataset

            samples = FolderDataset(
                args.data, args.split, offsets=(0,), height=height, width=width, intrinsics=args.intrinsics
            )
    report = evaluate_depth(
        estimator.predict_batch if estimator is not None else None,
        samples,
        options,
        classes=classes,
        labels_fn=labels_fn,
        reference_prior=prior,
        out_dir=args.out,
        pred_disps=pred_disps,
        keep_disps=args.save_pred_disps is not None,
    )
    if args.save_pred_disps is not None:
        _save_pred_disps(args.save_pred_disps, report.pred_disps)
    print(report.markdown())
    print(f"wrote {args.out / 'metrics.json'}, metrics.md, per_image.csv")
    if args.save_pred_disps is not None:
        print(f"wrote {args.save_pred_disps} ({len(report.pred_disps)} disparities, depth = 1/disparity)")
    return 0
