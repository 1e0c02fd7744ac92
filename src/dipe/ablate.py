"""``dipe ablate``: the paper's Table II as a command.

Every variant trains on the same data, from the same seed, for the same wall-clock budget, and is
evaluated the same way (:func:`dipe.demo.evaluate_run`); only the objective's switches differ. The
table has every metric overall and per motion class, the steps each variant managed, its wall time
and its peak memory; the written reading compares each variant with the baseline and says plainly
when a difference is within the evaluation noise (a paired block bootstrap over test frames). One
seed per variant means seed-to-seed variation is *not* measured; the reading says so.

Output folder: ``<variant>/train``, ``<variant>/eval``, ``<variant>/result.json`` (a finished variant
is reused on a rerun, an interrupted one resumes), ``ablation.json``, ``ablation.md``, ``ablation.html``
and ``figures/``.
"""

from __future__ import annotations

import gc
import json
import os
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dipe.demo import (
    CLASS_LABELS,
    METRIC_LABELS,
    check_budget,
    check_device,
    check_writable_folder,
    demo_config,
    evaluate_run,
    prepare_data,
    train_stage,
)
from dipe.evaluation.metrics import DEPTH_METRICS
from dipe.evaluation.report import atomic_write_text, write_json

__all__ = [
    "VARIANTS",
    "AblationOptions",
    "AblationResult",
    "PeakMemory",
    "Variant",
    "VariantResult",
    "ablation_report",
    "paired_difference",
    "parse_variants",
    "reading",
    "run_ablation",
]

Printer = Callable[[str], None]


@dataclass(frozen=True)
class Variant:
    """One row of Table II: a name, what it is, and the objective switches that make it."""

    name: str
    description: str
    objective: dict[str, Any]


_MASKS_ON = {"in_image_mask": True, "auto_mask": True, "min_reprojection": True}
VARIANTS: dict[str, Variant] = {
    v.name: v
    for v in (
        Variant(
            "baseline",
            "M_p + M_a + M_mr, plain multi-scale",
            {**_MASKS_ON, "outlier_mask": False, "multiscale": "plain"},
        ),
        Variant("outlier", "baseline + outlier mask M_ol", {**_MASKS_ON, "outlier_mask": True, "multiscale": "plain"}),
        Variant(
            "weighted",
            "baseline + weighted multi-scale (f = 0.25)",
            {**_MASKS_ON, "outlier_mask": False, "multiscale": "weighted", "scale_factor": 0.25},
        ),
        Variant(
            "dipe",
            "DiPE: outlier mask + weighted multi-scale",
            {**_MASKS_ON, "outlier_mask": True, "multiscale": "weighted", "scale_factor": 0.25},
        ),
        Variant(
            "monodepth2",
            "Monodepth2's full-resolution multi-scale, no outlier mask",
            {**_MASKS_ON, "outlier_mask": False, "multiscale": "full_resolution"},
        ),
    )
}
DEFAULT_VARIANTS = ("baseline", "outlier", "weighted", "dipe")


def parse_variants(text: str | Sequence[str]) -> list[str]:
    """``"baseline,dipe"`` -> ``["baseline", "dipe"]``; unknown or repeated names are an error."""
    names = [n.strip() for n in (text.split(",") if isinstance(text, str) else text) if n.strip()]
    if not names:
        raise ValueError("--variants names no variant; choose from " + ", ".join(VARIANTS))
    for n in names:
        if n not in VARIANTS:
            raise ValueError(f"--variants: unknown variant {n!r}; choose from {', '.join(VARIANTS)}")
    if len(set(names)) != len(names):
        raise ValueError(f"--variants: {','.join(names)} names a variant twice")
    return names


