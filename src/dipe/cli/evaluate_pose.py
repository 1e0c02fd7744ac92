"""``dipe evaluate pose``: the snippet ATE and whole-trajectory errors of a checkpoint on KITTI odometry, the
synthetic benchmark or a video with its poses, beside the three references (:mod:`dipe.evaluation.pose`)."""

from __future__ import annotations

import argparse

from dipe.cli.overrides import overrides_of

__all__ = ["run_pose"]


def _frames_and_K(seq):
    """A frame sequence's image files and pixel intrinsics at their full size, for two-view geometry."""
    from dipe.data.folder import image_size
    from dipe.evaluation.two_view_reference import K_pixels_from_norm

    images = list(seq.frames)
    return images, K_pixels_from_norm(seq.K_norm, *image_size(images[0]))


def run_pose(args: argparse.Namespace) -> int:
    """``dipe evaluate pose`` (its options are registered in :mod:`dipe.cli.evaluate`)."""
    from dipe.data.calib import poses_of_frames, read_poses
    from dipe.data.frames import TargetFrames
    from dipe.data.video import is_video, video_files
    from dipe.evaluation.pose import check_pose_mode, check_pose_options, depth_of_frames, evaluate_pose
    from dipe.inference import (
        DepthEstimator,
        PoseEstimator,
        check_inference_overrides,
        lengths_from_depth,
        resolve_device,
    )

    resolve_device(args.device)
    check_pose_options(args.snippet, args.batch_size)
    overrides = check_inference_overrides(overrides_of(args))
    if args.dataset is None:
        if not is_video(args.data):
            raise ValueError("--dataset is required unless --data is a video file (kitti_odom, synth or video)")
        args.dataset = "video"
    if args.dataset != "video":  # these would be ignored: the dataset's own poses and every frame are used
        given = [flag for flag, on in (("--poses", args.poses is not None), ("--stride", args.stride != 1),
                                       ("--cache", args.cache is not None)) if on]
        if given:
            flags = ", ".join(given)
            raise ValueError(f"{flags}: options of a video's evaluation, ignored by --dataset {args.dataset}")
    if args.dataset == "video":
        if args.poses is None:
            raise ValueError(f"--poses FILE (KITTI format, one pose per frame) is needed to evaluate {args.data}")
        poses = read_poses(args.poses)  # a missing, malformed or NaN file fails before the decoding
        if len(videos := video_files(args.data)) > 1:  # before decoding them all
            raise ValueError(f"--poses describe one video; {args.data} holds {len(videos)}: give one file")
    elif args.sequence is None:
        raise ValueError(f"--sequence is required for --dataset {args.dataset}")
    estimator = PoseEstimator.from_checkpoint(args.checkpoint, device=args.device, overrides=overrides)
    check_pose_mode(estimator.pose_mode, estimator.num_frames, args.pose_mode)
    height, width = getattr(estimator, "height", None), getattr(estimator, "width", None)
    if args.dataset == "video":
        from dipe.data.folder import NoIntrinsicsError
        from dipe.data.video import VideoDataset

        # Two-view geometry needs the intrinsics: a calib.txt beside the video, as training reads them. Without
        # one, a placeholder (normalised, centred) satisfies the dataset and two-view geometry is skipped.
        common = dict(offsets=(0,), height=height, width=width, stride=args.stride, cache=args.cache)
        try:
            dataset = VideoDataset(args.data, "all", **common)
            K_known = True
        except NoIntrinsicsError:
            dataset = VideoDataset(args.data, "all", **common, intrinsics=(1.0, 1.0, 0.5, 0.5))
            K_known = False
        gt = poses_of_frames(poses, dataset.videos[0].indices, args.poses, args.data)
        frames = TargetFrames(dataset)
        images, K_pixels = _frames_and_K(dataset.sequences[0]) if K_known else (None, None)
    elif args.dataset == "kitti_odom":
        from dipe.data.kitti_odometry import KittiOdometryDataset

        try:
            seq = int(args.sequence)
        except ValueError:
            raise ValueError(
                f"--sequence must be a KITTI odometry sequence number, got {args.sequence!r}"
            ) from None
        dataset = KittiOdometryDataset(
            args.data, offsets=(0,), height=height, width=width, camera=args.camera, sequences=[seq]
        )
        gt = dataset.camera_poses(seq, args.camera)
        if gt is None:
            raise FileNotFoundError(f"no ground-truth poses: {args.data / 'poses' / f'{seq:02d}.txt'}")
        gt = gt[: len(dataset)]
        frames = TargetFrames(dataset)
        images = [dataset.image_path(seq, f.frame, f.camera) for f in dataset.frames]
        K_pixels = dataset.projection(seq, args.camera)[:, :3]
    else:
        from dipe.data.folder import FolderDataset

        dataset = FolderDataset(
            args.data / args.split / args.sequence, offsets=(0,), height=height, width=width
        )
        seq = dataset.sequences[0]
        if seq.poses is None:
            raise FileNotFoundError(f"no ground-truth poses: {seq.folder / 'poses.txt'}")
        gt = seq.poses
        frames = TargetFrames(dataset)
        images, K_pixels = _frames_and_K(seq)
    two_view = None
    if args.two_view and images is None:
        print(f"two-view reference skipped: no intrinsics for {args.data} (a calib.txt beside it gives them)")
    elif args.two_view:
        from dipe.evaluation.two_view_reference import two_view_pairs

        two_view = two_view_pairs(images, K_pixels)
    from dipe.inference import needs_two_view

    on_prior = needs_two_view(estimator)
    if on_prior and two_view is None:
        from dipe.cli import UserError

        why = ("drop --no-two-view" if not args.two_view else
               f"put the clip's calib.txt beside {args.data} (P0 or K line), as for training" if images is None
               else "install opencv-python-headless")
        raise UserError(
            f"{args.checkpoint}: this pose network was trained on two-view geometry (objective.pose_prior: "
            f"two_view) and needs it to give poses; {why}"
        )
    report = evaluate_pose(
        estimator.predict,
        frames,
        gt,
        mode=estimator.pose_mode,
        num_frames=estimator.num_frames if estimator.pose_mode == "all" else 2,
        snippet_length=args.snippet,
        batch_size=args.batch_size,
        out_dir=args.out,
        two_view=two_view,
        pose_prior=two_view if on_prior else None,
        prior=estimator.pose_prior if on_prior else "two_view",
        depth_fn=depth_of_frames(DepthEstimator.from_checkpoint(args.checkpoint, args.device, overrides), frames)
        if lengths_from_depth(estimator) else None,  # each step's length from the depth
    )
    print(report.markdown())
    print(
        f"wrote {args.out / 'metrics.json'}, metrics.md, trajectory.png, trajectory_pred.kitti.txt and "
        "trajectory_gt.kitti.txt (unaligned estimate, ground truth; .tum.txt too)"
    )
    return 0
