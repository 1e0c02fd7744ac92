"""Run a training from a :class:`RunConfig`: plan and check everything, build the Lightning trainer, fit.

:func:`train` is the steps below in order, each its own function: :func:`~dipe.training.plan.plan_run`
(every decision and every check that can fail), :func:`prepare_run_folder`, :func:`build_callbacks`,
:func:`build_trainer`, the summary (:func:`~dipe.training.summary.run_summary`, a pure function),
:func:`remove_stale_temporaries` when resuming, and :func:`fit`.

Run folder layout (``config.run_dir``): ``config.yaml``, ``checkpoints/last.ckpt`` and the
``checkpoints/epoch=EE-step=SSSSSS.ckpt`` that ``trainer.keep_checkpoints`` keeps
(:mod:`dipe.training.checkpoints`), ``tb/`` (TensorBoard), ``figures/``, ``metrics.jsonl``.
"""

from __future__ import annotations

import math
import os
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from dipe.atomic import make_folder
from dipe.config import RunConfig, parse_keep_checkpoints, parse_max_time, save_config
from dipe.training.plan import RunPlan, plan_run, resolve_resume
from dipe.training.progress import RunClock, StopRecord

if TYPE_CHECKING:
    import lightning as L

    from dipe.training.module import DiPEModule

__all__ = [
    "TrainResult",
    "build_callbacks",
    "build_trainer",
    "fit",
    "prepare_run_folder",
    "remove_stale_temporaries",
    "resolve_resume",
    "train",
]

Printer = Callable[[str], None]


@dataclass
class TrainResult(StopRecord):
    """Where the run is and how far it got (and, from :class:`StopRecord`, why it stopped)."""

    run_dir: Path
    last_checkpoint: Path
    global_step: int
    epoch: int
    metrics: dict[str, float] = field(default_factory=dict)


def train(
    config: RunConfig,
    resume: str | os.PathLike | None = None,
    printer: Printer = print,
    extra_callbacks: list[Any] | None = None,
) -> TrainResult:
    """Train (or continue) the run described by ``config``; returns where it ended.

    Every check that can fail (paths, splits, sizes, precision, resume file) happens before the first step.
    ``trainer.max_time`` counts from this call, set-up included (:class:`~dipe.training.progress.TimeCap`).

    Args:
        config: the run (:func:`dipe.config.load_config`); checked again here, and not changed.
        resume: ``"last"`` (the run folder's ``checkpoints/last.ckpt``), a checkpoint path, or None.
        printer: where the summary and progress lines go (one string per call).
        extra_callbacks: Lightning callbacks to add after dipe's own (tests, applications).
    """
    started = time.monotonic()
    from dipe.training.console import quiet_lightning
    from dipe.training.summary import Placement, run_summary

    plan = plan_run(config, resume)
    module = _build_module(plan, printer)
    prepare_run_folder(plan)
    callbacks, clock = build_callbacks(plan, printer, started, extra_callbacks)
    with quiet_lightning():  # no advertisement, no restatement of the summary (dipe.training.console)
        trainer = build_trainer(plan, callbacks)
        if trainer.is_global_zero:
            placement = Placement(trainer.num_devices, trainer.num_nodes, trainer.world_size)
            for line in run_summary(plan.config, plan, placement, module.pretrained_source):
                printer(line)
            if plan.resume_from is not None:
                for name in remove_stale_temporaries(plan.run_dir / "checkpoints"):
                    printer(f"  removed the unfinished {name} of the interrupted run")
        fit(trainer, module, plan)
    return _finish(trainer, clock, plan, printer)


def _build_module(plan: RunPlan, printer: Printer) -> DiPEModule:
    """The Lightning module, seeded; a new run with ``model.init_from`` starts from that run's weights."""
    import lightning as L

    from dipe.training.module import DiPEModule

    config = plan.config
    L.seed_everything(config.trainer.seed, workers=True, verbose=False)
    module = DiPEModule(config, channels_last=plan.channels_last, coarse_conv=plan.coarse_conv)
    if config.model.init_from and plan.resume_from is None:  # a new run from another run's weights
        from dipe.training.init_from import init_from_checkpoint

        printer(f"  network weights: {init_from_checkpoint(module, config)} (fresh optimiser, schedule and step)")
    return module


