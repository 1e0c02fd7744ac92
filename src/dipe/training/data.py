"""Datasets and loaders of a run: one pipeline for every source that yields :class:`Sample`.

The training sampler is a pure function of ``(seed, epoch, rank)``: each epoch is one permutation,
split evenly between the processes (full batches only, so every rank takes the same number of steps),
and a run resumed mid-epoch skips exactly the batches it already trained on. Together with the
augmentation seeded by ``(seed, epoch, index)`` this makes a resumed run see the same data as an
uninterrupted one.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import lightning as L
import torch
from torch.utils.data import DataLoader, Dataset, Sampler, Subset

from dipe.config import RunConfig
from dipe.data.augment import AugmentedDataset, DrawKey
from dipe.data.memory_cache import MemoryCache, sample_nbytes
from dipe.data.registry import build_dataset
from dipe.data.sample import Batch, collate
from dipe.training.device import resolve_loader_workers

__all__ = [
    "DiPEDataModule",
    "EpochSampler",
    "KeyedDataset",
    "MemoryCachePlan",
    "RunDatasets",
    "build_datasets",
    "check_training_data",
    "fixed_subset",
    "prepare_data_config",
    "resolve_memory_cache",
    "write_split",
    "shard_for_validation",
]


class EpochSampler(Sampler[DrawKey]):
    """Shuffled indices of one rank for the current epoch, as :class:`DrawKey` (index, epoch).

    Each rank gets ``steps_per_epoch * batch_size`` indices; ``skip_batches()`` (called when iteration
    starts) says how many batches of this epoch were already trained on before a resume, and
    ``current_epoch()``, when given, which epoch it is (instead of :meth:`set_epoch`).
    """

    def __init__(
        self,
        size: int,
        batch_size: int,
        seed: int = 0,
        shuffle: bool = True,
        num_replicas: int = 1,
        rank: int = 0,
        skip_batches: Callable[[], int] | None = None,
        current_epoch: Callable[[], int] | None = None,
    ) -> None:
        if not 0 <= rank < num_replicas:
            raise ValueError(f"rank {rank} outside 0..{num_replicas - 1}")
        self.size = size
        self.batch_size = batch_size
        self.seed = seed
        self.shuffle = shuffle
        self.num_replicas = num_replicas
        self.rank = rank
        self.skip_batches = skip_batches
        self.current_epoch = current_epoch
        self.epoch = 0
        if self.steps_per_epoch < 1:
            raise ValueError(
                f"the training split has {size} samples: too few for one batch of {batch_size} "
                f"on each of {num_replicas} process(es)"
            )

    @property
    def steps_per_epoch(self) -> int:
        return self.size // (self.batch_size * self.num_replicas)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def epoch_indices(self, epoch: int) -> list[int]:
        """This rank's indices of ``epoch`` in order (a pure function of seed, epoch and rank)."""
        if self.shuffle:
            g = torch.Generator().manual_seed(self.seed * 100_003 + epoch)
            order = torch.randperm(self.size, generator=g).tolist()
        else:
            order = list(range(self.size))
        used = self.steps_per_epoch * self.batch_size * self.num_replicas
        return order[self.rank : used : self.num_replicas]

    def __iter__(self) -> Iterator[DrawKey]:
        if self.current_epoch is not None:
            self.epoch = int(self.current_epoch())
        indices = self.epoch_indices(self.epoch)
        skip = 0
        if self.skip_batches is not None:
            skip = min(max(int(self.skip_batches()), 0), self.steps_per_epoch)
        for i in indices[skip * self.batch_size :]:
            yield DrawKey(i, self.epoch)

    def __len__(self) -> int:
        return self.steps_per_epoch * self.batch_size


class KeyedDataset(Dataset):
    """A dataset indexed by :class:`DrawKey` (or a plain index): what the training loader reads through.

    :class:`EpochSampler` yields draw keys; :class:`AugmentedDataset` uses their epoch to seed the
    augmentation, and without augmentation this wrapper hands the dataset the plain index, so every
    dataset (synth, kitti, folder, ...) only ever sees integers.
    """

    def __init__(self, dataset: Dataset) -> None:
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)  # type: ignore[arg-type]

    def __getitem__(self, key: int | DrawKey) -> Any:
        return self.dataset[key.index if isinstance(key, DrawKey) else int(key)]


def shard_for_validation(dataset: Dataset, num_replicas: int, rank: int) -> Dataset:
    """This rank's validation samples: every ``num_replicas``-th from ``rank``, no padding duplicates.

    The module logs every metric weighted by its sample count with ``sync_dist``, which sums values and
    counts over the processes, so uneven shards still give the exact mean over all samples. Every rank
    needs at least one sample (a rank without batches would never join the reduction): with fewer
    samples than processes, every rank validates them all (the same mean).
    """
    n = len(dataset)  # type: ignore[arg-type]
    if num_replicas <= 1 or n < num_replicas:
        return dataset
    return Subset(dataset, list(range(rank, n, num_replicas)))


