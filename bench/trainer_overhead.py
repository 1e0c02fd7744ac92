"""What the trainer adds to the bare step: the demo's own Lightning run against its networks stepped bare.

One process. ``dipe.training.run.train`` runs the demo's config (its data, loader, memory cache, callbacks,
logging) for ``--steps`` steps; a callback times each step (``on_train_batch_start`` to ``_end``: forward,
objective, backward, Adam, ``self.log``) and the gap to the next one (loading, callbacks, progress; at an
epoch's end also validation and the checkpoint). Then,
in the same process and on the same networks, optimiser and last batches, the bare step as
``bench/train_step.py`` times it (``compute_losses``, backward, ``optimizer.step``), right after the run, so
the two are compared within a minute on one machine (its speed drifts between processes, BENCHMARKS.md).

    python bench/trainer_overhead.py --data runs/demo/data [--steps 60] [--bare-steps 10]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

import lightning as L  # noqa: E402
from train_step import machine, make_step  # noqa: E402


class StepTimer(L.Callback):
    """Lightning callback: per-step seconds inside the step and in the gaps between steps, kept apart by where
    they fall (the first epoch, an epoch's end, later epochs); keeps the last ``keep`` batches and the module."""

    def __init__(self, keep: int) -> None:
        self.keep = keep
        self.inside: list[float] = []
        self.between: list[float] = []  # the first epoch: every sample read from disk
        self.between_later: list[float] = []  # from the second epoch on (the memory cache serves them)
        self.boundaries: list[float] = []  # before an epoch's first batch: validation and the checkpoint came first
        self.batches: list = []
        self.module = None
        self._start = 0.0
        self._end: float | None = None

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        now = time.perf_counter()
        if self._end is not None:
            if batch_idx == 0:
                self.boundaries.append(now - self._end)
            elif trainer.current_epoch:
                self.between_later.append(now - self._end)
            else:
                self.between.append(now - self._end)
        self._start = now
        self.batches = [*self.batches, batch][-self.keep:]

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self._end = time.perf_counter()
        self.inside.append(self._end - self._start)
        self.module = pl_module


def bare_steps(module, batches, steps: int) -> list[float]:
    """bench/train_step.py's step (``make_step``) on the trained module's networks, optimiser and batches."""
    import torch

    from dipe.training.module import objective_for_step

    objective = objective_for_step(module.config, module.global_step)
    case = {
        "device": torch.device("cpu"),
        "autocast_dtype": None,
        "depth_net": module.depth_net,
        "pose_net": module.pose_net,
        "opt": module.trainer.optimizers[0],
        "objective_fn": module.objective_fn,
    }
    step_of = [make_step({**case, "batch": batch}, objective) for batch in batches]
    out = []
    for i in range(steps):
        t0 = time.perf_counter()
        float(step_of[i % len(step_of)]())
        out.append(time.perf_counter() - t0)
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, required=True, help="a demo benchmark folder (dipe demo writes runs/demo/data)")
    p.add_argument("--steps", type=int, default=60, help="steps of the Lightning run (an epoch is 98 steps; "
                   "the memory cache serves from the second on)")
    p.add_argument("--bare-steps", type=int, default=10)
    p.add_argument("--skip", type=int, default=5, help="first Lightning steps left out (warm-up)")
    args = p.parse_args()

    from dipe.apps.pipeline.presets import demo_config
    from dipe.training.run import train

    timer = StepTimer(keep=4)
    with tempfile.TemporaryDirectory() as tmp:
        config = demo_config(args.data, Path(tmp) / "run", None, "cpu", max_steps=args.steps, progress=False)
        train(config, printer=lambda *a: None, extra_callbacks=[timer])
        inside = timer.inside[args.skip:]
        between = timer.between[args.skip:]
        bare = bare_steps(timer.module, timer.batches, args.bare_steps)[2:]
    med = statistics.median
    rows = [
        ("Lightning step (forward, objective, backward, Adam, logging)", med(inside), len(inside)),
        ("between Lightning steps, first epoch (loading, callbacks)", med(between), len(between)),
        ("bare step, same networks, optimiser and batches", med(bare), len(bare)),
    ]
    if timer.between_later:
        rows.insert(2, ("between Lightning steps, later epochs", med(timer.between_later), len(timer.between_later)))
    if timer.boundaries:
        rows.insert(2, ("epoch end (validation, checkpoint, new epoch's first batch)", med(timer.boundaries),
                        len(timer.boundaries)))
    print(f"Machine: {machine()}. The demo's config, {args.steps} steps, one process; median seconds.\n")
    print("| what | s | n |\n|---|---|---|")
    for name, s, n in rows:
        print(f"| {name} | {s:.3f} | {n} |")
    print(f"\nLightning step / bare step: {med(inside) / med(bare):.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
