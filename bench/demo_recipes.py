"""Candidate recipes for ``dipe demo``: test AbsRel after every epoch, against steps and seconds.

Each candidate is the demo's recipe with one thing changed (a dotted override). Every (candidate, seed)
run is ``dipe demo`` on the same benchmark, keeping one checkpoint per epoch, and each checkpoint is
scored on the full test split with ``dipe evaluate depth``; the per-epoch checkpoints are deleted after.
The table gives test AbsRel at every kept step, the final one, and the run's own seconds per step (which
depend on what else the machine ran: the CPU is printed; idle step times come from bench/train_step.py).

    python bench/demo_recipes.py --data DIR --out runs/recipe [--candidates pairs_b8,all_b8,pairs_b4] [--seeds 0,1]
    python bench/demo_recipes.py --data DIR --out runs/recipe --report     # the table from what is on disk
    python bench/demo_recipes.py --data DIR --out runs/recipe --report --motion-class oncoming   # on those cars
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import subprocess
import sys
from pathlib import Path

# Each names the warm-up explicitly: configs/demo.yaml gained ``optim.warmup_steps: 100`` on 2026-12-18, after
# the first three candidates were run without one, so a folder keeps its meaning whatever the yaml says now.
# Each candidate names what demo.yaml has changed since it was first run, so that its folders keep their
# meaning: the warm-up (demo.yaml since session 7) and the pose network's input (pooled since session 9).
# And the steps (500, demo.yaml's), so that a change of the recipe's length cannot change them either.
_STEPS_500 = ["--steps", "500"]
_PAPER_POSE = ["--model.pose_downsample", "1"]
_RECIPE_WARMUP = ["--optim.warmup_steps", "100"]
_NO_WARMUP = [*_STEPS_500, *_PAPER_POSE, "--optim.warmup_steps", "0"]
_WARMUP = [*_STEPS_500, *_PAPER_POSE, *_RECIPE_WARMUP]
_POOLED = [*_RECIPE_WARMUP, "--model.pose_downsample", "2"]  # the recipe since session 9, less its step count
CANDIDATES: dict[str, list[str]] = {
    "pairs_b8": _NO_WARMUP,  # the recipe before the warm-up: batch 8, pose from pairs, 500 steps
    "all_b8": [*_NO_WARMUP, "--model.pose_mode", "all"],  # one pose pass for both sources (the paper's all-input)
    # half the batch, the same samples
    "pairs_b4": [*_PAPER_POSE, "--optim.warmup_steps", "0", "--data.batch_size", "4", "--steps", "1000"],
    # the paper's step schedule (lr/5 after 15 of 20 epochs, /25 after 18) scaled to the demo's 5.1 epochs
    "pairs_b8_decay": [*_NO_WARMUP, "--optim.milestones", "[3,4]"],
    # a linear lr warm-up over the first 100 steps: the demo's recipe since 2026-12-18
    "pairs_b8_w100": _WARMUP,
    # the recipe with the warm-up and the scaled step decay: lr 5e-4 to step 293, 1e-4 to 391, 2e-5 to 500
    "pairs_b8_w100_decay": [*_WARMUP, "--optim.milestones", "[3,4]"],
    # twice the lr, which the warm-up may now allow: does the recipe learn in fewer steps?
    "pairs_b8_w100_lr1e3": [*_WARMUP, "--optim.lr", "1e-3"],
    # the recipe in the other memory format: other kernels, so other float rounding, as on another CPU kind;
    # how far does the same seed land from itself when only the rounding changes?
    "pairs_b8_w100_nchw": [*_WARMUP, "--trainer.channels_last", "false"],
    # the recipe with the pose network on frames average-pooled 2x2 (80x32): its encoder was half of the step's
    # convolutions, and the step 1.39x faster (0.706 -> 0.507 s, BENCHMARKS.md)
    "pairs_b8_w100_pose2": [*_STEPS_500, *_POOLED],
    # pooled 4x4 (40x16): a quarter of pose2's pose convolutions again; the pose encoder's last stage is 2x1 there
    "pairs_b8_w100_pose4": [*_STEPS_500, *_RECIPE_WARMUP, "--model.pose_downsample", "4"],
    # the recipe at batch 4 (its step 0.64x of batch 8's, 0.332 against 0.519 s, bench/ab_step.py), 800 steps:
    # epoch checkpoints at 196, 392, 588 and 784 steps, so that 588 steps (0.75x the recipe's compute) and
    # 784 (1.0x) can each be set against the recipe's 500 steps of batch 8
    "pairs_b4_w100_pose2": [*_POOLED, "--data.batch_size", "4", "--steps", "800"],
    # the recipe stopped after four epochs (pairs_b8_w100_pose2's step-392 checkpoints, the same weights): what
    # 22% fewer steps cost (session 12: +0.012 on all pixels, +0.10 on oncoming cars; not adopted)
    "pairs_b8_w100_pose2_392": [*_POOLED, "--steps", "392"],
    # the recipe, and the recipe stopped after four epochs, each with a linear lr cool-down over its last fifth
    # (steps 400-499, 314-391): a run that stops at full lr ends wherever its last updates threw it (session 13)
    "pairs_b8_w100_pose2_cd20": [*_STEPS_500, *_POOLED, "--optim.cooldown_fraction", "0.2"],
    "pairs_b8_w100_pose2_392_cd20": [*_POOLED, "--steps", "392", "--optim.cooldown_fraction", "0.2"],
    # 392 steps with the cool-down over their second half (steps 196-391): does a longer decay buy back more?
    "pairs_b8_w100_pose2_392_cd50": [*_POOLED, "--steps", "392", "--optim.cooldown_fraction", "0.5"],
}
_CKPT = re.compile(r"step=(\d+)\.ckpt$")
_SPEED = re.compile(r"measured [\d.]+ steps/s \(([\d.]+) s/step\)")


def to_score(ckpts: list[Path]) -> list[Path]:
    """The checkpoints to score once each: ``last.ckpt`` is a link to the final epoch's file when the run ended
    on an epoch's last step, and is then scored under that file's name (its step) rather than twice."""
    return [c for c in ckpts if not c.is_symlink()]


def to_delete(ckpts: list[Path]) -> list[Path]:
    """Every scored checkpoint but the final one (``last.ckpt``, or the file it links to), after scoring."""
    last = next((c for c in ckpts if c.name == "last.ckpt"), None)
    keep = last.resolve() if last is not None else None
    return [c for c in to_score(ckpts) if c.name != "last.ckpt" and c.resolve() != keep]


def run(name: str, seed: int, data: Path, out: Path) -> Path:
    """Train one candidate at one seed (reused when done) and score each epoch's checkpoint."""
    folder = out / f"{name}_s{seed}"
    if (folder / "curve.done").is_file():
        return folder
    if not (folder / "train" / "dipe_stage_done.json").is_file():  # trained already: only score what is left
        argv = [sys.executable, "-m", "dipe", "demo", "--data", str(data), "--out", str(folder), "--seed", str(seed),
                "--no-progress", "--trainer.keep_checkpoints", "last,every=1", *CANDIDATES[name]]  # fmt: skip
        with open(out / f"{name}_s{seed}.log", "w") as log:
            subprocess.run(argv, stdout=log, stderr=subprocess.STDOUT, check=True)
    ckpts = sorted((folder / "train" / "checkpoints").glob("*.ckpt"))
    for ckpt in to_score(ckpts):
        if not (folder / "curve" / ckpt.stem / "metrics.json").is_file():
            argv = [sys.executable, "-m", "dipe", "evaluate", "depth", "--checkpoint", str(ckpt), "--dataset", "synth",
                    "--data", str(data), "--split", "test", "--out", str(folder / "curve" / ckpt.stem)]  # fmt: skip
            subprocess.run(argv, check=True, capture_output=True)
    for ckpt in to_delete(ckpts):
        ckpt.unlink()
    (folder / "curve.done").write_text("")
    return folder


