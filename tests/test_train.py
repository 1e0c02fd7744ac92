"""Training end to end on a tiny generated dataset (CPU): the step, the schedule, the sampler,
validation metrics, checkpoints that inference can load alone, and errors before work starts.

One short run (module fixture ``trained``) is shared by the tests that read its outputs: each run costs
start-up, validation figures and ~320 MB checkpoints, so the suite trains as little as it can.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch
from test_train_fixtures import make_tiny_dataset, tiny_overrides

from dipe.config import RunConfig, load_config
from dipe.data.sample import collate
from dipe.geometry import depth_to_disp
from dipe.training import TrainResult, compute_losses, train
from dipe.training.data import EpochSampler, build_datasets
from dipe.training.module import DiPEModule, NonFiniteLossError, validation_depth_metrics


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    # 8 training frames -> 6 samples (3 steps of 2); 4 validation frames -> 2 samples
    return make_tiny_dataset(tmp_path_factory.mktemp("tiny"), {"train": 8, "val": 4})


@dataclass
class TrainedRun:
    config: RunConfig
    result: TrainResult
    lines: list[str]
    bar: str = ""  # what the progress bar wrote

    @property
    def run(self) -> Path:
        return self.result.run_dir


@pytest.fixture(scope="module")
def trained(data_root, tmp_path_factory) -> TrainedRun:
    """2 epochs of 3 steps in bf16, validated after each, a step checkpoint every 3 steps, a progress bar."""
    import contextlib
    import io

    extra = {"trainer.max_epochs": 2, "trainer.precision": "bf16-mixed", "trainer.checkpoint_every_n_steps": 3,
             "trainer.progress_bar": True, "trainer.progress_every_n_steps": 1}
    cfg = load_config(None, tiny_overrides(data_root, tmp_path_factory.mktemp("trained") / "run", **extra))
    class Terminal(io.StringIO):  # a terminal stand-in: the tqdm bar (elsewhere: plain lines, test_train_parts)
        def isatty(self) -> bool:
            return True

    lines: list[str] = []
    bar = Terminal()
    with contextlib.redirect_stdout(bar):
        result = train(cfg, printer=lines.append)
    return TrainedRun(cfg, result, lines, bar.getvalue())


def test_schedule_is_15_epochs_at_lr_3_at_lr_over_5_2_at_lr_over_25():
    module = DiPEModule(
        load_config(None, {"data.root": "x", "model.pretrained": "scratch", "data.width": 64, "data.height": 64})
    )
    opt = module.configure_optimizers()
    optimiser, scheduler = opt["optimizer"], opt["lr_scheduler"]["scheduler"]
    assert opt["lr_scheduler"]["interval"] == "epoch"
    lrs = []
    for _ in range(20):
        lrs.append(optimiser.param_groups[0]["lr"])
        optimiser.step()
        scheduler.step()  # Lightning steps "epoch" schedulers at the end of each epoch
    assert lrs == pytest.approx([1e-4] * 15 + [2e-5] * 3 + [4e-6] * 2)


def test_sampler_shards_evenly_and_skips_trained_batches():
    ranks = [EpochSampler(11, 2, seed=3, num_replicas=2, rank=r) for r in range(2)]
    for s in ranks:
        s.set_epoch(4)
    seen = [[k.index for k in s] for s in ranks]
    assert len(seen[0]) == len(seen[1]) == 4 and not set(seen[0]) & set(seen[1])  # 2 steps of 2 per rank
    assert all(k.epoch == 4 for k in ranks[0])
    again = EpochSampler(11, 2, seed=3, num_replicas=2, rank=0, skip_batches=lambda: 1)
    again.set_epoch(4)
    assert [k.index for k in again] == seen[0][2:] and len(again) == 4


def test_overfitting_one_batch_drives_its_loss_down(data_root):
    torch.manual_seed(0)
    cfg = load_config(None, tiny_overrides(data_root, data_root / "unused"))
    module = DiPEModule(cfg)
    batch = collate([build_datasets(cfg, with_val=False).train[i] for i in (1, 4)])
    opt = torch.optim.Adam(module.parameters(), lr=5e-4)
    losses = []
    for _ in range(10):
        out = compute_losses(batch, module.depth_net, module.pose_net, cfg.objective)
        opt.zero_grad()
        out.loss.backward()
        opt.step()
        losses.append(float(out.loss.detach()))
    # measured: ~0.11 -> ~0.01 by step 10 (seeds 0-3); single steps are noisy, so average the last three
    assert sum(losses[-3:]) / 3 < 0.3 * losses[0], losses


def test_validation_depth_metrics_by_hand():
    min_depth, max_depth = 0.1, 100.0
    gt = torch.tensor([[1.0, 2.0, 3.0, 4.0], [1.0, 1.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0]]).view(3, 1, 1, 4)
    pred = torch.tensor([[2.0, 4.0, 6.0, 8.0], [1.0, 1.0, 1.0, 2.0], [1.0, 1.0, 1.0, 1.0]]).view(3, 1, 1, 4)
    disp = depth_to_disp(pred, min_depth, max_depth)
    rows = validation_depth_metrics(gt, disp, min_depth, max_depth, eval_max_depth=80.0)
    assert len(rows) == 2  # the image without ground truth is left out
    exact, off = rows
    # image 1: twice the truth, median scaling (2.5 / 5) makes it exact
    assert exact["abs_rel"] == pytest.approx(0, abs=1e-5) and exact["a1"] == 1.0
    # image 2: median scale 1; one pixel of four is 2 m for 1 m: |g-p|/g = 1 there
    assert off["abs_rel"] == pytest.approx(0.25, rel=1e-4) and off["sq_rel"] == pytest.approx(0.25, rel=1e-4)
    assert off["rmse"] == pytest.approx(0.5, rel=1e-4) and off["a1"] == 0.75 and off["a3"] == 0.75
    # ground truth beyond eval_max_depth does not count: of 30, 60, 90, 120 m only 30 and 60 are scored
    far = validation_depth_metrics(gt[:1] * 30, disp[:1], min_depth, max_depth, eval_max_depth=80.0)
    assert far[0]["abs_rel"] == pytest.approx(0, abs=1e-5)
    # a scaled prediction beyond eval_max_depth is clamped: median scale 50 turns 3 m into 150 -> 80 m
    gt2 = torch.tensor([50.0, 50.0, 50.0, 79.0]).view(1, 1, 1, 4)
    disp2 = depth_to_disp(torch.tensor([1.0, 1.0, 1.0, 3.0]).view(1, 1, 1, 4), min_depth, max_depth)
    clamped = validation_depth_metrics(gt2, disp2, min_depth, max_depth, eval_max_depth=80.0)
    assert clamped[0]["abs_rel"] == pytest.approx((1 / 79) / 4, rel=1e-3)


def test_run_reports_its_setup_and_one_line_per_epoch(trained):
    assert trained.result.global_step == 6 and trained.result.epoch == 2  # 6 samples / batch 2, 2 epochs
    lines = trained.lines
    assert any("precision bf16-mixed" in s for s in lines) and any("ImageNet weights: not loaded" in s for s in lines)
    assert any("6 training samples" in s and "2 validation samples" in s for s in lines)
    assert any("batch: 2 per process, 2 in all" in s for s in lines)
    from dipe.system import cpu_isa, usable_cores

    layout = [s for s in lines if s.strip().startswith("cpu: ")]  # the CPU's ISA and the choices made from it
    assert len(layout) == 1 and f"({cpu_isa()})" in layout[0] and f"{usable_cores()} threads" in layout[0]
    epochs = [s for s in lines if s.startswith("epoch ")]
    assert len(epochs) == 2 and "epoch 2/2" in epochs[1] and "val_abs_rel" in epochs[1]
    # After the first step (not timed) and four more: the measured speed and the expected end of the
    # run's 6 steps; at the end, why it stopped.
    speed = [s for s in lines if s.strip().startswith("measured ")]
    assert len(speed) == 1 and " steps/s (" in speed[0] and " s/step); 6 steps expected to finish at " in speed[0]
    assert " UTC (in " in speed[0] and "time cap" not in speed[0]
    r = trained.result
    assert (r.stop_reason, r.steps_planned, r.time_cap_s) == ("epochs", 6, None) and r.seconds_per_step > 0
    assert lines[-1] == "  stopped at step 6 of 6: its epochs" and not r.stopped_by_time_cap
    # One bar over the run's 6 steps (not one per 3-step epoch), so its remaining time is the run's.
    assert "/6 [" in trained.bar and "6/6 [" in trained.bar and "/3 [" not in trained.bar


def test_train_max_time_shorter_than_the_set_up_stops_before_the_first_step(data_root, tmp_path, capsys):
    """``dipe train --max-time`` counts from the start, set-up included: 1 ms is over before the first step,
    and the last line says that no step finished."""
    from dipe.cli import main

    run = tmp_path / "run"
    extra = {"trainer.max_epochs": 2, "log.tensorboard": False}
    args = [f"--{k}={v}" for k, v in tiny_overrides(data_root, run, **extra).items()]
    assert main(["train", *args, "--max-time", "0.001"]) == 0
    out = capsys.readouterr().out
    assert out.rstrip().splitlines()[-1] == (
        "dipe train: no training step finished within the time cap of 0.001 s: nothing was trained, and the speed "
        "of this machine was not measured"
    )
    assert "dipe train: done at step 0 (epoch 0); no checkpoint" in out
    assert not (run / "checkpoints" / "last.ckpt").exists()  # nothing trained, nothing to resume from


def test_stop_message_by_hand():
    from dipe.training.progress import format_duration, stop_message

    assert stop_message("time", 7, 400, 0.5, 12.0) == (
        "stopped by the time cap of 12 s at step 7 of 400: under-trained; the full run takes about 3.3 min on this "
        "machine at the measured 0.5 s/step"
    )
    assert stop_message("steps", 400, 400, 0.5) == "stopped at step 400 of 400: its steps"
    assert [format_duration(x) for x in (0.001, 42, 200, 2400, 9000)] == ["0.001 s", "42 s", "3.3 min", "40 min",
                                                                         "2.5 h"]


def test_saved_config_reloads_to_the_same_run(trained):
    assert load_config(trained.run / "config.yaml") == trained.config


def test_run_writes_metrics_histograms_and_one_checkpoint_per_saved_step(trained):
    run = trained.run
    assert (run / "figures" / "error_histograms.png").stat().st_size > 1000
    hist = json.loads((run / "figures" / "error_histograms.json").read_text())
    assert [h["step"] for h in hist["history"]] == [0, 3, 6]  # before training, after each validation
    assert all(sum(h["kept"]) <= sum(h["counts"]) for h in hist["history"])
    rows = [json.loads(s) for s in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows if "loss" in r] == [1, 2, 3, 4, 5, 6]
    assert {"loss", "photometric/scale3", "mask_outlier/scale0", "mask_final/scale0", "lr"} <= set(rows[0])
    val = [r for r in rows if "val/abs_rel" in r]
    assert [r["step"] for r in val] == [3, 6]
    for r in val:  # the plane is at a known depth: median scaling leaves the errors small but real
        assert 0 <= r["val/abs_rel"] < 1 and 0 <= r["val/a1"] <= 1 and r["val/rmse"] >= 0
    # Both checkpoint callbacks fire at step 3 and 6: one file each, and a single last.ckpt (no last-v1);
    # trainer.keep_checkpoints "last,best" (the default) keeps the newest and the best by val/abs_rel
    scores = {r["step"]: r["val/abs_rel"] for r in val}
    best = min(scores, key=lambda s: (scores[s], s))
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == sorted(
        {f"epoch={best // 3 - 1:02d}-step={best:06d}.ckpt", "epoch=01-step=000006.ckpt", "last.ckpt"}
    )
    assert (run / "checkpoints" / "last.ckpt").resolve().name == "epoch=01-step=000006.ckpt"
    assert (run / "tb").is_dir()


def test_checkpoint_alone_is_enough_for_inference(trained, tmp_path):
    from dipe.inference import DepthEstimator, PoseEstimator, load_checkpoint

    path = trained.result.last_checkpoint
    ckpt = torch.load(path, weights_only=False)
    assert ckpt["global_step"] == 6 and ckpt["dipe_config"]["data"]["width"] == 64
    assert ckpt["optimizer_states"] and ckpt["lr_schedulers"]

    config, depth_net, pose_net = load_checkpoint(path)
    assert config == trained.config
    est = DepthEstimator.from_checkpoint(path, device="cpu")
    depth = est.predict_batch(torch.rand(2, 3, 50, 70))
    assert depth.shape == (2, 1, 50, 70) and bool((depth > 0).all())
    pose = PoseEstimator.from_checkpoint(path, device="cpu")
    assert (pose.pose_mode, pose.num_frames) == ("pairs", 3)
    T = pose.predict(torch.rand(1, 3, 3, 64, 64), (0, -1, 1))
    assert T.shape == (1, 2, 4, 4)
    (tmp_path / "junk.ckpt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="junk.ckpt"):
        load_checkpoint(tmp_path / "junk.ckpt")


def test_bad_data_fails_before_anything_is_written(data_root, tmp_path):
    cfg = load_config(None, tiny_overrides(tmp_path / "nowhere", tmp_path / "run"))
    with pytest.raises(FileNotFoundError, match="nowhere"):
        train(cfg, printer=lambda s: None)
    cfg = load_config(None, tiny_overrides(data_root, tmp_path / "run", **{"data.train_split": "absent"}))
    with pytest.raises(FileNotFoundError, match="absent"):
        train(cfg, printer=lambda s: None)
    empty = tmp_path / "empty"
    (empty / "train").mkdir(parents=True)
    with pytest.raises((ValueError, FileNotFoundError)):
        train(load_config(None, tiny_overrides(empty, tmp_path / "run")), printer=lambda s: None)
    assert not (tmp_path / "run").exists()
    with pytest.raises(FileNotFoundError, match="last.ckpt"):
        train(load_config(None, tiny_overrides(data_root, tmp_path / "run")), resume="last")


def test_a_bad_start_fails_before_the_data_is_read(tmp_path):
    """``model.init_from`` is checked before the datasets are built (a video is decoded there): with both a
    missing start and missing data, the error is the start's."""
    cfg = load_config(None, tiny_overrides(tmp_path / "nowhere", tmp_path / "run",
                                           **{"model.init_from": str(tmp_path / "start.ckpt")}))
    with pytest.raises(FileNotFoundError, match=r"model\.init_from: checkpoint not found: .*start\.ckpt"):
        train(cfg, printer=lambda s: None)
    assert not (tmp_path / "run").exists()


