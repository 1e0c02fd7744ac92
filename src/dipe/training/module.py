"""The Lightning module: networks, optimiser and schedule; each step is :func:`compute_losses`.

Checkpoints written by Lightning carry, besides weights, optimiser, scheduler and loop state, the run's
config as a plain dict (``"dipe_config"``) and the package version (``"dipe_version"``), so that
inference needs nothing but the file.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import lightning as L
import torch
import torch.nn.functional as F
from torch import Tensor

from dipe import __version__
from dipe.config import RunConfig, config_from_dict, config_to_dict
from dipe.data.sample import Batch
from dipe.evaluation.metrics import DEPTH_METRICS
from dipe.geometry import disp_to_depth
from dipe.models.coarse_conv import use_coarse_conv
from dipe.models.factory import build_networks
from dipe.models.state import strip_compile_prefix  # re-exported: the name training code has used
from dipe.objective import ObjectiveConfig, dipe_objective
from dipe.training.step import StepOutput, compute_losses

__all__ = [
    "DiPEModule",
    "NonFiniteLossError",
    "objective_for_step",
    "step_scalars",
    "strip_compile_prefix",
    "validation_depth_metrics",
]


class NonFiniteLossError(RuntimeError):
    """The loss became NaN or infinite: training stops; the last good checkpoint stays on disk."""


def objective_for_step(config: RunConfig, step: int) -> ObjectiveConfig:
    """The objective optimised at ``step``: the configured one, without the auto-mask during the first
    ``trainer.auto_mask_warmup_steps`` steps and without the outlier mask during the first
    ``trainer.outlier_warmup_steps``. ``step`` is the global step, which a resumed run restores, so a
    schedule switches at the same step whether or not the run was interrupted.

    Why: from scratch, the auto-mask keeps only pixels where the current warp already beats the unwarped
    source, and the loss is the mean over kept pixels; a pose network that starts with a wrong motion is
    then trained on exactly the pixels that agree with it and stays wrong (on the synthetic benchmark its
    translations point nowhere after hundreds of steps, even with ground-truth depth). Without the
    auto-mask it finds the motion in tens of steps; once it has, the auto-mask helps (docs/results.md).
    The outlier warm-up tests the reading of the from-scratch study: that the outlier mask hurts while
    the networks are still far off (it then drops correctly explained static scene too), not later.
    """
    objective = config.objective
    off: dict[str, bool] = {}
    if step < config.trainer.auto_mask_warmup_steps and objective.auto_mask:
        off["auto_mask"] = False
    if step < config.trainer.outlier_warmup_steps and objective.outlier_mask:
        off["outlier_mask"] = False
    return dataclasses.replace(objective, **off) if off else objective


def warmup_factor(step: int, warmup_steps: int) -> float:
    """The lr multiplier of ``optim.warmup_steps`` at global ``step``: (step + 1) / N for the first N
    steps, then 1 (a function of the step only, so a resumed run continues the same ramp)."""
    return 1.0 if step >= warmup_steps else (step + 1) / warmup_steps


def cooldown_steps(max_steps: int, fraction: float) -> int:
    """How many of the run's last steps ``optim.cooldown_fraction`` decays over (at least one when > 0)."""
    return 0 if fraction <= 0 or max_steps < 1 else max(1, round(fraction * max_steps))


def cooldown_factor(step: int, max_steps: int, fraction: float) -> float:
    """The lr multiplier of the cool-down at global ``step``: 1 until the last N steps, then (max_steps - step) / N,
    so the first of them runs at the full lr and the last at 1/N of it."""
    n = cooldown_steps(max_steps, fraction)
    if n == 0 or step < max_steps - n:
        return 1.0
    return max(max_steps - step, 1) / n


def lr_factor(step: int, config: RunConfig) -> float:
    """Warm-up times cool-down: both functions of the global step only, so a resumed run continues them."""
    o = config.optim
    return warmup_factor(step, o.warmup_steps) * cooldown_factor(step, config.trainer.max_steps, o.cooldown_fraction)


