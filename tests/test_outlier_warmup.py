"""``trainer.outlier_warmup_steps``: the outlier mask is off for the first N optimiser steps and on after,
like ``trainer.auto_mask_warmup_steps``; it switches at the same global step across a resume, is logged
and shown in the run's summary, and bad values are refused by name."""

from __future__ import annotations

import dataclasses
import json

import pytest
from test_train_fixtures import StopAfter, make_tiny_dataset, tiny_overrides

import dipe.training.module as module_mod
from dipe.config import load_config
from dipe.training import train
from dipe.training.module import objective_for_step


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    return make_tiny_dataset(tmp_path_factory.mktemp("warmup") / "data", {"train": 8})


def _config(data_root, out, **extra):
    base = {"data.val_split": "", "log.histogram_samples": 0, "log.tensorboard": False}
    return load_config(None, tiny_overrides(data_root, out, **{**base, **extra}))


class _Recorder:
    """Wraps ``compute_losses``: per training step, (global step, outlier switch, masks in the loss)."""

    def __init__(self, monkeypatch) -> None:
        self.seen: list[tuple[int, bool, bool]] = []
        real = module_mod.compute_losses
        recorder = self

        def recording(batch, depth_net, pose_net, objective, *args, **kwargs):
            out = real(batch, depth_net, pose_net, objective, *args, **kwargs)
            if depth_net.training:
                recorder.seen.append(
                    (len(recorder.seen), objective.outlier_mask, "outlier" in out.objective.mask_fractions)
                )
            return out

        monkeypatch.setattr(module_mod, "compute_losses", recording)


def test_schedule_is_a_function_of_the_step(data_root, tmp_path):
    cfg = _config(data_root, tmp_path / "a", **{"trainer.outlier_warmup_steps": 2})
    assert [objective_for_step(cfg, s).outlier_mask for s in range(4)] == [False, False, True, True]
    assert objective_for_step(cfg, 0) == dataclasses.replace(cfg.objective, outlier_mask=False)
    assert objective_for_step(cfg, 2) is cfg.objective
    both = _config(
        data_root, tmp_path / "b", **{"trainer.outlier_warmup_steps": 3, "trainer.auto_mask_warmup_steps": 1}
    )
    assert [(objective_for_step(both, s).auto_mask, objective_for_step(both, s).outlier_mask) for s in range(4)] == [
        (False, False),
        (True, False),
        (True, False),
        (True, True),
    ]
    paper = _config(data_root, tmp_path / "c")
    assert paper.trainer.outlier_warmup_steps == 0 and objective_for_step(paper, 0) is paper.objective
    # a variant without the outlier mask stays without it
    off = _config(data_root, tmp_path / "d", **{"trainer.outlier_warmup_steps": 2, "objective.outlier_mask": False})
    assert not any(objective_for_step(off, s).outlier_mask for s in range(4))


@pytest.mark.parametrize(
    "value, message",
    [
        (-1, r"trainer.outlier_warmup_steps' must be >= 0, got -1"),
        (1.5, r"trainer.outlier_warmup_steps.*expected an integer, got 1.5"),
        ("two", r"trainer.outlier_warmup_steps.*expected an integer"),
        (True, r"trainer.outlier_warmup_steps.*expected an integer"),
    ],
)
def test_bad_warmup_is_refused_by_name(value, message, data_root, tmp_path):
    with pytest.raises(ValueError, match=message):
        _config(data_root, tmp_path / "x", **{"trainer.outlier_warmup_steps": value})


def test_outlier_mask_is_absent_from_the_loss_before_the_step_and_present_after(data_root, tmp_path, monkeypatch):
    recorder = _Recorder(monkeypatch)
    cfg = _config(data_root, tmp_path / "run", **{"trainer.outlier_warmup_steps": 2, "trainer.max_steps": 4})
    lines: list[str] = []
    train(cfg, printer=lines.append)
    assert recorder.seen == [(0, False, False), (1, False, False), (2, True, True), (3, True, True)]
    assert any("outlier mask off for the first 2 steps (trainer.outlier_warmup_steps)" in s for s in lines)
    rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    train_rows = {r["step"]: r for r in rows if "loss" in r}
    # row "step k" is written after the k-th optimiser step, i.e. training step k - 1
    assert [("mask_outlier/scale0" in train_rows[k]) for k in (1, 2, 3, 4)] == [False, False, True, True]


def test_schedule_switches_at_the_right_step_across_a_resume(data_root, tmp_path, monkeypatch):
    cfg = _config(
        data_root,
        tmp_path / "run",
        **{"trainer.outlier_warmup_steps": 3, "trainer.max_steps": 5, "trainer.checkpoint_every_n_steps": 2},
    )
    first = _Recorder(monkeypatch)
    assert train(cfg, printer=lambda s: None, extra_callbacks=[StopAfter(2)]).global_step == 2
    assert [on for _, on, _ in first.seen] == [False, False]
    resumed = _Recorder(monkeypatch)
    lines: list[str] = []
    assert train(cfg, resume="last", printer=lines.append).global_step == 5
    # global steps 2, 3, 4: off at 2 (< 3), on from 3, exactly as in an uninterrupted run
    assert [(on, in_loss) for _, on, in_loss in resumed.seen] == [(False, False), (True, True), (True, True)]
    assert any("resuming from" in s for s in lines) and any("outlier mask off for the first 3" in s for s in lines)
    rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    train_rows = {r["step"]: r for r in rows if "loss" in r}
    assert [("mask_outlier/scale0" in train_rows[k]) for k in (1, 2, 3, 4, 5)] == [False, False, False, True, True]