def prepare_run_folder(plan: RunPlan) -> Path:
    """Create the run folder and write what it holds before the first step: ``config.yaml`` (the settled
    config) and, for video data, ``split.json``. Returns the folder."""
    from dipe.training.data import write_split

    run_dir = plan.run_dir
    make_folder(run_dir)
    save_config(plan.config, run_dir / "config.yaml")
    write_split(plan.datasets, run_dir)  # video data: which frames train and which validate
    return run_dir


def _checkpoint_callbacks(plan: RunPlan) -> tuple[list[Any], Any]:
    """End-of-epoch checkpoints, and every ``trainer.checkpoint_every_n_steps`` steps, then the final one
    (:class:`~dipe.training.callbacks.FinalCheckpoint`); one retention rule for all."""
    from dipe.training.callbacks import AtomicModelCheckpoint, FinalCheckpoint
    from dipe.training.checkpoints import CheckpointRetention

    t, ckpt_dir = plan.config.trainer, plan.run_dir / "checkpoints"
    retention = CheckpointRetention(parse_keep_checkpoints(t.keep_checkpoints), ckpt_dir)
    common = dict(dirpath=ckpt_dir, filename="epoch={epoch:02d}-step={step:06d}", save_last="link",
                  auto_insert_metric_name=False, retention=retention)  # fmt: skip
    callbacks = [AtomicModelCheckpoint(every_n_epochs=1, save_on_train_epoch_end=True, **common)]
    if t.checkpoint_every_n_steps:
        callbacks.append(AtomicModelCheckpoint(every_n_train_steps=t.checkpoint_every_n_steps, **common))
    return callbacks, FinalCheckpoint(ckpt_dir / "last.ckpt", retention)


def build_callbacks(
    plan: RunPlan, printer: Printer, started: float, extra: list[Any] | None = None
) -> tuple[list[Any], RunClock]:
    """dipe's callbacks for the run (checkpoints, clock and time cap, metrics, figures, progress) then
    ``extra``; also the :class:`RunClock`, which says at the end why the run stopped.

    Args:
        plan: the run (:func:`dipe.training.plan.plan_run`).
        printer: where the clock's and the epoch summary's lines go.
        started: ``time.monotonic()`` when the run began (the time cap counts from it).
        extra: more Lightning callbacks, added last.
    """
    from dipe.training.callbacks import EpochSummary, ErrorHistograms, ImageLogger, MetricsFile, Throughput
    from dipe.training.progress import TimeCap, progress_callback

    config, run_dir = plan.config, plan.run_dir
    t, lg = config.trainer, config.log
    throughput, clock, max_time = Throughput(), RunClock(printer=printer), parse_max_time(t.max_time)
    periodic, final = _checkpoint_callbacks(plan)
    callbacks: list[Any] = [
        *periodic,
        clock,
        *([TimeCap(max_time, started=started)] if max_time is not None else []),
        throughput,
        MetricsFile(run_dir / "metrics.jsonl", lg.every_n_steps),
        ErrorHistograms(plan.datasets.val, run_dir / "figures", lg.histogram_samples, lg.histogram_bins,
                        lg.histogram_max_error),  # fmt: skip
        EpochSummary(throughput, printer=printer),
        final,
    ]
    if lg.images_every_n_steps and lg.tensorboard:
        callbacks.append(ImageLogger(lg.images_every_n_steps, lg.num_images))
    if t.progress_bar:
        callbacks.append(progress_callback(t.progress_every_n_steps, printer=printer))
    return callbacks + list(extra or []), clock


