"""Samples held in memory after their first read (dipe.data.memory_cache) and when a run holds them."""

from __future__ import annotations

import pytest
import torch
from torch.utils.data import Dataset

from dipe.config import load_config
from dipe.data.augment import AugmentedDataset, DrawKey
from dipe.data.memory_cache import MemoryCache, sample_nbytes
from dipe.data.sample import Sample
from dipe.training.data import MEMORY_CACHE_AUTO_BYTES, RunDatasets, resolve_memory_cache


class CountingSamples(Dataset):
    """``n`` samples of 3 frames ``[3, 3, 4, 5]`` float32 with depth ``[1, 4, 5]``; counts the reads."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.reads = [0] * n

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> Sample:
        self.reads[i] += 1
        g = torch.Generator().manual_seed(i)
        return Sample(
            frames=torch.rand(3, 3, 4, 5, generator=g),
            offsets=(0, -1, 1),
            K_norm=torch.eye(3),
            depth=torch.rand(1, 4, 5, generator=g),
            name=f"s{i}",
        )


# frames 3*3*4*5 floats, K 9 floats, depth 20 floats; motion, poses, frames_aug absent: 4 bytes each
SAMPLE_BYTES = 4 * (180 + 9 + 20)


def test_sample_bytes_count_every_tensor_by_hand():
    s = CountingSamples(1)[0]
    assert sample_nbytes(s) == SAMPLE_BYTES
    with_motion = s.with_(motion=torch.zeros(1, 4, 5, dtype=torch.uint8))
    assert sample_nbytes(with_motion) == SAMPLE_BYTES + 20


def test_each_sample_is_read_once_and_served_as_read():
    base = CountingSamples(4)
    cache = MemoryCache(base)
    first = [cache[i] for i in range(4)]
    again = [cache[i] for i in (3, 0, 2, 1, 0)]
    assert base.reads == [1, 1, 1, 1]
    assert again[0] is first[3] and again[1] is first[0]
    fresh = CountingSamples(4)
    assert all(torch.equal(first[i].frames, fresh[i].frames) for i in range(4))
    assert cache.held == 4 and cache.nbytes == 4 * SAMPLE_BYTES
    assert len(cache) == 4


class ViewSamples(CountingSamples):
    """Samples whose frames are views into one large buffer (as a decoder's output could be)."""

    def __getitem__(self, i: int) -> Sample:
        s = super().__getitem__(i)
        buffer = torch.zeros(100, 3, 3, 4, 5)
        buffer[7] = s.frames
        return s.with_(frames=buffer[7])


def test_a_held_sample_keeps_only_its_own_bytes():
    cache = MemoryCache(ViewSamples(2))
    held = cache[1]
    assert held.frames.untyped_storage().nbytes() == held.frames.nbytes == 180 * 4
    assert torch.equal(held.frames, CountingSamples(2)[1].frames)


def test_past_the_budget_samples_are_read_each_time():
    base = CountingSamples(4)
    cache = MemoryCache(base, max_bytes=2 * SAMPLE_BYTES)
    for _ in range(3):
        for i in range(4):
            cache[i]
    assert cache.held == 2 and cache.nbytes == 2 * SAMPLE_BYTES
    assert base.reads == [1, 1, 3, 3]


def test_augmentation_never_writes_into_a_held_sample():
    """Jitter and flip on top of the cache, over epochs that draw both: what is held stays what was read."""
    cache = MemoryCache(CountingSamples(3))
    aug = AugmentedDataset(cache, jitter_prob=1.0, flip_prob=1.0, seed=5)
    for epoch in range(3):
        for i in range(3):
            out = aug[DrawKey(i, epoch)]
            assert not torch.equal(out.frames, cache[i].frames)  # flipped
    fresh = CountingSamples(3)
    for i in range(3):
        assert torch.equal(cache[i].frames, fresh[i].frames) and torch.equal(cache[i].depth, fresh[i].depth)


def _datasets(n_train: int, n_val: int | None) -> RunDatasets:
    return RunDatasets(train=CountingSamples(n_train), val=None if n_val is None else CountingSamples(n_val))


def test_auto_holds_the_samples_only_without_loader_workers_and_within_the_budget():
    plan = resolve_memory_cache("auto", _datasets(10, 2), loader_workers=0, ram_bytes=64 * 2**30)
    assert plan.on and plan.estimated_bytes == 12 * SAMPLE_BYTES
    assert "auto: on, 12 samples" in plan.why and f"{MEMORY_CACHE_AUTO_BYTES / 2**20:.0f} MiB" in plan.why
    off = resolve_memory_cache("auto", _datasets(10, 2), loader_workers=2, ram_bytes=64 * 2**30)
    assert not off.on and "2 loader workers" in off.why
    # RAM / 8 below the estimate: 12 samples of 836 bytes need 10032 bytes, an eighth of 64 KiB is 8192
    small = resolve_memory_cache("auto", _datasets(10, 2), loader_workers=0, ram_bytes=64 * 1024)
    assert not small.on and "> 0 MiB" in small.why
    fits = resolve_memory_cache("auto", _datasets(10, None), loader_workers=0, ram_bytes=8 * 10 * SAMPLE_BYTES)
    assert fits.on and fits.estimated_bytes == 10 * SAMPLE_BYTES


def test_true_and_false_are_kept_whatever_the_workers_or_size():
    forced = resolve_memory_cache(True, _datasets(3, 1), loader_workers=4, ram_bytes=1)
    assert forced.on and forced.estimated_bytes == 4 * SAMPLE_BYTES
    datasets = _datasets(3, 1)
    plan = resolve_memory_cache(False, datasets, loader_workers=0, ram_bytes=2**40)
    assert not plan.on and plan.why == "data.memory_cache: false"
    assert plan.estimated_bytes is None and datasets.train.reads == [0, 0, 0]  # nothing read to decide


def test_auto_with_loader_workers_reads_nothing_to_decide():
    datasets = _datasets(3, 1)
    assert not resolve_memory_cache("auto", datasets, loader_workers=1).on
    assert datasets.train.reads == [0, 0, 0]


@pytest.mark.parametrize("value", ["yes", 1, "on"])
def test_memory_cache_takes_true_false_or_auto_only(value):
    with pytest.raises(ValueError, match="data.memory_cache"):
        load_config(None, {"data.memory_cache": value})


def test_runs_and_the_demo_leave_the_choice_to_auto():
    assert load_config(None, {}).data.memory_cache == "auto"
    assert load_config("demo", {}).data.memory_cache == "auto"


@pytest.mark.slow
def test_holding_the_samples_does_not_change_training(tmp_path):
    """Five steps over three epochs (the cache serves epochs 2 and 3) end at the same weights bit for bit
    with and without it, and the summary says which."""
    from test_train_fixtures import make_tiny_dataset, tiny_overrides

    from dipe.training.run import train

    root = make_tiny_dataset(tmp_path / "data", {"train": 6, "val": 3})
    weights = []
    for held in (True, False):
        lines: list[str] = []
        extra = {"data.memory_cache": held, "trainer.max_steps": 5, "trainer.max_epochs": 10, "trainer.seed": 2}
        result = train(load_config(None, tiny_overrides(root, tmp_path / f"run{held}", **extra)), printer=lines.append)
        assert result.epoch >= 2
        weights.append(torch.load(result.last_checkpoint, map_location="cpu", weights_only=True)["state_dict"])
        summary = next(line for line in lines if "loader workers" in line)
        assert ("samples held in memory (data.memory_cache: true" in summary) == held
        assert ("samples read each time (data.memory_cache: false)" in summary) == (not held)
    assert weights[0].keys() == weights[1].keys()
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
