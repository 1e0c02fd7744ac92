"""model.pose_downsample: the pose network on average-pooled frames, the same network otherwise."""

from __future__ import annotations

import pytest
import torch

from dipe.config import load_config
from dipe.models import PoseNet


@pytest.mark.parametrize("mode", ["pairs", "all"])
def test_downsampled_pose_equals_the_network_on_pooled_frames(mode):
    torch.manual_seed(0)
    full = PoseNet(mode=mode, num_frames=3, pretrained=None).double().eval()
    half = PoseNet(mode=mode, num_frames=3, pretrained=None, input_downsample=2).double().eval()
    half.load_state_dict(full.state_dict())  # the same weights: only the input differs
    stacked = torch.rand(2, 6 if mode == "pairs" else 9, 64, 160, dtype=torch.float64)
    pooled = stacked.reshape(2, -1, 32, 2, 80, 2).mean(dim=(3, 5))  # 2x2 averages by hand
    with torch.no_grad():
        torch.testing.assert_close(half.predict(stacked), full.predict(pooled), rtol=1e-10, atol=1e-12)
        out = half(torch.rand(2, 3, 3, 64, 160, dtype=torch.float64), (0, -1, 1))
    assert out.T_target_to_source.shape == (2, 2, 4, 4) and torch.isfinite(out.T_target_to_source).all()


def test_a_factor_that_does_not_divide_keeps_the_last_row_and_column():
    """ceil_mode: 64x160 frames pooled by 3 give 22x54, the last partial window averaged over what it has."""
    net = PoseNet(pretrained=None, input_downsample=3).eval()
    seen = []
    net.encoder.register_forward_pre_hook(lambda m, a: seen.append(a[0]))
    frames = torch.rand(1, 3, 3, 64, 160)
    with torch.no_grad():
        net(frames, (0, -1, 1))
    x = seen[0]
    assert x.shape[-2:] == (22, 54)
    target, source = frames[:, 0], frames[:, 1]  # the (-1, 0) pair stacks the source, then the target
    torch.testing.assert_close(x[0, :3, -1, -1], source[0, :, 63, 159])  # rows 63, columns 159: one pixel
    torch.testing.assert_close(x[0, 3:, 0, 0], target[0, :, :3, :3].mean(dim=(1, 2)))
    torch.testing.assert_close(x[0, 3:, -1, 0], target[0, :, 63, :3].mean(dim=1))


@pytest.mark.parametrize("bad", [0, -1, 1.5, True])
def test_bad_factors_are_refused_by_name(bad):
    with pytest.raises(ValueError, match="input_downsample"):
        PoseNet(pretrained=None, input_downsample=bad)
    with pytest.raises(ValueError, match="model.pose_downsample"):
        load_config(None, {"model.pose_downsample": bad})


def test_the_config_builds_it_and_the_default_is_the_paper():
    from dipe.models.factory import build_networks

    assert load_config(None, {}).model.pose_downsample == 1
    cfg = load_config(None, {"model.pretrained": "scratch", "model.pose_downsample": 2})
    _, pose = build_networks(cfg)
    assert pose.input_downsample == 2
