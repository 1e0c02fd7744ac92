"""The ResNet stem (7x7 conv, batch norm, ReLU, 3x3/2 max-pool) of an NCHW network, in three layouts.

In isolation PyTorch's NCHW max-pool is about 20x slower than its channels_last one on CPU (38 against 1.9 ms
at 640x192 batch 4). Does running the pool, or the whole stem, in channels_last inside an NCHW network (what
``auto`` picks at 640x192 on AVX2) pay for the conversions of the 64-channel half-resolution maps? Forward and
backward of the stem's two outputs (the pooled map and the skip map the decoder reads), the three layouts
stepped in turn, median ms:

    python bench/stem_layout.py [--size 640x192] [--rounds 8]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from train_step import machine  # noqa: E402

LAYOUTS = ("nchw", "pool_channels_last", "stem_channels_last")


def make_stem(in_channels: int, layout: str):
    import torch
    import torch.nn.functional as F
    from torch import nn

    class Stem(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.conv1 = nn.Conv2d(in_channels, 64, 7, 2, 3, bias=False)
            self.bn1 = nn.BatchNorm2d(64)
            if layout == "stem_channels_last":
                self.to(memory_format=torch.channels_last)

        def forward(self, x):
            if layout == "stem_channels_last":
                x = x.contiguous(memory_format=torch.channels_last)
            f0 = torch.relu(self.bn1(self.conv1(x)))
            pooled = f0.contiguous(memory_format=torch.channels_last) if layout == "pool_channels_last" else f0
            f1 = F.max_pool2d(pooled, 3, 2, 1)
            return f0.contiguous(), f1.contiguous()  # the NCHW network's layout for what follows

    return Stem()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", default="640x192", help="WIDTHxHEIGHT")
    p.add_argument("--rounds", type=int, default=8)
    args = p.parse_args(argv)
    if args.rounds < 3:
        p.error("--rounds must be at least 3 (the first 2 are warm-up)")
    import torch

    width, height = (int(v) for v in args.size.split("x"))
    torch.manual_seed(0)
    print(f"{machine()}; stem forward + backward, {args.size}, median ms of {args.rounds - 2} rounds after 2\n")
    print("| stem | " + " | ".join(LAYOUTS) + " | largest difference to nchw |")
    print("|---|" + "---|" * (len(LAYOUTS) + 1))
    for name, in_channels, batch in (("depth (3 channels, batch 4)", 3, 4), ("pose pairs (6 channels, batch 8)", 6, 8)):
        x = torch.rand(batch, in_channels, height, width)
        stems = {layout: make_stem(in_channels, layout) for layout in LAYOUTS}
        for stem in stems.values():
            stem.load_state_dict(stems["nchw"].state_dict())
        g0 = torch.randn(batch, 64, (height + 1) // 2, (width + 1) // 2)
        g1 = torch.randn(batch, 64, (height + 3) // 4, (width + 3) // 4)
        times: dict[str, list[float]] = {layout: [] for layout in LAYOUTS}
        for r in range(args.rounds):
            for layout, stem in stems.items():
                t0 = time.perf_counter()
                f0, f1 = stem(x)
                torch.autograd.backward([f0, f1], [g0, g1])
                if r >= 2:
                    times[layout].append(time.perf_counter() - t0)
        outs = {layout: stem(x)[1].detach() for layout, stem in stems.items()}
        diff = max(float((outs[k] - outs["nchw"]).abs().max()) for k in LAYOUTS)
        cells = " | ".join(f"{statistics.median(times[k]) * 1e3:.1f}" for k in LAYOUTS)
        print(f"| {name} | {cells} | {diff:.1e} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