def fixed_subset(dataset: Dataset, max_samples: int) -> Dataset:
    """``max_samples`` evenly spaced samples (all when 0 or more than there are): the same every epoch."""
    n = len(dataset)  # type: ignore[arg-type]
    if max_samples <= 0 or max_samples >= n:
        return dataset
    idx = torch.linspace(0, n - 1, max_samples).round().long().unique().tolist()
    return Subset(dataset, idx)


@dataclass
class RunDatasets:
    """The training split (not yet augmented) and the fixed validation samples (None: no validation)."""

    train: Dataset
    val: Dataset | None


def build_datasets(config: RunConfig, with_val: bool = True) -> RunDatasets:
    """Construct and validate both splits up front, so that bad paths fail before any training."""
    d = config.data
    train = build_dataset(d.dataset, d.root, d.train_split, d.offsets, d.height, d.width, d.options)
    prior = config.objective.pose_prior != "none"
    sparse = config.objective.sparse_depth_weight > 0 or config.objective.pose_length_weight > 0
    if config.objective.pose_teacher_weight > 0 or prior or sparse:
        from dipe.data.teacher import TwoViewTeacher

        train = TwoViewTeacher(train)
    val = None
    if with_val and d.val_split:
        val = build_dataset(d.dataset, d.root, d.val_split, d.offsets, d.height, d.width, d.options)
        if prior:  # the validation loss of a model with the prior needs its poses too
            from dipe.data.teacher import TwoViewTeacher

            val = TwoViewTeacher(val)
        val = fixed_subset(val, d.val_max_samples)
    return RunDatasets(train=train, val=val)


MEMORY_CACHE_AUTO_BYTES = 2 * 2**30  # data.memory_cache: auto holds at most this (and RAM / 8)


@dataclass(frozen=True)
class MemoryCachePlan:
    """Whether the run holds its samples in memory, the estimate it decided from (None: not needed, so not
    read), and why (for the summary)."""

    on: bool
    estimated_bytes: int | None
    why: str


