"""A run killed with SIGKILL after a checkpoint, or stopped mid-epoch by its time limit, and resumed with
``--resume last`` continues the same run: same final step count, and (deterministic mode) the same
losses and final weights as an uninterrupted run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch
from test_train_fixtures import StopAfter, make_tiny_dataset, tiny_overrides

from dipe.config import load_config
from dipe.training import train

# 8 frames -> 6 samples -> 3 steps per epoch at batch 2: the kill lands mid-epoch (step 2) and the
# resumed run crosses the epoch boundary (step 3) before it stops at step 5.
EXTRA = {
    "trainer.max_steps": 5,
    "trainer.checkpoint_every_n_steps": 2,
    "trainer.deterministic": True,
    "data.val_split": "",
    "log.histogram_samples": 0,
    "log.tensorboard": False,
}


def _losses(run) -> dict[int, float]:
    out: dict[int, float] = {}
    for line in (run / "metrics.jsonl").read_text().splitlines():
        row = json.loads(line)
        if "loss" in row:
            out[row["step"]] = row["loss"]  # steps the killed run logged again after the resume: later wins
    return out


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return make_tiny_dataset(tmp_path_factory.mktemp("resume") / "data", {"train": 8})


@pytest.fixture(scope="module")
def reference(data, tmp_path_factory):
    """The uninterrupted run; it writes only its epoch-end and final checkpoints (saving does not touch
    the training)."""
    out = tmp_path_factory.mktemp("reference") / "a"
    cfg = load_config(None, tiny_overrides(data, out, **{**EXTRA, "trainer.checkpoint_every_n_steps": 0}))
    result = train(cfg, printer=lambda s: None)
    assert result.global_step == 5
    return result


def _assert_same_run(run, reference) -> None:
    final = torch.load(run / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    expected = torch.load(reference.last_checkpoint, map_location="cpu", weights_only=False)
    assert final["global_step"] == expected["global_step"] == 5 and final["epoch"] == expected["epoch"]
    a, b = _losses(reference.run_dir), _losses(run)
    assert sorted(b) == sorted(a) == [1, 2, 3, 4, 5]
    for step in a:
        assert b[step] == pytest.approx(a[step], abs=1e-6), (step, a, b)
    for name, value in expected["state_dict"].items():
        assert torch.allclose(final["state_dict"][name].float(), value.float(), atol=1e-6), name


@pytest.mark.slow
def test_sigkill_then_resume_last_matches_an_uninterrupted_run(data, reference, tmp_path):
    run = tmp_path / "b"
    args = [f"--{k}={v}" for k, v in tiny_overrides(data, run, **EXTRA).items()]
    # The same number of threads as this process: float sums must be split the same way to match exactly.
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": str(torch.get_num_threads())}
    proc = subprocess.Popen(
        [sys.executable, "-m", "dipe", "train", *args],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    last = run / "checkpoints" / "last.ckpt"
    try:
        deadline = time.time() + 300
        while not last.exists() and proc.poll() is None and time.time() < deadline:
            time.sleep(0.02)
        still_running = proc.poll() is None
    finally:
        proc.send_signal(signal.SIGKILL)
        _, err = proc.communicate()
    assert last.exists(), f"the killed run wrote no checkpoint: {err.decode()[-2000:]}"
    if not still_running:
        pytest.skip("the run finished before it could be killed (machine too fast)")
    killed_at = torch.load(last, map_location="cpu", weights_only=False)["global_step"]
    assert 2 <= killed_at < 5

    from dipe.cli import main

    assert main(["train", *args, "--resume", "last"]) == 0
    _assert_same_run(run, reference)
    # A kill mid-write leaves a temporary file; the resumed run removes it and leaves none of its own.
    assert not [p.name for p in (run / "checkpoints").iterdir() if p.name.startswith(".")]


@pytest.mark.slow
def test_a_run_stopped_mid_epoch_by_its_time_limit_resumes_exactly(data, reference, tmp_path):
    # The checkpoint of such a stop is written by the epoch-end callback; Lightning then hands the
    # sampler the next epoch's number, which used to reshuffle the rest of the run.
    cfg = load_config(None, tiny_overrides(data, tmp_path / "b", **{**EXTRA, "trainer.checkpoint_every_n_steps": 0}))
    stopped = train(cfg, printer=lambda s: None, extra_callbacks=[StopAfter(2)])
    assert stopped.global_step == 2
    assert sorted(p.name for p in (tmp_path / "b" / "checkpoints").iterdir()) == [
        "epoch=00-step=000002.ckpt",
        "last.ckpt",
    ]
    assert train(cfg, resume="last", printer=lambda s: None).global_step == 5
    _assert_same_run(tmp_path / "b", reference)
