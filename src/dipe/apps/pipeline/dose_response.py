"""The dose-response study: the effect of the outlier mask (an arm against the baseline, paired by seed)
on each motion class, against the measured share of moving pixels at each traffic density.

An effect is reported with a paired t-interval over seeds (95%), and it "exceeds the uncertainty" when that
interval excludes zero. :func:`detectable_difference` is the power calculation done before a study: the
smallest mean paired difference a paired t-test at that many seeds detects with 80% power.

With a warm start per seed crossed with several arm seeds (``dipe ablate --init-seeds``), runs are paired by
(warm-start seed, arm seed), the interval is a t-interval over the independent warm starts
(:func:`crossed_interval`), and :func:`variance_split` says how much of the spread of the paired
differences comes from the warm start and how much from the arm's own seed.

Why this file is long: the intervals, the variance split, the pairing of runs and the table and figure that
print them are one study's statistics; each formula is written out in its docstring next to its code.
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
    "SeedSplit",
    "crossed_interval",
    "detectable_difference",
    "dose_response",
    "dose_response_figure",
    "dose_response_table",
    "paired_interval",
    "pairing_key",
    "spread_table",
    "t_quantile",
    "variance_split",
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
    """Per-seed differences (arm minus baseline), their mean and 95% paired t-interval (``seeds``: the
    seeds, or the (warm-start seed, arm seed) pairs of a crossed design)."""

    seeds: tuple[Any, ...]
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


def crossed_interval(arm: Mapping[tuple[int, int], float], baseline: Mapping[tuple[int, int], float]) -> PairedInterval:
    """The paired differences of a crossed design, ``arm``/``baseline``: (warm-start seed, arm seed) -> value.

    The mean is over every paired cell; the 95% interval is a t-interval over the independent warm starts:
    ``mean ± t_0.975,a-1 * sd(m_j) / sqrt(a)`` with ``m_j`` the mean difference of warm start ``j`` over its
    arm seeds and ``a`` the number of warm starts. The arm seeds of one warm start share its network, so they
    are not independent samples of the effect; the warm starts are (NaN bounds with one warm start).
    """
    cells = tuple(
        u for u in sorted(set(arm) & set(baseline)) if math.isfinite(arm[u]) and math.isfinite(baseline[u])
    )
    if not cells:
        return PairedInterval((), (), float("nan"), float("nan"), float("nan"))
    d = {u: float(arm[u] - baseline[u]) for u in cells}
    mean = float(np.mean(list(d.values())))
    warm = sorted({j for j, _ in cells})
    means = np.array([np.mean([v for (j, _), v in d.items() if j == w]) for w in warm])
    if means.size < 2:
        return PairedInterval(cells, tuple(d.values()), mean, float("nan"), float("nan"))
    half = t_quantile(means.size - 1) * float(means.std(ddof=1)) / math.sqrt(means.size)
    return PairedInterval(cells, tuple(d.values()), mean, mean - half, mean + half)


@dataclass(frozen=True)
class SeedSplit:
    """Where the spread of the paired differences comes from (:func:`variance_split`): variance
    components of the warm start, of the arm seed's main effect and the residual, and the shares."""

    warm_starts: int
    arm_seeds: int
    ms_warm: float
    ms_arm: float
    ms_residual: float
    var_warm: float
    var_arm: float
    var_residual: float

    @property
    def total(self) -> float:
        return self.var_warm + self.var_arm + self.var_residual

    @property
    def warm_share(self) -> float:
        """Share of the spread due to the warm start (NaN when there is no spread)."""
        return self.var_warm / self.total if self.total > 0 else float("nan")

    @property
    def arm_share(self) -> float:
        """Share due to the arm's own seed: its main effect and its interaction with the warm start."""
        return (self.var_arm + self.var_residual) / self.total if self.total > 0 else float("nan")


