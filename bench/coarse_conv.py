"""The training step with the encoders' last stage by oneDNN against NCHW matrix products, in one process.

Both set-ups (``trainer.coarse_conv: native`` and ``im2col``) are built side by side from the same seed and
stepped in turn, a few steps each per round, so that a machine whose speed drifts within minutes affects
both alike. Prints the medians, the minima and the ratio, with the CPU.

    python bench/coarse_conv.py [--size 160x64] [--batch 8] [--rounds 12] [--steps 3] [--nchw]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import train_step  # noqa: E402  (the bench's own case builder: the same networks, batch and step)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    train_step.add_in_process_arguments(p, rounds=12)
    p.add_argument("--first", default="native", choices=["native", "im2col"], help="which set-up steps first")
    args = p.parse_args(argv)

    from dipe.objective import ObjectiveConfig

    cfg = ObjectiveConfig(multiscale="weighted", outlier_mask=True)
    order = [args.first, "im2col" if args.first == "native" else "native"]
    steps = {}
    for name in order:
        steps[name] = train_step.make_step(train_step.in_process_case(args, coarse_conv=name), cfg)
    times = train_step.alternate(steps, args.rounds, args.steps)
    train_step.print_comparison(args, times, "trainer.coarse_conv", "native", note=f", {order[0]} first")
    return 0


if __name__ == "__main__":
    sys.exit(main())
