"""``optim.cooldown_fraction``: a linear lr decay over the last fraction of ``trainer.max_steps``, applied to
each step like the warm-up (so the saved optimiser state holds the undecayed lr and a resume continues it)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
from test_train_fixtures import StopAfter, logged_lrs, lr_schedule_run

from dipe.config import load_config
from dipe.training import train
from dipe.training.module import DiPEModule, cooldown_factor, cooldown_steps, lr_factor


def test_factor_by_hand():
    # 10 steps, the last fifth: steps 8 and 9 decay, to 2/2 and 1/2 of the lr
    assert cooldown_steps(10, 0.2) == 2
    assert [cooldown_factor(s, 10, 0.2) for s in range(10)] == [1.0] * 8 + [1.0, 0.5]
    # 500 steps, 0.2: steps 400-499 at 100/100, 99/100, ..., 1/100
    assert cooldown_steps(500, 0.2) == 100
    assert [cooldown_factor(s, 500, 0.2) for s in (399, 400, 401, 498, 499)] == [1.0, 1.0, 0.99, 0.02, 0.01]
    assert cooldown_steps(392, 0.2) == 78  # round(78.4): steps 314-391
    assert cooldown_factor(313, 392, 0.2) == 1.0 and cooldown_factor(391, 392, 0.2) == pytest.approx(1 / 78)
    assert cooldown_steps(4, 0.01) == 1  # a positive fraction decays at least the last step
    assert cooldown_factor(9, 10, 0.0) == 1.0 and cooldown_steps(10, 0.0) == 0
    assert cooldown_factor(12, 10, 0.5) == pytest.approx(1 / 5)  # past max_steps: never zero or negative


def test_warm_up_and_cool_down_multiply():
    cfg = load_config(None, {"optim.warmup_steps": 4, "optim.cooldown_fraction": 0.5, "trainer.max_steps": 6})
    # warm-up 1/4, 2/4, 3/4, 1, 1, 1; cool-down over steps 3-5: 3/3, 2/3, 1/3
    assert [lr_factor(s, cfg) for s in range(6)] == pytest.approx([0.25, 0.5, 0.75, 1.0, 2 / 3, 1 / 3])


class _Optimiser:
    def __init__(self, lr):
        self.param_groups = [{"lr": lr}]
        self.seen: list[float] = []

    def step(self, closure=None):
        self.seen.append(self.param_groups[0]["lr"])


def test_the_step_uses_the_decayed_lr_and_restores_it():
    config = SimpleNamespace(optim=SimpleNamespace(warmup_steps=0, cooldown_fraction=0.5),
                             trainer=SimpleNamespace(max_steps=8))  # fmt: skip
    opt = _Optimiser(1e-3)
    for step in range(8):
        DiPEModule.optimizer_step(SimpleNamespace(global_step=step, config=config), 0, 0, opt, None)
    assert opt.seen == pytest.approx([1e-3] * 5 + [0.75e-3, 0.5e-3, 0.25e-3])
    assert opt.param_groups[0]["lr"] == 1e-3


@pytest.mark.parametrize("value", [-0.1, 1.5, math.nan])
def test_bad_fraction_is_refused_by_name(value):
    with pytest.raises(ValueError, match="optim.cooldown_fraction"):
        load_config(None, {"optim.cooldown_fraction": value, "trainer.max_steps": 100})


def test_a_cool_down_needs_a_step_count():
    with pytest.raises(ValueError, match=r"optim.cooldown_fraction.*trainer.max_steps"):
        load_config(None, {"optim.cooldown_fraction": 0.2, "trainer.max_steps": -1})


@pytest.mark.slow
def test_the_decay_is_logged_and_continues_across_a_resume(tmp_path):
    cfg, metrics = lr_schedule_run(tmp_path, **{"optim.cooldown_fraction": 0.6})
    lines: list[str] = []
    assert train(cfg, printer=lines.append, extra_callbacks=[StopAfter(3)]).global_step == 3
    assert any("lr cool-down: linear over the last 3 of 5 steps (optim.cooldown_fraction)" in s for s in lines)
    resumed: list[str] = []
    assert train(cfg, resume="last", printer=resumed.append).global_step == 5
    # the epoch line shows the lr the last step used (1/3 of 1e-3), not the schedule's undecayed one
    assert any("step 5 |" in s and "| lr 3.33e-04 |" in s for s in resumed), resumed
    lr = logged_lrs(metrics)
    # steps 0-1 at the lr, then 3/3, 2/3, 1/3 of it; the metrics number the step just taken from 1
    assert [lr[k] for k in (1, 2, 3, 4, 5)] == pytest.approx([1e-3, 1e-3, 1e-3, 2e-3 / 3, 1e-3 / 3])


def test_the_demo_report_states_the_ramps():
    from dipe.apps.pipeline.demo_report import lr_note

    demo = load_config(None, {"optim.lr": 5e-4, "optim.warmup_steps": 100, "trainer.max_steps": 500})
    assert lr_note(demo) == "Optimiser Adam, lr 0.0005 with a linear warm-up over the first 100 steps"
    cooled = load_config(None, {"optim.warmup_steps": 100, "optim.cooldown_fraction": 0.2, "trainer.max_steps": 500})
    assert lr_note(cooled).endswith(
        "with a linear warm-up over the first 100 steps and a linear cool-down over the last 100 "
        "(optim.cooldown_fraction 0.2)"
    )
    assert lr_note(load_config(None, {"optim.lr": 1e-4})) == "Optimiser Adam, lr 0.0001"
