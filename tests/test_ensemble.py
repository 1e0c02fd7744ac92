"""DepthEnsemble: the geometric mean of median-scaled depths, checked against answers worked by hand."""

import numpy as np
import pytest
import torch

from dipe.inference import DepthEnsemble


class Fixed:
    """A depth model that returns one depth map for every image, tiled over the batch."""

    def __init__(self, depth, height=2, width=2):
        self.depth = torch.as_tensor(depth, dtype=torch.float32).view(1, 1, height, width)
        self.height, self.width = height, width

    def predict_batch(self, images):
        return self.depth.expand(images.shape[0], -1, -1, -1).clone()


def images(batch=1, height=2, width=2):
    return torch.rand(batch, 3, height, width)


def test_one_member_is_its_depth_over_its_median():
    # 3x1 image: median of (2, 4, 8) is 4, so the ensemble is (0.5, 1, 2).
    ens = DepthEnsemble([Fixed([2.0, 4.0, 8.0], 3, 1)])
    out = ens.predict_batch(images(2, 3, 1))
    assert out.shape == (2, 1, 3, 1)
    np.testing.assert_allclose(out[0, 0, :, 0].numpy(), [0.5, 1.0, 2.0], rtol=1e-6)
    np.testing.assert_allclose(out[1].numpy(), out[0].numpy())


def test_two_members_give_the_geometric_mean_of_their_scale_free_depths():
    # a = (1, 2, 4) / 2 = (0.5, 1, 2); b = (10, 10, 40) / 10 = (1, 1, 4); sqrt(a b) = (sqrt 0.5, 1, sqrt 8).
    ens = DepthEnsemble([Fixed([1.0, 2.0, 4.0], 3, 1), Fixed([10.0, 10.0, 40.0], 3, 1)])
    out = ens.predict_batch(images(1, 3, 1))[0, 0, :, 0].numpy()
    np.testing.assert_allclose(out, [np.sqrt(0.5), 1.0, np.sqrt(8.0)], rtol=1e-6)


def test_each_members_scale_drops_out():
    base = [1.0, 3.0, 2.0, 5.0, 4.0, 7.0]
    one = DepthEnsemble([Fixed(base, 3, 2)]).predict_batch(images(1, 3, 2))
    scaled = DepthEnsemble([Fixed(base, 3, 2), Fixed([37.0 * x for x in base], 3, 2)]).predict_batch(images(1, 3, 2))
    np.testing.assert_allclose(scaled.numpy(), one.numpy(), rtol=1e-6)


def test_predict_gives_depth_at_the_images_own_size():
    ens = DepthEnsemble([Fixed([1.0, 2.0, 3.0, 4.0]), Fixed([2.0, 2.0, 2.0, 2.0])])
    pred = ens.predict(np.zeros((5, 7, 3), dtype=np.uint8))
    assert pred.depth.shape == (5, 7)
    np.testing.assert_allclose(pred.disparity * pred.depth, 1.0, rtol=1e-5)


@pytest.mark.parametrize(
    "members, message",
    [
        ([], "at least one"),
        ([Fixed([1.0] * 4), Fixed([1.0] * 6, 3, 2)], "one input size"),
    ],
)
def test_bad_members_are_refused_when_built(members, message):
    with pytest.raises(ValueError, match=message):
        DepthEnsemble(members)


@pytest.mark.parametrize("bad", [[1.0, 0.0, 1.0, 1.0], [1.0, float("nan"), 1.0, 1.0], [1.0, -2.0, 1.0, 1.0]])
def test_a_member_returning_unusable_depth_is_named(bad):
    with pytest.raises(ValueError, match="not positive and finite"):
        DepthEnsemble([Fixed([1.0] * 4), Fixed(bad)]).predict_batch(images())


def test_estimators_from_two_checkpoints_are_members(tmp_path):
    from test_predict_fixtures import make_checkpoint

    from dipe.inference import DepthEstimator

    a, b = (DepthEstimator.from_checkpoint(make_checkpoint(tmp_path / f"{s}.ckpt", seed=s), device="cpu")
            for s in (1, 2))
    x = images(2, a.height, a.width)
    log_a, log_b = (m.predict_batch(x).log() for m in (a, b))
    expected = ((log_a - log_a.flatten(1).median(1).values.view(-1, 1, 1, 1))
                + (log_b - log_b.flatten(1).median(1).values.view(-1, 1, 1, 1))) / 2
    out = DepthEnsemble([a, b]).predict_batch(x)
    np.testing.assert_allclose(out.log().numpy(), expected.numpy(), atol=1e-5)
    assert not torch.allclose(log_a, log_b)  # two seeds: the mean is not either member
