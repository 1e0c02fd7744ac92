"""Speed of the synthetic benchmark generator: frames per second (rendering + PNG writing) at
640x192 and at the demo size, and the wall time of the whole demo preset.

    python bench/synth_speed.py [--frames 30] [--workers 2] [--skip-demo]

Prints a Markdown table; the numbers depend on the machine (say which when you quote them).
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

from dipe.synth import SynthConfig, generate


def _fps(config: SynthConfig, workers: int) -> tuple[float, float]:
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        generate(Path(tmp) / "out", config, progress=False, workers=workers)
        elapsed = time.perf_counter() - start
    return config.total_frames / elapsed, elapsed


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--frames", type=int, default=30, help="frames per measurement (one sequence)")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--skip-demo", action="store_true", help="do not time the whole demo preset")
    args = parser.parse_args()

    rows = []
    for width, height in ((640, 192), (320, 96)):
        config = SynthConfig.preset(
            "demo",
            width=width,
            height=height,
            train_sequences=1,
            val_sequences=0,
            test_sequences=0,
            train_frames=args.frames,
        )
        for workers in sorted({1, args.workers}):
            fps, elapsed = _fps(config, workers)
            rows.append((f"{width}x{height}, {args.frames} frames", workers, f"{fps:.1f}", f"{elapsed:.1f}"))
    if not args.skip_demo:
        demo = SynthConfig.preset("demo")
        fps, elapsed = _fps(demo, args.workers)
        rows.append(
            (
                f"demo preset ({demo.total_frames} frames, 320x96)",
                args.workers,
                f"{fps:.1f}",
                f"{elapsed:.1f}",
            )
        )

    cpu = platform.processor() or platform.machine()
    print(f"machine: {cpu}, {os.cpu_count()} CPUs, python {platform.python_version()}")
    print()
    print("| what | workers | frames/s | seconds |")
    print("| --- | --- | --- | --- |")
    for row in rows:
        print("| " + " | ".join(str(v) for v in row) + " |")


if __name__ == "__main__":
    main()
