"""Distributed training on CPU: two processes (DDP over gloo) see different samples, yet end every
step with the same weights (their gradients are averaged), and the effective batch is the sum of the
per-process batches.

The test runs this file as a script in a subprocess: Lightning's ``ddp`` strategy starts the second
process by re-running the command line, which must not be pytest itself.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import lightning as L
import pytest
import torch

HERE = Path(__file__).resolve().parent


class RankRecorder(L.Callback):
    """Writes ``rank<R>.json``: per step the batch size and sample names, and a hash of the parameters.

    Only parameters are compared: DDP averages their gradients, while BatchNorm running statistics
    stay per process (rank 0's are broadcast before each forward, then each rank updates its own).
    """

    def __init__(self, out_dir: Path) -> None:
        self.out_dir = Path(out_dir)
        self.rows: dict = {"steps": []}

    @staticmethod
    def _fingerprint(module: torch.nn.Module) -> str:
        h = hashlib.sha256()
        for name, p in module.named_parameters():
            h.update(name.encode())
            h.update(p.detach().cpu().contiguous().numpy().tobytes())
        return h.hexdigest()

    def on_train_start(self, trainer, pl_module) -> None:
        self.rows.update(
            rank=trainer.global_rank,
            world_size=trainer.world_size,
            threads=torch.get_num_threads(),
            initial=self._fingerprint(pl_module),
        )

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self.rows["steps"].append(
            {
                "step": trainer.global_step,
                "batch_size": len(batch),
                "names": list(batch.names),
                "weights": self._fingerprint(pl_module),
                "loss": float(outputs["loss"]) if isinstance(outputs, dict) else float(outputs),
            }
        )

    def on_train_end(self, trainer, pl_module) -> None:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        (self.out_dir / f"rank{trainer.global_rank}.json").write_text(json.dumps(self.rows))


def _main(data_root: str, run_dir: str, record_dir: str) -> int:
    """Two CPU processes, 2 samples each per step, 2 steps (8 samples, one epoch); no validation."""
    sys.path.insert(0, str(HERE))
    from test_train_fixtures import tiny_overrides

    from dipe.config import load_config
    from dipe.training import train

    extra = {
        "trainer.strategy": "ddp",
        "trainer.devices": 2,
        "trainer.max_epochs": 1,
        "data.val_split": "",
        "log.histogram_samples": 0,
        "log.tensorboard": False,
    }
    config = load_config(None, tiny_overrides(Path(data_root), Path(run_dir), **extra))
    result = train(config, printer=print, extra_callbacks=[RankRecorder(Path(record_dir))])
    print(f"done: step {result.global_step}", flush=True)
    return 0


@pytest.mark.slow
def test_two_cpu_processes_train_the_same_weights_on_twice_the_batch(tmp_path):
    from test_train_fixtures import make_tiny_dataset

    data = make_tiny_dataset(tmp_path / "data", {"train": 10})  # 8 samples: 2 steps of 2 x 2
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env.pop("OMP_NUM_THREADS", None)  # Lightning gives each of the 2 processes cpu_count // 2 threads
    proc = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), str(data), str(tmp_path / "run"), str(tmp_path / "rec")],
        env=env,
        capture_output=True,
        text=True,
        timeout=420,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-5000:]
    assert "done: step 2" in proc.stdout
    assert "batch: 2 per process, 4 in all" in proc.stdout
    assert "cpu x 2 device(s)" in proc.stdout and "strategy ddp" in proc.stdout

    ranks = [json.loads((tmp_path / "rec" / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert [r["rank"] for r in ranks] == [0, 1] and all(r["world_size"] == 2 for r in ranks)
    assert ranks[0]["initial"] == ranks[1]["initial"]  # DDP starts both from rank 0's weights
    steps0, steps1 = ranks[0]["steps"], ranks[1]["steps"]
    assert [s["step"] for s in steps0] == [s["step"] for s in steps1] == [1, 2]
    seen: list[str] = []
    for a, b in zip(steps0, steps1, strict=True):
        assert a["batch_size"] == b["batch_size"] == 2
        assert not set(a["names"]) & set(b["names"])  # each process trains on its own half
        seen += a["names"] + b["names"]
        assert a["weights"] == b["weights"], f"weights differ between ranks after step {a['step']}"
        assert a["loss"] != b["loss"]  # different data: only the gradient all-reduce can keep them equal
    assert len(set(seen)) == 8  # 2 steps x (2 + 2): the effective batch of 4 covers the epoch once
    assert steps0[-1]["weights"] != ranks[0]["initial"]
    ckpt = torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    assert ckpt["global_step"] == 2 and ckpt["dipe_config"]["trainer"]["devices"] == 2


if __name__ == "__main__":
    sys.exit(_main(*sys.argv[1:4]))
