"""``dipe ablate``: the paper's Table II as a command, fair by construction.

Every (variant, seed) run trains on the same data for exactly ``steps`` optimiser steps (``minutes`` is
only an upper bound; a run it stops early is flagged and left out of the reading), from the seed's
initialisation and data order (or from the weights of an ``init`` checkpoint: one for every seed, or each
seed its own, :mod:`dipe.apps.pipeline.warm_starts`), and is evaluated the same way; only the objective's
switches, read from the packaged ``configs/ablation_*.yaml``, differ.

Output folder: ``<variant>/seed<k>/{train,eval,settings.json,result.json}`` (crossed warm starts:
``<variant>/init<j>/seed<k>/``), ``ablation.json``,
``ablation.md``, ``ablation.html``, ``ablation_table.md`` and ``figures/``. A rerun reuses every run
whose settings fingerprint is unchanged, resumes an interrupted training, and redoes (never mixes in)
a run made with other settings.

Why this file is long: the ablation's one run loop and its dose-response span over densities share the
options, the checks made before any training and the outputs; the tables, the statistics, the runs' configs
and the warm starts already live in their own modules under :mod:`dipe.apps.pipeline`.
"""

from __future__ import annotations

import dataclasses
import gc
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from dipe.apps.pipeline.ablation_report import (
    ablation_report,
    abs_rel_bars,
    capped_headline,
    diagnostics_summary,
    main_table,
    reading,
)
from dipe.apps.pipeline.checks import (
    check_budget,
    check_data_folder,
    check_max_images,
    check_steps,
    check_writable_folder,
    parse_seeds,
)
from dipe.apps.pipeline.diagnostics import (
    CORRECT_WITHIN,
    MAX_TARGETS,
    diagnostics_over_training,
    missing_labels,
    oracle_diagnostics,
    training_points,
)
from dipe.apps.pipeline.evaluate import evaluate_run
from dipe.apps.pipeline.memory import PeakMemory
from dipe.apps.pipeline.presets import (
    ABLATE_MINUTES,
    ABLATE_OUT,
    ABLATE_STEPS,
    DEFAULT_VARIANTS,
    TRAINING_PRESETS,
    load_variants,
    parse_variants,
)
from dipe.apps.pipeline.results import SEED_KEY, VariantResult, check_same_settings, study_settings, variant_result
from dipe.apps.pipeline.runs import data_root_of, reuse_or_reset, run_fingerprint, run_settings
from dipe.apps.pipeline.train import train_stage
from dipe.apps.pipeline.warm_start_report import warm_start_spread
from dipe.apps.pipeline.warm_starts import check_warm_starts, plan_warm_starts
from dipe.atomic import atomic_write_text
from dipe.evaluation.report import write_json
from dipe.system import describe_machine
from dipe.training.device import resolve_device

__all__ = [
    "DEFAULT_MINUTES",
    "DEFAULT_OUT",
    "DEFAULT_STEPS",
    "AblationOptions",
    "AblationResult",
    "DoseResponseResult",
    "parse_traffic",
    "run_ablation",
    "run_dose_response",
]

DEFAULT_STEPS = ABLATE_STEPS
DEFAULT_MINUTES = ABLATE_MINUTES
DEFAULT_OUT = ABLATE_OUT
Printer = Callable[[str], None]


@dataclass
class AblationOptions:
    """What ``dipe ablate`` was asked for (``minutes`` bounds each run; ``max_steps`` > 0 is the older
    spelling of ``steps``; ``init``: the checkpoint every run starts from, with ``{seed}`` each seed's own, with
    ``{init_seed}`` each of ``init_seeds`` crossed with every seed; ``{traffic}``: the density's)."""

    out: Path = Path(DEFAULT_OUT)
    config: Path | None = None
    variants: list[str] = field(default_factory=lambda: list(DEFAULT_VARIANTS))
    steps: int = DEFAULT_STEPS
    minutes: float = DEFAULT_MINUTES
    seeds: list[int] = field(default_factory=lambda: [0])
    init: Path | None = None
    init_seeds: list[int] | None = None  # the crossed design: these warm starts x ``seeds``
    data: Path | None = None
    device: str = "auto"
    preset: str = "demo"  # the training set-up (configs/demo*.yaml) and the benchmark to generate
    synth: Any = None
    max_steps: int = -1
    eval_max_images: int = 0
    overrides: dict[str, Any] = field(default_factory=dict)
    progress: bool = True
    traffic: list[float] | None = None  # several densities: one ablation each, and the dose-response report
    # Delete each run's checkpoints once its result (metrics and mask diagnostics) is stored: a study of
    # many runs keeps ~230 MB per run otherwise. The result stays and a rerun reuses it.
    drop_checkpoints: bool = False

    def __post_init__(self) -> None:
        self.out = Path(self.out)
        self.config = None if self.config is None else Path(self.config)
        self.init = None if self.init is None else Path(self.init)
        self.data = None if self.data is None else Path(self.data)
        if self.max_steps > 0:
            self.steps = self.max_steps


