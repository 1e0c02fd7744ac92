"""What ``dipe predict --backend auto`` weighs: the one-off ONNX export against the per-frame saving.

Per network size: the export with its check (seconds), and ms per frame at batch 8 for PyTorch eager and ONNX
Runtime (median of 5 calls after one warm-up), scratch ResNet-18 weights. The saving per pixel-frame and the
export time give ``EXPORT_PIXEL_FRAMES`` in ``dipe.apps.predict.backend``.

    python bench/predict_backend.py
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "src") not in sys.path:
    sys.path.insert(0, str(ROOT / "src"))


def main() -> int:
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
    for width, height in ((160, 64), (320, 96), (640, 192)):
        config = RunConfig()
        config.data.width, config.data.height = width, height
        eager = DepthEstimator(DepthNet(num_layers=18, pretrained=None, validate=False), config, device="cpu")
        with tempfile.TemporaryDirectory() as folder:
            start = time.perf_counter()
            onnx = OnnxDepthEstimator(export_depth(eager, "onnx", Path(folder) / "depth.onnx").depth)
            export_s = time.perf_counter() - start
        x = torch.rand(8, 3, height, width)
        ms = {}
        for name, model in (("eager", eager), ("onnx", onnx)):
            model.predict_batch(x)
            times = []
            for _ in range(5):
                start = time.perf_counter()
                model.predict_batch(x)
                times.append(time.perf_counter() - start)
            ms[name] = 1000 * statistics.median(times) / 8
        saving_us = 1000 * (ms["eager"] - ms["onnx"]) / (width * height)
        pays = export_s / max(1e-9, (ms["eager"] - ms["onnx"]) / 1000)
        print(f"| {width}x{height} | {export_s:.2f} | {ms['eager']:.1f} | {ms['onnx']:.1f} | "
              f"{ms['eager'] / ms['onnx']:.2f}x | {saving_us:.2f} | {pays:.0f} |", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
