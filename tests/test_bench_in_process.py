"""The in-process bench comparisons: bench/two_streams.py's split backward (one network per worker thread) computes
the ordinary step's gradients, and bench/ab_step.py builds and times the two set-ups it is given."""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

import pytest
import torch

BENCH = Path(__file__).resolve().parents[1] / "bench"


def _load(name: str):
    sys.path.insert(0, str(BENCH))  # two_streams imports train_step beside it
    try:
        spec = importlib.util.spec_from_file_location(f"bench_{name}", BENCH / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(BENCH))
    return module


@pytest.fixture
def one_main_thread():
    """The main thread on one intra-op thread, as the workers are: the same kernels, so the same rounding."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_split_backward_gives_the_ordinary_gradients(one_main_thread):
    from dipe.objective import ObjectiveConfig

    two_streams, train_step = _load("two_streams"), _load("train_step")
    cfg = ObjectiveConfig(multiscale="weighted", outlier_mask=True)
    case_args = argparse.Namespace(
        device="cpu", size="64x64", batch=2, pose_mode="pairs", channels_last=False, adam="fused",
        compile="off", precision="32", coarse_conv="im2col", pose_downsample=1,
    )
    ordinary, split = train_step.build_case(case_args), train_step.build_case(case_args)
    pool = two_streams._single_thread_pool()
    try:
        loss_a = float(train_step.make_step(ordinary, cfg)())
        loss_b = float(two_streams.make_two_stream_step(split, cfg, pool)())
    finally:
        pool.shutdown()
    assert loss_a == pytest.approx(loss_b, rel=1e-6)
    grads_a, grads_b = two_streams._grads(ordinary), two_streams._grads(split)
    assert len(grads_a) == len(grads_b) > 100  # every weight of both networks got a gradient in both
    for a, b in zip(grads_a, grads_b, strict=True):
        torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-7)
    assert any(float(g.abs().max()) > 0 for g in grads_b[-10:])  # the pose network's last layers too
    # and the weights moved the same way
    for pa, pb in zip(ordinary["opt"].param_groups[0]["params"], split["opt"].param_groups[0]["params"], strict=True):
        torch.testing.assert_close(pb, pa, rtol=1e-5, atol=1e-6)


def test_bench_script_names_the_cpu_and_both_set_ups(capsys):
    from dipe.system import cpu_isa

    before = torch.get_num_threads()
    assert _load("two_streams").main(["--size", "64x64", "--batch", "1", "--rounds", "1", "--steps", "1"]) == 0
    assert torch.get_num_threads() == before  # the workers' one thread did not leak into the main thread
    out = capsys.readouterr().out
    assert f"({cpu_isa()})" in out and "64x64 batch 1" in out
    assert "gradient difference (norm over all weights, relative)" in out
    rows = [line for line in out.splitlines() if line.startswith(("| two threads", "| two streams"))]
    assert len(rows) == 2 and rows[0].endswith("| 1.00x |")


def test_ab_step_parses_settings_and_times_both(capsys):
    ab_step = _load("ab_step")
    setup = ab_step.parse_setup("pose_downsample=4,coarse_conv=native")
    assert setup == {"pose_downsample": 4, "coarse_conv": "native"}
    for bad in ("pose_downsample", "lr=1e-3"):
        with pytest.raises(argparse.ArgumentTypeError, match="key=value"):
            ab_step.parse_setup(bad)
    argv = ["--size", "64x64", "--batch", "1", "--rounds", "1", "--steps", "1", "--b", "pose_downsample=2"]
    assert ab_step.main(argv) == 0
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith(("| a:", "| b:"))]
    assert rows[0].startswith("| a: defaults |") and rows[0].endswith("| 1.00x |")
    assert rows[1].startswith("| b: pose_downsample=2 |")


def test_ab_step_setting_a_batch_builds_that_batch():
    """``batch=`` in one set-up overrides --batch for that set-up only (the batch-size candidates are timed so)."""
    ab_step, train_step = _load("ab_step"), _load("train_step")
    args = argparse.Namespace(size="64x64", batch=3, nchw=False)
    assert ab_step.parse_setup("batch=2") == {"batch": 2}
    assert len(train_step.in_process_case(args, **ab_step.parse_setup("batch=2"))["batch"]) == 2
    assert len(train_step.in_process_case(args)["batch"]) == 3


def test_trainer_overhead_sorts_the_gaps_by_where_they_fall():
    """Gaps before an epoch's first batch (validation, checkpoint) and those of later epochs (samples from
    memory) are kept apart from the first epoch's; the step times and the last batches are kept."""
    timer = cb = _load("trainer_overhead").StepTimer(keep=2)

    class Trainer:
        current_epoch = 0

    trainer = Trainer()
    for epoch, batches in ((0, 3), (1, 2)):
        trainer.current_epoch = epoch
        for i in range(batches):
            cb.on_train_batch_start(trainer, "module", f"b{epoch}{i}", i)
            cb.on_train_batch_end(trainer, "module", None, f"b{epoch}{i}", i)
    assert len(timer.inside) == 5 and all(t >= 0 for t in timer.inside)
    assert (len(timer.between), len(timer.boundaries), len(timer.between_later)) == (2, 1, 1)
    assert timer.batches == ["b10", "b11"] and timer.module == "module"