class PeakMemory:
    """Samples this process's resident memory (``/proc/self/statm``) in a thread; ``peak_mib`` after
    ``stop()``. Where ``/proc`` does not exist, falls back to ``ru_maxrss`` (a lifetime maximum)."""

    def __init__(self, interval_s: float = 0.2) -> None:
        self.interval_s = interval_s
        self.peak_bytes = 0
        self.start_bytes = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._page = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096

    def _rss(self) -> int:
        try:
            with open("/proc/self/statm") as f:
                return int(f.read().split()[1]) * self._page
        except (OSError, ValueError, IndexError):
            import resource

            return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            self.peak_bytes = max(self.peak_bytes, self._rss())

    def __enter__(self) -> PeakMemory:
        self.start_bytes = self.peak_bytes = self._rss()
        self._thread = threading.Thread(target=self._run, name="dipe-peak-memory", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.peak_bytes = max(self.peak_bytes, self._rss())

    @property
    def peak_mib(self) -> float:
        return self.peak_bytes / 2**20

    @property
    def start_mib(self) -> float:
        return self.start_bytes / 2**20


@dataclass
class AblationOptions:
    """What ``dipe ablate`` was asked for (``minutes`` is per variant)."""

    out: Path = Path("runs/ablate")
    config: Path | None = None
    variants: list[str] = field(default_factory=lambda: list(DEFAULT_VARIANTS))
    minutes: float = 5.0
    data: Path | None = None
    device: str = "auto"
    seed: int = 0
    synth: Any = None
    max_steps: int = -1
    eval_max_images: int = 0
    overrides: dict[str, Any] = field(default_factory=dict)
    progress: bool = True

    def __post_init__(self) -> None:
        self.out = Path(self.out)
        self.config = None if self.config is None else Path(self.config)
        self.data = None if self.data is None else Path(self.data)


@dataclass
class VariantResult:
    """One variant's numbers (``per_image``: image name -> AbsRel, and per class name -> (AbsRel, pixels))."""

    name: str
    description: str
    objective: dict[str, Any]
    depth: dict[str, dict[str, float]]  # "all" and each class -> metric -> value
    pixels: dict[str, int]
    reference: dict[str, dict[str, float]]
    pose_ate: float
    trajectory_ate: float
    global_step: int
    train_wall_s: float
    eval_wall_s: float
    peak_rss_mib: float
    start_rss_mib: float
    per_image: dict[str, float]
    per_image_class: dict[str, dict[str, list[float]]]  # class -> image -> [abs_rel, pixels]
    status: str = "trained"

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> VariantResult:
        return cls(**d)


def _base_config(options: AblationOptions, data_root: Path, train_seconds: float, device: str, variant: Variant):
    from dipe.config import load_config

    run_dir = options.out / variant.name / "train"
    objective = {f"objective.{k}": v for k, v in variant.objective.items()}
    if options.config is None:
        return demo_config(
            data_root,
            run_dir,
            train_seconds,
            device,
            options.seed,
            options.max_steps,
            options.progress,
            {**options.overrides, **objective},
            name=f"ablate_{variant.name}",
        )
    overrides = {
        "name": f"ablate_{variant.name}",
        "out": str(run_dir),
        "data.root": str(data_root),
        "trainer.max_time": f"{max(1.0, train_seconds):.0f}",
        "trainer.seed": options.seed,
        "trainer.accelerator": device,
        **({"trainer.max_steps": options.max_steps} if options.max_steps > 0 else {}),
        **options.overrides,
        **objective,
    }
    config = load_config(options.config, overrides)
    if config.data.dataset != "synth":
        raise ValueError(
            f"{options.config}: data.dataset is {config.data.dataset!r}; dipe ablate evaluates on the synthetic "
            "benchmark's test sequences, so the config must use dataset 'synth'"
        )
    return config


def _data_root(options: AblationOptions, printer: Printer) -> Path:
    if options.data is not None:
        root, _ = prepare_data(options.data, options.synth, True, options.progress, printer)
        return root
    if options.config is not None:
        from dipe.config import load_config

        root = Path(load_config(options.config).data.root)
        if (root / "dataset.json").is_file():
            printer(f"data: the config's dataset {root}")
            return root
    root, _ = prepare_data(options.out / "data", options.synth, False, options.progress, printer)
    return root


def _variant_result(
    variant: Variant, evaluation, training, wall_s: float, memory: PeakMemory | None, previous: dict[str, Any] | None
) -> VariantResult:
    d = evaluation.depth
    depth = {"all": dict(d.metrics), **{n: dict(c.metrics) for n, c in d.classes.items()}}
    pixels = {n: int(c.pixels) for n, c in d.classes.items()}
    per_class: dict[str, dict[str, list[float]]] = {}
    for r in d.images:
        for n, c in r.classes.items():
            if c.pixels > 0:
                per_class.setdefault(n, {})[r.name] = [float(c.metrics["abs_rel"]), float(c.pixels)]
    summary = evaluation.summary()["pose"]
    # A reused training keeps the time and memory measured when it ran.
    train_wall = wall_s if training.status != "reused" or previous is None else previous.get("train_wall_s", 0.0)
    peak = memory.peak_mib if memory is not None else (previous or {}).get("peak_rss_mib", float("nan"))
    start = memory.start_mib if memory is not None else (previous or {}).get("start_rss_mib", float("nan"))
    return VariantResult(
        name=variant.name,
        description=variant.description,
        objective=dict(variant.objective),
        depth=depth,
        pixels=pixels,
        reference=evaluation.reference,
        pose_ate=float(summary["ate_mean"]),
        trajectory_ate=float(summary["trajectory_ate_mean"]),
        global_step=training.global_step,
        train_wall_s=float(train_wall),
        eval_wall_s=float(evaluation.wall_s),
        peak_rss_mib=float(peak),
        start_rss_mib=float(start),
        per_image=evaluation.abs_rel_per_image,
        per_image_class=per_class,
        status=training.status,
    )


# --------------------------------------------------------------------------------------------------
# Noise and the written reading
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Difference:
    """``variant - baseline`` of a pixel-weighted per-image mean, with a 95% bootstrap interval."""

    value: float
    low: float
    high: float
    images: int

    @property
    def significant(self) -> bool:
        return self.images > 0 and (self.low > 0 or self.high < 0)


def paired_difference(
    variant: dict[str, float],
    baseline: dict[str, float],
    weights: dict[str, float] | None = None,
    block: int = 8,
    resamples: int = 2000,
    seed: int = 0,
) -> Difference:
    """Mean of ``variant[i] - baseline[i]`` over the images both have (weighted by ``weights[i]``),
    with a 95% interval from a block bootstrap: consecutive frames of a sequence are resampled
    together in blocks of ``block``, because neighbouring frames are nearly the same picture.

    ``variant``/``baseline``: image name (``split/sequence/frame``) -> value.
    """
    names = sorted(set(variant) & set(baseline))
    if not names:
        return Difference(float("nan"), float("nan"), float("nan"), 0)
    diff = np.array([variant[n] - baseline[n] for n in names], dtype=np.float64)
    w = np.array([1.0 if weights is None else weights[n] for n in names], dtype=np.float64)
    value = float(np.sum(w * diff) / np.sum(w))
    groups: dict[tuple[str, int], list[int]] = {}
    for i, n in enumerate(names):
        seq, _, frame = n.rpartition("/")
        groups.setdefault((seq, int(frame) // block if frame.isdigit() else i), []).append(i)
    blocks = list(groups.values())
    rng = np.random.default_rng(seed)
    stats = []
    for _ in range(resamples):
        pick = rng.integers(0, len(blocks), len(blocks))
        idx = np.concatenate([blocks[k] for k in pick])
        total = np.sum(w[idx])
        if total > 0:  # a resample of only zero-weight frames says nothing
            stats.append(np.sum(w[idx] * diff[idx]) / total)
    if not stats:
        return Difference(value, float("nan"), float("nan"), len(names))
    low, high = np.percentile(stats, [2.5, 97.5])
    return Difference(value, float(low), float(high), len(names))


def _class_values(result: VariantResult, name: str) -> tuple[dict[str, float], dict[str, float]]:
    rows = result.per_image_class.get(name, {})
    return {k: v[0] for k, v in rows.items()}, {k: v[1] for k, v in rows.items()}


def reading(results: Sequence[VariantResult]) -> list[str]:
    """A short written reading of the table, generated from the numbers (and honest about noise)."""
    if not results:
        return []
    lines = []
    by_name = {r.name: r for r in results}
    ref = results[0].reference["all"]["abs_rel"]
    best = min(results, key=lambda r: r.depth["all"]["abs_rel"])
    steps = [r.global_step for r in results]
    lines.append(
        f"Lowest AbsRel: **{best.name}** ({best.depth['all']['abs_rel']:.3f}); the row-prior reference scores "
        f"{ref:.3f}. "
        + (
            "Every variant beats the reference."
            if all(r.depth["all"]["abs_rel"] < ref for r in results)
            else "Not every variant beats the reference: "
            + ", ".join(r.name for r in results if r.depth["all"]["abs_rel"] >= ref)
            + " did not learn enough in the budget."
        )
    )
    base = by_name.get("baseline")
    if base is None:
        lines.append("No baseline in this run, so no differences are tested.")
    else:
        for r in results:
            if r is base:
                continue
            d = paired_difference(r.per_image, base.per_image)
            v, w = _class_values(r, "oncoming")
            bv, _ = _class_values(base, "oncoming")
            dc = paired_difference(v, bv, w)
            verdict = (
                "better than the baseline beyond the evaluation noise"
                if d.significant and d.value < 0
                else "worse than the baseline beyond the evaluation noise"
                if d.significant
                else "within the evaluation noise of the baseline"
            )
            text = (
                f"**{r.name}** vs baseline: AbsRel {r.depth['all']['abs_rel']:.3f} vs "
                f"{base.depth['all']['abs_rel']:.3f} (difference {d.value:+.4f}, 95% interval "
                f"{d.low:+.4f}..{d.high:+.4f} over {d.images} test frames): {verdict}."
            )
            if dc.images:
                on = (
                    "lower"
                    if dc.significant and dc.value < 0
                    else "higher"
                    if dc.significant
                    else "no different beyond noise"
                )
                text += (
                    f" On oncoming cars: {r.depth['oncoming']['abs_rel']:.3f} vs "
                    f"{base.depth['oncoming']['abs_rel']:.3f} ({dc.value:+.4f}, {dc.low:+.4f}..{dc.high:+.4f}; {on})."
                )
            lines.append(text)
    if max(steps) > 1.15 * max(1, min(steps)):
        lines.append(
            "The variants got the same wall-clock budget but not the same number of steps "
            f"({min(steps)}..{max(steps)}): "
            "speed differences and a shared CPU change how far each trained; compare with that in mind."
        )
    lines.append(
        "The intervals measure how much the result depends on which test frames were drawn; they do not measure "
        "seed-to-seed variation of training, which one seed per variant cannot show and which is usually larger. "
        "A difference inside these intervals is no evidence either way; the paper's differences (AbsRel 0.120 -> "
        "0.112 on KITTI) are small too."
    )
    return lines


# --------------------------------------------------------------------------------------------------
# The report and the command
# --------------------------------------------------------------------------------------------------


def ablation_report(results: Sequence[VariantResult], figs: dict[str, str], header: dict[str, Any]):
    from dipe.report import Figure, Report, Section, Table

    keys = list(DEPTH_METRICS)
    head = ["variant", "what", *[METRIC_LABELS[k] for k in keys], "steps", "train (s)", "peak RSS (MiB)"]
    rows = [
        [
            r.name,
            r.description,
            *[r.depth["all"][k] for k in keys],
            r.global_step,
            f"{r.train_wall_s:.0f}",
            f"{r.peak_rss_mib:.0f}",
        ]
        for r in results
    ]
    if results:
        refr = results[0].reference["all"]
        rows.append(["row-prior reference", "mean training depth per image row", *[refr[k] for k in keys], "", "", ""])
    best = int(np.argmin([r.depth["all"]["abs_rel"] for r in results])) if results else -1
    main = Table(head, rows, caption="All test pixels (median-scaled per image).", emphasis=(best,) if results else ())
    class_tables = []
    for cname, label in CLASS_LABELS.items():
        if not results or cname not in results[0].depth:
            continue
        crow = [[r.name, *[r.depth[cname][k] for k in keys]] for r in results]
        crow.append(["row-prior reference", *[results[0].reference.get(cname, {}).get(k, float("nan")) for k in keys]])
        class_tables.append(
            Table(
                ["variant", *[METRIC_LABELS[k] for k in keys]],
                crow,
                caption=f"{label} ({results[0].pixels.get(cname, 0):,} test pixels).",
            )
        )
    pose = Table(
        ["variant", "ATE 5-frame snippets (m)", "trajectory ATE, Sim(3) (m)", "eval (s)"],
        [[r.name, r.pose_ate, r.trajectory_ate, f"{r.eval_wall_s:.0f}"] for r in results],
        digits=4,
    )
    sections = [
        Section("Reading", list(reading(results))),
        Section("Depth, all pixels", [main]),
        Section("Depth per motion class", class_tables or ["No motion labels in this dataset."]),
        Section("Ego-motion", [pose]),
    ]
    if "bars" in figs:
        sections[1].blocks.append(
            Figure(
                figs["bars"],
                "AbsRel per variant (error bars: 95% block-bootstrap "
                "interval over test frames); dashed: the row-prior reference.",
            )
        )
    sections.append(
        Section(
            "How this was run",
            [
                f"Same data, seed {header['seed']} and budget ({header['minutes']:g} min of training per variant) "
                f"for each variant; precision {header['precision']}, device {header['device']}; machine: "
                f"{header['machine']}. Peak "
                "memory is this process's resident set sampled during the variant's training (variants run one after "
                "another in one process).",
                f"Reproduce: `{header['command']}`",
            ],
        )
    )
    return Report(
        "dipe ablate: Table II on the synthetic benchmark",
        f"Variants {', '.join(r.name for r in results)}; one seed each.",
        sections,
    )


@dataclass
class AblationResult:
    out: Path
    results: list[VariantResult]
    markdown: Path
    html: Path
    json: Path
    table_markdown: str


def _bars(results: Sequence[VariantResult], path: Path) -> None:
    from dipe.report.figures import metric_bars

    values, errors = [], []
    for r in results:
        v = np.array(list(r.per_image.values()))
        d = paired_difference(r.per_image, dict.fromkeys(r.per_image, 0.0))
        values.append(float(v.mean()) if v.size else float("nan"))
        errors.append(max(0.0, (d.high - d.low) / 2) if d.images else 0.0)
    metric_bars(
        [r.name for r in results],
        values,
        errors,
        path,
        "AbsRel (lower is better)",
        results[0].reference["all"]["abs_rel"] if results else None,
        "row-prior reference",
    )


def _machine() -> str:
    from dipe.demo import _machine as machine

    return machine()


def run_ablation(options: AblationOptions, printer: Printer = print, command: str = "dipe ablate") -> AblationResult:
    """Train and evaluate every variant (reusing finished ones), then write the table and the reading."""
    from dipe.report import write_report
    from dipe.report.document import table_markdown

    budget_s = check_budget(options.minutes)
    device = check_device(options.device)
    names = parse_variants(options.variants)
    if options.config is not None and not options.config.is_file():
        raise FileNotFoundError(f"--config file not found: {options.config}")
    out = check_writable_folder(options.out)
    for name in ("ablation.md", "ablation.html", "ablation.json"):
        (out / name).unlink(missing_ok=True)
    data_root = _data_root(options, printer)
    configs = {n: _base_config(options, data_root, budget_s, device, VARIANTS[n]) for n in names}  # all checked first
    results: list[VariantResult] = []
    for i, name in enumerate(names):
        variant = VARIANTS[name]
        config = configs[name]
        result_path = out / name / "result.json"
        previous = None
        if result_path.is_file():
            try:
                previous = json.loads(result_path.read_text())
            except json.JSONDecodeError:
                previous = None
        printer(f"[{i + 1}/{len(names)}] {name}: {variant.description}")
        gc.collect()
        with PeakMemory() as memory:
            t0 = time.perf_counter()
            training = train_stage(config, printer)
            wall = time.perf_counter() - t0
        evaluation = evaluate_run(
            training.checkpoint,
            data_root,
            out / name / "eval",
            device,
            options.eval_max_images,
            grid_rows=0,
            progress=options.progress,
            printer=printer,
        )
        result = _variant_result(
            variant, evaluation, training, wall, None if training.status == "reused" else memory, previous
        )
        write_json(result_path, asdict(result))
        results.append(result)
        printer(
            f"    AbsRel {result.depth['all']['abs_rel']:.4f} after {result.global_step} steps, "
            f"{result.train_wall_s:.0f} s, peak RSS {result.peak_rss_mib:.0f} MiB"
        )
    figs: dict[str, str] = {}
    if results:
        (out / "figures").mkdir(exist_ok=True)
        _bars(results, out / "figures" / "ablation_abs_rel.png")
        figs["bars"] = "figures/ablation_abs_rel.png"
    first = configs[names[0]]
    header = {
        "seed": options.seed,
        "minutes": options.minutes,
        "precision": first.trainer.precision,
        "device": device,
        "machine": _machine(),
        "command": command,
    }
    report = ablation_report(results, figs, header)
    write_json(
        out / "ablation.json",
        {
            "variants": [
                {k: v for k, v in asdict(r).items() if k not in ("per_image", "per_image_class")} for r in results
            ],
            "reading": reading(results),
            **header,
        },
    )
    md, html = write_report(report, out, stem="ablation")
    table = table_markdown(report.sections[1].blocks[0])
    atomic_write_text(out / "ablation_table.md", table)
    return AblationResult(out, results, md, html, out / "ablation.json", table)
