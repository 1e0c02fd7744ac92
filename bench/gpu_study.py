"""The dose-response study of docs/results.md ("When does the outlier mask help?") in one GPU call.

    python bench/gpu_study.py --out runs/gpu_study            # one GPU: the whole study, ~7.5 min estimated on an H100
    python bench/gpu_study.py --device cpu --dry --out DIR    # dry mode: tiny sizes, the same code path
    python bench/gpu_study.py --estimate                      # FLOPs of one step (measured) -> GPU time of the plan
    python bench/gpu_study.py --plan cpu --device cpu --out DIR   # the CPU study of docs/results.md, ~2.5 h

What runs (GPU plan; the dry plan is the same at tiny sizes):
1. one benchmark per traffic density (demo preset, 320x96, rendered by CPU processes);
2. per density and seed one baseline trained from scratch at that seed, the seed's own warm start; and at
   traffic 1 the from-scratch arms: baseline and outlier, and outlier with the warm-up schedule (off for the
   first half);
3. per density and seed the warm-started arms baseline, outlier and dipe, all at equal steps, from that
   seed's warm start (``--init .../seed{seed}/...``): every paired difference comes from its own starting
   network, so the interval over seeds covers how the effect varies between networks too.
Every job is one ``dipe ablate`` command in a child process; up to ``--jobs`` run at once on the one GPU
(the networks are small at 160x64: one process leaves an H100 idle between its kernels, several fill it).
At the end: one Markdown table (every arm against the baseline per motion class and density: per-seed
paired differences, mean, 95% paired t-interval, whether it excludes zero) and the dose-response figure
(``OUT/dose_response.png``), the per-phase wall times, and the estimate made before the run.

The dry mode runs in the test suite (tests/test_gpu_study.py), so that this script works before a device
is lent. Numbers go to docs/results.md by hand, with the card's name from the header.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "src") not in sys.path:
    sys.path.insert(0, str(ROOT / "src"))

# Assumptions of the estimate (not measured here: no GPU was lent when this was written).
H100_SUSTAINED_FLOPS = 150e12  # bf16 convolutions at 160x64: ~15% of the H100 SXM's 989 TFLOP/s dense peak
# One process's floor per training step: its one loader worker decodes 96 PNGs (batch 32 x 3 frames,
# ~0.3 ms each on one core) and jitters them, ~40 ms; the ~1500 kernel launches take ~15 ms of it.
STEP_LATENCY_S = 0.04
JOB_OVERHEAD_S = 20.0  # per ablate child: Python + torch + Lightning start, evaluation, mask diagnostics
RENDER_CPU_S_PER_FRAME = 0.065  # docs/synth.md measures 48 ms at 320x96; dense traffic draws more cars


@dataclass(frozen=True)
class Plan:
    preset: str
    traffic: tuple[float, ...]
    seeds: tuple[int, ...]
    base_steps: int
    warm_steps: int
    scratch_steps: int
    batch: int
    jobs: int
    eval_max_images: int = 0
    scratch_traffic: float = 1.0
    warm_arms: tuple[str, ...] = ("baseline", "outlier", "dipe")
    scratch_arms: tuple[str, ...] = ("baseline", "outlier")

    @property
    def outlier_warmup_steps(self) -> int:
        return self.scratch_steps // 2

    @property
    def auto_mask_warmup_steps(self) -> int:
        return min(150, self.scratch_steps // 2)

    def steps(self) -> dict[str, int]:
        """Optimiser steps per phase, all runs together."""
        n = len(self.seeds)
        return {
            "base": len(self.traffic) * n * self.base_steps,  # one warm start per density and seed
            "scratch": (len(self.scratch_arms) + 1) * n * self.scratch_steps,
            "warm": len(self.traffic) * n * len(self.warm_arms) * self.warm_steps,
        }


GPU_PLAN = Plan("demo", (0.0, 1.0, 4.0, 8.0), (0, 1, 2, 3, 4), 1500, 300, 800, batch=32, jobs=8)
# The CPU study of docs/results.md: 3 densities, 3 seeds, baseline against outlier; with a warm start per
# seed and density 5400 steps, about 2 h at the 1.3 s per step (evaluation included) that its first run
# measured on 2 cores (79 min for 3600 steps).
CPU_PLAN = Plan("demo", (1.0, 4.0, 8.0), (0, 1, 2), 300, 100, 100, batch=8, jobs=1, warm_arms=("baseline", "outlier"))
DRY_PLAN = Plan("tiny", (0.0, 4.0), (0, 1), 2, 1, 2, batch=2, jobs=2, eval_max_images=2,
                warm_arms=("baseline", "outlier"))  # fmt: skip
PLANS = {"gpu": GPU_PLAN, "cpu": CPU_PLAN, "dry": DRY_PLAN}


@dataclass
class Job:
    name: str
    argv: list[str]
    after: tuple[str, ...] = ()
    status: str = "waiting"
    wall_s: float = 0.0
    proc: subprocess.Popen | None = field(default=None, repr=False)
    log: IO[str] | None = field(default=None, repr=False)
    started: float = 0.0


def _t(x: float) -> str:
    return f"{x:g}"


def warm_start(out: Path, x: float, seed: int | str) -> Path:
    """The checkpoint of density ``x``'s warm start of ``seed`` (``"{seed}"``: the ``--init`` pattern)."""
    run = out / "base" / f"traffic{_t(x)}" / f"seed{seed}" / "baseline" / f"seed{seed}"
    return run / "train" / "checkpoints" / "last.ckpt"


