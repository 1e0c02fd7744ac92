"""What ``dipe predict --backend auto`` weighs: the one-off ONNX export against the per-frame saving.

Per network size: the export with its check (seconds), and ms per frame at batch 8 (``--batch``) for PyTorch
eager and ONNX Runtime (median of 5 calls after one warm-up), scratch ResNet-18 weights. The saving per
pixel-frame and the export time give ``EXPORT_PIXEL_FRAMES`` in ``dipe.apps.predict.backend``.

    python bench/predict_backend.py [--sizes 160x64,320x96,640x192] [--batch 8]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "src") not in sys.path:
    sys.path.insert(0, str(ROOT / "src"))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="160x64,320x96,640x192", help="WIDTHxHEIGHT, comma-separated")
    p.add_argument("--batch", type=int, default=8)
    args = p.parse_args(argv)
    sizes = [tuple(int(v) for v in size.split("x")) for size in args.sizes.split(",")]
    B = args.batch

    import torch

    from dipe.apps.export import OnnxDepthEstimator, export_depth
    from dipe.config import RunConfig
    from dipe.inference import DepthEstimator
    from dipe.models import DepthNet
    from dipe.system import describe_machine

    print(f"Machine: {describe_machine()}\n")
    print("| size | export + check s | eager ms/frame | onnx ms/frame | speed-up | saving us/pixel-frame "
          "| pays from frames |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    torch.manual_seed(0)
    for width, height in sizes:
        config = RunConfig()
        config.data.width, config.data.height = width, height
        eager = DepthEstimator(DepthNet(num_layers=18, pretrained=None, validate=False), config, device="cpu")
        with tempfile.TemporaryDirectory() as folder:
            start = time.perf_counter()
            onnx = OnnxDepthEstimator(export_depth(eager, "onnx", Path(folder) / "depth.onnx").depth)
            export_s = time.perf_counter() - start
        x = torch.rand(B, 3, height, width)
        ms = {}
        for name, model in (("eager", eager), ("onnx", onnx)):
            model.predict_batch(x)
            times = []
            for _ in range(5):
                start = time.perf_counter()
                model.predict_batch(x)
                times.append(time.perf_counter() - start)
            ms[name] = 1000 * statistics.median(times) / B
        saving_us = 1000 * (ms["eager"] - ms["onnx"]) / (width * height)
        pays = export_s / max(1e-9, (ms["eager"] - ms["onnx"]) / 1000)
        print(f"| {width}x{height} | {export_s:.2f} | {ms['eager']:.1f} | {ms['onnx']:.1f} | "
              f"{ms['eager'] / ms['onnx']:.2f}x | {saving_us:.2f} | {pays:.0f} |", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
