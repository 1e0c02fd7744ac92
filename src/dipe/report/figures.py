"""The report's pictures, each a function of plain arrays or of a run's files, written atomically as PNG.

- :func:`picture_grid`: per frame the input, ground-truth depth, predicted depth, outlier mask and
  final mask (what DiPE keeps and drops around oncoming cars).
- :func:`error_histograms`: the photometric-error distribution at several points of training
  (the paper's Fig. 3), from ``figures/error_histograms.json`` of a run.
- :func:`training_curves`: loss, validation AbsRel and mask kept-fractions from ``metrics.jsonl``.
- :func:`metric_bars`: one metric per variant (the ablation).
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dipe.evaluation.report import atomic_write_bytes

__all__ = [
    "GridRow",
    "error_histograms",
    "metric_bars",
    "picture_grid",
    "read_metrics_jsonl",
    "save_figure",
    "training_curves",
]


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | Path, dpi: int = 110) -> Path:
    """Save a matplotlib figure as PNG atomically and close it."""
    plt = _plt()
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    finally:
        plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return Path(path)


@dataclass
class GridRow:
    """One frame of the picture grid; every map is ``[H, W]`` at its own size (they are shown side by side).

    Attributes:
        image: ``[H, W, 3]`` float RGB in [0, 1].
        gt_depth: ground-truth depth in metres (0 = none).
        pred_depth: predicted depth, already median-scaled to the ground truth.
        outlier: pixels kept by the outlier mask (None when the mask is switched off).
        final: pixels kept by the final mask.
        highlight: pixels to outline on the input (the oncoming cars), optional.
    """

    name: str
    image: np.ndarray
    gt_depth: np.ndarray
    pred_depth: np.ndarray
    outlier: np.ndarray | None
    final: np.ndarray
    highlight: np.ndarray | None = None
    note: str = ""


def _inverse_depth(depth: np.ndarray, vmax: float) -> np.ndarray:
    """Depth -> disparity normalised to [0, 1] by ``vmax`` (near is bright), 0 where there is none."""
    inv = np.where(depth > 0, 1.0 / np.maximum(depth, 1e-3), 0.0)
    return np.clip(inv / max(vmax, 1e-9), 0.0, 1.0)


def _outline(mask: np.ndarray) -> np.ndarray:
    m = mask.astype(bool)
    edge = np.zeros_like(m)
    edge[1:, :] |= m[1:, :] != m[:-1, :]
    edge[:, 1:] |= m[:, 1:] != m[:, :-1]
    return edge & m


def picture_grid(rows: Sequence[GridRow], path: str | Path, title: str = "") -> Path:
    """Rows of frames x five columns: input (oncoming cars outlined), ground-truth depth, predicted
    depth (same colour scale, inverse depth), outlier mask and final mask (white = kept)."""
    if not rows:
        raise ValueError("picture_grid needs at least one row")
    plt = _plt()
    columns = [
        "input (oncoming outlined)",
        "ground-truth depth",
        "predicted depth",
        "outlier mask M_ol",
        "final mask M",
    ]
    h, w = rows[0].image.shape[:2]
    cell_w = 2.9
    cell_h = cell_w * h / w + 0.25
    fig, axes = plt.subplots(len(rows), 5, figsize=(5 * cell_w, len(rows) * cell_h + 0.6), squeeze=False)
    for i, row in enumerate(rows):
        valid = row.gt_depth[row.gt_depth > 0]
        vmax = 1.0 / max(float(np.percentile(valid, 2)), 1e-3) if valid.size else 1.0
        image = np.clip(row.image, 0, 1).copy()
        if row.highlight is not None and row.highlight.shape == image.shape[:2]:
            image[_outline(row.highlight)] = (0.1, 1.0, 0.2)
        panels = [
            (image, {}),
            (_inverse_depth(row.gt_depth, vmax), dict(cmap="magma", vmin=0, vmax=1)),
            (_inverse_depth(row.pred_depth, vmax), dict(cmap="magma", vmin=0, vmax=1)),
            (None if row.outlier is None else row.outlier.astype(float), dict(cmap="gray", vmin=0, vmax=1)),
            (row.final.astype(float), dict(cmap="gray", vmin=0, vmax=1)),
        ]
        for j, (data, kw) in enumerate(panels):
            ax = axes[i, j]
            ax.set_xticks([])
            ax.set_yticks([])
            if data is None:
                ax.text(0.5, 0.5, "switched off", ha="center", va="center", transform=ax.transAxes)
            else:
                ax.imshow(data, interpolation="nearest", **kw)
            if i == 0:
                ax.set_title(columns[j], fontsize=9)
        axes[i, 0].set_xlabel(row.name + (f"  ·  {row.note}" if row.note else ""), fontsize=7, loc="left")
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return save_figure(fig, path)


def error_histograms(histogram_json: str | Path, path: str | Path, max_curves: int = 6) -> Path:
    """The paper's Fig. 3 from a run's ``error_histograms.json``: density of the per-pixel photometric
    error at several points of training, all pixels and the pixels the final mask keeps.

    Fewer than ``max_curves`` points are shown, evenly spaced, always with the first and last.
    """
    histogram_json = Path(histogram_json)
    try:
        data = json.loads(histogram_json.read_text())
        edges = np.asarray(data["edges"], dtype=float)
        history = list(data["history"])
    except (OSError, ValueError, KeyError) as exc:
        raise ValueError(f"cannot read error histograms {histogram_json}: {exc}") from exc
    if not history:
        raise ValueError(f"{histogram_json}: no histogram recorded")
    keep = sorted(set(np.linspace(0, len(history) - 1, min(max_curves, len(history))).round().astype(int)))
    plt = _plt()
    centres = 0.5 * (edges[1:] + edges[:-1])
    width = edges[1] - edges[0]
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6), sharex=True, sharey=True)
    colours = plt.cm.viridis(np.linspace(0, 0.9, len(keep)))
    for colour, k in zip(colours, keep, strict=True):
        row = history[k]
        label = "before training" if row["step"] == 0 else f"step {row['step']}"
        label += f"  (mean {row['mean']:.3f}, sd {row['std']:.3f})" if "mean" in row else ""
        for ax, key in zip(axes, ("counts", "kept"), strict=True):
            counts = np.asarray(row.get(key, []), dtype=float)
            if counts.size != centres.size:
                continue
            density = counts / max(counts.sum() * width, 1e-12)
            ax.plot(centres, np.where(density > 0, density, np.nan), color=colour, label=label)
    axes[0].set_title("photometric error of all pixels (scale 0)", fontsize=10)
    axes[1].set_title("pixels kept by the final mask", fontsize=10)
    for ax in axes:
        ax.set_xlabel("photometric error")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("density (log scale: the tail is where outliers live)")
    axes[0].set_yscale("log")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)


def read_metrics_jsonl(path: str | Path) -> list[dict]:
    """Rows of a run's ``metrics.jsonl``; a torn last line (a killed run) is skipped, not fatal."""
    rows = []
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"training metrics not found: {path}")
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line:
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def _smooth(y: np.ndarray, n: int) -> np.ndarray:
    if len(y) < 3 or n < 2:
        return y
    n = min(n, len(y))
    kernel = np.ones(n) / n
    padded = np.concatenate([np.full(n // 2, y[0]), y, np.full(n - 1 - n // 2, y[-1])])
    return np.convolve(padded, kernel, mode="valid")


def training_curves(metrics_jsonl: str | Path, path: str | Path) -> Path:
    """Three panels: training loss, validation AbsRel (median-scaled), kept fraction of each mask."""
    rows = read_metrics_jsonl(metrics_jsonl)
    train = [r for r in rows if "loss" in r]
    val = [r for r in rows if "val/abs_rel" in r]
    if not train:
        raise ValueError(f"{metrics_jsonl}: no training rows")
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.4))
    steps = np.array([r["step"] for r in train], dtype=float)
    loss = np.array([r["loss"] for r in train], dtype=float)
    axes[0].plot(steps, loss, color="0.75", lw=0.8, label="per logged step")
    axes[0].plot(steps, _smooth(loss, 9), color="C0", label="moving mean")
    axes[0].set_title("training loss (Eq. 12)", fontsize=10)
    axes[0].legend(fontsize=7)
    if val:
        axes[1].plot([r["step"] for r in val], [r["val/abs_rel"] for r in val], "o-", color="C3")
    else:
        axes[1].text(0.5, 0.5, "no validation yet", ha="center", va="center", transform=axes[1].transAxes)
    axes[1].set_title("validation AbsRel (median-scaled)", fontsize=10)
    mask_keys = sorted(k for k in train[-1] if k.startswith("mask_") and k.endswith("/scale0"))
    for key in mask_keys:
        values = np.array([r.get(key, math.nan) for r in train], dtype=float)
        axes[2].plot(steps, _smooth(values, 9), label=key[5:-7])
    axes[2].set_title("kept fraction of pixels per mask (scale 0)", fontsize=10)
    if mask_keys:
        axes[2].legend(fontsize=7)
    for ax in axes:
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, path)


def metric_bars(
    names: Sequence[str],
    values: Sequence[float],
    errors: Sequence[float] | None,
    path: str | Path,
    ylabel: str,
    reference: float | None = None,
    reference_label: str = "",
) -> Path:
    """One bar per variant with an optional error bar and a dashed reference line."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(1.4 * len(names) + 2.5, 3.2))
    x = np.arange(len(names))
    ax.bar(x, values, yerr=errors, color=[f"C{i}" for i in range(len(names))], capsize=4)
    if reference is not None and math.isfinite(reference):
        ax.axhline(reference, color="0.3", ls="--", lw=1, label=reference_label)
        ax.legend(fontsize=8)
    ax.set_xticks(x, names)
    ax.set_ylabel(ylabel)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, path)
