import numpy as np
import pytest
import torch

from dipe.photometric import SSIM_C1, SSIM_C2, dssim, photometric_error, smoothness_loss


def _dssim_reference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Loop-by-loop SSIM over 3x3 windows with reflection padding, one channel [H, W]."""
    pa, pb = np.pad(a, 1, mode="reflect"), np.pad(b, 1, mode="reflect")
    out = np.zeros_like(a)
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            x, y = pa[i : i + 3, j : j + 3], pb[i : i + 3, j : j + 3]
            mx, my = x.mean(), y.mean()
            vx, vy = (x * x).mean() - mx * mx, (y * y).mean() - my * my
            cxy = (x * y).mean() - mx * my
            s = ((2 * mx * my + SSIM_C1) * (2 * cxy + SSIM_C2)) / ((mx**2 + my**2 + SSIM_C1) * (vx + vy + SSIM_C2))
            out[i, j] = np.clip((1 - s) / 2, 0, 1)
    return out


def test_photometric_error_of_identical_images_is_zero():
    x = torch.rand(2, 3, 9, 11)
    assert photometric_error(x, x).abs().max().item() < 1e-6
    assert photometric_error(x, x).shape == (2, 1, 9, 11)


def test_constant_images_by_hand():
    a = torch.full((1, 3, 5, 5), 0.2, dtype=torch.float64)
    b = torch.full((1, 3, 5, 5), 0.6, dtype=torch.float64)
    ssim = (2 * 0.2 * 0.6 + SSIM_C1) / (0.2**2 + 0.6**2 + SSIM_C1)  # variances are zero: C2 cancels
    expected_dssim = (1 - ssim) / 2
    torch.testing.assert_close(dssim(a, b), torch.full_like(a, expected_dssim))
    pe = photometric_error(a, b)
    torch.testing.assert_close(pe, torch.full((1, 1, 5, 5), 0.85 * expected_dssim + 0.15 * 0.4, dtype=torch.float64))


def test_dssim_matches_loop_reference_and_is_bounded():
    rng = np.random.default_rng(0)
    a = rng.random((3, 6, 7))
    b = np.clip(a + rng.normal(0, 0.3, a.shape), 0, 1)
    out = dssim(torch.from_numpy(a)[None], torch.from_numpy(b)[None])[0].numpy()
    for c in range(3):
        np.testing.assert_allclose(out[c], _dssim_reference(a[c], b[c]), atol=1e-10)
    big = dssim(torch.rand(4, 3, 16, 16), 1 - torch.rand(4, 3, 16, 16))
    assert big.min() >= 0 and big.max() <= 1


def test_source_view_dimension_broadcasts_and_matches_per_view():
    torch.manual_seed(0)
    target = torch.rand(2, 3, 8, 10)
    sources = torch.rand(2, 3, 3, 8, 10)  # [B, S, 3, H, W]
    batched = photometric_error(sources, target[:, None])
    assert batched.shape == (2, 3, 1, 8, 10)
    for s in range(3):
        torch.testing.assert_close(batched[:, s], photometric_error(sources[:, s], target))


def test_alpha_zero_is_l1_and_bad_alpha_rejected():
    a, b = torch.rand(1, 3, 4, 4), torch.rand(1, 3, 4, 4)
    torch.testing.assert_close(photometric_error(a, b, alpha=0.0), (a - b).abs().mean(1, keepdim=True))
    with pytest.raises(ValueError, match="alpha"):
        photometric_error(a, b, alpha=1.5)
    with pytest.raises(ValueError, match="matching shapes"):
        photometric_error(a, torch.rand(1, 3, 5, 4))


def test_smoothness_by_hand():
    # A disparity ramp in x on a flat image: |dx d*| = 1/mean, exp(0) = 1; no y gradient.
    disp = torch.tensor([[[[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]]]], dtype=torch.float64)
    image = torch.zeros(1, 3, 2, 3, dtype=torch.float64)
    assert smoothness_loss(disp, image).item() == pytest.approx(1 / 2.0)
    # An image edge between the columns damps the disparity gradient by exp(-|dI|).
    image[..., 2] = 1.0
    expected = (0.5 * 1 + 0.5 * np.exp(-1.0)) / 2  # two x-differences per row, mean over them
    assert smoothness_loss(disp, image).item() == pytest.approx(expected)
    # Constant disparity is perfectly smooth; scaling the disparity does not change the loss (d / mean(d)).
    assert smoothness_loss(torch.full((1, 1, 4, 4), 0.3), torch.rand(1, 3, 4, 4)).item() == pytest.approx(0.0)
    d = torch.rand(2, 1, 6, 6) + 0.1
    im = torch.rand(2, 3, 6, 6)
    assert smoothness_loss(d, im).item() == pytest.approx(smoothness_loss(4 * d, im).item(), rel=1e-5)


def test_smoothness_shape_errors():
    with pytest.raises(ValueError, match="disp must be"):
        smoothness_loss(torch.rand(1, 2, 4, 4), torch.rand(1, 3, 4, 4))
    with pytest.raises(ValueError, match="image must be"):
        smoothness_loss(torch.rand(1, 1, 4, 4), torch.rand(1, 3, 2, 4))
