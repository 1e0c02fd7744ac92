"""What happens around the loop, kept out of the loss code: throughput, images of masks and warps, the
photometric-error distributions of fixed validation samples (the paper's Fig. 3), a per-step metrics
file and a one-line summary per epoch. The checkpoint callbacks live in :mod:`dipe.training.checkpoints`,
the run's clock (speed and expected end, the whole-run progress bar, the time cap) in
:mod:`dipe.training.progress`; both are re-exported here.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from lightning.pytorch.utilities import rank_zero_only
from torch import Tensor
from torch.utils.data import Dataset

from dipe.atomic import atomic_write, atomic_write_bytes, make_folder
from dipe.data.sample import collate
from dipe.training.checkpoints import AtomicCheckpointIO, AtomicModelCheckpoint, FinalCheckpoint
from dipe.training.progress import RunClock, StepProgressBar, TimeCap
from dipe.training.step import compute_losses

__all__ = [
    "AtomicCheckpointIO",
    "AtomicModelCheckpoint",
    "EpochSummary",
    "ErrorHistograms",
    "FinalCheckpoint",
    "ImageLogger",
    "MetricsFile",
    "RunClock",
    "StepProgressBar",
    "Throughput",
    "TimeCap",
    "tensorboard_writer",
]


def tensorboard_writer(trainer: L.Trainer) -> Any | None:
    """The SummaryWriter of the run's TensorBoard logger, or None."""
    from lightning.pytorch.loggers import TensorBoardLogger

    for logger in trainer.loggers:
        if isinstance(logger, TensorBoardLogger):
            return logger.experiment
    return None


class Throughput(L.Callback):
    """Samples per second over all processes (global batch / step time), shown in the progress bar."""

    def __init__(self) -> None:
        self._t0: float | None = None
        self._samples = 0
        self.samples_per_s = float("nan")
        self._epoch_t0 = time.perf_counter()
        self._epoch_samples = 0

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._t0 = None
        self._epoch_t0 = time.perf_counter()
        self._epoch_samples = 0

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        now = time.perf_counter()
        n = len(batch) * trainer.world_size
        self._epoch_samples += n
        if self._t0 is None:  # the first batch includes start-up: not timed
            self._t0 = now
            return
        self._samples += n
        elapsed = now - self._t0
        if elapsed > 0:
            self.samples_per_s = self._samples / elapsed
            pl_module.log("train/samples_per_s", self.samples_per_s, prog_bar=True, batch_size=len(batch))
        if elapsed > 30:  # a moving window, so the bar follows changes in speed
            self._t0, self._samples = now, 0

    @property
    def epoch_samples_per_s(self) -> float:
        dt = time.perf_counter() - self._epoch_t0
        return self._epoch_samples / dt if dt > 0 else float("nan")


class MetricsFile(L.Callback):
    """Append the logged training scalars to ``metrics.jsonl`` every ``every_n_steps`` (rank 0).

    Training rows hold global rank 0's values (its own batch; not averaged over processes) and say so
    (``"rank": 0``); validation rows hold the metrics over all validation samples, sharded across the
    processes and reduced (``"rank": "all"``).

    Plain text that survives a kill: what a resumed run continues and what tests compare.
    """

    def __init__(self, path: Path, every_n_steps: int = 50) -> None:
        self.path = Path(path)
        self.every_n_steps = every_n_steps

    @rank_zero_only
    def _write(self, row: dict[str, Any]) -> None:
        make_folder(self.path.parent)
        with open(self.path, "a") as f:
            f.write(json.dumps(row) + "\n")

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        step = trainer.global_step
        if not trainer.is_global_zero or (step % self.every_n_steps and step != 1):
            return  # the float() reads below sync with the device: only where and when a row is written
        out = getattr(pl_module, "last_step", None)
        if out is None:
            return
        from dipe.training.module import step_scalars

        row: dict[str, Any] = {"step": step, "epoch": trainer.current_epoch, "rank": 0}
        row.update({k: float(v) for k, v in step_scalars(out).items()})
        row["lr"] = pl_module.applied_lr(step - 1)  # the step just taken (global_step counts it already)
        self._write(row)

    def on_validation_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        # (not on_validation_epoch_end: the module reduces and logs its metrics in that hook, after callbacks)
        if trainer.sanity_checking:
            return
        if not trainer.is_global_zero:
            return
        row: dict[str, Any] = {"step": trainer.global_step, "epoch": trainer.current_epoch, "rank": "all"}
        row.update({k: float(v) for k, v in trainer.callback_metrics.items() if k.startswith("val/")})
        if len(row) > 3:
            self._write(row)


