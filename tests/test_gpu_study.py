"""bench/gpu_study.py, the dose-response study in one GPU call, in its CPU dry mode: the whole path
(render per density, warm starts, warm and from-scratch arms as concurrent ``dipe ablate`` children, the
paired table and the figure) at tiny sizes; and the plan's bookkeeping and estimate."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

import gpu_study  # noqa: E402


def test_plans_count_their_steps_and_the_estimate_follows_the_flops():
    plan = gpu_study.GPU_PLAN
    steps = plan.steps()
    # 4 warm starts of 1500; 3 scratch arms x 5 seeds x 800; 4 densities x 5 seeds x 3 arms x 300
    assert steps == {"base": 6000, "scratch": 12000, "warm": 18000}
    assert plan.outlier_warmup_steps == 400 and plan.auto_mask_warmup_steps == 150
    jobs = gpu_study.jobs_of(plan, Path("out"), "cuda")
    assert len(jobs) == 4 + 4 * 5 + 2 * 5
    warm = next(j for j in jobs if j.name == "warm t8 s3")
    assert (
        warm.after == ("base t8",) and "--init" in warm.argv and "traffic8" in warm.argv[warm.argv.index("--init") + 1]
    )
    assert warm.argv[warm.argv.index("--variants") + 1] == "baseline,outlier,dipe"
    assert warm.argv[warm.argv.index("--trainer.auto_mask_warmup_steps") + 1] == "0"
    base = next(j for j in jobs if j.name == "base t8")  # its checkpoint is the warm starts' --init: kept
    assert "--drop-checkpoints" in warm.argv and "--drop-checkpoints" not in base.argv
    late = next(j for j in jobs if j.name == "scratch+warmup s0")
    assert late.argv[late.argv.index("--trainer.outlier_warmup_steps") + 1] == "400"
    # compute-bound at 10x the FLOPs, latency-bound at the measured size: both terms matter
    small, large = gpu_study.estimate(plan, 277e9), gpu_study.estimate(plan, 2770e9)
    assert large["warm"] == pytest.approx(18000 * 2770e9 / gpu_study.H100_SUSTAINED_FLOPS)
    assert small["warm"] == pytest.approx(18000 * gpu_study.STEP_LATENCY_S / 8)
    assert small["total"] < 8 * 60  # the plan was sized for 8 minutes on one H100
    cpu = gpu_study.CPU_PLAN
    assert sum(cpu.steps().values()) * 2.1 / 60 < 140  # ~2 h on 2 cores at section 5's measured 2.1 s/step


@pytest.mark.slow
def test_gpu_study_dry_run_prints_the_table_and_the_figure(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", "")}
    out = tmp_path / "study"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "bench" / "gpu_study.py"), "--device", "cpu", "--dry", "--out", str(out)],
        capture_output=True,
        text=True,
        env=env,
        timeout=2400,  # seconds on an idle 2-core machine; measured 30 min on a starved shared one
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    table = [s for s in proc.stdout.splitlines() if s.startswith("| ")]
    assert table[0].startswith("| study | traffic | movers (test px) | arm | pixels |")
    rows = [[c.strip() for c in s.strip("|").split("|")] for s in table[2:]]
    warm = {(r[1], r[3], r[4]) for r in rows if r[0] == "warm start"}
    assert {("0", "outlier", "all pixels"), ("4", "outlier", "oncoming")} <= warm
    scratch = {r[3] for r in rows if r[0] == "from scratch"}
    assert scratch == {"outlier", "outlier+warmup"}
    assert all(len(r[7].split(" / ")) == 2 for r in rows)  # two seeds paired in every row
    assert (out / "dose_response.png").stat().st_size > 5000
    assert "figure:" in proc.stdout and "estimate (before the run)" in proc.stdout
    assert list((out / "base").rglob("last.ckpt")) and not list((out / "warm").rglob("*.ckpt"))
    assert not list((out / "scratch").rglob("*.ckpt")) and not list((out / "scratch_warmup").rglob("*.ckpt"))
    # --report: the same table from the results on disk, nothing trained; --seeds 0 keeps only seed 0's pairs
    (out / "dose_response.png").unlink()
    report = subprocess.run(
        [sys.executable, str(ROOT / "bench" / "gpu_study.py"), "--dry", "--report", "--seeds", "0", "--out", str(out)],
        capture_output=True, text=True, env=env, timeout=600,
    )  # fmt: skip
    assert report.returncode == 0, report.stdout[-3000:] + report.stderr[-3000:]
    again = [[c.strip() for c in s.strip("|").split("|")] for s in report.stdout.splitlines() if s.startswith("| ")][2:]
    assert [r[:5] for r in again] == [r[:5] for r in rows]
    assert all(r[7] == row[7].split(" / ")[0] for r, row in zip(again, rows, strict=True))
    assert (out / "dose_response.png").stat().st_size > 5000 and not (out / "logs" / "report.log").exists()