def test_nan_loss_stops_with_the_step_and_keeps_the_last_good_checkpoint(data_root, tmp_path, monkeypatch):
    import dipe.training.module as module_mod

    real = module_mod.compute_losses
    calls = {"n": 0}

    def poisoned(*args, **kwargs):
        out = real(*args, **kwargs)
        calls["n"] += 1
        if calls["n"] == 3:
            out.loss = out.loss * float("nan")
        return out

    monkeypatch.setattr(module_mod, "compute_losses", poisoned)
    cfg = load_config(
        None,
        tiny_overrides(
            data_root,
            tmp_path / "run",
            **{"trainer.checkpoint_every_n_steps": 2, "data.val_split": "", "log.tensorboard": False},
        ),
    )
    with pytest.raises(NonFiniteLossError, match=r"at step 2 .*last finite values: \{'loss': "):
        train(cfg, printer=lambda s: None)
    ckpt = torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", weights_only=False)
    assert ckpt["global_step"] == 2
    assert all(bool(torch.isfinite(v).all()) for v in ckpt["state_dict"].values() if v.is_floating_point())


def test_auto_mask_warmup_trains_the_first_steps_without_it_then_with_it(data_root, tmp_path, monkeypatch):
    import dipe.training.module as module_mod
    from dipe.training.module import objective_for_step

    cfg = load_config(None, tiny_overrides(data_root, tmp_path / "run", **{"trainer.auto_mask_warmup_steps": 2}))
    assert [objective_for_step(cfg, s).auto_mask for s in range(4)] == [False, False, True, True]
    # everything but the auto-mask is the configured objective, and a config without warm-up is untouched
    assert objective_for_step(cfg, 0) == dataclasses.replace(cfg.objective, auto_mask=False)
    paper = load_config(None, tiny_overrides(data_root, tmp_path / "x"))
    assert objective_for_step(paper, 0) is paper.objective and paper.trainer.auto_mask_warmup_steps == 0

    seen: list[bool] = []
    real = module_mod.compute_losses

    def recording(batch, depth_net, pose_net, objective, *args, **kwargs):
        if depth_net.training:
            seen.append(objective.auto_mask)
        return real(batch, depth_net, pose_net, objective, *args, **kwargs)

    monkeypatch.setattr(module_mod, "compute_losses", recording)
    cfg = load_config(
        None,
        tiny_overrides(
            data_root,
            tmp_path / "run",
            **{"trainer.auto_mask_warmup_steps": 2, "trainer.max_steps": 4, "log.tensorboard": False},
        ),
    )
    lines: list[str] = []
    train(cfg, printer=lines.append)
    assert seen == [False, False, True, True]
    assert any("auto-mask off for the first 2 steps" in s for s in lines)
    with pytest.raises(ValueError, match=r"trainer.auto_mask_warmup_steps.*-1"):
        load_config(None, tiny_overrides(data_root, tmp_path / "y", **{"trainer.auto_mask_warmup_steps": -1}))


