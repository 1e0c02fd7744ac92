"""The demo's report: its tables, its pictures and its prose (the text lives here, not in the pipeline).

Why this file is long: the report's prose and tables are one document; splitting it would scatter one
page's wording over modules.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from dipe.apps.pipeline.diagnostics_tables import mask_class_table, mask_depth_table
from dipe.atomic import make_folder
from dipe.evaluation.metrics import DEPTH_METRICS
from dipe.training.progress import full_run_estimate

__all__ = [
    "CLASS_LABELS",
    "METRIC_LABELS",
    "build_report",
    "depth_table",
    "diagnostics_section",
    "no_step_report",
    "pose_table",
    "demo_headline",
    "stop_headline",
    "write_figures",
]

METRIC_LABELS = {
    "abs_rel": "AbsRel",
    "sq_rel": "SqRel",
    "rmse": "RMSE",
    "rmse_log": "RMSE log",
    "a1": "δ<1.25",
    "a2": "δ<1.25²",
    "a3": "δ<1.25³",
}
CLASS_LABELS = {"static": "static scene", "same_direction": "cars, same direction", "oncoming": "oncoming cars"}


def stop_headline(training: Any, minutes: float | None, steps: int) -> str | None:
    """The report's first sentence and the console's last line when the time cap cut the run short
    (``training``: a :class:`~dipe.apps.pipeline.train.TrainingOutcome`; ``steps``: the recipe's steps);
    None for a run that trained its steps."""
    if not training.stopped_by_time_cap:
        return None
    cap = f"--minutes {minutes:g}" if minutes is not None else "trainer.max_time"
    planned = training.steps_planned or steps
    if training.global_step == 0:
        return (
            f"No training step finished within the time cap ({cap}): nothing was trained or evaluated, and this "
            f"machine's speed was not measured. To train its {planned} steps, run without --minutes or with a "
            "longer cap."
        )
    full = full_run_estimate(planned, training.seconds_per_step, training.first_step_s)
    return (
        f"Stopped by the time cap at step {training.global_step} of {planned} ({cap}): the result is "
        f"under-trained; {full}. Run without --minutes to train all {planned} steps."
    )


def demo_headline(training: Any, minutes: float | None, steps: int) -> str | None:
    """The report's first sentence(s) and the console's last line: :func:`stop_headline`, then the warning
    of a depth network that collapsed to one constant depth (its numbers mean nothing); None for neither."""
    from dipe.training.module import collapse_message  # Lightning: imported when a report is made

    parts = [stop_headline(training, minutes, steps)]
    if training.global_step > 0:
        parts.append(collapse_message(training.disp_spread, training.global_step))
    return " ".join(p for p in parts if p) or None


def depth_table(evaluation: Any, label: str = "DiPE (this run)") -> Any:
    """Rows: the network overall and per motion class, the row-prior reference overall and per class."""
    from dipe.report import Table

    keys = list(DEPTH_METRICS)
    header = ["predictor", "pixels", *[METRIC_LABELS.get(k, k) for k in keys]]
    rows: list[list[object]] = [[f"{label}: all", "all", *[evaluation.depth.metrics[k] for k in keys]]]
    for name, c in evaluation.depth.classes.items():
        rows.append([f"{label}: {CLASS_LABELS.get(name, name)}", f"{c.pixels:,}", *[c.metrics[k] for k in keys]])
    rows.append(["row-prior reference: all", "all", *[evaluation.reference["all"][k] for k in keys]])
    for name, c in evaluation.depth.classes.items():
        ref = evaluation.reference.get(name, {})
        rows.append(
            [
                f"row-prior reference: {CLASS_LABELS.get(name, name)}",
                f"{c.pixels:,}",
                *[ref.get(k, float("nan")) for k in keys],
            ]
        )
    return Table(header, rows, emphasis=(0,))


def diagnostics_section(oracle: Any, trained: Any, targets: int, step: int) -> Any:
    """The demo's section "What the masks remove, per motion class": how to read it, the oracle table and the
    trained tables (overall and split by whether the depth is right)."""
    from dipe.report import Section

    tol = f"{trained.correct_within:.0%}"
    return Section(
        "What the masks remove, per motion class",
        [
            f"Each mask of the training objective at scale 0 on {targets} evenly spaced test targets (both "
            "neighbours as sources). Cells: % of (pixel, source) pairs the mask removes / % of pixels it removes "
            "from every source; with two sources the minimum-reprojection mask drops about half the pairs by "
            "construction. **Oracle**: the benchmark's true depth and camera motion go into the objective, so a "
            "perfect model's photometric error is left only where the static-scene assumption breaks (movers, "
            "occlusions, the strip that leaves the view) or the image formation does (colour quantisation, "
            "resampling, depth edges): what the masks remove even for a perfect model. It runs at the data's "
            "native resolution (it needs ground truth at the frames' size). **Trained**: the same with this run's "
            f"networks (step {step}) at their training resolution; the difference to the oracle is, roughly, what "
            "the masks remove because the networks have not learnt the scene yet. The second trained table "
            f"splits each class by whether the network's median-scaled depth is within {tol} of the truth: a "
            "static pixel with wrong depth that a mask removes is an error taken out of the loss that it could "
            "have learnt from; a removed mover is what the outlier mask is meant to take out. With one short run "
            "and a few dozen frames these describe this run; they are not measured effects of the masks on "
            "accuracy.",
            mask_class_table(oracle, caption="Oracle (true depth and camera motion)."),
            mask_class_table(trained, caption=f"Trained (this run's networks, step {step})."),
            mask_depth_table(
                trained, caption=f"Trained: % of pairs removed, by whether the depth is within {tol} of the truth."
            ),
        ],
    )


def _ate(value: Any) -> str:
    if value is None:
        return "n/a"
    mean, std = value
    return "n/a" if mean != mean else f"{mean:.4f} ± {std:.4f}"


def pose_table(evaluation: Any) -> Any:
    """One row per test sequence: the network's snippet ATE beside the three references a user would pick
    instead (no motion, driving straight at the mean speed, classical two-view geometry), then the
    trajectory figures."""
    from dipe.evaluation.two_view_reference import POSE_REFERENCES
    from dipe.report import Table

    rows = []
    notes = []
    for p in evaluation.pose:
        refs = p.get("references") or {}
        rows.append(
            [
                p["sequence"],
                f"{p['ate_mean']:.4f} ± {p['ate_std']:.4f}",
                *[_ate(refs.get(name)) for name in POSE_REFERENCES],
                p["snippets"],
                p["trajectory_ate"],
                p["trajectory_length"],
            ]
        )
        tv = p.get("two_view")
        if tv and tv["snippets"] < tv["total"]:
            notes.append(f"{p['sequence']}: two-view geometry scored {tv['snippets']} of {tv['total']} snippets")
    caption = (
        "Snippet ATE (m, 5 frames, one scale fitted per snippet), mean ± sd over the sequence's snippets. "
        "The references see no more than the network: zero motion and constant velocity look at no image, "
        "two-view geometry (OpenCV: KLT tracks, five-point MAGSAC++) at the same frames."
    )
    if notes:
        caption += " " + "; ".join(notes) + " (undecided pairs skipped)."
    return Table(
        [
            "test sequence",
            "DiPE",
            *POSE_REFERENCES,
            "snippets",
            "trajectory ATE, Sim(3)-aligned (m)",
            "length (m)",
        ],
        rows,
        digits=3,
        caption=caption,
    )


def _steps_note(training: Any, config: Any) -> str:
    planned = training.steps_planned or config.trainer.max_steps
    capped = ", stopped by the time cap" if training.stopped_by_time_cap else ""
    return f"{training.global_step} of {planned} steps{capped}"


def lr_note(config: Any) -> str:
    """The optimiser's lr and its per-step ramps, as the report's "how this run was made" states them."""
    from dipe.training.module import cooldown_steps

    o, ramps = config.optim, []
    if o.warmup_steps:
        ramps.append(f"a linear warm-up over the first {o.warmup_steps} steps")
    n = cooldown_steps(config.trainer.max_steps, o.cooldown_fraction)
    if n:
        ramps.append(f"a linear cool-down over the last {n} (optim.cooldown_fraction {o.cooldown_fraction:g})")
    return f"Optimiser Adam, lr {o.lr:g}" + (f" with {' and '.join(ramps)}" if ramps else "")


def no_step_report(result_bits: dict[str, Any], training: Any, config: Any, headline: str | None) -> Any:
    """The report of a run the time cap stopped before its first step: the headline and how it was made,
    nothing evaluated."""
    from dipe.report import Report, Section, Table

    timings = result_bits["timings"]
    return Report(
        "dipe demo: depth and ego-motion learnt from video",
        f"**{headline or 'No training step finished.'}**",
        [
            Section(
                "How this run was made",
                [
                    Table(["stage", "wall time (s)"], [[k.replace("_s", ""), v] for k, v in timings.items()], digits=1),
                    f"Machine: {result_bits['machine']}. Training set-up: {config.name} "
                    f"({config.data.width}x{config.data.height}, batch {config.data.batch_size}, "
                    f"{_steps_note(training, config)}); files in `train/`.",
                    f"Reproduce: `{result_bits['command']}`",
                ],
            )
        ],
        footer=f"Written by dipe {result_bits['version']} on {result_bits['date']}.",
    )


def write_figures(out: Path, train_dir: Path, evaluation: Any) -> dict[str, str]:
    """Write the report's pictures into ``out/figures``; returns name -> path relative to ``out``."""
    from dipe.report import figures

    fig_dir = out / "figures"
    make_folder(fig_dir)
    made: dict[str, str] = {}
    if evaluation.grid:
        figures.picture_grid(evaluation.grid, fig_dir / "masks_oncoming.png")
        made["grid"] = "figures/masks_oncoming.png"
    hist = train_dir / "figures" / "error_histograms.json"
    if hist.is_file():
        figures.error_histograms(hist, fig_dir / "error_histograms.png")
        made["histograms"] = "figures/error_histograms.png"
    elif (train_dir / "figures" / "error_histograms.png").is_file():
        shutil.copyfile(train_dir / "figures" / "error_histograms.png", fig_dir / "error_histograms.png")
        made["histograms"] = "figures/error_histograms.png"
    metrics = train_dir / "metrics.jsonl"
    if metrics.is_file():
        try:
            figures.training_curves(metrics, fig_dir / "training_curves.png")
            made["curves"] = "figures/training_curves.png"
        except ValueError:
            pass
    for p in evaluation.pose:
        src = evaluation.eval_dir / "pose" / p["sequence"] / "trajectory.png"
        if src.is_file():
            name = f"figures/trajectory_{p['sequence']}.png"
            shutil.copyfile(src, out / name)
            made[f"trajectory_{p['sequence']}"] = name
    return made


def build_report(
    result_bits: dict[str, Any],
    evaluation: Any,
    training: Any,
    figs: dict[str, str],
    config: Any,
    diagnostics: Any = None,
    headline: str | None = None,
) -> Any:
    """The demo's report: verdict, depth table, mask pictures, error histograms, curves, ego-motion and
    how the run was made (``result_bits``: timings, machine, command, version, date; ``diagnostics``: an
    optional section from :func:`diagnostics_section`; ``headline``: :func:`stop_headline`, which then
    opens the report)."""
    from dipe.report import Figure, Report, Section

    ref = evaluation.reference["all"]["abs_rel"]
    got = evaluation.depth.metrics["abs_rel"]
    better = (ref - got) / ref if ref > 0 else float("nan")
    verdict = (
        f"**AbsRel {got:.3f} against {ref:.3f} for the row-prior reference: "
        f"{abs(better):.0%} {'lower' if better > 0 else 'higher'}.**"
    )
    t = result_bits["timings"]
    if training.pretrained == "scratch":
        pretrained = "from scratch (no ImageNet weights on this machine)"
    elif training.pretrained.startswith("init_from:"):
        pretrained = f"initialised from the checkpoint {training.pretrained.split(':', 1)[1]}"
    else:
        pretrained = f"initialised from ImageNet weights ({training.pretrained})"
    steps = f"{training.global_step} step{'' if training.global_step == 1 else 's'}"
    lead = (
        f"DiPE trained for {t['train_s'] / 60:.1f} min ({steps}, batch "
        f"{config.data.batch_size}, {config.data.width}x{config.data.height}) on "
        f"{result_bits['machine']}, from video alone, and evaluated on held-out test sequences. " + verdict
    )
    if headline:
        lead = f"**{headline}** {lead}"
    sections = []
    blocks: list[Any] = [
        "Depth is scored per image after median scaling (monocular depth has no scale), Garg crop, "
        f"ground truth 0.001..{config.data.eval_max_depth:g} m; the per-class rows weight each image by its "
        "pixels of that class and take the scale from the static background. The **row-prior reference** "
        "predicts every image as the mean training depth of each image row: a network that does not beat it "
        "has learnt nothing about the scene.",
        depth_table(evaluation),
    ]
    sections.append(Section("Depth on the test sequences", blocks))
    if "grid" in figs:
        sections.append(
            Section(
                "What the masks do around oncoming cars",
                [
                    Figure(
                        figs["grid"],
                        "Test frames with the most oncoming-car pixels (outlined in green). Inverse depth "
                        "on one colour scale per row (bright = near). The outlier mask M_ol (for the previous frame) "
                        "and "
                        "the final mask (kept for at least one source view; white = enters the loss) are those of the "
                        "training objective evaluated with the trained networks.",
                    ),
                ],
            )
        )
    if "histograms" in figs:
        sections.append(
            Section(
                "Photometric errors during training (the paper's Fig. 3)",
                [
                    Figure(
                        figs["histograms"],
                        "Distribution of the per-pixel photometric error of fixed validation frames "
                        "at several points of training: left all pixels, right the pixels the final mask keeps. "
                        "Training "
                        "moves mass towards small errors; the outlier mask cuts the long tail of the right panel.",
                    ),
                ],
            )
        )
    if "curves" in figs:
        sections.append(
            Section(
                "Training curves",
                [
                    Figure(
                        figs["curves"],
                        "Training loss, validation AbsRel after each epoch and the fraction of pixels each mask keeps.",
                    ),
                ],
            )
        )
    if diagnostics is not None:
        sections.append(diagnostics)
    pose_blocks: list[Any] = [
        "ATE on 5-frame snippets as in the paper (SfMLearner protocol, one least-squares scale per snippet); the "
        "whole trajectory is chained from the predicted frame-to-frame motions and aligned with one Sim(3).",
        pose_table(evaluation),
    ]
    pose_blocks += [
        Figure(
            v,
            f"Top view of test sequence {k.split('_', 1)[1]}: ground truth and the chained "
            "prediction after Sim(3) alignment.",
        )
        for k, v in figs.items()
        if k.startswith("trajectory_")
    ]
    sections.append(Section("Ego-motion on the test sequences", pose_blocks))
    timings = result_bits["timings"]
    from dipe.report import Table

    sections.append(
        Section(
            "How this run was made",
            [
                Table(["stage", "wall time (s)"], [[k.replace("_s", ""), v] for k, v in timings.items()], digits=1),
                f"Networks: depth and pose ResNet-{config.model.num_layers}, {pretrained}"
                + (
                    f"; the pose network sees the frames average-pooled {config.model.pose_downsample}x"
                    f"{config.model.pose_downsample} (model.pose_downsample; the paper: full resolution)"
                    if config.model.pose_downsample > 1
                    else ""
                )
                + ". Objective: DiPE "
                f"(outlier mask l={config.objective.outlier_lower:g}, u={config.objective.outlier_upper:g}; weighted "
                f"multi-scale f={config.objective.scale_factor:g})"
                + (
                    f", the auto-mask switched on after {config.trainer.auto_mask_warmup_steps} steps (from scratch it "
                    "would trap the pose network in a wrong motion; docs/results.md)"
                    if config.trainer.auto_mask_warmup_steps and config.objective.auto_mask
                    else ""
                )
                + f". {lr_note(config)}. Precision "
                f"{config.trainer.precision}. Training {training.status} ({_steps_note(training, config)}); "
                "files in `train/`, evaluation outputs in "
                "`eval/`, "
                "all numbers in `metrics.json`.",
                f"Reproduce: `{result_bits['command']}`",
            ],
        )
    )
    return Report(
        "dipe demo: depth and ego-motion learnt from video",
        lead,
        sections,
        footer=f"Written by dipe {result_bits['version']} on {result_bits['date']}.",
    )
