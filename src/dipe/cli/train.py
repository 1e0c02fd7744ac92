"""``dipe train --config CONFIG.yaml [--section.key value ...]``: thin; see :func:`dipe.training.train`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dipe.cli.overrides import accept_overrides, overrides_of

# short flag -> dotted config key
_SHORT = {
    "devices": "trainer.devices",
    "accelerator": "trainer.accelerator",
    "strategy": "trainer.strategy",
    "precision": "trainer.precision",
    "max_steps": "trainer.max_steps",
    "max_time": "trainer.max_time",
    "seed": "trainer.seed",
    "out": "out",
    "name": "name",
}


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "train",
        help="train depth and pose networks from a YAML config",
        description="Train DiPE. Any config key can be overridden: --data.root DIR --objective.outlier_mask false.",
        allow_abbrev=False,
    )
    accept_overrides(p)
    p.add_argument(
        "--config", help="run config: a YAML file, or a packaged name (kitti_eigen_zhou, synth_demo, ...)"
    )
    p.add_argument("--print-config", action="store_true", help="print the resolved config and exit")
    p.add_argument("--resume", help="'last' (this run's checkpoints/last.ckpt) or a checkpoint path")
    p.add_argument("--devices", help="number of devices or 'auto'")
    p.add_argument("--accelerator", help="cpu, gpu or auto")
    p.add_argument("--strategy", help="auto or ddp")
    p.add_argument(
        "--precision",
        help="32, bf16-mixed, 16-mixed (training on a GPU only), or auto: bf16-mixed where native "
        "(compute capability >= 8.0), else 16-mixed on a GPU, 32 on CPU (docs/gpu.md)",
    )
    p.add_argument("--max-steps", dest="max_steps", type=int)
    p.add_argument(
        "--max-time",
        dest="max_time",
        help="a time cap, DD:HH:MM:SS or seconds, counted from the start (set-up included); a run it stops "
        "short says so at the end, with how long the full run takes at the measured speed",
    )
    p.add_argument("--seed", type=int)
    p.add_argument(
        "--deterministic",
        action="store_true",
        help="deterministic algorithms: bit-exact repeats and resumes on CPU; on CUDA the same data and "
        "seeds but not bit-exact (grid_sample/interpolate backward use atomic adds; docs/gpu.md)",
    )
    p.add_argument("--out", help="run folder (default runs/<config name>)")
    p.add_argument("--name", help="run name")
    p.set_defaults(func=run)


def resolve_config(args: argparse.Namespace):
    """The RunConfig the arguments describe (file <- dotted overrides <- short flags)."""
    import yaml

    from dipe.config import apply_overrides, config_from_dict, load_config

    overrides = overrides_of(args)
    for flag, key in _SHORT.items():
        value = getattr(args, flag, None)
        if value is not None:
            overrides[key] = yaml.safe_load(str(value)) if flag in ("devices",) else value
    if args.deterministic:
        overrides["trainer.deterministic"] = True
    ckpt = None
    if args.resume and args.resume != "last":
        # Read safely first (dipe.models.checkpoint): a file holding code is refused here, before
        # Lightning's own loader (which restores the optimiser and loops; only for files you made) runs.
        from dipe.models.checkpoint import read_training_checkpoint

        ckpt_path = Path(args.resume)
        if not ckpt_path.is_file():
            raise FileNotFoundError(f"checkpoint to resume from not found: {ckpt_path}")
        ckpt = read_training_checkpoint(ckpt_path)
    if args.config is not None:
        return load_config(args.config, overrides)
    if ckpt is not None:  # continue a run from its checkpoint alone
        return config_from_dict(apply_overrides(ckpt.config, overrides))
    if args.resume == "last" and "out" in overrides:
        saved = Path(overrides["out"]) / "config.yaml"
        if saved.is_file():
            return load_config(saved, overrides)
    return load_config(None, overrides)


def run(args: argparse.Namespace) -> int:
    config = resolve_config(args)
    if args.print_config:
        from dipe.config import config_to_yaml

        sys.stdout.write(config_to_yaml(config))
        return 0
    from dipe.training import train
    from dipe.training.module import NonFiniteLossError

    try:
        result = train(config, resume=args.resume)
    except NonFiniteLossError as exc:
        print(f"dipe train: stopped: {exc}", file=sys.stderr)
        return 1
    saved = f"last checkpoint {result.last_checkpoint}" if result.last_checkpoint.is_file() else "no checkpoint"
    print(f"dipe train: done at step {result.global_step} (epoch {result.epoch}); {saved}")
    if result.stopped_by_time_cap:  # the last line says so: a capped run is not the run its config describes
        print(f"dipe train: {result.stop_message()}")
    return 0
