"""``dipe ablate``: the paper's Table II as a command (same data, seeds and step count per variant)."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path


def register(subparsers) -> None:
    from dipe.apps.pipeline.presets import ABLATE_MINUTES as DEFAULT_MINUTES
    from dipe.apps.pipeline.presets import ABLATE_OUT as DEFAULT_OUT
    from dipe.apps.pipeline.presets import ABLATE_STEPS as DEFAULT_STEPS
    from dipe.apps.pipeline.presets import DEFAULT_VARIANTS, VARIANT_NAMES
    from dipe.cli.demo import add_run_options

    p = subparsers.add_parser(
        "ablate",
        help="train and evaluate objective variants (Table II) with the same data, seeds and step count",
        description="Variants (each the objective of its packaged config, configs/ablation_<name>.yaml or "
        f"monodepth2.yaml): {', '.join(VARIANT_NAMES)}. Every variant trains exactly --steps optimiser steps per "
        "seed; --minutes only bounds each run (a run it stops early is flagged in the table and left out of the "
        "reading). Without --config the demo's training set-up (configs/demo.yaml) is used. Rerun the same "
        "command to continue after Ctrl-C: finished runs of the same settings are reused, others redone.",
    )
    p.add_argument("--config", type=Path, default=None, help="base run config (YAML, dataset synth)")
    p.add_argument(
        "--variants", default=",".join(DEFAULT_VARIANTS), help=f"comma-separated (default {','.join(DEFAULT_VARIANTS)})"
    )
    p.add_argument(
        "--steps",
        default=None,
        help=f"optimiser steps every variant trains, per seed (default {DEFAULT_STEPS})",
    )
    p.add_argument(
        "--seeds",
        default=None,
        help="comma-separated training seeds, one run per variant and seed (default 0); the table shows mean ± "
        "std and the per-seed paired difference to the baseline",
    )
    p.add_argument("--seed", type=int, default=None, help=argparse.SUPPRESS)  # the older single-seed spelling
    p.add_argument(
        "--init",
        type=Path,
        default=None,
        metavar="CHECKPOINT",
        help="start every run from this dipe checkpoint's network weights (fresh optimiser, schedule and step "
        "counter); the config key model.init_from does the same for dipe train. Placeholders: {seed} (each seed "
        "its own warm start, e.g. 'warm/s{seed}/last.ckpt'), {init_seed} with --init-seeds, {traffic}",
    )
    p.add_argument(
        "--init-seeds",
        default=None,
        metavar="SEEDS",
        help="the crossed design: every warm start of these seeds (--init with {init_seed}) continued with every "
        "seed of --seeds, e.g. --init-seeds 0,1,2 --seeds 0,1; runs in OUT/<variant>/init<j>/seed<k>/, and the "
        "report's interval is over the warm starts, with the warm start's share of the spread",
    )
    p.add_argument(
        "--minutes",
        type=float,
        default=DEFAULT_MINUTES,
        help=f"upper bound on each run's training in minutes (default {DEFAULT_MINUTES:g})",
    )
    p.add_argument("--out", type=Path, default=Path(DEFAULT_OUT), help=f"output folder (default {DEFAULT_OUT})")
    p.add_argument(
        "--data",
        type=Path,
        default=None,
        help="synthetic benchmark (default: the config's data.root, else OUT/data generated)",
    )
    p.add_argument(
        "--traffic",
        default=None,
        help="traffic densities of the generated benchmark, comma-separated (e.g. 0,1,4): one ablation per "
        "density in OUT/traffic<X>/ and a dose-response report (the effect per motion class against the "
        "measured mover share); --init may contain {traffic}. One value = --synth.traffic",
    )
    p.add_argument(
        "--drop-checkpoints",
        action="store_true",
        help="delete each run's checkpoints once its metrics and mask diagnostics are stored (about 230 MB per "
        "run at the demo's size); a rerun still reuses the results, but a finished run can no longer be "
        "resumed, predicted with or used as --init",
    )
    p.add_argument("--max-steps", type=int, default=-1, help=argparse.SUPPRESS)  # the older spelling of --steps
    add_run_options(p, seed=False)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from dipe.apps.pipeline.checks import check_budget, check_steps, parse_seeds
    from dipe.apps.pipeline.presets import ABLATE_STEPS, parse_variants
    from dipe.cli.overrides import overrides_of

    check_budget(args.minutes)  # the checks that need no torch come before it is loaded (seconds)
    if args.steps is not None:
        steps = check_steps(args.steps)
    else:
        steps = args.max_steps if args.max_steps > 0 else ABLATE_STEPS
    if args.seeds is not None and args.seed is not None:
        raise ValueError("give --seeds or --seed, not both")
    seeds = parse_seeds(args.seeds) if args.seeds is not None else [args.seed or 0]
    variants = parse_variants(args.variants)
    init_seeds = None if args.init_seeds is None else _init_seeds(args.init_seeds)

    from dipe.apps.ablate import AblationOptions, parse_traffic, run_ablation, run_dose_response

    overrides = overrides_of(args)
    # --synth.KEY VALUE: the generated benchmark's parameters; every other key: the run config
    synth_changes = {k.partition(".")[2]: v for k, v in overrides.items() if k.startswith("synth.")}
    overrides = {k: v for k, v in overrides.items() if not k.startswith("synth.")}
    traffic = parse_traffic(args.traffic) if args.traffic is not None else None
    if traffic is not None and len(traffic) == 1:
        synth_changes["traffic"], traffic = traffic[0], None
    synth = None
    if synth_changes:
        from dipe.synth import SynthConfig

        synth = SynthConfig.preset(args.preset, **synth_changes)
    options = AblationOptions(
        out=args.out,
        config=args.config,
        variants=variants,
        steps=steps,
        minutes=args.minutes,
        seeds=seeds,
        init=args.init,
        init_seeds=init_seeds,
        data=args.data,
        device=args.device,
        preset=args.preset,
        eval_max_images=args.eval_max_images,
        progress=not args.no_progress,
        overrides=overrides,
        synth=synth,
        traffic=traffic,
        drop_checkpoints=args.drop_checkpoints,
    )
    argv = sys.argv[2:] if sys.argv[1:2] == ["ablate"] else []
    command = ("dipe ablate " + " ".join(shlex.quote(a) for a in argv)).strip()
    if traffic is not None:
        span = run_dose_response(options, command=command)
        print()
        print(span.table_markdown)
        print(f"report: {span.markdown.resolve()}")
        return 0
    result = run_ablation(options, command=command)
    print()
    print(result.table_markdown)
    print(f"report: {result.html.resolve()}")
    print(f"        {result.markdown.resolve()}")
    if result.headline:  # the last line: capped runs are not the study's result
        print(f"dipe ablate: {result.headline}")
    return 0


def _init_seeds(text: str) -> list[int]:
    """``--init-seeds``: checked as ``--seeds`` is, the error naming this option."""
    from dipe.apps.pipeline.checks import parse_seeds

    try:
        return parse_seeds(text)
    except ValueError as exc:
        raise ValueError(str(exc).replace("--seeds", "--init-seeds")) from None
