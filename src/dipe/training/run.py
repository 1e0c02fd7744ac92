"""Run a training from a :class:`RunConfig`: check everything, build the Lightning trainer, fit.

Run folder layout (``config.run_dir``): ``config.yaml``, ``checkpoints/last.ckpt`` and the
``checkpoints/epoch=EE-step=SSSSSS.ckpt`` that ``trainer.keep_checkpoints`` keeps
(:mod:`dipe.training.checkpoints`), ``tb/`` (TensorBoard), ``figures/``, ``metrics.jsonl``.
"""

from __future__ import annotations

import math
import os
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from dipe.config import RunConfig, config_from_dict, parse_keep_checkpoints, parse_max_time, save_config
from dipe.training.progress import StopRecord

__all__ = ["TrainResult", "resolve_resume", "train"]


@dataclass
class TrainResult(StopRecord):
    """Where the run is and how far it got (and, from :class:`StopRecord`, why it stopped)."""

    run_dir: Path
    last_checkpoint: Path
    global_step: int
    epoch: int
    metrics: dict[str, float] = field(default_factory=dict)


def resolve_resume(resume: str | os.PathLike | None, run_dir: Path) -> Path | None:
    """``"last"`` -> ``<run>/checkpoints/last.ckpt``; a path -> itself; each must exist."""
    if resume is None or str(resume) == "":
        return None
    path = run_dir / "checkpoints" / "last.ckpt" if str(resume) == "last" else Path(resume)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint to resume from not found: {path}")
    return path


def _accelerator(config: RunConfig) -> str:
    acc = config.trainer.accelerator
    if acc == "auto":
        return "gpu" if torch.cuda.is_available() else "cpu"
    return acc


def _devices(config: RunConfig) -> int | str:
    d = config.trainer.devices
    if isinstance(d, str) and d != "auto" and d.lstrip("-").isdigit():
        return int(d)
    if d == "auto" and _accelerator(config) == "cpu":
        return 1  # "auto" on CPU would mean one process; say so explicitly
    return d