def step_scalars(out: StepOutput) -> dict[str, Tensor]:
    """Detached scalars of one step, named for TensorBoard: losses per scale and mask kept-fractions."""
    o = out.objective
    scalars: dict[str, Tensor] = {"loss": out.loss.detach()}
    for r, (pe, es) in enumerate(zip(o.photometric, o.smoothness, strict=False)):
        scalars[f"photometric/scale{r}"] = pe.detach()
        scalars[f"smoothness/scale{r}"] = es.detach()
    for name, per_scale in o.mask_fractions.items():
        for r, frac in enumerate(per_scale):
            scalars[f"mask_{name}/scale{r}"] = frac.detach()
    if out.teacher_loss is not None:
        scalars["pose_teacher"] = out.teacher_loss
    if out.sparse_depth_loss is not None:
        scalars["sparse_depth"] = out.sparse_depth_loss
    if out.pose_length_loss is not None:
        scalars["pose_length"] = out.pose_length_loss
    return scalars


# Below this spread of the sigmoid disparity over an image's pixels the depth network predicts one depth
# everywhere: its sigmoid saturated (at lr 5e-4 from scratch, within 10 steps for some seeds; measured
# 1e-26 on such a network, 0.09-0.13 on a healthy demo network; docs/faq.md).
COLLAPSED_SPREAD = 1e-4


def disparity_spread(disp: Tensor) -> Tensor:
    """Per image, the standard deviation of the network's sigmoid disparity ``[B, 1, H, W]`` over its pixels
    (``[B]``). Absolute, not relative: a sigmoid saturated at 0 has tiny values whose relative spread is large."""
    return disp.detach().flatten(1).double().std(1)


def collapse_message(spread: float, step: int) -> str | None:
    """The warning (console and report headline) when the last validation's mean :func:`disparity_spread`
    is below :data:`COLLAPSED_SPREAD`; None for a network whose depth varies."""
    if not spread < COLLAPSED_SPREAD:  # NaN (no validation) is not a collapse
        return None
    return (
        f"The depth network predicts one constant depth (disparity spread {spread:.1e} over the "
        f"validation images at step {step}): its sigmoid saturated and the result is meaningless. From scratch "
        "at a high learning rate this happens in the first steps; a linear warm-up prevents it "
        "(--optim.warmup_steps 100, docs/faq.md), or lower --optim.lr."
    )


def validation_depth_metrics(
    gt: Tensor, disp: Tensor, min_depth: float, max_depth: float, eval_max_depth: float = 80.0
) -> list[dict[str, float]]:
    """Depth metrics of each validation image that has ground truth, by the evaluation's own protocol.

    ``gt [B, 1, H', W']`` (0 = none), ``disp [B, 1, H, W]`` the network's sigmoid output. As in
    ``dipe evaluate depth`` (:func:`dipe.evaluation.depth.evaluate_image`, without a crop): disparity
    resized to the ground truth's size, ``1e-3 < gt < eval_max_depth`` counts, per-image median
    scaling, clamp. One numpy pass per image, cheap next to the network, and only at validation.
    """
    from dipe.evaluation.depth import DepthOptions, evaluate_image

    scaled_disp, _ = disp_to_depth(disp.detach().float(), min_depth, max_depth)
    scaled_disp = F.interpolate(scaled_disp, size=gt.shape[-2:], mode="bilinear", align_corners=False)
    preds = (1.0 / scaled_disp.clamp_min(1e-6))[:, 0].double().cpu().numpy()
    gts = gt[:, 0].double().cpu().numpy()
    options = DepthOptions(crop="none", min_depth=1e-3, max_depth=eval_max_depth)
    rows = []
    for g, p in zip(gts, preds, strict=True):
        result = evaluate_image(g, p, options)
        if result is not None:
            rows.append(result.metrics)
    return rows