def jobs_of(plan: Plan, out: Path, device: str) -> list[Job]:
    """The study as ``dipe ablate`` commands, with what each must wait for. Every (density, seed) has its
    own warm start, trained at that seed; the seed's arms continue from it (``--init`` with ``{seed}``). Only
    the warm starts keep their checkpoints (~230 MB each, 20 on the GPU plan); every arm drops its own once
    its result is stored, which would otherwise fill a third of the GPU machine's disk (75 runs)."""
    common = ["--preset", plan.preset, "--device", device, "--minutes", "60", "--no-progress",
              "--eval-max-images", str(plan.eval_max_images), "--data.batch_size", str(plan.batch)]  # fmt: skip
    if plan.batch <= 2:  # the dry plan: tiny data, no loader processes
        common += ["--data.val_batch_size", "2", "--data.num_workers", "0", "--data.val_max_samples", "2"]
    jobs: list[Job] = []
    for x in plan.traffic:
        data = out / "data" / f"traffic{_t(x)}"
        for k in plan.seeds:
            jobs.append(
                Job(f"base t{_t(x)} s{k}", ["ablate", *common, "--variants", "baseline", "--seeds", str(k),
                                            "--steps", str(plan.base_steps), "--data", str(data),
                                            "--out", str(out / "base" / f"traffic{_t(x)}" / f"seed{k}")])
            )  # fmt: skip
        for k in plan.seeds:
            jobs.append(
                Job(
                    f"warm t{_t(x)} s{k}",
                    ["ablate", *common, "--variants", ",".join(plan.warm_arms), "--steps", str(plan.warm_steps),
                     "--seeds", str(k), "--init", str(warm_start(out, x, "{seed}")), "--data", str(data),
                     "--trainer.auto_mask_warmup_steps", "0", "--drop-checkpoints",
                     "--out", str(out / "warm" / f"traffic{_t(x)}" / f"seed{k}")],
                    after=(f"base t{_t(x)} s{k}",),
                )
            )  # fmt: skip
    data = out / "data" / f"traffic{_t(plan.scratch_traffic)}"
    scratch = ["--steps", str(plan.scratch_steps), "--data", str(data), "--drop-checkpoints",
               "--trainer.auto_mask_warmup_steps", str(plan.auto_mask_warmup_steps)]  # fmt: skip
    for k in plan.seeds:
        jobs.append(
            Job(f"scratch s{k}", ["ablate", *common, *scratch, "--variants", ",".join(plan.scratch_arms), "--seeds",
                                  str(k), "--out", str(out / "scratch" / f"seed{k}")])
        )  # fmt: skip
        jobs.append(
            Job(f"scratch+warmup s{k}", ["ablate", *common, *scratch, "--variants", "outlier", "--seeds", str(k),
                                         "--trainer.outlier_warmup_steps", str(plan.outlier_warmup_steps),
                                         "--out", str(out / "scratch_warmup" / f"seed{k}")])
        )  # fmt: skip
    return jobs