def train(
    config: RunConfig,
    resume: str | os.PathLike | None = None,
    printer=print,
    extra_callbacks: list[Any] | None = None,
) -> TrainResult:
    """Train (or continue) the run described by ``config``; returns where it ended.

    Every check that can fail (paths, splits, sizes, precision, resume file) happens before the first step.
    ``trainer.max_time`` counts from this call, set-up included (:class:`~dipe.training.progress.TimeCap`).
    """
    started = time.monotonic()
    import lightning as L
    from lightning.pytorch.loggers import TensorBoardLogger

    from dipe.system import usable_cores
    from dipe.training.callbacks import (
        AtomicCheckpointIO,
        AtomicModelCheckpoint,
        EpochSummary,
        ErrorHistograms,
        FinalCheckpoint,
        ImageLogger,
        MetricsFile,
        Throughput,
    )
    from dipe.training.checkpoints import CheckpointRetention
    from dipe.training.data import (
        DiPEDataModule,
        build_datasets,
        check_training_data,
        prepare_data_config,
        resolve_memory_cache,
        write_split,
    )
    from dipe.training.device import (
        apply_device_settings,
        check_devices,
        cpu_layout,
        cuda_capability,
        device_settings,
        resolve_channels_last,
        resolve_coarse_conv,
        resolve_loader_workers,
    )
    from dipe.training.module import DiPEModule, collapse_message, cooldown_steps
    from dipe.training.progress import RunClock, StepProgressBar, TimeCap

    config = config_from_dict(_as_dict(config))  # re-validate: a config edited in code is checked too
    run_dir = config.run_dir
    ckpt_path = resolve_resume(resume, run_dir)
    t = config.trainer
    accelerator = _accelerator(config)
    # Training on CPU with 16-mixed is refused here, not when a config is read (inference loads it).
    settings = device_settings(t, accelerator, cuda_capability() if accelerator != "cpu" else None)
    check_devices(accelerator, _devices(config), t.num_nodes)

    data_notes = prepare_data_config(config)  # a video root picks the video dataset and its frame cache
    datasets = build_datasets(config)
    data_check = check_training_data(datasets, config)  # folder and video data: refused when unusable
    n_val = len(datasets.val) if datasets.val is not None else 0  # type: ignore[arg-type]

    size = (config.data.height, config.data.width)
    layout = cpu_layout(t, size=size) if accelerator == "cpu" else None
    channels_last = (
        layout.channels_last if layout is not None else resolve_channels_last(t.channels_last, "", *size, "gpu")
    )
    coarse_conv = layout.coarse_conv if layout is not None else resolve_coarse_conv(t.coarse_conv, "", *size, "gpu")
    cores = usable_cores()
    loader_workers = resolve_loader_workers(config.data.num_workers, accelerator, cores)
    memory_cache = resolve_memory_cache(config.data.memory_cache, datasets, loader_workers)
    L.seed_everything(t.seed, workers=True, verbose=False)
    module = DiPEModule(config, channels_last=channels_last, coarse_conv=coarse_conv)
    if config.model.init_from and ckpt_path is None:  # a new run from another run's weights (fresh optimiser)
        from dipe.training.init_from import init_from_checkpoint

        printer(f"  network weights: {init_from_checkpoint(module, config)} (fresh optimiser, schedule and step)")

    ckpt_dir = run_dir / "checkpoints"
    run_dir.mkdir(parents=True, exist_ok=True)
    save_config(config, run_dir / "config.yaml")
    write_split(datasets, run_dir)  # video data: which frames train and which validate

    name_pattern = "epoch={epoch:02d}-step={step:06d}"
    retention = CheckpointRetention(parse_keep_checkpoints(t.keep_checkpoints), ckpt_dir)
    callbacks: list[Any] = [
        AtomicModelCheckpoint(
            dirpath=ckpt_dir,
            filename=name_pattern,
            every_n_epochs=1,
            save_last="link",
            auto_insert_metric_name=False,
            save_on_train_epoch_end=True,
            retention=retention,
        ),
    ]
    if t.checkpoint_every_n_steps:
        callbacks.append(
            AtomicModelCheckpoint(
                dirpath=ckpt_dir,
                filename=name_pattern,
                every_n_train_steps=t.checkpoint_every_n_steps,
                save_last="link",
                auto_insert_metric_name=False,
                retention=retention,
            )
        )
    throughput = Throughput()
    clock = RunClock(printer=printer)
    max_time = parse_max_time(t.max_time)
    callbacks += [
        clock,
        *([TimeCap(max_time, started=started)] if max_time is not None else []),
        throughput,
        MetricsFile(run_dir / "metrics.jsonl", config.log.every_n_steps),
        ErrorHistograms(
            datasets.val,
            run_dir / "figures",
            config.log.histogram_samples,
            config.log.histogram_bins,
            config.log.histogram_max_error,
        ),
        EpochSummary(throughput, printer=printer),
        FinalCheckpoint(ckpt_dir / "last.ckpt", retention),
    ]
    if config.log.images_every_n_steps and config.log.tensorboard:
        callbacks.append(ImageLogger(config.log.images_every_n_steps, config.log.num_images))
    if t.progress_bar:
        callbacks.append(StepProgressBar(refresh_rate=t.progress_every_n_steps))
    callbacks += list(extra_callbacks or [])
    loggers = [TensorBoardLogger(save_dir=str(run_dir), name="tb", version="")] if config.log.tensorboard else False

    deterministic: bool | str = False
    if t.deterministic:
        # On CUDA, grid_sample, reflection-pad and interpolate backward have no deterministic kernel
        # (atomic adds): warn there instead of failing; the guarantee is in docs/gpu.md.
        deterministic = True if accelerator == "cpu" else "warn"
    apply_device_settings(settings)
    if layout is not None:
        torch.set_num_threads(layout.threads)

    trainer = L.Trainer(
        accelerator=accelerator,
        devices=_devices(config),
        num_nodes=t.num_nodes,
        strategy=t.strategy,
        precision=settings.precision,
        max_epochs=t.max_epochs,
        max_steps=t.max_steps,
        max_time=None,  # the TimeCap callback above
        deterministic=deterministic,
        logger=loggers,
        callbacks=callbacks,
        plugins=[AtomicCheckpointIO()],
        log_every_n_steps=config.log.every_n_steps,
        check_val_every_n_epoch=t.val_every_n_epochs,
        limit_val_batches=1.0 if n_val else 0,
        num_sanity_val_steps=0,
        enable_progress_bar=t.progress_bar,
        enable_model_summary=False,
        use_distributed_sampler=False,  # the sampler shards by rank itself (see dipe.training.data)
        default_root_dir=str(run_dir),
    )
    if trainer.is_global_zero:
        per_process = config.data.batch_size
        printer(f"dipe train: run {config.name!r} in {run_dir}")
        printer(
            f"  device: {accelerator} x {trainer.num_devices} device(s) x {trainer.num_nodes} node(s), "
            f"strategy {t.strategy}, precision {settings.precision}" + (", deterministic" if t.deterministic else "")
        )
        if layout is not None:
            auto = {"auto": t.channels_last == "auto", "coarse_auto": t.coarse_conv == "auto"}
            printer(f"  {layout.summary(settings.precision, **auto)}")
        for note in settings.notes:
            printer(f"  note: {note}")
        if t.compile == "all" and trainer.world_size > 1:
            printer("  note: compile 'all' under DDP runs each network's backward as one graph, so gradient "
                    "all-reduces cannot overlap it; 'objective' keeps the overlap (docs/gpu.md)")
        printer(
            f"  data: {config.data.dataset} at {config.data.root}: {len(datasets.train)} training samples "
            f"({config.data.train_split}), {n_val} validation samples ({config.data.val_split}), "
            f"{config.data.width}x{config.data.height}, offsets {list(config.data.offsets)}"
        )
        for note in data_notes + list(getattr(datasets.train, "notes", [])):
            printer(f"  note: {note}")
        if data_check is not None:
            printer(f"  {data_check.summary_line()} (dipe check {config.data.root} for the table)")
        printer(
            f"  batch: {per_process} per process, {per_process * trainer.world_size} in all; "
            f"{loader_workers} loader workers"
            + (f" (data.num_workers: auto, {cores} usable cores)" if config.data.num_workers == "auto" else "")
            + f"; samples {'held in memory' if memory_cache.on else 'read each time'} ({memory_cache.why})"
        )
        source = module.pretrained_source
        if config.model.init_from:
            printer(f"  start: the network weights of {config.model.init_from} (model.init_from)")
        else:
            loaded = f"loaded ({source})" if source != "scratch" else "not loaded, from scratch"
            printer(f"  ImageNet weights: {loaded}")
        if config.optim.warmup_steps:
            printer(f"  lr warm-up: linear over the first {config.optim.warmup_steps} steps (optim.warmup_steps)")
        if config.optim.cooldown_fraction:
            n = cooldown_steps(t.max_steps, config.optim.cooldown_fraction)
            printer(f"  lr cool-down: linear over the last {n} of {t.max_steps} steps (optim.cooldown_fraction)")
        if t.auto_mask_warmup_steps and config.objective.auto_mask:
            printer(f"  auto-mask off for the first {t.auto_mask_warmup_steps} steps (trainer.auto_mask_warmup_steps)")
        if t.outlier_warmup_steps and config.objective.outlier_mask:
            printer(f"  outlier mask off for the first {t.outlier_warmup_steps} steps (trainer.outlier_warmup_steps)")
        if ckpt_path is not None:
            printer(f"  resuming from {ckpt_path}")
            for stale in _stale_temporaries(ckpt_dir):  # what a killed run was writing: never complete
                stale.unlink(missing_ok=True)
                printer(f"  removed the unfinished {stale.name} of the interrupted run")
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*does not have many workers.*")
        warnings.filterwarnings("ignore", message=".*`isinstance\\(treespec, LeafSpec\\)`.*")
        # A mid-epoch resume is exact: EpochSampler skips the batches this epoch already trained on.
        warnings.filterwarnings("ignore", message=".*resuming from a checkpoint that ended before the epoch ended.*")
        warnings.filterwarnings("ignore", message=".*Checkpoint directory .* exists and is not empty.*")
        datamodule = DiPEDataModule(config, datasets, loader_workers, memory_cache.on)
        trainer.fit(module, datamodule=datamodule, ckpt_path=ckpt_path)
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if v.numel() == 1}
    p = clock.finish(trainer)
    result = TrainResult(
        run_dir=run_dir,
        last_checkpoint=ckpt_dir / "last.ckpt",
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


def _as_dict(config: RunConfig) -> dict:
    from dipe.config import config_to_dict

    return config_to_dict(config)