DROPPED_MARKER = "checkpoints_dropped.txt"  # in a run's train/ folder: its checkpoints were deleted on purpose


@dataclass
class AblationResult:
    out: Path
    results: list[VariantResult]
    markdown: Path
    html: Path
    json: Path
    table_markdown: str
    headline: str | None = None  # runs the time cap stopped before their steps (None: none)


def run_ablation(options: AblationOptions, printer: Printer = print, command: str = "dipe ablate") -> AblationResult:
    """Train and evaluate every (variant, seed) run (reusing finished ones), then write the table and
    the reading. Every setting, the configs and the ``init`` checkpoint are checked before any training."""
    from dipe.report import write_report
    from dipe.report.document import table_markdown

    check_budget(options.minutes)
    check_steps(options.steps)
    check_max_images(options.eval_max_images)
    seeds = parse_seeds(options.seeds)
    check_data_folder(options.data)
    device = resolve_device(options.device)
    names = parse_variants(options.variants)
    if options.config is not None and not options.config.is_file():
        raise FileNotFoundError(f"--config file not found: {options.config}")
    traffic = None if options.synth is None else float(options.synth.traffic)
    warm = plan_warm_starts(options.init, seeds, options.init_seeds, traffic)
    check_warm_starts(warm)  # every seed's checkpoint: missing, foreign or trained differently is one error now
    if options.overrides and (options.config is not None or options.preset in TRAINING_PRESETS):
        from dipe.config import load_config

        # a bad key or value is one error now, before the benchmark is generated
        load_config(options.config or TRAINING_PRESETS[options.preset], options.overrides)
    out = check_writable_folder(options.out)
    for name in ("ablation.md", "ablation.html", "ablation.json", "ablation_table.md"):
        (out / name).unlink(missing_ok=True)
    data_root = data_root_of(options, printer)
    _check_data_traffic(options, data_root)
    variants = load_variants(names)
    # unit: (warm-start seed or None, seed); unit by unit, so that a stopped study stays paired
    runs = [(v, u) for u in warm.units for v in variants.values()]
    run_options = {u: dataclasses.replace(options, init=warm.paths[u]) for u in warm.units}

    def run_root_of(name: str, unit: tuple[int | None, int]) -> Path:
        return out / name / (f"init{unit[0]}" if warm.crossed else "") / f"seed{unit[1]}"

    configs = {
        (v.name, u): run_settings(run_options[u], data_root, device, v, u[1], run_root_of(v.name, u) / "train")
        for v, u in runs
    }
    checked: set[Path] = set()
    for v, u in runs:
        if warm.paths[u] is not None and warm.paths[u] not in checked:
            from dipe.training.init_from import check_init_checkpoint

            check_init_checkpoint(configs[v.name, u])  # architecture: before any training
            checked.add(warm.paths[u])

    def settings_of(config: Any) -> dict[str, Any]:
        # pooled over seeds by the --init pattern: each seed's own checkpoint is in its config and fingerprint
        found = study_settings(config, data_root)
        return found if warm.pattern is None else {**found, "model.init_from": warm.pattern}

    missing = missing_labels(data_root, tuple(configs[runs[0][0].name, runs[0][1]].data.offsets))
    if missing is not None:
        printer(f"mask diagnostics: skipped, {missing}")
    results: list[VariantResult] = []
    for i, (variant, unit) in enumerate(runs):
        config, seed = configs[variant.name, unit], unit[1]
        run_root = run_root_of(variant.name, unit)
        fingerprint = run_fingerprint(config, data_root, run_options[unit])
        start = f"warm start {unit[0]}, " if warm.crossed else ""
        printer(f"[{i + 1}/{len(runs)}] {variant.name}, {start}seed {seed}: {variant.description}")
        previous = reuse_or_reset(run_root, fingerprint, printer)
        if previous is not None:
            result = VariantResult.from_dict({**previous, "status": "reused"})
            printer(f"    reusing the finished run in {run_root}")
        else:
            gc.collect()
            with PeakMemory() as memory:
                t0 = time.perf_counter()
                training = train_stage(config, printer)
                wall = time.perf_counter() - t0
            evaluation = evaluate_run(
                training.checkpoint,
                data_root,
                run_root / "eval",
                device,
                options.eval_max_images,
                grid_rows=0,
                progress=options.progress,
                printer=printer,
            )
            result = variant_result(
                variant,
                evaluation,
                training,
                wall,
                None if training.status == "reused" else memory,
                None,
                seed,
                options.steps,
                fingerprint,
                settings_of(config),
            )
            result.init_seed = unit[0]
            write_json(run_root / "result.json", asdict(result))
        if not result.settings:  # a record of before the settings were stored: same fingerprint, same settings
            result.settings = settings_of(config)
        # Stored with the run: computed once (again only for a record of other diagnostics settings).
        diag_settings = {"max_targets": MAX_TARGETS, "correct_within": CORRECT_WITHIN}
        dropped = run_root / "train" / DROPPED_MARKER
        stale = missing is None and result.mask_diagnostics.get("settings") != diag_settings
        if stale and dropped.is_file():
            printer(f"    mask diagnostics: not recomputed, the checkpoints of {run_root} were dropped")
        elif stale:
            points = training_points(run_root / "train", result.global_step, warm.paths[unit])
            over = diagnostics_over_training(points, config, data_root, device, printer=printer)
            result.mask_diagnostics = {
                "settings": diag_settings,
                "targets": over[-1][1].samples if over else 0,
                "points": [
                    {"step": step, "checkpoint": str(p.checkpoint), "counts": d.to_dict()}
                    for p, (step, d) in zip(points, over, strict=True)
                ],
            }
            stored = asdict(result)
            if previous is not None:
                stored["status"] = previous.get("status", stored["status"])
            write_json(run_root / "result.json", stored)
        if options.drop_checkpoints and (run_root / "train" / "checkpoints").is_dir():
            shutil.rmtree(run_root / "train" / "checkpoints")
            dropped.write_text("dipe ablate --drop-checkpoints removed the checkpoints after storing result.json\n")
        results.append(result)
        flag = (
            f" (stopped by the time cap at step {result.global_step} of {options.steps}: under-trained)"
            if result.stopped_early
            else ""
        )
        printer(
            f"    AbsRel {result.depth['all']['abs_rel']:.4f} after {result.global_step} steps{flag}, "
            f"{result.train_wall_s:.0f} s, peak RSS {result.peak_rss_mib:.0f} MiB"
        )
    check_same_settings(results)
    figs: dict[str, str] = {}
    if results:
        (out / "figures").mkdir(exist_ok=True)
        abs_rel_bars(results, out / "figures" / "ablation_abs_rel.png")
        figs["bars"] = "figures/ablation_abs_rel.png"
    first = configs[runs[0][0].name, runs[0][1]]
    header = {
        "seeds": seeds,
        "steps": options.steps,
        "minutes": options.minutes,
        "init": warm.pattern,
        **({"init_seeds": list(options.init_seeds or [])} if warm.crossed else {}),
        "settings": {k: v for k, v in (results[0].settings if results else {}).items() if k != SEED_KEY},
        "precision": first.trainer.precision,
        "device": device,
        "machine": describe_machine(),
        "command": command,
    }
    oracle = None
    if missing is None:
        printer(f"mask diagnostics: the oracle on up to {MAX_TARGETS} test targets")
        masked = [c for c in configs.values() if c.objective.outlier_mask]
        oracle = oracle_diagnostics(data_root, masked[0] if masked else first)
    diagnostics = diagnostics_summary(results, oracle)
    report = ablation_report(results, figs, header, oracle)
    write_json(
        out / "ablation.json",
        {
            "variants": [
                {
                    **{
                        k: v
                        for k, v in asdict(r).items()
                        if k not in ("per_image", "per_image_class", "mask_diagnostics")
                    },
                    "stopped_early": r.stopped_early,
                }
                for r in results
            ],
            "reading": reading(results),
            "headline": capped_headline(results, options.minutes),
            "mask_diagnostics": diagnostics,
            "warm_start_spread": warm_start_spread(results),  # empty unless every seed has its own warm start
            **header,
        },
    )
    md, html = write_report(report, out, stem="ablation")
    table = table_markdown(main_table(results))
    atomic_write_text(out / "ablation_table.md", table)
    headline = capped_headline(results, options.minutes)
    return AblationResult(out, results, md, html, out / "ablation.json", table, headline)