def curve(folder: Path, motion_class: str | None = None) -> dict[int, float]:
    """step -> test AbsRel of one run, on all pixels or on one ``motion_class`` of ``dipe evaluate``'s
    (``static``, ``same_direction``, ``oncoming``); ``last`` is the run's final step."""
    points: dict[int, float] = {}
    done = folder / "train" / "dipe_stage_done.json"  # absent: the run was stopped; its last is an epoch's
    last_step = json.loads(done.read_text())["global_step"] if done.is_file() else -1
    for metrics in sorted((folder / "curve").glob("*/metrics.json")):
        m = _CKPT.search(metrics.parent.name + ".ckpt")
        step = int(m.group(1)) if m else last_step
        if step >= 0:
            scores = json.loads(metrics.read_text())
            points[step] = float((scores[motion_class] if motion_class else scores)["abs_rel"])
    return dict(sorted(points.items()))


def seconds_per_step(log: Path) -> float | None:
    m = _SPEED.search(log.read_text()) if log.is_file() else None
    return float(m.group(1)) if m else None


def table(out: Path, names: list[str], seeds: list[int], motion_class: str | None = None) -> str:
    pixels = f" ({motion_class} pixels)" if motion_class else ""
    rows = [f"| candidate | seed | test AbsRel{pixels} at step (samples) | final | s/step in its run |",
            "|---|---|---|---|---|"]
    finals: dict[str, list[float]] = {}
    for name in names:
        for seed in seeds:
            folder = out / f"{name}_s{seed}"
            if not (folder / "curve.done").is_file():
                continue
            c = curve(folder, motion_class)
            args = CANDIDATES[name]
            batch = int(args[args.index("--data.batch_size") + 1]) if "--data.batch_size" in args else 8
            cells = ", ".join(f"{s} ({s * batch}): {a:.3f}" for s, a in c.items())
            spd = seconds_per_step(out / f"{name}_s{seed}.log")
            if not (folder / "train" / "dipe_stage_done.json").is_file():  # stopped: no final, not averaged
                rows.append(f"| {name} | {seed} | {cells} | stopped at step {max(c)} | {spd or '-'} |")
                continue
            final = c[max(c)]
            finals.setdefault(name, []).append(final)
            rows.append(f"| {name} | {seed} | {cells} | {final:.3f} | {spd if spd is not None else '-'} |")
    lines = ["\n".join(rows), ""]
    for name, values in finals.items():
        spread = f" ± {statistics.stdev(values):.3f}" if len(values) > 1 else ""
        lines.append(
            f"- {name}: final test AbsRel{pixels} {statistics.mean(values):.3f}{spread} over {len(values)} seed(s)"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="the demo benchmark (dipe synth --preset demo)")
    p.add_argument("--out", type=Path, default=Path("runs/recipe"))
    p.add_argument("--candidates", default=",".join(CANDIDATES))
    p.add_argument("--seeds", default="0,1")
    p.add_argument("--report", action="store_true", help="only print the table of the finished runs")
    p.add_argument("--motion-class", choices=["static", "same_direction", "oncoming"], default=None,
                   help="the table's AbsRel on these pixels only (default: all)")
    args = p.parse_args(argv)
    names = args.candidates.split(",")
    unknown = sorted(set(names) - set(CANDIDATES))
    if unknown:
        p.error(f"unknown candidates {unknown}; known: {', '.join(CANDIDATES)}")
    seeds = [int(s) for s in args.seeds.split(",")]
    from dipe.system import describe_machine

    args.out.mkdir(parents=True, exist_ok=True)
    if not args.report:
        for seed in seeds:
            for name in names:
                run(name, seed, args.data, args.out)
    print(f"Machine: {describe_machine()}\n")
    print(table(args.out, names, seeds, args.motion_class))
    return 0


if __name__ == "__main__":
    sys.exit(main())
