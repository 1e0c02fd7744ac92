"""Depth of a model fitted on the KITTI 07 clip, on the clip's own held-out frames: the question "did the
fit learn the depth of its street?", beside the raw sample's "does it carry to another street?"
(bench/video_depth_raw.py).

    python bench/video_depth_tail.py --checkpoint runs/fit07_s0/train/checkpoints/last.ckpt \\
        [--data ../shared/data/kitti_odom_sample] [--out runs/fit07_s0/depth_tail]

The odometry sample has no depth sensor, so the ground truth is triangulated: KLT tracks chained from
frame t to t + 5, triangulated with the ground-truth poses (which no fit sees), kept where the two rays
meet at 1 degree or more (depth error about 4% for a 0.5 px track error) and reproject within 1 px. These
points lie mostly off the direction of travel (parked cars, walls, the road's edges); moving objects are
not removed. The lowest points lie 1.5-1.6 m below the camera, the road for a camera mounted at 1.65 m.

Scored frames: 144-154 (tracked to 149-159), in the tail that ``dipe fit`` holds out; frames 0-142 train
it. Each predictor's depth is median-scaled per image at the points. AbsRel, RMSE log and delta < 1.25
are taken over the points of all scored frames. References: one depth for every pixel, the row prior
(mean triangulated depth per image row, from the same kind of points on training frames 0-137) and, with
``--untrained``, the network before training.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT.parent / "shared" / "data" / "kitti_odom_sample"
GAP = 5
MIN_ANGLE_DEG = 1.0
MAX_REPROJ_PX = 1.0
TAIL = range(144, 155)
PRIOR_FRAMES = range(0, 138)


def chained_tracks(greys: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Corners of the first image tracked frame to frame to the last (each step checked forward-backward
    within 1 px, as :mod:`dipe.two_view` tracks): pixels ``[N, 2]`` in the first and in the last."""
    import cv2

    from dipe.two_view import TwoViewConfig

    cfg = TwoViewConfig()
    corners = cv2.goodFeaturesToTrack(greys[0], cfg.max_corners, cfg.quality, cfg.min_distance)
    if corners is None:
        return np.zeros((0, 2)), np.zeros((0, 2))
    start = corners.reshape(-1, 2).astype(np.float32)
    now = start.copy()
    alive = np.ones(len(start), bool)
    lk = dict(winSize=(cfg.window, cfg.window), maxLevel=cfg.max_level)
    H, W = greys[0].shape
    for a, b in zip(greys[:-1], greys[1:], strict=True):
        nxt, st, _ = cv2.calcOpticalFlowPyrLK(a, b, now.reshape(-1, 1, 2), None, **lk)
        back, st_back, _ = cv2.calcOpticalFlowPyrLK(b, a, nxt, None, **lk)
        nxt, back = nxt.reshape(-1, 2), back.reshape(-1, 2)
        inside = (nxt[:, 0] >= 0) & (nxt[:, 0] <= W - 1) & (nxt[:, 1] >= 0) & (nxt[:, 1] <= H - 1)
        alive &= (st.ravel() == 1) & (st_back.ravel() == 1) & (np.linalg.norm(back - now, axis=1) < cfg.fb_px) & inside
        now = nxt
    return start[alive].astype(np.float64), now[alive].astype(np.float64)


def triangulated_points(greys: list[np.ndarray], K, T_ab) -> tuple[np.ndarray, np.ndarray]:
    """Pixels ``[N, 2]`` of the first image and their metric depth ``[N]``, from tracks through ``greys``
    and the pose ``T_{a->b}`` of the last image relative to the first."""
    import cv2

    p0, p1 = chained_tracks(greys)
    if not len(p0):
        return np.zeros((0, 2)), np.zeros(0)
    X = cv2.triangulatePoints(K @ np.eye(4)[:3], K @ T_ab[:3], p0.T.astype(np.float64), p1.T.astype(np.float64))
    X = X[:3] / X[3]
    Xb = T_ab[:3, :3] @ X + T_ab[:3, 3:4]
    # The rays from both camera centres to each point: keep wide angles and small reprojection errors.
    c_b = -T_ab[:3, :3].T @ T_ab[:3, 3]
    ray_b = X - c_b[:, None]
    cos = (X * ray_b).sum(0) / (np.linalg.norm(X, axis=0) * np.linalg.norm(ray_b, axis=0))
    angle = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    with np.errstate(divide="ignore", invalid="ignore"):
        reproj_a = np.linalg.norm(((K @ X)[:2] / (K @ X)[2]).T - p0, axis=1)
        reproj_b = np.linalg.norm(((K @ Xb)[:2] / (K @ Xb)[2]).T - p1, axis=1)
    depth = X[2]
    good = (
        (Xb[2] > 0) & (angle >= MIN_ANGLE_DEG) & (np.maximum(reproj_a, reproj_b) <= MAX_REPROJ_PX)
        & (depth > 1.0) & (depth < 80.0)
    )
    return p0[good].astype(np.float64), depth[good]