def _check_data_traffic(options: AblationOptions, data_root: Path) -> None:
    """A benchmark named with ``--data`` is used as it is; asked for another density, that is an error."""
    import json

    if options.synth is None or options.data is None:
        return
    recorded = float(json.loads((data_root / "dataset.json").read_text()).get("parameters", {}).get("traffic", 1.0))
    if recorded != float(options.synth.traffic):
        raise ValueError(
            f"--data {options.data} holds a benchmark at synth.traffic {recorded:g}, but synth.traffic "
            f"{options.synth.traffic:g} was asked for; name another folder (or none, to generate it)"
        )


def parse_traffic(text: str | float | list[float]) -> list[float]:
    """``"0,1,4"`` -> ``[0.0, 1.0, 4.0]``: distinct densities, each checked as ``synth.traffic`` is."""
    from dipe.synth import SynthConfig

    items = [
        t for t in (text.split(",") if isinstance(text, str) else [text] if isinstance(text, float | int) else text)
    ]
    values: list[float] = []
    for item in items:
        try:
            value = float(item)
        except (TypeError, ValueError):
            raise ValueError(f"--traffic: {item!r} is not a number (e.g. --traffic 0,1,4)") from None
        SynthConfig.preset("tiny", traffic=value)  # the same checks and message as --synth.traffic
        values.append(value)
    if not values:
        raise ValueError("--traffic names no density (e.g. --traffic 0,1,4)")
    if len(set(values)) != len(values):
        raise ValueError(f"--traffic: {text} names a density twice")
    return values


