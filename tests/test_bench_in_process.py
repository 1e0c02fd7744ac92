"""The bench's training-step case is the training module's own set-up (bench/train_step.py builds its networks
through ``DiPEModule``), and bench/ab_step.py builds and times the two set-ups it is given."""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

import pytest
import torch

BENCH = Path(__file__).resolve().parents[1] / "bench"


def _load(name: str):
    sys.path.insert(0, str(BENCH))  # ab_step imports train_step beside it
    try:
        spec = importlib.util.spec_from_file_location(f"bench_{name}", BENCH / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(BENCH))
    return module


def _structure(depth_net, pose_net) -> list[tuple]:
    """What a step computes with: each submodule's class, each weight's name, shape and memory format."""
    rows = []
    for prefix, net in (("depth", depth_net), ("pose", pose_net)):
        rows += [(prefix, name, type(m).__name__) for name, m in net.named_modules()]
        for name, p in net.named_parameters():
            cl = p.ndim == 4 and p.is_contiguous(memory_format=torch.channels_last) and not p.is_contiguous()
            rows.append((prefix, name, tuple(p.shape), p.dtype, "channels_last" if cl else "contiguous"))
    return rows


@pytest.mark.parametrize(
    ("channels_last", "coarse_conv", "pose_mode", "pose_downsample"),
    [(True, "im2col", "pairs", 2), (False, "native", "all", 1)],
)
def test_the_bench_case_has_the_training_modules_networks(channels_last, coarse_conv, pose_mode, pose_downsample):
    """The case's networks and optimiser are what ``DiPEModule`` builds from the same keys (a config written
    here, not through the bench's own translation): same classes, weights, shapes and memory format."""
    from dipe.config import config_from_dict
    from dipe.models.coarse_conv import CoarseMapConv2d
    from dipe.training.module import DiPEModule

    train_step = _load("train_step")
    args = argparse.Namespace(
        device="cpu", size="96x64", batch=2, pose_mode=pose_mode, channels_last=channels_last, adam="fused",
        compile="off", precision="32", coarse_conv=coarse_conv, pose_downsample=pose_downsample,
    )
    case = train_step.build_case(args)
    config = config_from_dict({
        "data": {"height": 64, "width": 96, "batch_size": 2},
        "model": {"pretrained": "scratch", "pose_mode": pose_mode, "pose_downsample": pose_downsample},
        "trainer": {"channels_last": channels_last, "coarse_conv": coarse_conv},
    })  # fmt: skip
    module = DiPEModule(config, channels_last=channels_last, coarse_conv=coarse_conv == "im2col")
    expected = _structure(module.depth_net, module.pose_net)
    assert _structure(case["depth_net"], case["pose_net"]) == expected
    assert any(row[-1] == "channels_last" for row in expected) == channels_last  # the check can tell
    n_coarse = sum(isinstance(m, CoarseMapConv2d) for m in case["depth_net"].modules())
    assert (n_coarse > 0) == (coarse_conv == "im2col")
    assert case["depth_net"].validate is False and case["pose_net"].input_downsample == pose_downsample
    # the optimiser is the module's: Adam over both networks' weights, fused as optim.fused
    opt, module_opt = case["opt"], module.configure_optimizers()["optimizer"]
    assert type(opt) is type(module_opt) and opt.defaults == module_opt.defaults
    n_weights = sum(1 for _ in case["depth_net"].parameters()) + sum(1 for _ in case["pose_net"].parameters())
    assert sum(len(g["params"]) for g in opt.param_groups) == n_weights


def test_the_bench_case_steps_and_moves_the_weights():
    from dipe.objective import ObjectiveConfig

    train_step = _load("train_step")
    args = argparse.Namespace(
        device="cpu", size="64x64", batch=1, pose_mode="pairs", channels_last=False, adam="loop",
        compile="off", precision="32", coarse_conv="native", pose_downsample=1,
    )
    case = train_step.build_case(args)
    before = [p.detach().clone() for p in case["pose_net"].parameters()]
    loss = float(train_step.make_step(case, ObjectiveConfig())())
    assert loss > 0 and loss == loss
    assert case["opt"].defaults["fused"] is False  # --adam loop: optim.fused false
    assert any(not torch.equal(a, p) for a, p in zip(before, case["pose_net"].parameters(), strict=True))


def test_ab_step_parses_settings_and_times_both(capsys):
    ab_step = _load("ab_step")
    setup = ab_step.parse_setup("pose_downsample=4,coarse_conv=native")
    assert setup == {"pose_downsample": 4, "coarse_conv": "native"}
    for bad in ("pose_downsample", "lr=1e-3"):
        with pytest.raises(argparse.ArgumentTypeError, match="key=value"):
            ab_step.parse_setup(bad)
    argv = ["--size", "64x64", "--batch", "1", "--rounds", "1", "--steps", "1", "--b", "pose_downsample=2"]
    assert ab_step.main(argv) == 0
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith(("| a:", "| b:"))]
    assert rows[0].startswith("| a: defaults |") and rows[0].endswith("| 1.00x |")
    assert rows[1].startswith("| b: pose_downsample=2 |")


def test_ab_step_setting_a_batch_builds_that_batch():
    """``batch=`` in one set-up overrides --batch for that set-up only (the batch-size candidates are timed so)."""
    ab_step, train_step = _load("ab_step"), _load("train_step")
    args = argparse.Namespace(size="64x64", batch=3, nchw=False)
    assert ab_step.parse_setup("batch=2") == {"batch": 2}
    assert len(train_step.in_process_case(args, **ab_step.parse_setup("batch=2"))["batch"]) == 2
    assert len(train_step.in_process_case(args)["batch"]) == 3


def test_the_raw_bench_feeds_grey_as_luma_in_three_equal_channels():
    bench = _load("video_depth_raw")
    seen = []
    predict = bench.grey_input(lambda images: seen.append(images) or images[:, :1])
    rgb = torch.zeros(1, 3, 1, 3)
    rgb[0, 0, 0, 0] = rgb[0, 1, 0, 1] = rgb[0, 2, 0, 2] = 1.0  # pure red, green, blue pixels
    predict(rgb)
    assert seen[0].shape == (1, 3, 1, 3)
    for channel in range(3):
        torch.testing.assert_close(seen[0][0, channel, 0], torch.tensor([0.299, 0.587, 0.114]))


def test_the_raw_bench_takes_batch_norm_statistics_from_the_adapting_images_alone():
    bench = _load("video_depth_raw")

    class Net(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.bn = torch.nn.BatchNorm2d(3)

        def forward(self, x):
            return [self.bn(x)]

    class Estimator:
        depth_net = Net()

        def predict_disp(self, images):
            return self.depth_net(images)[0]

    estimator = Estimator()
    estimator.depth_net.bn.running_mean.fill_(5.0)  # statistics of the training clip, to be replaced
    estimator.depth_net.eval()
    images = torch.rand(4, 3, 2, 3) + torch.tensor([0.0, 1.0, 2.0]).view(1, 3, 1, 1)
    assert bench.adapt_batch_norm(estimator, images) == 1
    bn = estimator.depth_net.bn
    torch.testing.assert_close(bn.running_mean, images.mean(dim=(0, 2, 3)))
    torch.testing.assert_close(bn.running_var, images.var(dim=(0, 2, 3), unbiased=True))
    assert not estimator.depth_net.training  # scored in eval mode, with the new statistics