def scores(pred: np.ndarray, gt: np.ndarray) -> tuple[float, float, float]:
    """AbsRel, RMSE log and delta < 1.25 of ``pred`` median-scaled to ``gt``, summed (not averaged)."""
    pred = pred * np.median(gt) / np.median(pred)
    ratio = np.maximum(pred / gt, gt / pred)
    return float(np.sum(np.abs(pred - gt) / gt)), float(np.sum(np.log(pred / gt) ** 2)), float(np.sum(ratio < 1.25))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, action="append", required=True, help="repeatable")
    p.add_argument("--data", type=Path, default=SAMPLE)
    p.add_argument("--out", type=Path, help="write depth_tail.json here")
    p.add_argument("--untrained", action="store_true",
                   help="also score the first checkpoint's network with its parameters reset (seed 0)")
    args = p.parse_args(argv)

    import torch

    from dipe.data.calib import projection_matrix, read_kitti_calib, read_poses
    from dipe.inference import DepthEstimator
    from dipe.two_view import read_grey

    seq = args.data / "sequences" / "07"
    K = projection_matrix(read_kitti_calib(seq / "calib.txt"), "P0", seq / "calib.txt")[:, :3]
    poses = read_poses(args.data / "poses" / "07.txt")
    frames = sorted((seq / "image_0").glob("*.png"))
    if len(frames) < TAIL.stop + GAP:
        raise SystemExit(f"{seq / 'image_0'}: needs frames 0-{TAIL.stop + GAP - 1}, has {len(frames)}")
    grey = {}

    def image(t: int) -> np.ndarray:
        if t not in grey:
            grey[t] = read_grey(frames[t])
        return grey[t]

    def points(t: int):
        T_ab = np.linalg.inv(poses[t + GAP]) @ poses[t]
        return triangulated_points([image(k) for k in range(t, t + GAP + 1)], K, T_ab)

    H, W = image(0).shape
    rows_sum, rows_n = np.zeros(H), np.zeros(H)
    for t in PRIOR_FRAMES:
        xy, d = points(t)
        r = np.clip(np.round(xy[:, 1]).astype(int), 0, H - 1)
        np.add.at(rows_sum, r, d)
        np.add.at(rows_n, r, 1)
    filled = rows_n > 0
    row_prior = np.interp(np.arange(H), np.flatnonzero(filled), rows_sum[filled] / rows_n[filled])
    tail = {t: points(t) for t in TAIL}
    n = sum(len(d) for _, d in tail.values())

    predictors = {"one depth for every pixel": lambda t, xy: np.ones(len(xy)),
                  "row prior (training frames' points)": lambda t, xy: row_prior[np.round(xy[:, 1]).astype(int)]}
    estimators = {str(ck): DepthEstimator.from_checkpoint(ck, device="cpu") for ck in args.checkpoint}
    if args.untrained:
        torch.manual_seed(0)
        untrained = DepthEstimator.from_checkpoint(args.checkpoint[0], device="cpu")
        for module in untrained.depth_net.modules():
            if hasattr(module, "reset_parameters"):
                module.reset_parameters()
        estimators["untrained network"] = untrained
    for name, est in estimators.items():

        def model(t, xy, est=est):
            rgb = torch.from_numpy(np.repeat(image(t)[None, None], 3, axis=1).astype(np.float32) / 255.0)
            depth = est.predict_batch(rgb)[0, 0].numpy()
            return depth[np.round(xy[:, 1]).astype(int), np.round(xy[:, 0]).astype(int)]

        predictors[name] = model

    results = {}
    for name, fn in predictors.items():
        total = np.zeros(3)
        for t, (xy, d) in tail.items():
            total += scores(fn(t, xy), d)
        results[name] = {"abs_rel": total[0] / n, "rmse_log": float(np.sqrt(total[1] / n)), "a1": total[2] / n}
    print(f"frames {TAIL.start}-{TAIL.stop - 1} of KITTI 07, {n} triangulated points "
          f"({min(len(d) for _, d in tail.values())}-{max(len(d) for _, d in tail.values())} per frame)")
    print("| predictor | abs_rel | rmse_log | a1 |\n| --- | --- | --- | --- |")
    for name, r in results.items():
        print(f"| {name} | {r['abs_rel']:.3f} | {r['rmse_log']:.3f} | {r['a1']:.3f} |")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "depth_tail.json").write_text(json.dumps({"points": n, "results": results}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
