"""``optim.warmup_steps``: a linear lr ramp over the first N optimiser steps, applied to each step and
undone after it, so the epoch schedule, the saved optimiser state and a resumed run see the unwarmed lr."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch
from test_train_fixtures import StopAfter, logged_lrs, lr_schedule_run

from dipe.config import load_config
from dipe.training import train
from dipe.training.module import DiPEModule, warmup_factor


def test_factor_by_hand():
    assert [warmup_factor(s, 4) for s in range(6)] == [0.25, 0.5, 0.75, 1.0, 1.0, 1.0]
    assert warmup_factor(0, 0) == 1.0 and warmup_factor(7, 1) == 1.0


class _Optimiser:
    """Records the lr of every group while ``step`` runs."""

    def __init__(self, lrs):
        self.param_groups = [{"lr": lr} for lr in lrs]
        self.seen: list[list[float]] = []

    def step(self, closure=None):
        self.seen.append([g["lr"] for g in self.param_groups])
        if closure is not None:
            closure()


@pytest.mark.parametrize("step, expected", [(0, 0.1), (4, 0.5), (9, 1.0), (10, 1.0)])
def test_the_step_uses_the_ramped_lr_of_every_group_and_restores_it(step, expected):
    config = SimpleNamespace(optim=SimpleNamespace(warmup_steps=10, cooldown_fraction=0.0),
                             trainer=SimpleNamespace(max_steps=-1))  # fmt: skip
    owner = SimpleNamespace(global_step=step, config=config)
    opt = _Optimiser([1e-3, 4e-3])  # two groups, e.g. optim.pose_decoder_lr_scale 4
    calls = []
    DiPEModule.optimizer_step(owner, 0, 0, opt, lambda: calls.append(1))
    assert opt.seen == [[pytest.approx(1e-3 * expected), pytest.approx(4e-3 * expected)]] and calls == [1]
    assert [g["lr"] for g in opt.param_groups] == [1e-3, 4e-3]  # restored exactly


@pytest.mark.parametrize("value", [-1, 2.5, True, "ten"])
def test_bad_warmup_is_refused_by_name(value):
    with pytest.raises(ValueError, match="optim.warmup_steps"):
        load_config(None, {"optim.warmup_steps": value})


@pytest.mark.slow
def test_the_ramp_is_logged_and_continues_across_a_resume(tmp_path):
    cfg, metrics = lr_schedule_run(tmp_path, **{"optim.warmup_steps": 10})
    lines: list[str] = []
    assert train(cfg, printer=lines.append, extra_callbacks=[StopAfter(2)]).global_step == 2
    assert any("lr warm-up: linear over the first 10 steps (optim.warmup_steps)" in s for s in lines)
    saved = torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=True)
    assert saved["optimizer_states"][0]["param_groups"][0]["lr"] == pytest.approx(1e-3)  # the unwarmed lr
    assert train(cfg, resume="last", printer=lambda s: None).global_step == 5
    lr = logged_lrs(metrics)
    assert [lr[k] for k in (1, 2, 3, 4, 5)] == pytest.approx([1e-4, 2e-4, 3e-4, 4e-4, 5e-4])