class DiPEModule(L.LightningModule):
    """Depth and pose networks trained with the DiPE objective."""

    def __init__(
        self,
        config: RunConfig | dict[str, Any],
        pretrained: str | None = None,
        channels_last: bool | None = None,
        coarse_conv: bool | None = None,
    ) -> None:
        super().__init__()
        self.config = config if isinstance(config, RunConfig) else config_from_dict(config)
        self.depth_net, self.pose_net = build_networks(self.config, pretrained)
        # The loop checks the loss once per step; the networks' own finiteness checks would sync again.
        for net in (self.depth_net, self.pose_net):
            if hasattr(net, "validate"):
                net.validate = False
        self.objective_fn = dipe_objective
        t = self.config.trainer
        if channels_last is None or coarse_conv is None:  # not decided by the caller (dipe.training.run)
            from dipe.system import cpu_isa
            from dipe.training.device import resolve_channels_last, resolve_coarse_conv

            d, isa = self.config.data, cpu_isa()
            if channels_last is None:
                channels_last = resolve_channels_last(t.channels_last, isa, d.height, d.width)
            if coarse_conv is None:
                coarse_conv = resolve_coarse_conv(t.coarse_conv, isa, d.height, d.width)
        if channels_last:
            self.depth_net.to(memory_format=torch.channels_last)
            self.pose_net.to(memory_format=torch.channels_last)
        if coarse_conv:  # after the memory format: the last stage goes back to NCHW
            for net in (self.depth_net, self.pose_net):
                use_coarse_conv(net.encoder)
        if t.compile in ("objective", "all"):
            # Fuses the loss's elementwise chains (SSIM, warping, masks): one graph per scale shape.
            self.objective_fn = torch.compile(dipe_objective, dynamic=False)
        if t.compile == "all":
            # In place (nn.Module.compile): the networks stay themselves, so their weights keep their
            # names (no "_orig_mod." as torch.compile(module) would add) and a checkpoint loads and
            # resumes with any compile setting. dynamic=False with full training batches (drop_last):
            # one graph for training, one per validation batch shape (docs/gpu.md for DDP).
            self.depth_net.compile(dynamic=False)
            self.pose_net.compile(dynamic=False)
        self.last_step: StepOutput | None = None
        self._last_finite: dict[str, Tensor] = {}
        self._scalars: dict[str, Tensor] = {}
        self._bad_step: Tensor | None = None  # first step whose loss was NaN/inf (-1: none), on the device
        self._bad_value: Tensor | None = None

    @property
    def pretrained_source(self) -> str:
        return str(getattr(self.depth_net, "pretrained_source", "unknown"))

    # -- steps ------------------------------------------------------------------------------------

    def training_step(self, batch: Batch, batch_idx: int) -> Tensor:
        self.last_step = None  # the previous step's tensors must not live through this step's forward
        objective = objective_for_step(self.config, self.global_step)
        out = compute_losses(batch, self.depth_net, self.pose_net, objective, self.objective_fn)
        scalars = step_scalars(out)
        self._track_finite(out.loss.detach())
        self._scalars = scalars
        if (self.global_step + 1) % self.config.trainer.finite_check_every_n_steps == 0:
            self.check_finite()
        self.last_step = out
        n = len(batch)
        self.log("train/loss", scalars["loss"], prog_bar=True, batch_size=n)
        for key, value in scalars.items():
            if key != "loss":
                self.log(f"train/{key}", value, batch_size=n)
        self.log("train/lr", self.applied_lr(self.global_step), batch_size=n)
        if self.config.trainer.auto_mask_warmup_steps:
            self.log("train/auto_mask_on", float(objective.auto_mask), batch_size=n)
        if self.config.trainer.outlier_warmup_steps:
            self.log("train/outlier_mask_on", float(objective.outlier_mask), batch_size=n)
        return out.loss

    # -- the finite check: on the device every step, on the host every N steps and before each save --

    def _track_finite(self, loss: Tensor) -> None:
        if self._bad_step is None or self._bad_step.device != loss.device:
            self._bad_step = torch.full((), -1, dtype=torch.long, device=loss.device)
            self._bad_value = torch.zeros((), dtype=torch.float32, device=loss.device)
        first = ~torch.isfinite(loss) & (self._bad_step < 0)
        self._bad_step = torch.where(first, self.global_step, self._bad_step)
        self._bad_value = torch.where(first, loss.float(), self._bad_value)

    def check_finite(self) -> None:
        """Raise :class:`NonFiniteLossError` on EVERY process when any process saw a NaN/inf loss.

        One all-reduce of (first bad step, its loss) per process: all processes decide together and raise
        the same message, instead of one raising while the others wait in the next all-reduce.
        """
        if self._bad_step is None:
            return
        world, rank = self.trainer.world_size, self.trainer.global_rank
        state = torch.stack([self._bad_step.double(), self._bad_value.double()])
        if world > 1:  # a table of every rank's state: own row filled, summed over the processes
            table_t = torch.zeros(world, 2, dtype=torch.float64, device=state.device)
            table_t[rank] = state
            state = self.trainer.strategy.reduce(table_t, reduce_op="sum")
        table = state.reshape(-1, 2).cpu().tolist()
        bad = [(int(step), value, rank) for rank, (step, value) in enumerate(table) if step >= 0]
        if not bad:
            self._last_finite = self._scalars
            return
        step, value, _ = min(bad)
        ranks = sorted(r for s, _, r in bad if s == step)
        last = {k: v for k, v in self._last_finite.items() if "/" not in k or "scale0" in k}
        if last:
            values = torch.stack([v.float() for v in last.values()])
            if world > 1:
                values = self.trainer.strategy.reduce(values, reduce_op="mean")
            last = {k: round(float(v), 6) for k, v in zip(last, values.cpu().tolist(), strict=True)}
        where = f" on rank {', '.join(map(str, ranks))} of {world}" if world > 1 else ""
        mean = " (mean over processes)" if world > 1 and last else ""
        raise NonFiniteLossError(
            f"loss is {value} at step {step}{where} (epoch {self.current_epoch}; checked every "
            f"{self.config.trainer.finite_check_every_n_steps} steps and before each checkpoint); "
            f"last finite values{mean}: {last or 'none (first step)'}; "
            "training stopped on every process, the last good checkpoint is kept"
        )

    def on_validation_epoch_start(self) -> None:
        # per batch, on the device (no host sync): (loss * n, photometric * n, n, sum of disparity_spread)
        self._val_loss: list[Tensor] = []
        self._val_depth = [0.0] * (len(DEPTH_METRICS) + 1)  # sums of each metric over images, and their count

    def validation_step(self, batch: Batch, batch_idx: int) -> None:
        out = compute_losses(batch, self.depth_net, self.pose_net, self.config.objective, self.objective_fn)
        n = float(len(batch))
        loss, photometric = out.loss.detach().double(), out.objective.photometric[0].detach().double()
        spread = disparity_spread(out.disps[0]).sum()
        self._val_loss.append(torch.stack([loss * n, photometric * n, torch.ones_like(loss) * n, spread]))
        if batch.depth is not None:
            o = self.config.objective
            rows = validation_depth_metrics(
                batch.depth, out.disps[0], o.min_depth, o.max_depth, self.config.data.eval_max_depth
            )
            for i, name in enumerate(DEPTH_METRICS):
                self._val_depth[i] += sum(r[name] for r in rows)
            self._val_depth[-1] += len(rows)

    def on_validation_epoch_end(self) -> None:
        """Means over ALL validation samples: each process holds a shard (dipe.training.data), so sums and
        counts are added over the processes (one all-reduce), then divided: exact for uneven shards,
        where averaging per-process means (or Lightning's weighted sync, which rounds an integer mean
        of the counts) is not."""
        loss = torch.stack(self._val_loss).sum(0) if self._val_loss else torch.zeros(4, dtype=torch.float64)
        depth = torch.as_tensor(self._val_depth, dtype=torch.float64)
        totals = torch.cat([loss.to(self.device), depth.to(self.device)])
        if self.trainer.world_size > 1:
            totals = self.trainer.strategy.reduce(totals, reduce_op="sum")
        t = totals.cpu().tolist()
        # The values are now the same on every process (sync_dist only keeps Lightning's check quiet).
        if t[2] > 0:
            self.log("val/loss", t[0] / t[2], prog_bar=True, sync_dist=True)
            self.log("val/photometric", t[1] / t[2], sync_dist=True)
            self.log("val/disp_spread", t[3] / t[2], sync_dist=True)
        count = t[-1]
        if count > 0:
            for i, name in enumerate(DEPTH_METRICS):
                self.log(f"val/{name}", t[4 + i] / count, prog_bar=name == "abs_rel", sync_dist=True)

    # -- optimiser and checkpoint -------------------------------------------------------------------

    def configure_optimizers(self) -> dict:
        o = self.config.optim
        params = list(self.parameters())
        groups: list[dict[str, Any]] = [{"params": params}]
        decoder = getattr(self.pose_net, "decoder", None)
        if o.pose_decoder_lr_scale != 1.0 and decoder is not None:
            fast = {id(p) for p in decoder.parameters()}
            groups = [
                {"params": [p for p in params if id(p) not in fast]},
                {"params": [p for p in params if id(p) in fast], "lr": o.lr * o.pose_decoder_lr_scale},
            ]
        optimiser = torch.optim.Adam(
            groups, lr=o.lr, betas=(o.beta1, o.beta2), weight_decay=o.weight_decay, fused=o.fused
        )
        scheduler = torch.optim.lr_scheduler.MultiStepLR(
            optimiser, milestones=list(o.milestones), gamma=o.gamma
        )
        # interval "epoch": Lightning steps it at the END of each epoch, so epochs 0-14 run at lr.
        return {
            "optimizer": optimiser,
            "lr_scheduler": {"scheduler": scheduler, "interval": "epoch", "frequency": 1},
        }

    def applied_lr(self, step: int) -> float:
        """The lr the first group's update uses at global ``step``: the scheduled one times ``lr_factor``."""
        scheduled = self.trainer.optimizers[0].param_groups[0]["lr"]
        return float(scheduled) * lr_factor(step, self.config)

    def optimizer_step(self, epoch, batch_idx, optimizer, optimizer_closure=None) -> None:
        """The scheduled step, with the warm-up's and cool-down's factor (``lr_factor``) applied to this step
        only: every group's lr is scaled and restored after, so the epoch schedule and a resumed run (which
        restores the global step) see the unscaled values."""
        factor = lr_factor(self.global_step, self.config)
        if factor == 1.0:
            optimizer.step(closure=optimizer_closure)
            return
        scheduled = [group["lr"] for group in optimizer.param_groups]
        for group in optimizer.param_groups:
            group["lr"] *= factor
        try:
            optimizer.step(closure=optimizer_closure)
        finally:
            for group, lr in zip(optimizer.param_groups, scheduled, strict=True):
                group["lr"] = lr

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        if self.trainer.state.fn == "fit":
            self.check_finite()  # never write NaN weights as the "last good" checkpoint
        checkpoint["dipe_config"] = config_to_dict(self.config)
        checkpoint["dipe_version"] = __version__

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        # Runs before the weights are loaded: a checkpoint of torch.compile(module) (older dipe with
        # trainer.compile: all) names its weights "depth_net._orig_mod.*"; these are the same weights.
        checkpoint["state_dict"] = strip_compile_prefix(checkpoint["state_dict"])
