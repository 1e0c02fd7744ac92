import math

import pytest
import torch
import torch.nn.functional as F

from dipe.geometry import depth_to_disp, disp_to_depth, scale_intrinsics, warp
from dipe.masks import auto_mask, in_image_mask, min_reprojection_mask, outlier_mask
from dipe.objective import ObjectiveConfig, dipe_objective, image_pyramid, masked_mean
from dipe.photometric import photometric_error, smoothness_loss

OFFSETS = (0, -1, 1)


def _random_problem(B=2, H=32, W=64, seed=0, requires_grad=False):
    g = torch.Generator().manual_seed(seed)
    frames = torch.rand(B, 3, 3, H, W, generator=g)
    frames = F.avg_pool2d(frames.reshape(B * 3, 3, H, W), 3, 1, 1).reshape(B, 3, 3, H, W)  # some texture scale
    images = image_pyramid(frames, 4)
    disps = [torch.rand(B, 1, H >> r, W >> r, generator=g).mul(0.3).add(0.05) for r in range(4)]
    if requires_grad:
        disps = [d.requires_grad_() for d in disps]
    T = torch.eye(4).repeat(B, 2, 1, 1)
    T[:, 0, 0, 3] = 0.1
    T[:, 1, 0, 3] = -0.1
    T[:, :, 2, 3] = torch.tensor([-0.5, 0.5])
    if requires_grad:
        T.requires_grad_()
    K_norm = torch.tensor([[0.58, 0, 0.5], [0, 1.92, 0.5], [0, 0, 1.0]]).repeat(B, 1, 1)
    return images, disps, T, K_norm


def test_image_pyramid_halves_and_averages():
    x = torch.arange(16.0).view(1, 1, 1, 4, 4).expand(1, 2, 3, 4, 4)
    pyr = image_pyramid(x, 3)
    assert [p.shape[-2:] for p in pyr] == [(4, 4), (2, 2), (1, 1)]
    assert pyr[1][0, 0, 0, 0, 0].item() == pytest.approx((0 + 1 + 4 + 5) / 4)
    assert pyr[2][0, 0, 0].item() == pytest.approx(7.5)
    with pytest.raises(ValueError, match="divisible"):
        image_pyramid(torch.rand(1, 2, 3, 12, 20), 4)


def test_weights_are_exactly_f_to_the_r_and_lambda_e_to_the_r():
    images, disps, T, K = _random_problem()
    out = dipe_objective(images, OFFSETS, disps, T, K, ObjectiveConfig())
    assert out.scale_weights == [1.0, 0.25, 0.0625, 0.015625]
    assert out.smoothness_weights == pytest.approx([1e-3, 5e-4, 2.5e-4, 1.25e-4], abs=0)
    recomposed = (
        sum(
            w * p + sw * s
            for w, p, sw, s in zip(
                out.scale_weights, out.photometric, out.smoothness_weights, out.smoothness, strict=False
            )
        )
        / 4
    )
    torch.testing.assert_close(out.loss, recomposed)
    for mode in ("plain", "full_resolution"):
        assert dipe_objective(images, OFFSETS, disps, T, K, ObjectiveConfig(multiscale=mode)).scale_weights == [1.0] * 4
    assert ObjectiveConfig(scale_factor=0.5).multiscale == "weighted"
    out5 = dipe_objective(images, OFFSETS, disps, T, K, ObjectiveConfig(scale_factor=0.5))
    assert out5.scale_weights == [1.0, 0.5, 0.25, 0.125]
    # Changing f changes only the weights, not the per-scale terms.
    for a, b in zip(out.photometric, out5.photometric, strict=False):
        torch.testing.assert_close(a, b)


def test_each_scale_term_matches_an_independent_computation():
    images, disps, T, K_norm = _random_problem(seed=3)
    cfg = ObjectiveConfig()
    out = dipe_objective(images, OFFSETS, disps, T, K_norm, cfg)
    for r in range(4):
        h, w = images[r].shape[-2:]
        target = images[r][:, 0]
        _, depth = disp_to_depth(disps[r], 0.1, 100.0)
        K = scale_intrinsics(K_norm, w, h)
        errs, ids, grids = [], [], []
        for s in (1, 2):
            warped, grid = warp(images[r][:, s], depth, T[:, s - 1], K)
            errs.append(photometric_error(warped, target))
            ids.append(photometric_error(images[r][:, s], target))
            grids.append(grid)
        errors = torch.stack(errs, 1)
        identity = torch.stack(ids, 1)
        mask = (
            outlier_mask(errors, 1.0, 0.5)
            & in_image_mask(torch.stack(grids, 1))
            & auto_mask(errors, identity)
            & min_reprojection_mask(errors)
        )
        expected = sum((errors[:, s] * mask[:, s]).sum() / (mask[:, s].sum() + 1e-7) for s in range(2))
        torch.testing.assert_close(out.photometric[r], expected)
        torch.testing.assert_close(out.smoothness[r], smoothness_loss(disps[r], target))
        assert torch.equal(out.scales[r].masks["final"], mask)
        assert out.mask_fractions["final"][r].item() == pytest.approx(mask.float().mean().item())


