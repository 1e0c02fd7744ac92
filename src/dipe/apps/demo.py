"""``dipe demo``: generate a small synthetic driving benchmark, train DiPE on it for the recipe's number
of steps (the preset's ``trainer.max_steps``), evaluate depth and ego-motion on held-out sequences and
write a report with pictures.

Everything is real: the frames are rendered, the networks are trained from the photometric error
alone (no depth or pose supervision), and the test sequences are never seen in training.

The run folder (``--out``)::

    data/        the synthetic benchmark (reused when complete)
    train/       the training run (config.yaml, checkpoints/, metrics.jsonl, tb/, figures/)
    eval/        depth/ (metrics.json, metrics.md, per_image.csv) and pose/<sequence>/
    figures/     the report's pictures
    metrics.json everything the report says, as numbers
    report.md, report.html

A rerun resumes an unfinished training of the same configuration (Ctrl-C, then run again) and
restarts one with a different configuration. The report files are removed at the start and written
last, atomically, so a report on disk is always the report of a finished run.

``minutes`` is an optional time cap on training (set-up included; data and evaluation are extra). A run
it stops short is under-trained, and the report's headline and the console's last lines say so, with
how long the full run takes at the measured speed. A cap shorter than the set-up and first step leaves
nothing to evaluate: the report then says that no step finished (and ``dipe demo`` exits with 1).
"""

from __future__ import annotations

import datetime
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dipe.apps.pipeline.checks import (
    check_cap,
    check_data_folder,
    check_max_images,
    check_seed,
    check_steps,
    check_writable_folder,
)
from dipe.apps.pipeline.data import prepare_data
from dipe.apps.pipeline.demo_report import (
    build_report,
    demo_headline,
    depth_table,
    diagnostics_section,
    no_step_report,
    write_figures,
)
from dipe.apps.pipeline.diagnostics import (
    MAX_TARGETS,
    checkpoint_diagnostics,
    missing_labels,
    oracle_diagnostics,
    removal_summary,
)
from dipe.apps.pipeline.evaluate import RunEvaluation, evaluate_run
from dipe.apps.pipeline.presets import DEMO_OUT, TRAINING_PRESETS, demo_config
from dipe.apps.pipeline.train import TrainingOutcome, train_stage
from dipe.evaluation.report import write_json
from dipe.system import describe_machine
from dipe.training.device import resolve_device

__all__ = ["DEFAULT_OUT", "DemoOptions", "DemoResult", "run_demo"]

DEFAULT_OUT = DEMO_OUT
REPORT_FILES = ("report.html", "report.md", "metrics.json")

Printer = Callable[[str], None]


@dataclass
class DemoOptions:
    """What ``dipe demo`` was asked for; Python callers (tests) can set the hidden knobs.

    Attributes:
        out: run folder. data: the synthetic benchmark (default ``out/data``).
        steps: optimiser steps to train (default None: the preset's ``trainer.max_steps``, the recipe).
        minutes: an optional time cap on training in minutes (default None: no cap).
        device: ``auto``, ``cpu`` or ``cuda``. seed: training seed.
        preset: ``tiny``, ``demo`` or ``full``: the packaged training set-up (``configs/demo*.yaml``) and,
            unless ``synth`` is given, the benchmark to generate.
        synth: the benchmark to generate when ``data`` has none (default: the preset's).
        max_steps: the older spelling of ``steps`` (> 0 sets it; -1: not given).
        eval_max_images: evaluate depth on this many evenly spaced test frames (0: all).
        overrides: dotted config overrides applied last (``{"data.batch_size": 4}``).
        grid_rows: frames in the picture grid.
    """

    out: Path = Path(DEFAULT_OUT)
    minutes: float | None = None
    data: Path | None = None
    device: str = "auto"
    seed: int = 0
    preset: str = "demo"
    synth: Any = None
    max_steps: int = -1
    steps: int | None = None
    eval_max_images: int = 0
    overrides: dict[str, Any] = field(default_factory=dict)
    grid_rows: int = 4
    progress: bool = True

    def __post_init__(self) -> None:
        self.out = Path(self.out)
        self.data = None if self.data is None else Path(self.data)
        if self.steps is None and self.max_steps > 0:
            self.steps = self.max_steps


@dataclass
class DemoResult:
    """Where the report is and what it says. ``evaluation`` is None when no training step finished
    within the time cap; ``headline`` is the report's first sentence about that (None for a run that
    trained its steps)."""

    out: Path
    report_html: Path
    report_md: Path
    metrics: Path
    evaluation: RunEvaluation | None
    training: TrainingOutcome
    timings: dict[str, float]
    table_markdown: str
    headline: str | None = None

    @property
    def trained(self) -> bool:
        return self.evaluation is not None

    @property
    def abs_rel(self) -> float:
        return float(self.evaluation.depth.metrics["abs_rel"])

    @property
    def reference_abs_rel(self) -> float:
        return float(self.evaluation.reference["all"]["abs_rel"])


