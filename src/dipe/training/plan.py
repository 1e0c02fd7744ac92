"""The plan of a training run: every decision :func:`dipe.training.run.train` takes before it builds
anything, taken once from the config and the machine, with every check that can fail.

:func:`plan_run` reads the data (so a bad path or an empty split fails here, before the first step) and
settles the device, the CPU layout, the loader workers and the memory cache; the later steps (run folder,
callbacks, trainer, summary) only read the :class:`RunPlan`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import torch

from dipe.config import RunConfig, validate_config
from dipe.training.device import (
    CpuLayout,
    DeviceSettings,
    check_devices,
    cpu_layout,
    cuda_capability,
    device_settings,
    resolve_channels_last,
    resolve_coarse_conv,
    resolve_loader_workers,
)

if TYPE_CHECKING:
    from dipe.data.check import DataCheck
    from dipe.training.data import MemoryCachePlan, RunDatasets

__all__ = ["RunPlan", "accelerator_of", "devices_of", "plan_run", "resolve_resume"]


def resolve_resume(resume: str | os.PathLike | None, run_dir: Path) -> Path | None:
    """``"last"`` -> ``<run>/checkpoints/last.ckpt``; a path -> itself; each must exist."""
    if resume is None or str(resume) == "":
        return None
    path = run_dir / "checkpoints" / "last.ckpt" if str(resume) == "last" else Path(resume)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint to resume from not found: {path}")
    return path


def accelerator_of(config: RunConfig) -> str:
    """``trainer.accelerator`` with ``auto`` decided: ``gpu`` when CUDA is available, else ``cpu``."""
    acc = config.trainer.accelerator
    if acc == "auto":
        return "gpu" if torch.cuda.is_available() else "cpu"
    return acc


def devices_of(config: RunConfig) -> int | str:
    """``trainer.devices`` as Lightning takes it (a count as an int; ``auto`` on the CPU is one process)."""
    d = config.trainer.devices
    if isinstance(d, str) and d != "auto" and d.lstrip("-").isdigit():
        return int(d)
    if d == "auto" and accelerator_of(config) == "cpu":
        return 1  # "auto" on CPU would mean one process; say so explicitly
    return d


@dataclass(frozen=True)
class RunPlan:
    """What a run will do, decided before anything is built.

    Attributes:
        config: the run config with the data keys settled (:func:`dipe.training.data.prepare_data_config`):
            what ``config.yaml`` in the run folder holds.
        resume_from: the checkpoint to continue from (None: a new run).
        accelerator, devices: as Lightning takes them.
        settings: precision and backend flags (:class:`dipe.training.device.DeviceSettings`).
        layout: the CPU layout (:class:`dipe.training.device.CpuLayout`; None on a GPU).
        channels_last, coarse_conv: the networks' memory format and last-stage convolution.
        datasets: the training and validation data (:class:`dipe.training.data.RunDatasets`).
        data_notes: lines about what the data keys settled, and the dataset's own notes.
        data_check: the usable-frames check of folder and video data (None for other datasets).
        cores, loader_workers: usable cores and data loader processes.
        memory_cache: whether samples are held in memory, and why (:class:`dipe.training.data.MemoryCachePlan`).
    """

    config: RunConfig
    resume_from: Path | None
    accelerator: str
    devices: int | str
    settings: DeviceSettings
    layout: CpuLayout | None
    channels_last: bool
    coarse_conv: bool
    datasets: RunDatasets
    data_notes: tuple[str, ...]
    data_check: DataCheck | None
    cores: int
    loader_workers: int
    memory_cache: MemoryCachePlan

    @property
    def run_dir(self) -> Path:
        return self.config.run_dir

    @property
    def n_train(self) -> int:
        return len(self.datasets.train)

    @property
    def n_val(self) -> int:
        return len(self.datasets.val) if self.datasets.val is not None else 0


def plan_run(config: RunConfig, resume: str | os.PathLike | None = None) -> RunPlan:
    """Check ``config`` and decide everything :class:`RunPlan` holds; the first error stops the run before
    anything is written.

    Args:
        config: a run config (as :func:`dipe.config.load_config` returns it; edited in code is fine: it is
            checked again here). It is not changed.
        resume: ``"last"``, a checkpoint path, or None (:func:`resolve_resume`).
    """
    from dipe.system import usable_cores
    from dipe.training.data import build_datasets, check_training_data, prepare_data_config, resolve_memory_cache

    validate_config(config)
    resume_from = resolve_resume(resume, config.run_dir)
    t = config.trainer
    accelerator = accelerator_of(config)
    # Training on CPU with 16-mixed is refused here, not when a config is read (inference loads it).
    settings = device_settings(t, accelerator, cuda_capability() if accelerator != "cpu" else None)
    check_devices(accelerator, devices_of(config), t.num_nodes)
    config, notes = prepare_data_config(config)  # a video root picks the video dataset and its frame cache
    if config.model.init_from and resume_from is None:  # a bad start fails before datasets (video decoding)
        from dipe.training.init_from import check_init_checkpoint

        check_init_checkpoint(config)
    datasets = build_datasets(config)
    data_check = check_training_data(datasets, config)  # folder and video data: refused when unusable
    size = (config.data.height, config.data.width)
    layout = cpu_layout(t, size=size) if accelerator == "cpu" else None
    if layout is not None:
        channels_last, coarse_conv = layout.channels_last, layout.coarse_conv
    else:
        channels_last = resolve_channels_last(t.channels_last, "", *size, "gpu")
        coarse_conv = resolve_coarse_conv(t.coarse_conv, "", *size, "gpu")
    cores = usable_cores()
    loader_workers = resolve_loader_workers(config.data.num_workers, accelerator, cores)
    return RunPlan(
        config=config,
        resume_from=resume_from,
        accelerator=accelerator,
        devices=devices_of(config),
        settings=settings,
        layout=layout,
        channels_last=channels_last,
        coarse_conv=coarse_conv,
        datasets=datasets,
        data_notes=tuple(notes) + tuple(getattr(datasets.train, "notes", [])),
        data_check=data_check,
        cores=cores,
        loader_workers=loader_workers,
        memory_cache=resolve_memory_cache(config.data.memory_cache, datasets, loader_workers),
    )
