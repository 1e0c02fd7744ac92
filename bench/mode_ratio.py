"""Weighted against full-resolution multi-scale: step-time ratio measured in one process, interleaved.

This project's CPU is a shared virtual machine whose speed drifts by +-20% within minutes, so two
separate runs can disagree by more than the difference being measured. Here the same networks and batch
alternate a ``weighted`` step and a ``full_resolution`` step, round after round, so both modes see the
same machine; the table gives each mode's median and the ratio of medians. (Peak memory needs one
process per mode: ``bench/train_step.py``.)

    python bench/mode_ratio.py --size 640x192 --batch 4 --precisions 32,bf16-mixed --rounds 8
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train_step import _sgemm_gflops, build_case, machine, make_step  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--size", default="640x192")
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--precisions", default="32,bf16-mixed")
    p.add_argument("--modes", default="weighted,full_resolution")
    p.add_argument("--rounds", type=int, default=8)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--device", default="cpu")
    a = p.parse_args()
    from dipe.objective import ObjectiveConfig

    modes = a.modes.split(",")
    print(f"Machine: {machine()}; {a.size} batch {a.batch}, channels_last, outlier mask on, fused Adam\n")
    head = " | ".join(f"{m} s/step" for m in modes)
    print(f"| precision | {head} | {modes[0]} / {modes[-1]} | sgemm GFLOP/s |")
    print("|---|" + "---|" * len(modes) + "---|---|")
    for precision in a.precisions.split(","):
        args = argparse.Namespace(
            size=a.size,
            batch=a.batch,
            precision=precision,
            device=a.device,
            channels_last=True,
            adam="fused",
            compile="off",
        )
        probe = _sgemm_gflops() if a.device == "cpu" else None
        case = build_case(args)
        steps = {m: make_step(case, ObjectiveConfig(multiscale=m, outlier_mask=True)) for m in modes}
        times: dict[str, list[float]] = {m: [] for m in modes}
        for r in range(a.warmup + a.rounds):
            for m in modes:
                t0 = time.perf_counter()
                float(steps[m]())
                if r >= a.warmup:
                    times[m].append(time.perf_counter() - t0)
        med = {m: statistics.median(v) for m, v in times.items()}
        cells = " | ".join(f"{med[m]:.3f}" for m in modes)
        print(f"| {precision} | {cells} | {med[modes[0]] / med[modes[-1]]:.2f} | {probe:.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