@dataclass
class DoseResponseResult:
    out: Path
    studies: dict[float, AblationResult]
    points: list[Any]
    markdown: Path
    table_markdown: str


def run_dose_response(
    options: AblationOptions, printer: Printer = print, command: str = "dipe ablate"
) -> DoseResponseResult:
    """One ablation per density of ``options.traffic`` (``OUT/traffic<X>/``, each on its own generated
    benchmark), then ``OUT/dose_response.{md,html,json}`` with the table and figure of the effect on each
    motion class against the measured mover share. ``init`` and ``data`` may contain ``{traffic}``: one
    warm start and one benchmark per density (``init`` also ``{seed}`` or ``{init_seed}``: one warm start per
    seed and density). Every density, benchmark and init file is checked before any work."""

    from dipe.apps.pipeline.dose_response import dose_response, dose_response_figure, dose_response_table
    from dipe.report import Figure, Report, Section, write_report
    from dipe.report.document import table_markdown
    from dipe.synth import SynthConfig

    traffics = parse_traffic(options.traffic or [1.0])
    if options.data is not None and len(traffics) > 1 and "{traffic}" not in str(options.data):
        raise ValueError(
            f"--data names one benchmark but --traffic asks for {len(traffics)} densities; leave --data out "
            "(each density's benchmark is generated in OUT/traffic<X>/data) or put {traffic} in it"
        )
    base = options.synth if options.synth is not None else SynthConfig.preset(options.preset)
    synths = {t: base.with_(traffic=t) for t in traffics}
    seeds = parse_seeds(options.seeds)
    for t in traffics:  # every density's warm starts, before the first density trains
        check_warm_starts(plan_warm_starts(options.init, seeds, options.init_seeds, t))
    out = check_writable_folder(options.out)
    studies: dict[float, AblationResult] = {}
    for t in traffics:
        printer(f"== traffic {t:g} ==")
        data = None if options.data is None else Path(str(options.data).replace("{traffic}", f"{t:g}"))
        sub = dataclasses.replace(options, out=out / f"traffic{t:g}", synth=synths[t], data=data, traffic=None)
        studies[t] = run_ablation(sub, printer, command)
    points = dose_response({t: r.results for t, r in studies.items()})
    (out / "figures").mkdir(exist_ok=True)
    dose_response_figure(points, out / "figures" / "dose_response.png")
    table = dose_response_table(points)
    report = Report(
        "dipe ablate: dose-response over traffic density",
        f"Densities {', '.join(f'{t:g}' for t in traffics)}; seeds {', '.join(map(str, options.seeds))}; "
        f"{options.steps} steps per run.",
        [
            Section(
                "Effect per motion class",
                [
                    table,
                    Figure(
                        "figures/dose_response.png",
                        "Mean paired ΔAbsRel "
                        "(arm minus baseline) with its 95% paired t-interval over seeds, against the measured share "
                        "of moving pixels in the test split; below the dashed line the arm is better.",
                    ),
                ],
            ),
            Section("The studies", [f"traffic {t:g}: `{r.markdown.relative_to(out)}`" for t, r in studies.items()]),
            Section("How this was run", [f"Reproduce: `{command}`"]),
        ],
    )
    md, _ = write_report(report, out, stem="dose_response")
    write_json(
        out / "dose_response.json",
        {"traffic": traffics, "points": [asdict(p) for p in points], "command": command},
    )
    return DoseResponseResult(out, studies, points, md, table_markdown(table))
