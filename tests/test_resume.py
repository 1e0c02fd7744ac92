"""A run killed with SIGKILL after a checkpoint and resumed with ``--resume last`` continues the same
run: same final step count, and (deterministic mode) the same losses as an uninterrupted run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from test_train_fixtures import make_tiny_dataset, tiny_overrides

from dipe.config import load_config
from dipe.training import train

EXTRA = {
    "trainer.max_steps": 7,  # crosses the epoch boundary at step 4 (8 samples / batch 2)
    "trainer.checkpoint_every_n_steps": 2,
    "trainer.deterministic": True,
    "data.val_split": "",
    "log.histogram_samples": 0,
}


def _losses(run) -> dict[int, float]:
    out: dict[int, float] = {}
    for line in (run / "metrics.jsonl").read_text().splitlines():
        row = json.loads(line)
        if "loss" in row:
            out[row["step"]] = row["loss"]  # a resumed run re-logs nothing twice, but later lines win
    return out


@pytest.mark.slow
def test_sigkill_then_resume_last_matches_an_uninterrupted_run(tmp_path):
    data = make_tiny_dataset(tmp_path / "data", {"train": 10})
    reference = train(load_config(None, tiny_overrides(data, tmp_path / "a", **EXTRA)), printer=lambda s: None)
    assert reference.global_step == 7

    run = tmp_path / "b"
    args = [f"--{k}={v}" for k, v in tiny_overrides(data, run, **EXTRA).items()]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "dipe", "train", *args], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    first = run / "checkpoints" / "epoch=00-step=000002.ckpt"
    deadline = time.time() + 300
    while not first.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    still_running = proc.poll() is None
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert first.exists(), "the killed run wrote no checkpoint"
    if not still_running:
        pytest.skip("the run finished before it could be killed (machine too fast)")
    assert not any(p.name.endswith(".tmp") for p in (run / "checkpoints").iterdir() if p.name.startswith("epoch"))

    from dipe.cli import main

    assert main(["train", *args, "--resume", "last"]) == 0
    import torch

    ckpt = torch.load(run / "checkpoints" / "last.ckpt", weights_only=False)
    assert ckpt["global_step"] == 7
    a, b = _losses(tmp_path / "a"), _losses(run)
    assert sorted(b) == sorted(a) == list(range(1, 8))
    for step in a:
        assert b[step] == pytest.approx(a[step], abs=1e-6), (step, a, b)