def test_disparity_spread_and_the_collapse_warning_by_hand():
    from dipe.training.module import COLLAPSED_SPREAD, collapse_message, disparity_spread

    two = torch.tensor([[0.0, 0, 0, 0, 1, 1, 1, 1], [0.3] * 8]).reshape(2, 1, 2, 4)  # per image: 8 pixels
    spread = disparity_spread(two)
    assert spread.tolist() == pytest.approx([(8 * 0.25 / 7) ** 0.5, 0.0])  # unbiased std of {0,0,0,0,1,1,1,1}
    # a sigmoid saturated at 0: tiny values, large relative spread, yet one depth everywhere
    tiny = torch.tensor([1e-27, 3e-27, 2e-27, 5e-27]).reshape(1, 1, 2, 2)
    assert float(disparity_spread(tiny)[0]) < COLLAPSED_SPREAD
    message = collapse_message(1e-26, 40)
    assert message is not None and "one constant depth" in message and "at step 40" in message
    assert "--optim.warmup_steps" in message
    assert collapse_message(0.1, 40) is None and collapse_message(float("nan"), 40) is None


def test_a_collapsed_depth_network_is_reported_at_the_end_of_the_run(data_root, tmp_path, collapsed_depth, trained):
    extra = {"log.tensorboard": False, "trainer.max_epochs": 1}
    cfg = load_config(None, tiny_overrides(data_root, tmp_path / "run", **extra))
    lines: list[str] = []
    result = train(cfg, printer=lines.append)
    assert "one constant depth" in lines[-1] and f"at step {result.global_step})" in lines[-1]
    rows = [json.loads(s) for s in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [r["val/disp_spread"] for r in rows if "val/disp_spread" in r][-1] < 1e-20
    # the healthy run of the fixture: its spread is logged, well above the threshold, and nothing is said
    rows = [json.loads(s) for s in (trained.run / "metrics.jsonl").read_text().splitlines()]
    spreads = [r["val/disp_spread"] for r in rows if "val/disp_spread" in r]
    assert len(spreads) == 2 and min(spreads) > 1e-3
    assert not any("constant depth" in s for s in trained.lines)