def variance_split(differences: Mapping[tuple[int, int], float]) -> SeedSplit | None:
    """Two-way random-effects ANOVA (one run per cell) of the paired differences ``d_jk`` of warm start ``j``
    (``a`` of them) and arm seed ``k`` (``b``): ``d_jk = mu + W_j + S_k + E_jk`` with independent
    ``W ~ N(0, s2_w)``, ``S ~ N(0, s2_s)``, ``E ~ N(0, s2_e)`` (``E`` holds the seed-by-warm-start interaction,
    which one run per cell cannot tell from noise). With row means ``m_j``, column means ``m_k`` and grand
    mean ``m``::

        MS_w = b * sum_j (m_j - m)^2 / (a - 1)                          E[MS_w] = s2_e + b * s2_w
        MS_s = a * sum_k (m_k - m)^2 / (b - 1)                          E[MS_s] = s2_e + a * s2_s
        MS_e = sum_jk (d_jk - m_j - m_k + m)^2 / ((a - 1) * (b - 1))    E[MS_e] = s2_e

    so ``s2_w = max(0, (MS_w - MS_e) / b)``, ``s2_s = max(0, (MS_s - MS_e) / a)``, ``s2_e = MS_e``; the warm
    start's share of the spread is ``s2_w / (s2_w + s2_s + s2_e)``, the arm seed's the rest. (Reading the arm
    seeds as nested in the warm starts instead pools ``S`` and ``E`` into one within-warm-start term; the
    shares are the same up to how ``S`` is estimated.)

    Only a complete table is analysed: the arm seeds shared by every warm start that has more than one, and
    the warm starts that have all of them (so 5 warm starts with arm seed 0, three of them also with arm seed
    1, give the 3 x 2 block). None when fewer than two warm starts or two arm seeds remain (one arm seed per
    warm start cannot separate the two).
    """
    seeds_of: dict[int, set[int]] = {}
    for j, k in differences:
        seeds_of.setdefault(j, set()).add(k)
    several = [ks for ks in seeds_of.values() if len(ks) > 1]
    seeds = sorted(set.intersection(*several)) if several else []
    warm = sorted(j for j, ks in seeds_of.items() if set(seeds) <= ks)
    a, b = len(warm), len(seeds)
    if a < 2 or b < 2:
        return None
    d = np.array([[float(differences[j, k]) for k in seeds] for j in warm])
    m, rows, cols = d.mean(), d.mean(axis=1), d.mean(axis=0)
    ms_w = b * float(((rows - m) ** 2).sum()) / (a - 1)
    ms_s = a * float(((cols - m) ** 2).sum()) / (b - 1)
    ms_e = float(((d - rows[:, None] - cols[None, :] + m) ** 2).sum()) / ((a - 1) * (b - 1))
    return SeedSplit(a, b, ms_w, ms_s, ms_e, max(0.0, (ms_w - ms_e) / b), max(0.0, (ms_s - ms_e) / a), ms_e)


def pairing_key(result: VariantResult, crossed: bool) -> Any:
    """What pairs an arm's run with the baseline's: the seed, or in a crossed design (warm-start seed, seed)."""
    return (result.init_seed, result.seed) if crossed else result.seed


def is_crossed(results: Sequence[VariantResult]) -> bool:
    """Several arm seeds continue one warm start (``--init-seeds``): pairs are (warm-start seed, seed)."""
    return any(r.init_seed is not None and r.init_seed != r.seed for r in results)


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
    split: SeedSplit | None = None  # crossed designs: the spread's warm-start and arm-seed shares


