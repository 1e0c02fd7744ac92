"""Pictures for the dataset card: a preview grid (frames, depth, motion labels) and the depth histogram.

python -m dipe.synth.preview ROOT --out docs/img/synth_preview.png --hist docs/img/synth_depth_hist.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from dipe.atomic import make_folder
from dipe.data.synth import read_depth_png, read_image_png, read_motion_png

# label colours: static (none), same-direction (blue), oncoming (red), other mover (yellow)
LABEL_COLOURS = np.array([[0, 0, 0], [40, 110, 255], [255, 40, 40], [255, 210, 0]], np.uint8)


def pick_frames(root: Path, count: int = 4) -> list[tuple[str, str, int]]:
    """Frames that show the label kinds: prefer ones with an oncoming car, then other movers."""
    meta = json.loads((root / "dataset.json").read_text())
    scored = []
    for split in ("test", "val", "train"):
        for seq in meta["splits"].get(split, []):
            folder = root / split / seq / "motion"
            n = len(list(folder.iterdir()))
            for t in range(0, n, max(1, n // 10)):
                m = read_motion_png(folder / f"{t:06d}.png")
                kinds = {int(k) for k in np.unique(m)} - {0}
                score = 4 * (2 in kinds) + 2 * (3 in kinds) + (1 in kinds) + 0.001 * (m == 2).mean()
                scored.append((score, split, seq, t))
    scored.sort(key=lambda s: -s[0])
    chosen: list[tuple[str, str, int]] = []
    for _, split, seq, t in scored:
        if all((split, seq) != (c[0], c[1]) for c in chosen):
            chosen.append((split, seq, t))
        if len(chosen) == count:
            break
    return chosen


def depth_colour(depth: np.ndarray, near: float = 3.0, far: float = 80.0) -> np.ndarray:
    """Log depth in the magma colour map (near bright, far dark); no ground truth (sky) in black."""
    from matplotlib import colormaps

    d = np.clip(np.where(depth > 0, depth, far), near, far)
    scaled = 1.0 - np.log(d / near) / np.log(far / near)
    rgb = (colormaps["magma"](0.1 + 0.9 * scaled)[..., :3] * 255).astype(np.uint8)
    rgb[depth <= 0] = 0
    return rgb


def motion_overlay(image: np.ndarray, motion: np.ndarray) -> np.ndarray:
    """The frame darkened, movers painted in their label colour."""
    out = (image.astype(np.float32) * 0.45).astype(np.uint8)
    moving = motion > 0
    out[moving] = (0.3 * image[moving] + 0.7 * LABEL_COLOURS[np.clip(motion[moving], 0, 3)]).astype(np.uint8)
    return out


def make_preview(root: str | Path, out: str | Path, count: int = 4) -> Path:
    """A grid with one row per frame: image | depth | motion labels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    root = Path(root)
    frames = pick_frames(root, count)
    fig, axes = plt.subplots(len(frames), 3, figsize=(12, 1.25 * len(frames) + 0.4), squeeze=False)
    for row, (split, seq, t) in enumerate(frames):
        folder = root / split / seq
        name = f"{t:06d}.png"
        image = read_image_png(folder / "image" / name)
        depth = read_depth_png(folder / "depth" / name)
        motion = read_motion_png(folder / "motion" / name)
        panels = [image, depth_colour(depth), motion_overlay(image, motion)]
        for col, panel in enumerate(panels):
            ax = axes[row, col]
            ax.imshow(panel, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if col == 0:
                ax.set_ylabel(f"{split}/{seq}\n{t:06d}", fontsize=7)
    for col, title in enumerate(["frame", "depth (log, 3-80 m; sky black)", "motion: same dir. / oncoming / other"]):
        axes[0, col].set_title(title, fontsize=9)
    fig.tight_layout(pad=0.3)
    out = Path(out)
    make_folder(out.parent)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def make_depth_histogram(root: str | Path, out: str | Path) -> Path:
    """Bar chart of the ground-truth depth histogram stored in ``dataset.json``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    meta = json.loads((Path(root) / "dataset.json").read_text())
    hist = meta["statistics"]["all"]["depth_histogram"]
    edges = np.array(hist["bin_edges_m"], float)
    pixels = np.array(hist["pixels"], float)
    share = pixels / max(pixels.sum(), 1)
    fig, ax = plt.subplots(figsize=(6, 2.6))
    labels = [f"{int(a)}-{int(b)}" for a, b in zip(edges[:-1], edges[1:], strict=True)]
    ax.bar(range(len(share)), 100 * share, color="#4a6fa5")
    ax.set_xticks(range(len(share)), labels, rotation=45, fontsize=7)
    ax.set_xlabel("ground-truth depth (m)")
    ax.set_ylabel("% of pixels with depth")
    ax.set_title(f"{meta['width']}x{meta['height']}, {meta['statistics']['all']['frames']} frames", fontsize=9)
    fig.tight_layout()
    out = Path(out)
    make_folder(out.parent)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("root", help="a folder written by dipe synth")
    parser.add_argument("--out", required=True, help="preview PNG")
    parser.add_argument("--hist", help="depth histogram PNG")
    parser.add_argument("--count", type=int, default=4)
    args = parser.parse_args(argv)
    print(make_preview(args.root, args.out, args.count))
    if args.hist:
        print(make_depth_histogram(args.root, args.hist))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