def run_demo(options: DemoOptions, printer: Printer = print, command: str = "dipe demo") -> DemoResult:
    """The whole demo: checks, data, training for the recipe's steps (within the cap, if any),
    evaluation, report."""
    from dipe import __version__
    from dipe.report import write_report
    from dipe.report.document import table_markdown
    from dipe.synth import SynthConfig

    cap_s = check_cap(options.minutes)
    steps = -1 if options.steps is None else check_steps(options.steps)
    check_max_images(options.eval_max_images)
    check_seed(options.seed)
    check_data_folder(options.data)
    device = resolve_device(options.device)
    if options.overrides and options.preset in TRAINING_PRESETS:
        from dipe.config import load_config

        # a bad key or value is one error now, before the benchmark is generated (the network's size,
        # which the benchmark decides, joins them after it)
        load_config(TRAINING_PRESETS[options.preset], {**({"trainer.max_steps": steps} if steps > 0 else {}),
                                                       **options.overrides})
    out = check_writable_folder(options.out)
    explicit = options.data is not None
    data_dir = options.data if explicit else out / "data"
    if explicit and not data_dir.exists():
        check_writable_folder(data_dir, "data folder")
    for name in REPORT_FILES:
        (out / name).unlink(missing_ok=True)
    timings: dict[str, float] = {}

    printer("[1/5] data")
    t0 = time.perf_counter()
    synth = options.synth if options.synth is not None else SynthConfig.preset(options.preset)
    data_root, generated = prepare_data(data_dir, synth, explicit, options.progress, printer)
    timings["data_s"] = time.perf_counter() - t0

    config = demo_config(
        data_root,
        out / "train",
        cap_s,
        device,
        options.seed,
        steps,
        options.progress,
        options.overrides,
        preset=options.preset,
    )
    cap = f", capped at {options.minutes:g} min (--minutes)" if cap_s is not None else ""
    planned = f"{config.trainer.max_steps} steps" if config.trainer.max_steps > 0 else "until its last epoch"
    printer(f"[2/5] training {planned} on {device} ({config.trainer.precision}){cap}")
    t0 = time.perf_counter()
    training = train_stage(config, printer)
    timings["train_s"] = time.perf_counter() - t0
    bits = {
        "timings": timings,
        "machine": describe_machine(),
        "command": command,
        "version": __version__,
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "minutes": options.minutes,
    }
    training_numbers = {
        "global_step": training.global_step,
        "steps_planned": training.steps_planned or config.trainer.max_steps,
        "stop_reason": training.stop_reason,
        "seconds_per_step": training.seconds_per_step,
        "first_step_s": training.first_step_s,
        "time_cap_minutes": options.minutes,
        "epoch": training.epoch,
        "status": training.status,
        "pretrained": training.pretrained,
        "precision": config.trainer.precision,
        "device": device,
        "data_generated": generated,
    }
    headline = demo_headline(training, options.minutes, config.trainer.max_steps)
    if training.global_step == 0:  # the cap left nothing to evaluate: say so, in a complete report
        printer("[3/5] evaluation: skipped, no training step finished within the time cap")
        printer("[4/5] mask diagnostics: skipped, likewise")
        printer("[5/5] report")
        write_json(out / "metrics.json", {"training": training_numbers, "timings_s": timings,
                                          "machine": bits["machine"], "headline": headline})
        md, html = write_report(no_step_report(bits, training, config, headline), out)
        return DemoResult(out, html, md, out / "metrics.json", None, training, timings, "", headline)

    printer("[3/5] evaluation on the test sequences")
    t0 = time.perf_counter()
    evaluation = evaluate_run(
        training.checkpoint,
        data_root,
        out / "eval",
        device,
        options.eval_max_images,
        options.grid_rows,
        options.progress,
        printer,
    )
    timings["eval_s"] = time.perf_counter() - t0

    printer(f"[4/5] mask diagnostics on up to {MAX_TARGETS} test targets (oracle and trained)")
    t0 = time.perf_counter()
    missing = missing_labels(data_root, tuple(config.data.offsets))
    if missing is None:
        oracle = oracle_diagnostics(data_root, config)
        trained = checkpoint_diagnostics(training.checkpoint, config, data_root, device)
        diag_section = diagnostics_section(oracle, trained, trained.samples, training.global_step)
        diag_numbers: dict[str, Any] = {
            "targets": trained.samples,
            "step": training.global_step,
            "oracle": oracle.to_dict(),
            "trained": trained.to_dict(),
            "summary": {"oracle": removal_summary(oracle), "trained": removal_summary(trained)},
        }
    else:
        printer(f"    skipped: {missing}")
        diag_section, diag_numbers = None, {"skipped": missing}
    timings["diagnostics_s"] = time.perf_counter() - t0

    printer("[5/5] report")
    figs = write_figures(out, config.run_dir, evaluation)
    report = build_report(bits, evaluation, training, figs, config, diag_section, headline)
    summary = {
        **({"headline": headline} if headline else {}),
        **evaluation.summary(),
        "training": training_numbers,
        "mask_diagnostics": diag_numbers,
        "timings_s": timings,
        "machine": bits["machine"],
        "figures": figs,
    }
    write_json(out / "metrics.json", summary)
    md, html = write_report(report, out)
    table = table_markdown(depth_table(evaluation))
    return DemoResult(out, html, md, out / "metrics.json", evaluation, training, timings, table, headline)
