"""``model.pose_translation_scale``: the pose decoder's factor on the translation. The rotation keeps the
paper's 0.01; the translation is the same network output times the scale, so a scale of 1.0 is exactly
100x the paper's; a model folder rebuilds its network with the scale it was trained with."""

from __future__ import annotations

import pytest
import torch

from dipe.models import POSE_SCALE, PoseDecoder, PoseNet


def test_the_translation_is_the_same_output_times_the_scale_and_the_rotation_is_untouched():
    torch.manual_seed(0)
    paper = PoseDecoder(64, num_outputs=2)
    big = PoseDecoder(64, num_outputs=2, translation_scale=1.0)
    big.load_state_dict(paper.state_dict())
    x = torch.randn(3, 64, 2, 5)
    a, b = paper(x), big(x)
    assert a.shape == b.shape == (3, 2, 6)
    assert torch.equal(a[..., :3], b[..., :3])
    assert torch.allclose(b[..., 3:], a[..., 3:] / POSE_SCALE, rtol=1e-5, atol=1e-7)
    assert a[..., 3:].abs().max() > 0  # not a trivial zero output


@pytest.mark.parametrize("bad", [0.0, -0.1, float("nan"), float("inf")])
def test_a_scale_that_is_not_positive_and_finite_is_refused(bad):
    from dipe.config import load_config

    with pytest.raises(ValueError, match="translation_scale"):
        PoseDecoder(64, translation_scale=bad)
    with pytest.raises(ValueError, match="model.pose_translation_scale"):
        load_config(None, {"data.root": "x", "model.pose_translation_scale": bad})


def test_a_model_folder_keeps_the_scale_it_was_trained_with(tmp_path):
    from dipe.config import load_config
    from dipe.inference import load_checkpoint
    from dipe.models.factory import build_networks
    from dipe.models.model_folder import save_model_folder

    config = load_config(None, {"data.root": "x", "model.pretrained": "scratch", "model.pose_translation_scale": 0.1})
    torch.manual_seed(0)
    depth, pose = build_networks(config)
    assert pose.decoder.translation_scale == 0.1
    folder = save_model_folder(tmp_path / "m", config, depth, pose)
    config2, _, pose2 = load_checkpoint(folder)
    assert config2.model.pose_translation_scale == 0.1 and pose2.decoder.translation_scale == 0.1
    frames = torch.rand(1, 3, 3, 64, 128)
    pose.eval()
    with torch.no_grad():
        assert torch.allclose(pose(frames, (0, -1, 1)).translation, pose2(frames, (0, -1, 1)).translation, atol=1e-6)
    assert PoseNet(pretrained=False).decoder.translation_scale == POSE_SCALE  # the default is the paper's
