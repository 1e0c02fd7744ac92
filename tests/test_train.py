"""Training end to end on a tiny generated dataset (CPU): the step, the schedule, the sampler,
checkpoints that inference can load alone, and errors before work starts."""

from __future__ import annotations

import json

import pytest
import torch
from test_train_fixtures import make_tiny_dataset, tiny_overrides

from dipe.config import load_config
from dipe.data.sample import collate
from dipe.training import compute_losses, train
from dipe.training.data import EpochSampler, build_datasets
from dipe.training.module import DiPEModule, NonFiniteLossError


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    return make_tiny_dataset(tmp_path_factory.mktemp("tiny"), {"train": 10, "val": 4})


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
    batch = collate([build_datasets(cfg, with_val=False).train[i] for i in (1, 5)])
    opt = torch.optim.Adam(module.parameters(), lr=5e-4)
    losses = []
    for _ in range(25):
        out = compute_losses(batch, module.depth_net, module.pose_net, cfg.objective)
        opt.zero_grad()
        out.loss.backward()
        opt.step()
        losses.append(float(out.loss.detach()))
    assert losses[-1] < 0.6 * losses[0], losses


def test_train_end_to_end_checkpoint_and_inference(data_root, tmp_path):
    from dipe.inference import DepthEstimator, PoseEstimator, load_checkpoint

    cfg = load_config(
        None,
        tiny_overrides(data_root, tmp_path / "run", **{"trainer.max_epochs": 2, "trainer.precision": "bf16-mixed"}),
    )
    lines: list[str] = []
    result = train(cfg, printer=lines.append)
    assert result.global_step == 8 and result.epoch == 2  # 8 training samples / batch 2, 2 epochs
    assert any("precision bf16-mixed" in s for s in lines) and any("ImageNet weights: not loaded" in s for s in lines)
    assert sum(s.startswith("epoch ") for s in lines) == 2
    run = tmp_path / "run"
    assert load_config(run / "config.yaml") == cfg  # the saved config reloads to the same run
    assert (run / "figures" / "error_histograms.png").stat().st_size > 1000
    hist = json.loads((run / "figures" / "error_histograms.json").read_text())
    assert [h["step"] for h in hist["history"]] == [0, 4, 8]
    rows = [json.loads(s) for s in (run / "metrics.jsonl").read_text().splitlines()]
    assert {"loss", "photometric/scale3", "mask_outlier/scale0", "mask_final/scale0"} <= set(rows[0])
    assert any("val/abs_rel" in r for r in rows)
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == [
        "epoch=00-step=000004.ckpt",
        "epoch=01-step=000008.ckpt",
        "last.ckpt",
    ]
    ckpt = torch.load(run / "checkpoints" / "last.ckpt", weights_only=False)
    assert ckpt["global_step"] == 8 and ckpt["dipe_config"]["data"]["width"] == 64
    assert ckpt["optimizer_states"] and ckpt["lr_schedulers"]

    config, depth_net, pose_net = load_checkpoint(run / "checkpoints" / "last.ckpt")
    assert config == cfg
    est = DepthEstimator.from_checkpoint(run / "checkpoints" / "last.ckpt", device="cpu")
    depth = est.predict_batch(torch.rand(2, 3, 50, 70))
    assert depth.shape == (2, 1, 50, 70) and bool((depth > 0).all())
    pose = PoseEstimator.from_checkpoint(run / "checkpoints" / "last.ckpt", device="cpu")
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
        tiny_overrides(data_root, tmp_path / "run", **{"trainer.checkpoint_every_n_steps": 2, "data.val_split": ""}),
    )
    with pytest.raises(NonFiniteLossError, match=r"at step 2 .*last finite values: \{'loss': "):
        train(cfg, printer=lambda s: None)
    ckpt = torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", weights_only=False)
    assert ckpt["global_step"] == 2
    assert all(bool(torch.isfinite(v).all()) for v in ckpt["state_dict"].values() if v.is_floating_point())