def run_jobs(jobs: list[Job], parallel: int, logs: Path, threads: int) -> None:
    """Run the jobs as child processes, at most ``parallel`` at once, each when what it waits for is done.
    A failed job's dependants are skipped; the others go on."""
    logs.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", ""),
           "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}  # fmt: skip
    by_name = {j.name: j for j in jobs}
    while any(j.status in ("waiting", "running") for j in jobs):
        for j in jobs:
            if j.status == "running" and j.proc is not None and j.proc.poll() is not None:
                j.wall_s = time.perf_counter() - j.started
                j.log.close()
                j.status = "done" if j.proc.returncode == 0 else "failed"
                print(f"  {j.status}: {j.name} ({j.wall_s:.0f} s)", flush=True)
        for j in jobs:
            if j.status == "waiting" and any(by_name[a].status in ("failed", "skipped") for a in j.after):
                j.status = "skipped"
        running = sum(j.status == "running" for j in jobs)
        for j in jobs:
            if running >= parallel:
                break
            if j.status == "waiting" and all(by_name[a].status == "done" for a in j.after):
                j.log = open(logs / (j.name.replace(" ", "_") + ".log"), "w")  # noqa: SIM115 - closed when it ends
                j.proc = subprocess.Popen([sys.executable, "-m", "dipe", *j.argv], stdout=j.log,
                                          stderr=subprocess.STDOUT, env=env, cwd=str(ROOT))  # fmt: skip
                j.started, j.status = time.perf_counter(), "running"
                print(f"  started: {j.name} ({j.log.name})", flush=True)
                running += 1
        time.sleep(0.2)


def densities(plan: Plan) -> list[float]:
    """Every traffic density a job of the plan trains on: rendered before any job starts, so that no two
    jobs generate the same benchmark."""
    return sorted({*plan.traffic, plan.scratch_traffic})


def render(plan: Plan, out: Path, workers: int) -> float:
    from dipe.synth import SynthConfig, generate

    start = time.perf_counter()
    for x in densities(plan):
        folder = out / "data" / f"traffic{_t(x)}"
        if not (folder / "dataset.json").is_file():
            generate(folder, SynthConfig.preset(plan.preset, traffic=x), overwrite=True, progress=False,
                     workers=workers)  # fmt: skip
    return time.perf_counter() - start


def _results(folder: Path, rename: str | None = None) -> list:
    from dipe.apps.pipeline.results import VariantResult

    found = []
    for path in sorted(folder.glob("*/seed*/result.json")):
        r = VariantResult.from_dict(json.loads(path.read_text()))
        if rename:
            r.name = rename
        found.append(r)
    return found


def collect(plan: Plan, out: Path):
    """The dose-response points of the warm study and the from-scratch comparison."""
    from dipe.apps.pipeline.dose_response import dose_response

    warm = {x: [r for k in plan.seeds for r in _results(out / "warm" / f"traffic{_t(x)}" / f"seed{k}")]
            for x in plan.traffic}  # fmt: skip
    scratch = [r for k in plan.seeds for r in _results(out / "scratch" / f"seed{k}")]
    scratch += [r for k in plan.seeds for r in _results(out / "scratch_warmup" / f"seed{k}", "outlier+warmup")]
    warm = {x: rs for x, rs in warm.items() if rs}
    return dose_response(warm) if warm else [], dose_response({plan.scratch_traffic: scratch}) if scratch else []


def study_table(warm_points, scratch_points) -> str:
    from dipe.apps.pipeline.dose_response import dose_response_table
    from dipe.report.document import Table, table_markdown

    a, b = dose_response_table(warm_points), dose_response_table(scratch_points)
    rows = [["warm start", *r] for r in a.rows] + [["from scratch", *r] for r in b.rows]
    return table_markdown(Table(["study", *a.header], rows, caption=a.caption))