def test_full_resolution_mode_computes_every_term_at_full_resolution():
    images, disps, T, K = _random_problem()
    out = dipe_objective(images, OFFSETS, disps, T, K, ObjectiveConfig(multiscale="full_resolution"))
    for terms in out.scales:
        assert terms.errors.shape[-2:] == (32, 64)
        assert terms.masks["final"].shape[-2:] == (32, 64)
    native = dipe_objective(images, OFFSETS, disps, T, K, ObjectiveConfig(multiscale="plain"))
    assert [t.errors.shape[-1] for t in native.scales] == [64, 32, 16, 8]
    # Scale 0 is the same computation in both modes.
    torch.testing.assert_close(out.photometric[0], native.photometric[0])
    # Smoothness always uses each scale's native disparity and target.
    for a, b in zip(out.smoothness, native.smoothness, strict=False):
        torch.testing.assert_close(a, b)


def test_masks_can_be_switched_off_one_by_one():
    images, disps, T, K = _random_problem()
    all_on = dipe_objective(images, OFFSETS, disps, T, K, ObjectiveConfig())
    assert set(all_on.mask_fractions) == {"outlier", "in_image", "auto", "min_reprojection", "final"}
    for flag, name in [
        ("outlier_mask", "outlier"),
        ("in_image_mask", "in_image"),
        ("auto_mask", "auto"),
        ("min_reprojection", "min_reprojection"),
    ]:
        out = dipe_objective(images, OFFSETS, disps, T, K, ObjectiveConfig(**{flag: False}))
        assert name not in out.mask_fractions
        assert all(f >= a for f, a in zip(out.mask_fractions["final"], all_on.mask_fractions["final"], strict=False))
    none = ObjectiveConfig(outlier_mask=False, in_image_mask=False, auto_mask=False, min_reprojection=False)
    out = dipe_objective(images, OFFSETS, disps, T, K, none)
    assert all(f.item() == 1.0 for f in out.mask_fractions["final"])


def test_per_sample_normalisation():
    errors = torch.tensor([1.0, 3.0, 2.0, 2.0]).view(2, 1, 1, 1, 2)
    mask = torch.tensor([True, True, True, False]).view(2, 1, 1, 1, 2)
    assert masked_mean(errors, mask, "batch").item() == pytest.approx(6.0 / 3, rel=1e-6)
    assert masked_mean(errors, mask, "sample").item() == pytest.approx((2.0 + 2.0) / 2, rel=1e-6)


def test_no_gradient_through_masks_and_gradients_only_through_kept_pixels():
    images, disps, T, K = _random_problem(B=1, requires_grad=True)
    cfg = ObjectiveConfig(ssim_weight=0.0, smoothness_weight=0.0, num_scales=1)  # pure per-pixel L1
    out = dipe_objective(images, OFFSETS, disps, T, K, cfg)
    for m in out.scales[0].masks.values():
        assert not m.requires_grad
    out.loss.backward()
    kept_any = out.scales[0].masks["final"].any(dim=1)[:, 0]  # [B, H, W]
    grad = disps[0].grad[:, 0]
    assert (grad[~kept_any] == 0).all()
    assert (grad[kept_any] != 0).float().mean() > 0.9
    assert T.grad is not None and T.grad.abs().sum() > 0
    # With every pixel masked out, nothing reaches depth or pose.
    images, disps, T, K = _random_problem(B=1, requires_grad=True)
    cfg = ObjectiveConfig(outlier_lower=0.0, outlier_upper=0.0, smoothness_weight=0.0)  # empty band
    out = dipe_objective(images, OFFSETS, disps, T, K, cfg)
    out.loss.backward()
    assert all(d.grad.abs().sum() == 0 for d in disps) and T.grad.abs().sum() == 0


def test_bad_inputs_name_the_argument():
    images, disps, T, K = _random_problem()
    with pytest.raises(ValueError, match=r"disps\[1\]"):
        dipe_objective(images, OFFSETS, [disps[0], disps[0], disps[2], disps[3]], T, K)
    with pytest.raises(ValueError, match="T_target_to_source"):
        dipe_objective(images, OFFSETS, disps, T[:, :1], K)
    with pytest.raises(ValueError, match="offsets"):
        dipe_objective(images, (1, -1, 2), disps, T, K)
    with pytest.raises(ValueError, match="multiscale"):
        ObjectiveConfig(multiscale="fullres")
    with pytest.raises(ValueError, match="outlier_lower"):
        ObjectiveConfig(outlier_lower=-1.0)


