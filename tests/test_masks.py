import pytest
import torch

from dipe.masks import auto_mask, in_image_mask, min_reprojection_mask, outlier_mask


def test_outlier_mask_removes_injected_patch_and_keeps_clean_pixels():
    torch.manual_seed(0)
    B, S, H, W = 1, 2, 32, 32
    errors = 0.1 + 0.01 * torch.randn(B, S, 1, H, W)  # clean errors ~ N(0.1, 0.01)
    errors[:, 0, :, 4:12, 4:12] = 0.9  # an oncoming car in view 0 (64 px of 2048)
    mask = outlier_mask(errors, lower=1.0, upper=0.5)
    assert mask.dtype == torch.bool and mask.shape == errors.shape
    assert not mask[:, 0, :, 4:12, 4:12].any()
    # mu and sigma are dominated by the patch: mu ~ 0.125, sigma ~ 0.14, so the band (mu - sigma, mu + 0.5 sigma)
    # contains every clean pixel.
    clean = torch.ones_like(mask)
    clean[:, 0, :, 4:12, 4:12] = False
    assert mask[clean].float().mean() > 0.99


def test_outlier_thresholds_follow_definition():
    torch.manual_seed(1)
    errors = torch.rand(2, 2, 1, 10, 10)
    for lower, upper in [(1.0, 0.5), (0.5, 1.0), (0.0, 0.0), (2.0, 2.0)]:
        mask = outlier_mask(errors, lower, upper)
        for b in range(2):
            flat = errors[b].reshape(-1)
            mu, sigma = flat.mean(), flat.std(unbiased=True)
            expected = (errors[b] > mu - lower * sigma) & (errors[b] < mu + upper * sigma)
            assert torch.equal(mask[b], expected)
    # Widening u keeps more; widening l keeps more.
    assert outlier_mask(errors, 1.0, 1.0).sum() > outlier_mask(errors, 1.0, 0.5).sum()
    assert outlier_mask(errors, 2.0, 0.5).sum() > outlier_mask(errors, 1.0, 0.5).sum()
    with pytest.raises(ValueError, match="non-negative"):
        outlier_mask(errors, -1.0, 0.5)  # the release's signed convention is refused


def test_outlier_statistics_are_per_sample():
    torch.manual_seed(2)
    a = torch.rand(1, 2, 1, 8, 8)
    b = torch.rand(1, 2, 1, 8, 8) * 10 + 5  # a very different sample
    together = outlier_mask(torch.cat([a, b]), 1.0, 0.5)
    assert torch.equal(together[0:1], outlier_mask(a))
    assert torch.equal(together[1:2], outlier_mask(b))


def test_in_image_mask():
    grid = torch.tensor([[-1.0, 0.0], [1.0, 1.0], [1.01, 0.0], [0.0, -1.2], [0.3, 0.2]]).view(1, 1, 1, 5, 2)
    m = in_image_mask(grid)
    assert m.shape == (1, 1, 1, 1, 5)
    assert m.flatten().tolist() == [True, True, False, False, True]
    assert in_image_mask(grid[:, 0]).shape == (1, 1, 1, 5)
    with pytest.raises(ValueError, match="grid"):
        in_image_mask(torch.zeros(1, 3, 3, 3))


def test_auto_and_min_reprojection_by_hand():
    errors = torch.tensor([0.2, 0.5, 0.3, 0.3]).view(1, 2, 1, 1, 2)  # views: [0.2, 0.5], [0.3, 0.3]
    identity = torch.tensor([0.1, 0.9, 0.4, 0.3]).view(1, 2, 1, 1, 2)
    assert auto_mask(errors, identity).flatten().tolist() == [False, True, True, False]
    assert min_reprojection_mask(errors).flatten().tolist() == [True, False, False, True]
    ties = torch.full((1, 2, 1, 1, 1), 0.4)
    assert min_reprojection_mask(ties).all()
    with pytest.raises(ValueError, match="identity_errors"):
        auto_mask(errors, identity[:, :1])
    with pytest.raises(ValueError, match=r"\[B, S, 1, H, W\]"):
        min_reprojection_mask(torch.rand(2, 1, 4, 4))


def test_masks_carry_no_gradient():
    errors = torch.rand(1, 2, 1, 4, 4, requires_grad=True)
    identity = torch.rand(1, 2, 1, 4, 4, requires_grad=True)
    grid = (torch.rand(1, 2, 4, 4, 2) * 3 - 1.5).requires_grad_()
    for m in (outlier_mask(errors), auto_mask(errors, identity), min_reprojection_mask(errors), in_image_mask(grid)):
        assert m.dtype == torch.bool and not m.requires_grad