def build_trainer(plan: RunPlan, callbacks: list[Any]) -> L.Trainer:
    """The Lightning trainer of the run, after the process-wide device settings (precision flags, CPU
    threads) are applied."""
    import lightning as L
    from lightning.pytorch.loggers import TensorBoardLogger

    from dipe.training.callbacks import AtomicCheckpointIO
    from dipe.training.device import apply_device_settings

    config, t = plan.config, plan.config.trainer
    deterministic: bool | str = False
    if t.deterministic:
        # On CUDA, grid_sample, reflection-pad and interpolate backward have no deterministic kernel
        # (atomic adds): warn there instead of failing; the guarantee is in docs/gpu.md.
        deterministic = True if plan.accelerator == "cpu" else "warn"
    apply_device_settings(plan.settings)
    if plan.layout is not None:
        torch.set_num_threads(plan.layout.threads)
    loggers = [TensorBoardLogger(save_dir=str(plan.run_dir), name="tb", version="")] if config.log.tensorboard else []
    return L.Trainer(
        accelerator=plan.accelerator,
        devices=plan.devices,
        num_nodes=t.num_nodes,
        strategy=t.strategy,
        precision=plan.settings.precision,
        max_epochs=t.max_epochs,
        max_steps=t.max_steps,
        max_time=None,  # the TimeCap callback
        deterministic=deterministic,
        logger=loggers or False,
        callbacks=callbacks,
        plugins=[AtomicCheckpointIO()],
        log_every_n_steps=config.log.every_n_steps,
        check_val_every_n_epoch=t.val_every_n_epochs,
        limit_val_batches=1.0 if plan.n_val else 0,
        num_sanity_val_steps=0,
        enable_progress_bar=t.progress_bar,
        enable_model_summary=False,
        use_distributed_sampler=False,  # the sampler shards by rank itself (see dipe.training.data)
        default_root_dir=str(plan.run_dir),
    )


def remove_stale_temporaries(ckpt_dir: Path) -> list[str]:
    """Remove what a killed run was writing (never complete: ``.NAME.ckpt.*.tmp``, ``.last.ckpt.*.link``);
    returns the names removed."""
    removed = []
    for stale in _stale_temporaries(ckpt_dir):
        stale.unlink(missing_ok=True)
        removed.append(stale.name)
    return removed


def fit(trainer: L.Trainer, module: DiPEModule, plan: RunPlan) -> None:
    """``trainer.fit`` on the plan's data, from ``plan.resume_from`` when resuming, without the Lightning
    warnings that do not apply to dipe's loaders and checkpoints."""
    from dipe.training.data import DiPEDataModule

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*does not have many workers.*")
        warnings.filterwarnings("ignore", message=".*`isinstance\\(treespec, LeafSpec\\)`.*")
        # A mid-epoch resume is exact: EpochSampler skips the batches this epoch already trained on.
        warnings.filterwarnings("ignore", message=".*resuming from a checkpoint that ended before the epoch ended.*")
        warnings.filterwarnings("ignore", message=".*Checkpoint directory .* exists and is not empty.*")
        # log.every_n_steps counts steps across epochs, so an epoch shorter than it loses no logged step.
        warnings.filterwarnings("ignore", message=".*is smaller than the logging interval.*")
        datamodule = DiPEDataModule(plan.config, plan.datasets, plan.loader_workers, plan.memory_cache.on)
        trainer.fit(module, datamodule=datamodule, ckpt_path=plan.resume_from)


def _finish(trainer: L.Trainer, clock: RunClock, plan: RunPlan, printer: Printer) -> TrainResult:
    """The result of a fitted run; prints why it stopped early and a collapsed depth network."""
    from dipe.training.module import collapse_message

    metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if v.numel() == 1}
    p = clock.finish(trainer)
    result = TrainResult(
        run_dir=plan.run_dir,
        last_checkpoint=plan.run_dir / "checkpoints" / "last.ckpt",
        global_step=trainer.global_step,
        epoch=trainer.current_epoch,
        metrics=metrics,
        stop_reason=p.stop_reason,
        steps_planned=p.steps_planned,
        seconds_per_step=p.seconds_per_step,
        time_cap_s=p.time_cap_s,
        first_step_s=p.first_step_s,
    )
    if trainer.is_global_zero and p.stop_reason:
        printer(f"  {result.stop_message()}")
    collapsed = collapse_message(metrics.get("val/disp_spread", math.nan), trainer.global_step)
    if trainer.is_global_zero and collapsed:
        printer(f"  warning: {collapsed}")
    return result


def _stale_temporaries(ckpt_dir: Path) -> list[Path]:
    """Temporary checkpoint files and links (``.NAME.ckpt.*.tmp``, ``.last.ckpt.*.link``) left by a kill."""
    if not ckpt_dir.is_dir():
        return []
    return sorted(
        p for p in ckpt_dir.iterdir() if p.name.startswith(".") and p.name.endswith((".ckpt.tmp", ".tmp", ".link"))
    )