# --------------------------------------------------------------------------------------------------
# Recovery: a free per-pixel depth optimised with the objective and the true poses recovers the truth.
# --------------------------------------------------------------------------------------------------


def _texture(u: torch.Tensor, v: torch.Tensor, seed: int) -> torch.Tensor:
    """Smooth multi-frequency colour texture on a surface parametrised by metres (u, v) -> [..., 3]."""
    g = torch.Generator().manual_seed(seed)
    out = torch.zeros(*u.shape, 3, dtype=u.dtype)
    for _ in range(12):
        k = torch.randn(2, generator=g) * 2.5
        phase = torch.rand(3, generator=g) * 2 * math.pi
        amp = torch.rand(3, generator=g) * 0.5 + 0.5
        out += amp * torch.sin(k[0] * u[..., None] + k[1] * v[..., None] + phase)
    return 0.5 + 0.12 * out / 3


def _render(K: torch.Tensor, centre: torch.Tensor, H: int, W: int, ss: int = 4):
    """Ray-cast a ground plane (y = 1.5 m below the target camera) and a wall (z = 14 m) from a camera at
    ``centre`` (target frame, no rotation). Returns colour [3, H, W] (supersampled) and depth [1, H, W] at
    pixel centres."""

    def cast(us, vs):
        rays = torch.stack([(us - K[0, 2]) / K[0, 0], (vs - K[1, 2]) / K[1, 1], torch.ones_like(us)], -1)
        t_wall = (14.0 - centre[2]) / rays[..., 2]
        t_ground = torch.where(
            rays[..., 1] > 1e-6, (1.5 - centre[1]) / rays[..., 1].clamp(min=1e-6), torch.full_like(us, 1e9)
        )
        t = torch.minimum(t_wall, t_ground)
        X = centre + t[..., None] * rays
        ground = t_ground < t_wall
        colour = torch.where(ground[..., None], _texture(X[..., 0], X[..., 2], 1), _texture(X[..., 0], X[..., 1], 2))
        return colour, t  # rays have z = 1, so t is the depth (z) relative to the camera

    jj, ii = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    offs = (torch.arange(ss, dtype=torch.float64) + 0.5) / ss
    colour = torch.zeros(H, W, 3, dtype=torch.float64)
    for dy in offs:
        for dx in offs:
            colour += cast(ii + dx, jj + dy)[0]
    colour /= ss * ss
    _, depth = cast(ii + 0.5, jj + 0.5)
    return colour.permute(2, 0, 1).float(), depth[None].float()


def test_recovery_of_known_depth_with_true_pose():
    torch.manual_seed(0)
    H, W = 64, 128
    K_norm = torch.tensor([[0.58, 0, 0.5], [0, 1.92, 0.5], [0, 0, 1.0]], dtype=torch.float64)
    K = scale_intrinsics(K_norm, W, H)
    centres = {
        0: torch.zeros(3, dtype=torch.float64),
        -1: torch.tensor([-0.5, 0.0, -0.4], dtype=torch.float64),
        1: torch.tensor([0.5, 0.0, 0.4], dtype=torch.float64),
    }
    frames, true_depth = [], None
    for o in OFFSETS:
        colour, depth = _render(K, centres[o], H, W)
        frames.append(colour)
        if o == 0:
            true_depth = depth
    frames = torch.stack(frames)[None]  # [1, 3, 3, H, W]
    T = torch.eye(4).repeat(1, 2, 1, 1)
    T[0, 0, :3, 3] = -centres[-1].float()  # X_source = X_target - centre
    T[0, 1, :3, 3] = -centres[1].float()
    images = image_pyramid(frames, 4)

    logit = torch.full((1, 1, H, W), torch.logit(depth_to_disp(torch.tensor(6.0))).item(), requires_grad=True)
    opt = torch.optim.Adam([logit], lr=0.05)
    cfg = ObjectiveConfig()
    for _ in range(250):
        disp = torch.sigmoid(logit)
        disps = [disp] + [F.avg_pool2d(disp, 2**r) for r in range(1, 4)]
        loss = dipe_objective(images, OFFSETS, disps, T, K_norm[None].float(), cfg).loss
        opt.zero_grad()
        loss.backward()
        opt.step()
    _, depth = disp_to_depth(torch.sigmoid(logit).detach())
    border = 6  # pixels that leave both source views carry no signal
    rel = ((depth - true_depth).abs() / true_depth)[..., border:-border, border:-border]
    assert rel.median().item() < 0.05
