"""What holding the samples in memory (``data.memory_cache``) saves the demo per step: its own training loader.

The demo's config and data, read through the run's own loader (``DiPEDataModule``, augmentation on, loading
in this process as ``data.num_workers: auto`` picks on 2 cores), for two epochs with the cache off and on,
alternated ``--rounds`` times in one process. No network runs: the table is the time a step waits for its
batch, which the cache removes from the second epoch on (the first reads every sample once either way).

    python bench/memory_cache.py [--data runs/demo/data] [--rounds 2] [--epochs 2]

``--data`` is a demo benchmark (``dipe demo`` writes one to ``runs/demo/data``); without one, the demo preset
is generated into a temporary folder first (about 40 s).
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

from train_step import machine  # noqa: E402


def epoch_times(data: Path, held: bool, epochs: int) -> list[float]:
    """Seconds per batch of each epoch, the demo's loader with ``data.memory_cache`` = ``held``."""
    from dipe.apps.pipeline.presets import demo_config
    from dipe.training.data import DiPEDataModule, build_datasets

    config = demo_config(data, data / "unused-run", None, "cpu", overrides={"data.num_workers": 0})
    dm = DiPEDataModule(config, build_datasets(config), num_workers=0, memory_cache=held)
    loader = dm.train_dataloader()
    sampler = dm._sampler  # no trainer: the epoch comes from set_epoch, nothing is skipped
    sampler.current_epoch = sampler.skip_batches = None
    out = []
    for epoch in range(epochs):
        sampler.set_epoch(epoch)
        t0 = time.perf_counter()
        n = 0
        for _ in loader:
            n += 1
        out.append((time.perf_counter() - t0) / n)
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, default=None, help="a demo benchmark folder (default: generate one)")
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--epochs", type=int, default=2)
    args = p.parse_args()
    if args.rounds < 1 or args.epochs < 2:
        p.error("--rounds must be >= 1 and --epochs >= 2 (the cache serves the second epoch on)")

    import torch

    torch.set_num_threads(2)
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data
        if data is None:
            from dipe.synth import SynthConfig, generate

            data = generate(Path(tmp) / "demo", SynthConfig.preset("demo"), progress=False)
        results: dict[bool, list[list[float]]] = {False: [], True: []}
        for _ in range(args.rounds):
            for held in (False, True):
                results[held].append(epoch_times(Path(data), held, args.epochs))
                print(f"memory cache {'on ' if held else 'off'}: " + ", ".join(
                    f"epoch {e + 1} {s * 1000:.1f} ms" for e, s in enumerate(results[held][-1])), flush=True)
    lines = [
        f"Machine: {machine()}. The demo's training loader (batch 8, augmentation on, no loader worker), "
        f"median over {args.rounds} alternated rounds, ms per batch:",
        "",
        "| memory cache | epoch 1 | later epochs | saved per step from epoch 2 |",
        "|---|---|---|---|",
    ]
    first = {h: statistics.median(r[0] for r in results[h]) for h in results}
    later = {h: statistics.median(s for r in results[h] for s in r[1:]) for h in results}
    for held in (False, True):
        saved = f"{(later[False] - later[True]) * 1000:.1f} ms" if held else "-"
        lines.append(f"| {'on' if held else 'off'} | {first[held] * 1000:.1f} | {later[held] * 1000:.1f} | {saved} |")
    print("\n" + "\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
