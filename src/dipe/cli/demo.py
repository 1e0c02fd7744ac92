"""``dipe demo``: the whole method in one command (data, training for the recipe's steps, evaluation, report)."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from dipe.cli.overrides import accept_overrides, overrides_of


def register(subparsers) -> None:
    from dipe.apps.pipeline.presets import DEMO_OUT as DEFAULT_OUT

    p = subparsers.add_parser(
        "demo",
        help="train DiPE on a synthetic benchmark for a fixed number of steps and write a report",
        description="Generate (or reuse) the demo synthetic benchmark, train DiPE for the recipe's number of "
        "steps (the preset's trainer.max_steps, so every machine trains the same recipe; a run repeats exactly "
        "on one machine, while another CPU's float rounding moves the result about as far as another seed does), "
        "evaluate depth and ego-motion on held-out sequences and write report.html / report.md in --out. After "
        "the first steps it prints the measured speed and the expected end. Run it again after Ctrl-C to resume. "
        "The training set-up is the packaged configs/demo.yaml; change it with dotted overrides (--optim.lr 1e-4).",
        epilog="Exit status: 0 when the report is written (also for a run --minutes stopped short: its report "
        "and last lines say so); 1 when --minutes stopped training before its first step (the report, written, "
        "says that no step finished); 2 for a bad argument.",
    )
    p.add_argument("--out", type=Path, default=Path(DEFAULT_OUT), help=f"run folder (default {DEFAULT_OUT})")
    p.add_argument(
        "--steps",
        default=None,
        help="optimiser steps to train (default: the preset's recipe, trainer.max_steps of configs/demo.yaml, "
        "demo_tiny.yaml or demo_full.yaml)",
    )
    p.add_argument(
        "--minutes",
        type=float,
        default=None,
        help="an optional time cap on training in minutes, set-up included (default: none; data generation and "
        "evaluation are extra). A run it stops short is under-trained: the report's headline and the last "
        "lines say so, with how long the full run takes at the measured speed",
    )
    p.add_argument("--data", type=Path, default=None, help="synthetic benchmark folder (default OUT/data)")
    p.add_argument("--max-steps", type=int, default=-1, help=argparse.SUPPRESS)  # the older spelling of --steps
    add_run_options(p)
    p.set_defaults(func=_run)


def add_run_options(p: argparse.ArgumentParser, seed: bool = True) -> None:
    """Options that ``dipe demo`` and ``dipe ablate`` share."""
    from dipe.apps.pipeline.presets import TRAINING_PRESETS

    p.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto")
    if seed:
        p.add_argument("--seed", type=int, default=0, help="training seed (default 0)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars (logs, CI)")
    p.add_argument(
        "--preset",
        choices=list(TRAINING_PRESETS),
        default="demo",
        help="size of the run: the synthetic benchmark to generate and the packaged training set-up "
        "(configs/demo_tiny.yaml, demo.yaml, demo_full.yaml): tiny (for quick checks), demo (default, 320x96 "
        "frames trained at 160x64) or full (640x192 frames trained at 320x96, batch 16, for a GPU)",
    )
    p.add_argument(
        "--eval-max-images",
        type=int,
        default=0,
        help="evaluate depth on this many evenly spaced test frames (default 0: all)",
    )
    accept_overrides(p, deprecated_set=True)


def _run(args: argparse.Namespace) -> int:
    from dipe.apps.pipeline.checks import check_cap, check_seed, check_steps

    check_cap(args.minutes)  # before torch is loaded (seconds) or anything is created
    check_seed(args.seed)
    steps = check_steps(args.steps) if args.steps is not None else None
    if steps is None and args.max_steps != -1:
        steps = check_steps(args.max_steps)

    from dipe.apps.demo import DemoOptions, run_demo

    options = DemoOptions(
        out=args.out,
        minutes=args.minutes,
        steps=steps,
        data=args.data,
        device=args.device,
        seed=args.seed,
        preset=args.preset,
        eval_max_images=args.eval_max_images,
        progress=not args.no_progress,
        overrides=overrides_of(args),
    )
    command = (
        "dipe demo " + " ".join(shlex.quote(a) for a in sys.argv[2:]) if sys.argv[1:2] == ["demo"] else "dipe demo"
    )
    result = run_demo(options, command=command.strip())
    print()
    if not result.trained:
        print(f"report: {result.report_html.resolve()}")
        print(f"dipe demo: {result.headline}")
        return 1
    print(result.table_markdown)
    ref, got = result.reference_abs_rel, result.abs_rel
    change = (ref - got) / ref
    word = "lower (better)" if change > 0 else "higher (worse: train longer)"
    print(f"AbsRel {got:.3f} vs {ref:.3f} for the row-prior reference: {abs(change):.0%} {word}.")
    print(f"report: {result.report_html.resolve()}")
    print(f"        {result.report_md.resolve()}")
    if result.headline:  # the last line: a capped run is not the recipe's result
        print(f"dipe demo: {result.headline}")
    return 0