def _colourise(disp: Tensor) -> Tensor:
    """``[B, 1, H, W]`` -> ``[B, 3, H, W]`` with matplotlib's magma, normalised per image."""
    from matplotlib import colormaps

    d = disp.float()
    lo = d.amin(dim=(1, 2, 3), keepdim=True)
    hi = d.amax(dim=(1, 2, 3), keepdim=True)
    d = ((d - lo) / (hi - lo).clamp_min(1e-8)).squeeze(1).cpu().numpy()
    rgb = colormaps["magma"](d)[..., :3]
    return torch.from_numpy(rgb).permute(0, 3, 1, 2).float()


class ImageLogger(L.Callback):
    """Every ``every_n_steps``: target, warped sources, disparity and each mask (scale 0) to TensorBoard."""

    def __init__(self, every_n_steps: int = 500, num_images: int = 2) -> None:
        self.every_n_steps = every_n_steps
        self.num_images = num_images

    @rank_zero_only
    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if not self.every_n_steps or not self.num_images or trainer.global_step % self.every_n_steps:
            return
        writer = tensorboard_writer(trainer)
        out = getattr(pl_module, "last_step", None)
        if writer is None or out is None:
            return
        k = min(self.num_images, len(batch))
        step = trainer.global_step
        terms = out.objective.scales[0]
        writer.add_images("images/target", batch.frames[:k, batch.target_index].float().cpu(), step)
        for j, offset in enumerate(batch.source_offsets):
            writer.add_images(f"images/warped_{offset:+d}", terms.warped[:k, j].float().clamp(0, 1).cpu(), step)
        writer.add_images("images/disparity", _colourise(out.disps[0][:k].detach()), step)
        for name, mask in terms.masks.items():
            for j, offset in enumerate(batch.source_offsets):
                writer.add_images(f"masks/{name}_{offset:+d}", mask[:k, j].float().cpu(), step)


