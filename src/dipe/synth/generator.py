"""Write a synthetic benchmark to disk in the format of :mod:`dipe.data.synth`.

Each sequence is rendered into ``OUT/<split>/.<seq>.tmp`` and renamed when complete; ``dataset.json``
is written last, so a folder without it is an interrupted run (``--overwrite`` cleans it up). Work is
split into chunks of frames; a chunk rebuilds its sequence's scene from the seed, so chunks can run in
any process and the bytes do not depend on how many workers there were.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from dipe import __version__
from dipe.atomic import make_folder
from dipe.data.calib import write_calib, write_poses
from dipe.data.synth import DEPTH_SCALE, write_depth_png
from dipe.geometry import intrinsics_to_integer_centres
from dipe.synth.config import SPLITS, SynthConfig
from dipe.synth.render import RenderedFrame, render_frame
from dipe.synth.scene import Scene, build_scene
from dipe.synth.statistics import motion_statistics

__all__ = [
    "GENERATOR_VERSION",
    "ONCOMING_RANGE",
    "generate",
    "intrinsics",
    "motion_summary",
    "render_sequence",
    "sequence_name",
    "sequence_scene",
]

GENERATOR_VERSION = "1.0"
ONCOMING_RANGE = (5.0, 40.0)  # metres: "a frame shows an oncoming car" when one is visible in this range
DEPTH_BINS = [0, 5, 10, 15, 20, 25, 30, 40, 50, 60, 80, 120, 256]
LABEL_NAMES = {0: "static", 1: "same-direction mover", 2: "oncoming", 3: "other mover"}
_CHUNK = 10


def sequence_name(index: int) -> str:
    return f"{index:03d}"


def intrinsics(config: SynthConfig) -> np.ndarray:
    """Pixel intrinsics ``[3, 3]`` in the continuous convention of :mod:`dipe.geometry`."""
    W, H = config.width, config.height
    return np.array([[config.fx_norm * W, 0, 0.5 * W], [0, config.fy_norm * H, 0.5 * H], [0, 0, 1]], np.float64)


def sequence_scene(config: SynthConfig, split: str, index: int) -> Scene:
    """The scene of one sequence: a pure function of ``(seed, split, index)`` and the parameters."""
    entropy = [config.seed, SPLITS.index(split), index]
    rng = np.random.default_rng(np.random.SeedSequence(entropy))
    # what another traffic density adds or removes: a stream of its own (the seed sequence's first child)
    traffic_rng = np.random.default_rng(np.random.SeedSequence(entropy, spawn_key=(0,)))
    # the road and camera of ego_motion "varied": the second child, so "straight" keeps every draw it had
    motion_rng = np.random.default_rng(np.random.SeedSequence(entropy, spawn_key=(1,)))
    return build_scene(config, config.frames(split), rng, traffic_rng, motion_rng)


def render_sequence(
    config: SynthConfig, split: str, index: int, frames: range | None = None
) -> Iterator[RenderedFrame]:
    """Render frames of one sequence in memory (the tests and the preview use this)."""
    scene = sequence_scene(config, split, index)
    K = intrinsics(config)
    rays: dict = {}
    for t in frames if frames is not None else range(config.frames(split)):
        yield render_frame(scene, t, K, config.width, config.height, config.supersample, rays)


@dataclass(frozen=True)
class _Chunk:
    split: str
    index: int
    start: int
    stop: int
    folder: str


def frame_statistics(frame: RenderedFrame) -> dict:
    """Per-frame numbers that dataset.json aggregates."""
    H, W = frame.depth.shape
    lo, hi = ONCOMING_RANGE
    oncoming = (frame.motion == 2) & (frame.depth >= lo) & (frame.depth <= hi)
    valid = frame.depth > 0
    hist, _ = np.histogram(frame.depth[valid], bins=DEPTH_BINS)
    return {
        "oncoming": bool(oncoming.sum() >= max(1, int(0.001 * H * W))),
        "labels": np.bincount(frame.motion.reshape(-1), minlength=4)[:4].tolist(),
        "hist": hist.tolist(),
        "sky": int((~valid).sum()),
    }


def _render_chunk(config: SynthConfig, chunk: _Chunk) -> list[dict]:
    torch.set_num_threads(1)
    folder = Path(chunk.folder)
    stats = []
    for t, frame in zip(
        range(chunk.start, chunk.stop),
        render_sequence(config, chunk.split, chunk.index, range(chunk.start, chunk.stop)),
        strict=True,
    ):
        name = f"{t:06d}.png"
        Image.fromarray(frame.image, mode="RGB").save(folder / "image" / name, format="PNG")
        write_depth_png(folder / "depth" / name, frame.depth)
        Image.fromarray(frame.motion, mode="L").save(folder / "motion" / name, format="PNG")
        stats.append(frame_statistics(frame))
    return stats


def motion_summary(config: SynthConfig) -> dict[str, dict[str, dict[str, float]]]:
    """:func:`dipe.synth.statistics.motion_statistics` of every sequence, ``{split: {sequence: stats}}``
    (from the scenes' poses: nothing is rendered); sequences shorter than a snippet are left out."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for split in SPLITS:
        if config.frames(split) < 5:
            continue
        out[split] = {
            sequence_name(i): {
                k: round(v, 5) for k, v in motion_statistics(sequence_scene(config, split, i).camera.poses()).items()
            }
            for i in range(config.sequences(split))
        }
    return out


def _looks_like_output(out: Path) -> bool:
    names = {p.name for p in out.iterdir()}
    return "dataset.json" in names or bool(names & set(SPLITS))


def _prepare_output(out: Path, overwrite: bool) -> None:
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"output {out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise FileExistsError(f"output folder {out} is not empty; pass --overwrite to replace it")
        if not _looks_like_output(out):
            raise FileExistsError(
                f"refusing to overwrite {out}: it is not empty and does not look like a dipe synth output "
                "(no dataset.json, no train/val/test folders)"
            )
        for p in out.iterdir():
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
    make_folder(out)


def _aggregate(per_frame: list[dict]) -> dict:
    if not per_frame:
        return {"frames": 0}
    n = len(per_frame)
    labels = np.sum([s["labels"] for s in per_frame], axis=0)
    hist = np.sum([s["hist"] for s in per_frame], axis=0)
    sky = sum(s["sky"] for s in per_frame)
    total = int(labels.sum())
    return {
        "frames": n,
        "frames_with_oncoming_5_40m": int(sum(s["oncoming"] for s in per_frame)),
        "fraction_with_oncoming_5_40m": round(sum(s["oncoming"] for s in per_frame) / n, 4),
        "label_pixel_fraction": {LABEL_NAMES[k]: round(float(labels[k]) / total, 5) for k in range(4)},
        "mover_pixel_fraction": round(float(labels[1:].sum()) / total, 5),
        "sky_pixel_fraction": round(sky / total, 5),
        "depth_histogram": {"bin_edges_m": DEPTH_BINS, "pixels": hist.astype(int).tolist()},
    }


def generate(
    out: str | Path,
    config: SynthConfig,
    overwrite: bool = False,
    progress: bool = True,
    workers: int = 1,
) -> Path:
    """Render every split of ``config`` into ``out`` and return ``out``.

    Checks the config and the output folder before any rendering. ``workers > 1`` renders chunks of
    frames in parallel processes (same bytes as one worker).
    """
    config.validate()
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise ValueError(f"workers must be an integer >= 0 (0 = one per CPU), got {workers!r}")
    if workers == 0:
        workers = max(1, min(os.cpu_count() or 1, 8))
    out = Path(out)
    _prepare_output(out, overwrite)

    K = intrinsics(config)
    chunks: list[_Chunk] = []
    sequences: dict[str, list[str]] = {s: [] for s in SPLITS}
    pending: dict[tuple[str, int], int] = {}
    for split in SPLITS:
        (out / split).mkdir(exist_ok=True)
        for index in range(config.sequences(split)):
            name = sequence_name(index)
            sequences[split].append(name)
            tmp = out / split / f".{name}.tmp"
            for kind in ("image", "depth", "motion"):
                (tmp / kind).mkdir(parents=True, exist_ok=True)
            n = config.frames(split)
            for start in range(0, n, _CHUNK):
                chunks.append(_Chunk(split, index, start, min(n, start + _CHUNK), str(tmp)))
            pending[(split, index)] = -(-n // _CHUNK)

    stats: dict[tuple[str, int], dict[int, list[dict]]] = {key: {} for key in pending}

    def finish(chunk: _Chunk, chunk_stats: list[dict]) -> None:
        key = (chunk.split, chunk.index)
        stats[key][chunk.start] = chunk_stats
        pending[key] -= 1
        if pending[key] == 0:
            tmp = Path(chunk.folder)
            scene = sequence_scene(config, chunk.split, chunk.index)
            write_poses(tmp / "poses.txt", scene.camera.poses())
            write_calib(tmp / "calib.txt", intrinsics_to_integer_centres(torch.from_numpy(K)).numpy(), key="P2")
            tmp.rename(out / chunk.split / sequence_name(chunk.index))

    bar = None
    if progress:
        from tqdm import tqdm

        # disable=None: no bar when the output is not a terminal (a log file would get one line of carriage returns)
        bar = tqdm(total=config.total_frames, unit="frame", desc=f"dipe synth {out.name}", dynamic_ncols=True,
                   disable=None)
    try:
        if workers == 1:
            for chunk in chunks:
                finish(chunk, _render_chunk(config, chunk))
                if bar is not None:
                    bar.update(chunk.stop - chunk.start)
        else:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                futures = [(chunk, pool.submit(_render_chunk, config, chunk)) for chunk in chunks]
                try:
                    for chunk, future in futures:
                        finish(chunk, future.result())
                        if bar is not None:
                            bar.update(chunk.stop - chunk.start)
                except BaseException:
                    for _, future in futures:
                        future.cancel()
                    raise
    except BaseException:
        for split in SPLITS:
            for tmp in (out / split).glob(".*.tmp"):
                shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        if bar is not None:
            bar.close()

    per_split = {}
    everything: list[dict] = []
    for split in SPLITS:
        frames = [
            s
            for index in range(config.sequences(split))
            for start in sorted(stats[(split, index)])
            for s in stats[(split, index)][start]
        ]
        per_split[split] = _aggregate(frames)
        everything += frames
    motion = motion_summary(config)
    K_norm = K / np.array([[config.width], [config.height], [1.0]])
    meta = {
        "format": "dipe-synth",
        "generator": "dipe.synth",
        "version": GENERATOR_VERSION,
        "dipe_version": __version__,
        "seed": config.seed,
        "width": config.width,
        "height": config.height,
        "parameters": config.to_dict(),
        "K_norm": K_norm.round(12).tolist(),
        "depth_png_scale": DEPTH_SCALE,
        "motion_labels": {str(k): v for k, v in LABEL_NAMES.items()},
        "oncoming_range_m": list(ONCOMING_RANGE),
        "traffic": config.traffic,
        "splits": sequences,
        "frames_per_sequence": {s: config.frames(s) for s in SPLITS},
        "statistics": {"all": _aggregate(everything), **per_split},
        "ego_motion": config.ego_motion,
        "motion_statistics": motion,
    }
    tmp_meta = out / ".dataset.json.tmp"
    tmp_meta.write_text(json.dumps(meta, indent=2) + "\n")
    tmp_meta.rename(out / "dataset.json")
    return out
