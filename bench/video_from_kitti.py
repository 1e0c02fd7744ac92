"""Write the KITTI odometry sample (../shared/data/kitti_odom_sample, sequence 07, frames 0-159) as an mp4,
the way a user's own footage arrives: one video file, plus the camera's calib.txt and the ground-truth
poses of those frames beside it (for ``dipe evaluate pose --poses``).

    python bench/video_from_kitti.py [--out runs/kitti07] [--crf 12]

Writes OUT/drive07.mp4 (H.264, 10 fps, 1226x370, the grey frames as RGB), OUT/calib.txt (P0 of the
sequence) and OUT/drive07_poses.txt (KITTI format, one line per frame). Prints a table of what it wrote.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from fractions import Fraction
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT.parent / "shared" / "data" / "kitti_odom_sample"


def main(argv: list[str] | None = None) -> int:
    import av
    from PIL import Image

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=SAMPLE)
    p.add_argument("--out", type=Path, default=ROOT / "runs" / "kitti07")
    p.add_argument("--crf", type=int, default=12, help="x264 quality (0 lossless, 12 near-lossless)")
    args = p.parse_args(argv)
    seq = args.data / "sequences" / "07"
    frames = sorted((seq / "image_0").glob("*.png"))
    if not frames:
        print(f"no frames in {seq / 'image_0'}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    video = args.out / "drive07.mp4"
    t0 = time.perf_counter()
    tmp = video.with_name(".drive07.mp4.tmp")
    with av.open(str(tmp), mode="w", format="mp4") as container:
        stream = container.add_stream("libx264", rate=Fraction(10))
        stream.options = {"crf": str(args.crf), "preset": "medium"}
        stream.pix_fmt = "yuv420p"
        with Image.open(frames[0]) as first:
            stream.width, stream.height = first.size
        for path in frames:
            rgb = np.array(Image.open(path).convert("RGB"))
            for packet in stream.encode(av.VideoFrame.from_ndarray(rgb, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    tmp.replace(video)
    shutil.copyfile(seq / "calib.txt", args.out / "calib.txt")
    poses = (args.data / "poses" / "07.txt").read_text().splitlines()[: len(frames)]
    (args.out / "drive07_poses.txt").write_text("\n".join(poses) + "\n")
    seconds = time.perf_counter() - t0
    print("| file | what |\n| --- | --- |")
    print(f"| {video} | {len(frames)} frames, 10 fps, {rgb.shape[1]}x{rgb.shape[0]}, H.264 crf {args.crf}, "
          f"{video.stat().st_size / 1e6:.1f} MB, written in {seconds:.1f} s |")
    print(f"| {args.out / 'calib.txt'} | the sequence's calib.txt (P0: camera 0) |")
    print(f"| {args.out / 'drive07_poses.txt'} | ground-truth poses of frames 0-{len(frames) - 1} (KITTI format) |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