class ErrorHistograms(L.Callback):
    """The distribution of per-pixel photometric errors (scale 0, all source views) of fixed validation
    samples, before training and after every validation: TensorBoard histograms and a PNG figure
    ``figures/error_histograms.png`` with one curve per point of training (the paper's Fig. 3), plus the
    numbers in ``figures/error_histograms.json``."""

    def __init__(
        self,
        dataset: Dataset | None,
        figure_dir: Path,
        num_samples: int = 4,
        bins: int = 50,
        max_error: float = 0.5,
    ) -> None:
        self.dataset = dataset
        self.figure_dir = Path(figure_dir)
        self.num_samples = num_samples
        self.edges = np.linspace(0.0, max_error, bins + 1)
        self.history: list[dict[str, Any]] = []

    def state_dict(self) -> dict[str, Any]:
        return {"history": self.history}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.history = list(state_dict.get("history", []))

    def _samples(self):
        if self.dataset is None or not self.num_samples:
            return None
        n = min(self.num_samples, len(self.dataset))  # type: ignore[arg-type]
        return collate([self.dataset[i] for i in range(n)]) if n else None

    @torch.no_grad()
    def _measure(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        batch = self._samples()
        if batch is None:
            return
        was_training = pl_module.training
        pl_module.eval()
        try:
            batch = batch.to(pl_module.device)
            out = compute_losses(batch, pl_module.depth_net, pl_module.pose_net, pl_module.config.objective)
        finally:
            pl_module.train(was_training)
        terms = out.objective.scales[0]
        errors = terms.errors.float().flatten().cpu().numpy()
        final = terms.masks["final"].flatten().cpu().numpy()
        counts, _ = np.histogram(np.clip(errors, 0, self.edges[-1]), bins=self.edges)
        kept, _ = np.histogram(np.clip(errors[final], 0, self.edges[-1]), bins=self.edges)
        step = trainer.global_step
        self.history.append(
            {
                "step": int(step),
                "epoch": int(trainer.current_epoch),
                "counts": counts.tolist(),
                "kept": kept.tolist(),
                "mean": float(errors.mean()),
                "std": float(errors.std(ddof=1)),
            }
        )
        writer = tensorboard_writer(trainer)
        if writer is not None:
            writer.add_histogram("photometric_error/all", errors, step, bins=self.edges)
            if final.any():
                writer.add_histogram("photometric_error/kept", errors[final], step, bins=self.edges)
        self._save_figure()

    def _save_figure(self) -> None:
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        make_folder(self.figure_dir)
        centres = 0.5 * (self.edges[1:] + self.edges[:-1])
        width = self.edges[1] - self.edges[0]
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
        colours = plt.cm.viridis(np.linspace(0, 1, max(len(self.history), 2)))
        for row, colour in zip(self.history, colours, strict=False):
            for ax, key in zip(axes, ("counts", "kept"), strict=False):
                counts = np.asarray(row[key], dtype=float)
                density = counts / max(counts.sum() * width, 1e-12)
                ax.plot(centres, density, color=colour, label=f"step {row['step']}")
        axes[0].set_title("photometric error, all pixels (scale 0)")
        axes[1].set_title("pixels kept by the final mask")
        for ax in axes:
            ax.set_xlabel("photometric error")
        axes[0].set_ylabel("density")
        axes[1].legend(fontsize=7, loc="upper right")
        fig.tight_layout()
        png = self.figure_dir / "error_histograms.png"
        try:
            atomic_write(png, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
        finally:
            plt.close(fig)
        atomic_write_bytes(
            self.figure_dir / "error_histograms.json",
            json.dumps({"edges": self.edges.tolist(), "history": self.history}).encode(),
        )

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.is_global_zero and not self.history:
            self._measure(trainer, pl_module)

    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.is_global_zero and not trainer.sanity_checking:
            self._measure(trainer, pl_module)


class EpochSummary(L.Callback):
    """One line per epoch: losses, validation metrics, learning rate, speed, elapsed time."""

    def __init__(self, throughput: Throughput | None = None, printer=print) -> None:
        self.throughput = throughput
        self.printer = printer
        self._t0 = time.perf_counter()

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._t0 = time.perf_counter()

    def _line(self, trainer: L.Trainer, pl_module: L.LightningModule) -> str:
        m = trainer.callback_metrics
        parts = [f"epoch {trainer.current_epoch + 1}/{trainer.max_epochs}", f"step {trainer.global_step}"]
        for key, label in (
            ("train/loss", "loss"),
            ("val/loss", "val_loss"),
            ("val/abs_rel", "val_abs_rel"),
            ("val/a1", "val_a1"),
        ):
            if key in m:
                parts.append(f"{label} {float(m[key]):.4f}")
        # the lr the last step used (the schedule's times the warm-up's and cool-down's factor), as MetricsFile logs it
        parts.append(f"lr {pl_module.applied_lr(max(trainer.global_step - 1, 0)):.2e}")
        if self.throughput is not None:
            parts.append(f"{self.throughput.epoch_samples_per_s:.1f} samples/s (epoch)")
        parts.append(f"{time.perf_counter() - self._t0:.0f}s")
        return " | ".join(parts)

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.is_global_zero:
            self.printer(self._line(trainer, pl_module))
