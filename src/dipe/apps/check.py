"""``dipe check``: the data check of :mod:`dipe.data.check` as a report folder.

Writes ``OUT/check.md`` (the table, findings and verdict, as printed), ``OUT/check.json`` (every number,
including the per-frame measures) and ``OUT/motion.png`` (motion and brightness over time, one line per
sequence, with the static thresholds) and ``OUT/trajectory.png`` (the two-view geometry's camera path), each
atomically.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from dipe.atomic import atomic_write, atomic_write_text, make_folder
from dipe.data.check import DataCheck, check_data
from dipe.data.measure import EXPOSURE_JUMP, NEAR_STATIC_MOTION, STATIC_MOTION

__all__ = ["plot_motion", "run_check", "write_check"]


def plot_motion(report: DataCheck, path: str | Path) -> Path:
    """Motion between neighbouring frames (top) and mean brightness (bottom) against the frame number."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 5), dpi=100)
    ax, bx = fig.subplots(2, 1, sharex=True)
    for s in report.sequences:
        if s.measures is None or len(s.measures) == 0:
            continue
        frames = np.arange(len(s.measures)) * s.stride
        ax.plot(frames[1:], s.measures.motion, lw=1.2, label=s.name)
        bx.plot(frames, s.measures.brightness, lw=1.2, label=s.name)
    ax.axhline(STATIC_MOTION, color="tab:red", ls="--", lw=1, label=f"static (< {STATIC_MOTION})")
    ax.axhline(NEAR_STATIC_MOTION, color="tab:orange", ls=":", lw=1, label=f"near-static (< {NEAR_STATIC_MOTION})")
    if report.min_motion is not None:
        ax.axhline(report.min_motion, color="k", ls="-.", lw=1, label=f"min_motion {report.min_motion}")
    ax.set_ylabel("motion (grey levels)")
    ax.set_ylim(bottom=0)
    ax.set_title(f"{report.source}: {report.verdict}")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=7)
    bx.set_ylabel("mean brightness")
    bx.set_xlabel(f"frame (exposure jump: a step > {EXPOSURE_JUMP} grey levels)")
    bx.grid(True, alpha=0.3)
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", bbox_inches="tight"))
    return Path(path)


def plot_geometry_trajectory(report: DataCheck, path: str | Path) -> Path:
    """Top view of each sequence's two-view trajectory (steps of unit length: direction only)."""
    from dipe.visual import plot_top_view

    styles = ["b-", "g-", "m-", "c-", "y-"]
    curves = [
        (f"{s.name} (two-view geometry, unit steps)", s.geometry.trajectory, styles[i % len(styles)])
        for i, s in enumerate(report.sequences)
        if s.geometry is not None and s.geometry.pairs
    ]
    plot_top_view(path, curves, f"{report.source}: camera path from two-view geometry", unit="unit steps")
    return Path(path)


def write_check(report: DataCheck, out: str | Path) -> dict[str, Path]:
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"--out must be a folder: {out}")
    make_folder(out)
    files = {"md": out / "check.md", "json": out / "check.json", "png": out / "motion.png"}
    atomic_write_text(files["md"], report.markdown())
    atomic_write_text(files["json"], json.dumps(report.to_dict(), indent=1) + "\n")
    plot_motion(report, files["png"])
    if any(s.geometry is not None and s.geometry.pairs for s in report.sequences):
        files["trajectory"] = plot_geometry_trajectory(report, out / "trajectory.png")
    return files


def run_check(
    data: str | Path,
    out: str | Path,
    dataset: str | None = None,
    offsets: tuple[int, ...] = (0, -1, 1),
    options: dict[str, Any] | None = None,
    split: str | None = None,
    height: int | None = None,
    width: int | None = None,
    geometry: bool = True,
) -> tuple[DataCheck, dict[str, Path]]:
    """Check ``data`` and write the report folder ``out``."""
    report = check_data(data, dataset, offsets, options, split, height, width, geometry=geometry)
    return report, write_check(report, out)
