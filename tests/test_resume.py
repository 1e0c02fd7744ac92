"""A run killed with SIGKILL after a checkpoint and resumed with ``--resume last`` continues the same
run: same final step count, and (deterministic mode) the same losses and final weights as an
uninterrupted run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch
from test_train_fixtures import make_tiny_dataset, tiny_overrides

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


@pytest.mark.slow
def test_sigkill_then_resume_last_matches_an_uninterrupted_run(tmp_path):
    data = make_tiny_dataset(tmp_path / "data", {"train": 8})
    # The reference writes only its epoch-end and final checkpoints; saving does not touch the training.
    reference_cfg = load_config(
        None, tiny_overrides(data, tmp_path / "a", **{**EXTRA, "trainer.checkpoint_every_n_steps": 0})
    )
    reference = train(reference_cfg, printer=lambda s: None)
    assert reference.global_step == 5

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
    final = torch.load(last, map_location="cpu", weights_only=False)
    expected = torch.load(reference.last_checkpoint, map_location="cpu", weights_only=False)
    assert final["global_step"] == expected["global_step"] == 5 and final["epoch"] == expected["epoch"]
    a, b = _losses(tmp_path / "a"), _losses(run)
    assert sorted(b) == sorted(a) == [1, 2, 3, 4, 5]
    for step in a:
        assert b[step] == pytest.approx(a[step], abs=1e-6), (step, killed_at, a, b)
    for name, value in expected["state_dict"].items():
        assert torch.allclose(final["state_dict"][name].float(), value.float(), atol=1e-6), name
    # A kill mid-write leaves a temporary file; the resumed run removes it and leaves none of its own.
    assert not [p.name for p in (run / "checkpoints").iterdir() if p.name.startswith(".")]