def resolve_memory_cache(
    setting: bool | str, datasets: RunDatasets, loader_workers: int, ram_bytes: int | None = None
) -> MemoryCachePlan:
    """``data.memory_cache``: true/false are kept; ``auto`` holds the samples when the loading runs in the
    training process (no loader worker: each worker would hold a copy of its own, and workers hide the
    reading anyway) and both splits fit in ``min(2 GiB, RAM / 8)``, estimated from the first training
    sample. Reading the demo's samples was about 9% of its training time on a 2-core CPU (docs/decisions.md)."""
    from dipe.system import physical_memory_bytes

    if setting is False:
        return MemoryCachePlan(False, None, "data.memory_cache: false")
    if setting == "auto" and loader_workers > 0:
        return MemoryCachePlan(False, None, f"auto: off, {loader_workers} loader workers read in parallel")
    n = len(datasets.train) + (len(datasets.val) if datasets.val is not None else 0)  # type: ignore[arg-type]
    estimate = sample_nbytes(datasets.train[0]) * n if len(datasets.train) else 0  # type: ignore[arg-type]
    size = f"{n} samples, about {estimate / 2**20:.0f} MiB"
    if setting is True:
        return MemoryCachePlan(True, estimate, f"data.memory_cache: true; {size}")
    ram = physical_memory_bytes() if ram_bytes is None else ram_bytes
    budget = MEMORY_CACHE_AUTO_BYTES if ram is None else min(MEMORY_CACHE_AUTO_BYTES, ram // 8)
    if estimate > budget:
        return MemoryCachePlan(False, estimate, f"auto: off, {size} > {budget / 2**20:.0f} MiB")
    return MemoryCachePlan(True, estimate, f"auto: on, {size} <= {budget / 2**20:.0f} MiB, no loader worker")


def prepare_data_config(config: RunConfig) -> tuple[RunConfig, list[str]]:
    """The run's config with what the data keys leave open settled, and what to print about it.

    A ``data.root`` that is a video (or a folder of videos) selects the ``video`` dataset whatever the
    config named, and its decoded frames are cached in ``video_cache/`` beside the run folder unless
    ``data.options.cache`` names a folder. ``config`` itself is left as it is: the settled config is a
    new one (what the run folder's ``config.yaml`` holds, and what a rerun is compared against).

    Args:
        config: a checked run config (:func:`dipe.config.load_config`).

    Returns:
        ``(settled config, notes)``: the notes are one line per key this changed, for the run summary.
    """
    from dipe.data.registry import dataset_for_root

    d = config.data
    notes = []
    changes: dict[str, Any] = {}
    chosen = dataset_for_root(d.dataset, d.root)
    if chosen != d.dataset:
        notes.append(f"data.dataset: video (chosen from data.root {d.root}; the config said {d.dataset!r})")
        changes["dataset"] = chosen
    if changes.get("dataset", d.dataset) == "video" and "cache" not in d.options:
        changes["options"] = {**d.options, "cache": str(config.run_dir.parent / "video_cache")}
    if not changes:
        return config, notes
    return dataclasses.replace(config, data=dataclasses.replace(d, **changes)), notes


def check_training_data(datasets: RunDatasets, config: RunConfig):
    """The data check of ``dipe check`` on folder and video training data (None for other datasets).

    Raises ValueError naming why when no training sample is usable.
    """
    from dipe.data.folder import FolderDataset
    from dipe.data.teacher import TwoViewTeacher

    train = datasets.train
    if isinstance(train, TwoViewTeacher):
        train = train.dataset
    if not isinstance(train, FolderDataset):
        return None
    from dipe.data.check import check_dataset

    report = check_dataset(train, source=config.data.root)
    if report.usable_samples == 0:
        reasons = "; ".join(f.message for f in report.findings if f.level == "error") or "no samples"
        raise ValueError(f"{config.data.root}: no usable training samples: {reasons}")
    return report


def write_split(datasets: RunDatasets, run_dir) -> None:
    """A video dataset's time split (which frames train, which validate) as ``run_dir/split.json``."""
    if hasattr(datasets.train, "split_record"):
        import json
        from pathlib import Path

        from dipe.atomic import atomic_write_text

        atomic_write_text(Path(run_dir) / "split.json", json.dumps(datasets.train.split_record(), indent=2) + "\n")


class DiPEDataModule(L.LightningDataModule):
    """Loaders over prepared datasets: augmentation in the workers, pinned memory on GPUs."""

    def __init__(
        self,
        config: RunConfig,
        datasets: RunDatasets,
        num_workers: int | None = None,
        memory_cache: bool = False,
    ) -> None:
        """``num_workers``: the loader processes the run resolved ``data.num_workers`` to (None: resolved
        here, for a CUDA run when CUDA is available). ``memory_cache``: hold both splits' samples in memory
        after their first read (:class:`MemoryCache`; what ``data.memory_cache`` resolved to)."""
        super().__init__()
        self.config = config
        if memory_cache:
            val = MemoryCache(datasets.val) if datasets.val is not None else None
            datasets = RunDatasets(train=MemoryCache(datasets.train), val=val)
        self.datasets = datasets
        if num_workers is None:
            accelerator = "cuda" if torch.cuda.is_available() else "cpu"
            num_workers = resolve_loader_workers(config.data.num_workers, accelerator)
        self.num_workers = num_workers

    def transfer_batch_to_device(self, batch: Any, device: torch.device, dataloader_idx: int) -> Any:
        return batch.to(device, non_blocking=True) if isinstance(batch, Batch) else batch

    def _current_epoch(self) -> int:
        # Not the value Lightning passes to set_epoch: that counts epochs whose end was *processed*, one
        # ahead of current_epoch after a checkpoint written at an epoch end that was not the epoch's
        # last batch (a max_time or should_stop stop), which shuffled the resumed run differently.
        return self.trainer.current_epoch if self.trainer is not None else 0

    def _skip_batches(self) -> int:
        trainer = self.trainer
        if trainer is None:
            return 0
        steps = self._sampler.steps_per_epoch
        return trainer.global_step - trainer.current_epoch * steps

    def _loader_kwargs(self, batch_size: int) -> dict:
        d = self.config.data
        workers = self.num_workers
        return dict(
            batch_size=batch_size,
            num_workers=workers,
            collate_fn=collate,
            pin_memory=d.pin_memory and torch.cuda.is_available(),
            persistent_workers=workers > 0,
        )

    def train_dataloader(self) -> DataLoader:
        d = self.config.data
        trainer = self.trainer
        world = trainer.world_size if trainer is not None else 1
        rank = trainer.global_rank if trainer is not None else 0
        dataset: Dataset = self.datasets.train
        if d.augment:
            dataset = AugmentedDataset(
                dataset, d.jitter_prob, d.flip_prob, seed=self.config.trainer.seed,
                crop_prob=d.crop_prob, crop_scale=d.crop_scale,
            )
        else:  # the sampler's draw keys are not indices: the wrapper unpacks them
            dataset = KeyedDataset(dataset)
        self._sampler = EpochSampler(
            len(self.datasets.train),  # type: ignore[arg-type]
            d.batch_size,
            seed=self.config.trainer.seed,
            num_replicas=world,
            rank=rank,
            skip_batches=self._skip_batches,
            current_epoch=self._current_epoch,
        )
        return DataLoader(dataset, sampler=self._sampler, drop_last=True, **self._loader_kwargs(d.batch_size))

    def val_dataloader(self) -> DataLoader | list:
        if self.datasets.val is None:
            return []
        trainer = self.trainer
        world = trainer.world_size if trainer is not None else 1
        rank = trainer.global_rank if trainer is not None else 0
        kwargs = self._loader_kwargs(self.config.data.val_batch_size)
        kwargs["num_workers"] = min(kwargs["num_workers"], 2)
        kwargs["persistent_workers"] = kwargs["num_workers"] > 0
        return DataLoader(shard_for_validation(self.datasets.val, world, rank), shuffle=False, **kwargs)