def study_figure(warm_points, out: Path, title: str) -> Path | None:
    """The dose-response figure of the warm study in ``out`` (none without warm-started results)."""
    if not warm_points:
        return None
    from dipe.apps.pipeline.dose_response import dose_response_figure

    return dose_response_figure(warm_points, out / "dose_response.png", title=title)


def step_flops(plan: Plan) -> float:
    """FLOPs of one training step (forward, objective, backward) at the plan's batch and training size,
    counted by ``torch.utils.flop_counter.FlopCounterMode`` on the CPU (convolutions and matmuls; the
    objective's elementwise work is not counted)."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from dipe.apps.pipeline.presets import network_size
    from dipe.data.sample import Batch
    from dipe.models import DepthNet, PoseNet
    from dipe.objective import ObjectiveConfig
    from dipe.synth import SynthConfig
    from dipe.training import compute_losses

    synth = SynthConfig.preset(plan.preset)
    width, height = network_size(synth.width, synth.height)
    torch.manual_seed(0)
    depth_net = DepthNet(num_layers=18, pretrained=None, validate=False)
    pose_net = PoseNet(mode="pairs", num_frames=3, num_layers=18, pretrained=None, validate=False)
    K = torch.tensor([[0.58, 0, 0.5], [0, 1.92, 0.5], [0, 0, 1.0]]).expand(plan.batch, 3, 3).clone()
    batch = Batch(frames=torch.rand(plan.batch, 3, 3, height, width), offsets=(0, -1, 1), K_norm=K,
                  names=[str(i) for i in range(plan.batch)])  # fmt: skip
    counter = FlopCounterMode(display=False)
    with counter:
        compute_losses(batch, depth_net, pose_net, ObjectiveConfig()).loss.backward()
    return float(counter.get_total_flops())


def estimate(plan: Plan, flops: float) -> dict[str, float]:
    """Seconds per phase on one H100, from the measured FLOPs per step and the assumptions above."""
    from dipe.synth import SynthConfig

    steps = plan.steps()
    frames = len(densities(plan)) * SynthConfig.preset(plan.preset).total_frames
    n = len(plan.traffic) * len(plan.seeds)  # warm starts (and warm jobs): one per density and seed
    per_phase_jobs = {"base": n + 2 * len(plan.seeds), "warm": n}
    out = {"render": frames * RENDER_CPU_S_PER_FRAME / 16}
    for phase, n in steps.items():
        concurrent = min(plan.jobs, per_phase_jobs["warm" if phase == "warm" else "base"])
        out[phase] = max(n * flops / H100_SUSTAINED_FLOPS, n * STEP_LATENCY_S / concurrent)
    out["overhead"] = len(jobs_of(plan, Path("x"), "cuda")) * JOB_OVERHEAD_S / plan.jobs
    out["total"] = sum(out.values())
    return out


def _print_estimate(plan: Plan, flops: float, label: str) -> None:
    e = estimate(plan, flops)
    steps = plan.steps()
    print(f"estimate ({label}): {flops / 1e9:.1f} GFLOP per training step at batch {plan.batch} (FlopCounterMode); "
          f"{sum(steps.values())} steps in all ({', '.join(f'{k} {v}' for k, v in steps.items())}); at "
          f"{H100_SUSTAINED_FLOPS / 1e12:.0f} TFLOP/s sustained and a {1000 * STEP_LATENCY_S:.0f} ms per-process step "
          f"floor with {plan.jobs} processes: " + ", ".join(f"{k} {v:.0f} s" for k, v in e.items()))  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda", help="cuda (the study) or cpu (only with --dry)")
    parser.add_argument("--dry", action="store_true", help="tiny sizes: the same code path in seconds per run")
    parser.add_argument("--plan", choices=list(PLANS), default=None,
                        help="gpu (default), cpu (the ~2-hour study on 2 cores, with --device cpu) or dry")  # fmt: skip
    parser.add_argument("--out", type=Path, default=Path("runs/gpu_study"))
    parser.add_argument("--jobs", type=int, default=0, help="concurrent ablate processes (default: the plan's)")
    parser.add_argument("--estimate", action="store_true", help="only measure FLOPs per step and print the estimate")
    parser.add_argument("--seeds", help="comma list of seeds instead of the plan's (e.g. more seeds for a study)")
    parser.add_argument("--report", action="store_true",
                        help="train nothing: the table and figure of the results already in --out")  # fmt: skip
    args = parser.parse_args(argv)
    plan = PLANS[args.plan or ("dry" if args.dry else "gpu")]
    args.dry = args.dry or plan is DRY_PLAN
    if args.jobs:
        plan = Plan(**{**plan.__dict__, "jobs": args.jobs})
    if args.seeds:
        plan = Plan(**{**plan.__dict__, "seeds": tuple(int(k) for k in args.seeds.split(","))})
    if args.report:
        warm_points, scratch_points = collect(plan, args.out)
        print(study_table(warm_points, scratch_points))
        figure = study_figure(warm_points, args.out, f"dipe gpu_study: {args.out}")
        if figure is not None:
            print(f"\nfigure: {figure}")
        return 0
    if args.estimate:
        _print_estimate(plan, step_flops(plan), "GPU plan" if not args.dry else "dry plan")
        return 0
    import torch

    if args.device == "cpu" and plan is GPU_PLAN:
        print("the GPU plan on a CPU would take days; use --dry (dry mode) or --plan cpu", file=sys.stderr)
        return 2
    if args.device == "cuda" and not torch.cuda.is_available():
        print("no CUDA device here; run with --device cpu --dry for the dry mode", file=sys.stderr)
        return 2
    if args.device == "cuda":
        capability = ".".join(map(str, torch.cuda.get_device_capability(0)))
        name = f"{torch.cuda.get_device_name(0)}, compute capability {capability}"
    elif args.dry:
        name = f"CPU dry run ({os.cpu_count()} cores), tiny sizes: the numbers mean nothing"
    else:
        from dipe.system import describe_machine

        name = describe_machine()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    _print_estimate(plan, step_flops(plan), "before the run")
    cores = os.cpu_count() or 1
    rendered = render(plan, out, workers=max(1, min(cores, 16)))
    print(f"rendered {len(densities(plan))} benchmarks in {rendered:.0f} s", flush=True)
    jobs = jobs_of(plan, out, args.device)
    run_jobs(jobs, plan.jobs, out / "logs", threads=max(1, cores // plan.jobs))
    warm_points, scratch_points = collect(plan, out)
    figure = study_figure(warm_points, out, f"dipe gpu_study: {name}")
    wall = time.perf_counter() - start
    phases = {
        p: max((j.wall_s for j in jobs if j.name.startswith(p)), default=0.0) for p in ("base", "warm", "scratch")
    }
    kind = "GPU" if args.device == "cuda" else "CPU"
    print(f"\ndipe {kind} study: {name}; torch {torch.__version__}; {wall:.0f} s in all (render {rendered:.0f} s; "
          f"longest job per phase: " + ", ".join(f"{k} {v:.0f} s" for k, v in phases.items()) + ")\n")  # fmt: skip
    print(f"plan: traffic {', '.join(map(_t, plan.traffic))}; seeds {', '.join(map(str, plan.seeds))}; batch "
          f"{plan.batch}; a warm start per density and seed, {plan.base_steps} steps, then {plan.warm_steps} steps "
          f"per arm; from scratch {plan.scratch_steps} steps at traffic {_t(plan.scratch_traffic)} (outlier+warmup: "
          f"off for the first {plan.outlier_warmup_steps})\n")  # fmt: skip
    print(study_table(warm_points, scratch_points))
    print(f"\nfigure: {figure if figure is not None else 'none (no warm-started results)'}")
    failed = [j.name for j in jobs if j.status != "done"]
    if failed:
        print(f"FAILED or skipped jobs (logs in {out / 'logs'}): {', '.join(failed)}")
        return 1
    return 0 if not math.isnan(wall) else 1


if __name__ == "__main__":
    sys.exit(main())