def _per_seed(runs: Sequence[VariantResult], pixel_class: str, crossed: bool = False) -> dict[Any, float]:
    """Seed (crossed: (warm-start seed, seed)) -> AbsRel of ``pixel_class``; a class without pixels in the
    test split (no movers at traffic 0) has no value and is left out."""
    values = {pairing_key(r, crossed): r.depth.get(pixel_class, {}).get("abs_rel") for r in runs}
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
        crossed = is_crossed(results)
        for arm, runs in groups.items():
            if arm == baseline:
                continue
            for cls in CLASSES:
                a, b = _per_seed(runs, cls, crossed), _per_seed(base, cls, crossed)
                interval = crossed_interval(a, b) if crossed else paired_interval(a, b)
                if not interval.seeds:
                    continue
                cells = dict(zip(interval.seeds, interval.differences, strict=True))
                split = variance_split(cells) if crossed else None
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
                        split,
                    )
                )
    return points


def _pairs_cell(iv: PairedInterval) -> str:
    """The per-pair differences: plain per seed, or ``w<j>s<k>: Δ`` per (warm start, arm seed) pair."""
    if iv.seeds and isinstance(iv.seeds[0], tuple):
        return " / ".join(f"w{j}s{k}: {d:+.4f}" for (j, k), d in zip(iv.seeds, iv.differences, strict=True))
    return " / ".join(f"{d:+.4f}" for d in iv.differences)


def _interval_cell(iv: PairedInterval) -> str:
    if math.isfinite(iv.low):
        return f"{iv.low:+.4f}..{iv.high:+.4f}"
    return "— (one warm start)" if iv.seeds and isinstance(iv.seeds[0], tuple) else "— (one seed)"


def _share_cells(split: SeedSplit | None) -> list[str]:
    if split is None or not math.isfinite(split.warm_share):
        return ["—", "—"]
    return [f"{100 * split.warm_share:.0f}%", f"{100 * split.arm_share:.0f}%"]


SHARE_HEADER = ["warm-start share of the spread", "arm-seed share"]
SHARE_CAPTION = (
    " Crossed warm starts (w<j>s<k>: warm start j, arm seed k): the interval is a t-interval over the warm "
    "starts' mean differences, and the shares split the variance of the paired differences into the warm "
    "start's and the arm seed's (two-way random-effects ANOVA, dipe.apps.pipeline.dose_response.variance_split)."
)


def dose_response_table(points: Sequence[DosePoint]) -> Any:
    """One row per (density, arm, class): means, the paired differences per seed, the 95% interval (and with
    crossed warm starts the warm start's and the arm seed's shares of the spread)."""
    from dipe.report import Table

    crossed = any(p.interval.seeds and isinstance(p.interval.seeds[0], tuple) for p in points)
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
                _pairs_cell(iv),
                f"{iv.mean:+.4f}",
                _interval_cell(iv),
                "**yes**" if iv.exceeds else "no",
                *(_share_cells(p.split) if crossed else []),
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
            *(SHARE_HEADER if crossed else []),
        ],
        rows,
        caption="AbsRel of each arm minus the baseline's, paired by seed, per motion class and traffic density; "
        "'exceeds it': the 95% paired t-interval over seeds excludes zero." + (SHARE_CAPTION if crossed else ""),
    )


def spread_table(points: Sequence[DosePoint]) -> Any:
    """The ablation report's table of warm starts of their own (one density): per arm and class the
    difference of every (warm start, arm seed) pair, the mean, the 95% interval over warm starts and the
    shares of the spread (— with one arm seed per warm start: the two cannot be told apart)."""
    from dipe.report import Table

    rows = [
        [p.arm, CLASSES[p.pixel_class], _pairs_cell(p.interval), f"{p.interval.mean:+.4f}",
         _interval_cell(p.interval), "**yes**" if p.interval.exceeds else "no", *_share_cells(p.split)]
        for p in points
    ]  # fmt: skip
    return Table(
        ["arm", "pixels", "Δ per pair", "mean Δ", "95% interval (t over warm starts)", "exceeds it", *SHARE_HEADER],
        rows,
        caption="AbsRel of each arm minus the baseline's, paired by warm start and seed; every warm start is its "
        "own starting network, so the interval is over independent warm starts." + SHARE_CAPTION,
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
