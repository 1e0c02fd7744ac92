"""The dose-response study: the effect of the outlier mask (an arm against the baseline, paired by seed)
on each motion class, against the measured share of moving pixels at each traffic density.

An effect is reported with a paired t-interval over seeds (95%), and it "exceeds the uncertainty" when that
interval excludes zero. :func:`detectable_difference` is the power calculation done before a study: the
smallest mean paired difference a paired t-test at that many seeds detects with 80% power.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dipe.apps.pipeline.results import VariantResult, by_variant, check_same_settings

__all__ = [
    "CLASSES",
    "DATA_KEYS",
    "DosePoint",
    "PairedInterval",
    "detectable_difference",
    "dose_response",
    "dose_response_figure",
    "dose_response_table",
    "paired_interval",
    "t_quantile",
]

CLASSES = {"all": "all pixels", "static": "static scene", "same_direction": "same direction", "oncoming": "oncoming"}
# What an arm and the baseline it is paired with must share (the objective and its schedule may differ).
DATA_KEYS = (
    "data.root",
    "synth.traffic",
    "synth.seed",
    "data.size",
    "data.batch_size",
    "trainer.max_steps",
    "model.init_from",
)

# Student t quantiles by degrees of freedom (a df between two rows takes the smaller one: conservative).
_T975 = {
    1: 12.706,
    2: 4.303,
    3: 3.182,
    4: 2.776,
    5: 2.571,
    6: 2.447,
    7: 2.365,
    8: 2.306,
    9: 2.262,
    10: 2.228,
    12: 2.179,
    15: 2.131,
    20: 2.086,
    30: 2.042,
    60: 2.000,
    120: 1.980,
}
_T80 = {
    1: 1.376,
    2: 1.061,
    3: 0.978,
    4: 0.941,
    5: 0.920,
    6: 0.906,
    7: 0.896,
    8: 0.889,
    9: 0.883,
    10: 0.879,
    12: 0.873,
    15: 0.866,
    20: 0.860,
    30: 0.854,
    60: 0.848,
    120: 0.845,
}


def t_quantile(df: int, level: float = 0.975) -> float:
    """Student t quantile at ``level`` (0.975 or 0.8) for ``df`` degrees of freedom."""
    table = {0.975: _T975, 0.8: _T80}.get(level)
    if table is None:
        raise ValueError(f"t_quantile: level must be 0.975 or 0.8, got {level}")
    if df < 1:
        raise ValueError(f"t_quantile: need at least 1 degree of freedom, got {df}")
    if df > max(table):
        return 1.96 if level == 0.975 else 0.8416
    return table[max(k for k in table if k <= df)]


@dataclass(frozen=True)
class PairedInterval:
    """Per-seed differences (arm minus baseline), their mean and 95% paired t-interval."""

    seeds: tuple[int, ...]
    differences: tuple[float, ...]
    mean: float
    low: float
    high: float

    @property
    def exceeds(self) -> bool:
        """The interval excludes zero (a paired t-test at 5%, two-sided)."""
        return bool(np.isfinite(self.low) and (self.low > 0 or self.high < 0))


def paired_interval(arm: Mapping[int, float], baseline: Mapping[int, float]) -> PairedInterval:
    """``arm``/``baseline``: seed -> value; only seeds both have are paired (non-finite values skipped)."""
    seeds = tuple(s for s in sorted(set(arm) & set(baseline)) if math.isfinite(arm[s]) and math.isfinite(baseline[s]))
    d = np.array([arm[s] - baseline[s] for s in seeds], dtype=np.float64)
    if d.size == 0:
        return PairedInterval((), (), float("nan"), float("nan"), float("nan"))
    mean = float(d.mean())
    if d.size < 2:
        return PairedInterval(seeds, tuple(d.tolist()), mean, float("nan"), float("nan"))
    half = t_quantile(d.size - 1) * float(d.std(ddof=1)) / math.sqrt(d.size)
    return PairedInterval(seeds, tuple(d.tolist()), mean, mean - half, mean + half)


def detectable_difference(sd_of_differences: float, seeds: int) -> float:
    """The smallest mean paired difference a two-sided paired t-test (5%) detects with 80% power at
    ``seeds`` seeds, when the per-seed differences scatter with standard deviation ``sd_of_differences``:
    ``(t_0.975 + t_0.8) * sd / sqrt(n)`` with ``n - 1`` degrees of freedom."""
    if seeds < 2:
        raise ValueError(f"a paired test needs at least 2 seeds, got {seeds}")
    return (t_quantile(seeds - 1) + t_quantile(seeds - 1, 0.8)) * sd_of_differences / math.sqrt(seeds)


@dataclass(frozen=True)
class DosePoint:
    """One arm against the baseline at one density, in one motion class."""

    traffic: float
    mover_share: float
    arm: str
    pixel_class: str
    baseline_mean: float
    arm_mean: float
    interval: PairedInterval


def _per_seed(runs: Sequence[VariantResult], pixel_class: str) -> dict[int, float]:
    """Seed -> AbsRel of ``pixel_class``; a class without pixels in the test split (no movers at traffic
    0) has no value and is left out."""
    values = {r.seed: r.depth.get(pixel_class, {}).get("abs_rel") for r in runs}
    return {s: float(v) for s, v in values.items() if isinstance(v, int | float) and math.isfinite(v)}


def dose_response(studies: Mapping[float, Sequence[VariantResult]], baseline: str = "baseline") -> list[DosePoint]:
    """Every arm against ``baseline`` at every density (``studies``: traffic -> the runs at it).

    Refuses (naming the key) runs of one arm that differ in anything but the seed, an arm paired with a
    baseline on other data or another budget, and a density whose runs were made at another traffic.
    """
    points: list[DosePoint] = []
    for traffic, results in sorted(studies.items()):
        groups = by_variant(results)
        if baseline not in groups:
            raise ValueError(f"traffic {traffic:g}: no {baseline!r} runs to compare with")
        for runs in groups.values():
            check_same_settings(runs)
        check_same_settings(list(results), DATA_KEYS)
        recorded = {r.settings.get("synth.traffic") for r in results if r.settings}
        if recorded and recorded != {float(traffic)}:
            raise ValueError(
                f"runs listed under traffic {traffic:g} were made at synth.traffic {sorted(recorded)}; "
                "each density's runs must come from its own benchmark"
            )
        shares = [r.settings.get("test.mover_share") for r in results if r.settings.get("test.mover_share") is not None]
        share = float(shares[0]) if shares else float("nan")
        base = groups[baseline]
        for arm, runs in groups.items():
            if arm == baseline:
                continue
            for cls in CLASSES:
                a, b = _per_seed(runs, cls), _per_seed(base, cls)
                interval = paired_interval(a, b)
                if not interval.seeds:
                    continue
                # both means over the paired seeds only, so that their difference is the mean difference
                points.append(
                    DosePoint(
                        float(traffic),
                        share,
                        arm,
                        cls,
                        float(np.mean([b[k] for k in interval.seeds])),
                        float(np.mean([a[k] for k in interval.seeds])),
                        interval,
                    )
                )
    return points


def dose_response_table(points: Sequence[DosePoint]) -> Any:
    """One row per (density, arm, class): means, the paired differences per seed, the 95% interval."""
    from dipe.report import Table

    rows = []
    for p in points:
        iv = p.interval
        rows.append(
            [
                f"{p.traffic:g}",
                f"{100 * p.mover_share:.1f}%" if math.isfinite(p.mover_share) else "?",
                p.arm,
                CLASSES[p.pixel_class],
                f"{p.baseline_mean:.4f}",
                f"{p.arm_mean:.4f}",
                " / ".join(f"{d:+.4f}" for d in iv.differences),
                f"{iv.mean:+.4f}",
                f"{iv.low:+.4f}..{iv.high:+.4f}" if math.isfinite(iv.low) else "— (one seed)",
                "**yes**" if iv.exceeds else "no",
            ]
        )
    return Table(
        [
            "traffic",
            "movers (test px)",
            "arm",
            "pixels",
            "baseline AbsRel",
            "arm AbsRel",
            "Δ per seed",
            "mean Δ",
            "95% interval (paired t)",
            "exceeds it",
        ],
        rows,
        caption="AbsRel of each arm minus the baseline's, paired by seed, per motion class and traffic density; "
        "'exceeds it': the 95% paired t-interval over seeds excludes zero.",
    )


def dose_response_figure(points: Sequence[DosePoint], path: str | Path, title: str = "") -> Path:
    """The effect (mean paired ΔAbsRel with its 95% interval) on each motion class against the measured
    mover share: one panel per class, one line per arm."""
    import matplotlib

    from dipe.report.figures import save_figure

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    classes = [c for c in CLASSES if any(p.pixel_class == c for p in points)]
    arms = list(dict.fromkeys(p.arm for p in points))
    fig, axes = plt.subplots(1, max(1, len(classes)), figsize=(3.2 * max(1, len(classes)), 3.0), sharex=True)
    axes = np.atleast_1d(axes)
    for ax, cls in zip(axes, classes, strict=False):
        for i, arm in enumerate(arms):
            ps = sorted((p for p in points if p.arm == arm and p.pixel_class == cls), key=lambda p: p.mover_share)
            if not ps:
                continue
            x = np.array([100 * p.mover_share for p in ps]) + 0.04 * (i - (len(arms) - 1) / 2)
            y = np.array([p.interval.mean for p in ps])
            lo = np.array([p.interval.low for p in ps])
            hi = np.array([p.interval.high for p in ps])
            err = np.where(np.isfinite(lo), np.vstack([y - lo, hi - y]), 0.0)
            ax.errorbar(x, y, yerr=err, marker="o", capsize=3, color=f"C{i + 1}", label=arm)
        ax.axhline(0.0, color="0.3", lw=1, ls="--")
        ax.set_title(CLASSES[cls], fontsize=9)
        ax.set_xlabel("movers, % of test pixels")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("ΔAbsRel vs baseline (lower: better)")
    if arms:
        axes[0].legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)
