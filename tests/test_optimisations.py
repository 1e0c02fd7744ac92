"""Every speed-up keeps the loss of a fixed batch equal to the plain, unoptimised computation.

The reference below is Eq. 12 written the slow, obvious way: one source view at a time, identity errors
recomputed wherever they are needed, the disparity upsampled per view, no caching.
"""

import pytest
import torch
import torch.nn.functional as F

from dipe.data.sample import Batch
from dipe.geometry import disp_to_depth, scale_intrinsics, warp
from dipe.models import DepthNet, PoseNet
from dipe.objective import ObjectiveConfig, dipe_objective, image_pyramid
from dipe.photometric import photometric_error, smoothness_loss
from dipe.training.step import compute_losses

OFFSETS = (0, -1, 1)


def reference_loss(frames: torch.Tensor, offsets, disps, T, K_norm, cfg: ObjectiveConfig) -> torch.Tensor:
    B, Fr, _, H, W = frames.shape
    t = offsets.index(0)
    srcs = [i for i, o in enumerate(offsets) if o != 0]
    total = 0.0
    for r in range(cfg.num_scales):
        # Each level from the full-resolution frames directly (2^r x 2^r block means).
        level = (
            frames if r == 0 else F.avg_pool2d(frames.reshape(B * Fr, 3, H, W), 2**r).reshape(B, Fr, 3, H >> r, W >> r)
        )
        if cfg.multiscale == "full_resolution":
            imgs, disp = frames, F.interpolate(disps[r], size=(H, W), mode="bilinear", align_corners=False)
        else:
            imgs, disp = level, disps[r]
        h, w = imgs.shape[-2:]
        depth = disp_to_depth(disp, cfg.min_depth, cfg.max_depth)[1]
        K = scale_intrinsics(K_norm, w, h)
        target = imgs[:, t]
        errors, keep = [], []
        for j, s in enumerate(srcs):
            warped, grid = warp(imgs[:, s], depth, T[:, j], K)
            e = photometric_error(warped, target, cfg.ssim_weight)
            m = torch.ones_like(e, dtype=torch.bool)
            if cfg.in_image_mask:
                m &= (grid.abs() <= 1).all(-1)[:, None]
            if cfg.auto_mask:
                m &= e.detach() < photometric_error(imgs[:, s], target, cfg.ssim_weight)
            errors.append(e)
            keep.append(m)
        stacked = torch.stack([e.detach() for e in errors], 1)
        for b in range(B):  # outlier statistics per sample, over all its views
            if cfg.outlier_mask:
                mu, sigma = stacked[b].mean(), stacked[b].std()
                for j in range(len(srcs)):
                    e = errors[j][b].detach()
                    keep[j][b] &= (e > mu - cfg.outlier_lower * sigma) & (e < mu + cfg.outlier_upper * sigma)
        if cfg.min_reprojection:
            minimum = stacked.min(1).values
            keep = [k & (e.detach() <= minimum) for k, e in zip(keep, errors, strict=False)]
        pe = sum((e * k).sum() / (k.sum() + 1e-7) for e, k in zip(errors, keep, strict=False))
        weight = cfg.scale_factor**r if cfg.multiscale == "weighted" else 1.0
        smooth = smoothness_loss(disps[r], level[:, t])
        total = total + cfg.photometric_weight * weight * pe + cfg.smoothness_weight * cfg.smoothness_factor**r * smooth
    return total / cfg.num_scales


def _batch(B=2, H=64, W=96, seed=0):
    g = torch.Generator().manual_seed(seed)
    frames = torch.rand(B, 3, 3, H // 4, W // 4, generator=g)
    frames = F.interpolate(frames.flatten(0, 1), size=(H, W), mode="bilinear").view(B, 3, 3, H, W)
    K = torch.tensor([[0.58, 0, 0.5], [0, 1.92, 0.5], [0, 0, 1.0]]).repeat(B, 1, 1)
    return frames, K


@pytest.mark.parametrize("mode", ["weighted", "full_resolution", "plain"])
@pytest.mark.parametrize("outlier", [True, False])
def test_batched_objective_equals_per_view_reference(mode, outlier):
    frames, K = _batch()
    g = torch.Generator().manual_seed(1)
    disps = [torch.rand(2, 1, 64 >> r, 96 >> r, generator=g) * 0.3 + 0.02 for r in range(4)]
    T = torch.eye(4).repeat(2, 2, 1, 1)
    T[:, 0, :3, 3] = torch.tensor([0.05, 0.0, -0.4])
    T[:, 1, :3, 3] = torch.tensor([-0.05, 0.01, 0.4])
    cfg = ObjectiveConfig(multiscale=mode, outlier_mask=outlier)
    fast = dipe_objective(image_pyramid(frames, 4), OFFSETS, disps, T, K, cfg).loss
    slow = reference_loss(frames, OFFSETS, disps, T, K, cfg)
    assert abs(fast.item() - slow.item()) <= 1e-5 * abs(slow.item())


def _nets():
    torch.manual_seed(0)
    return DepthNet(pretrained=None), PoseNet(mode="pairs", num_frames=3, pretrained=None)


def test_training_step_loss_equals_reference_and_channels_last_changes_nothing():
    frames, K = _batch()
    batch = Batch(frames=frames, offsets=OFFSETS, K_norm=K)
    depth_net, pose_net = _nets()
    cfg = ObjectiveConfig()
    out = compute_losses(batch, depth_net, pose_net, cfg)
    slow = reference_loss(frames, OFFSETS, out.disps, out.T_target_to_source, K, cfg)
    assert abs(out.loss.item() - slow.item()) <= 1e-5 * abs(slow.item())
    # channels_last reorders the convolutions' float32 sums (~1e-7), which can flip a pixel sitting on a
    # mask threshold and move the loss by more than that; in float64 the layouts must agree to rounding.
    depth_net, pose_net = depth_net.double(), pose_net.double()
    batch64 = Batch(frames=frames.double(), offsets=OFFSETS, K_norm=K)
    nchw = compute_losses(batch64, depth_net, pose_net, cfg)
    depth_net.to(memory_format=torch.channels_last)
    pose_net.to(memory_format=torch.channels_last)
    cl = compute_losses(batch64, depth_net, pose_net, cfg)
    for a, b in zip(cl.disps, nchw.disps, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-7)
    assert abs(cl.loss.item() - nchw.loss.item()) <= 1e-5 * abs(nchw.loss.item())


def test_bf16_autocast_loss_within_one_percent_of_fp32():
    frames, K = _batch()
    batch = Batch(frames=frames, offsets=OFFSETS, K_norm=K)
    depth_net, pose_net = _nets()
    cfg = ObjectiveConfig()
    fp32 = compute_losses(batch, depth_net, pose_net, cfg).loss.item()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        bf16 = compute_losses(batch, depth_net, pose_net, cfg).loss.item()
    assert abs(bf16 - fp32) <= 0.01 * abs(fp32)


def test_recomputing_the_errors_in_backward_changes_neither_loss_nor_gradients():
    frames, K = _batch()
    grads = []
    for recompute in (False, True):
        disps = [
            (
                torch.rand(2, 1, 64 >> r, 96 >> r, generator=torch.Generator().manual_seed(r)) * 0.3 + 0.02
            ).requires_grad_()
            for r in range(4)
        ]
        T = torch.eye(4).repeat(2, 2, 1, 1)
        T[:, :, 0, 3] = torch.tensor([0.05, -0.05])
        T.requires_grad_()
        cfg = ObjectiveConfig(recompute_errors=recompute)
        loss = dipe_objective(image_pyramid(frames, 4), OFFSETS, disps, T, K, cfg).loss
        loss.backward()
        grads.append((loss.detach(), [d.grad for d in disps], T.grad))
    torch.testing.assert_close(grads[0][0], grads[1][0], rtol=0, atol=0)
    for a, b in zip(grads[0][1], grads[1][1], strict=True):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-9)
    torch.testing.assert_close(grads[0][2], grads[1][2], rtol=1e-6, atol=1e-9)


def test_fused_adam_takes_the_same_steps_as_the_per_parameter_loop():
    """Same gradients in, same parameters out (to float rounding): only the optimiser's kernel differs."""
    from dipe.config import RunConfig
    from dipe.training.module import DiPEModule

    frames, K = _batch()
    batch = Batch(frames=frames, offsets=OFFSETS, K_norm=K)
    modules, optimisers = [], []
    for fused in (True, False):
        cfg = RunConfig()
        cfg.model.pretrained = "scratch"
        cfg.optim.lr = 1e-3
        cfg.optim.fused = fused
        torch.manual_seed(0)
        modules.append(DiPEModule(cfg, pretrained="scratch"))
        optimisers.append(modules[-1].configure_optimizers()["optimizer"])
        assert optimisers[-1].defaults["fused"] is fused
    fused_net, loop_net = modules
    start = [p.detach().clone() for p in fused_net.parameters()]
    for _ in range(3):
        for opt in optimisers:
            opt.zero_grad()
        compute_losses(batch, fused_net.depth_net, fused_net.pose_net, cfg.objective).loss.backward()
        for a, b in zip(fused_net.parameters(), loop_net.parameters(), strict=True):
            b.grad = None if a.grad is None else a.grad.clone()
        for opt in optimisers:
            opt.step()
    assert max((p - s).abs().max().item() for p, s in zip(fused_net.parameters(), start, strict=True)) > 1e-3
    # To float rounding: 2 ulp relative (a 1-ulp difference of a weight near 1 is 1.19e-7, above any atol
    # of 1e-7; seen with NCHW weights, which trainer.channels_last: auto picks at 640x192 on AVX2).
    for a, b in zip(fused_net.parameters(), loop_net.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=2.4e-7, atol=1e-7)


def test_box_filter_and_its_backward_equal_average_pooling():
    from dipe.photometric import box_filter3

    def reference(x):
        flat = x.reshape(-1, *x.shape[-3:])
        return F.avg_pool2d(F.pad(flat, (1, 1, 1, 1), mode="reflect"), 3, 1).reshape(x.shape)

    g = torch.Generator().manual_seed(0)
    x = torch.rand(2, 2, 3, 7, 9, dtype=torch.float64, generator=g).requires_grad_()
    upstream = torch.rand(2, 2, 3, 7, 9, dtype=torch.float64, generator=g)
    fast, slow = box_filter3(x), reference(x)
    torch.testing.assert_close(fast, slow, rtol=0, atol=1e-14)
    (g_fast,) = torch.autograd.grad(fast, x, upstream)
    (g_slow,) = torch.autograd.grad(slow, x, upstream)
    torch.testing.assert_close(g_fast, g_slow, rtol=0, atol=1e-14)
    assert torch.autograd.gradcheck(box_filter3, (x[:1, :1].detach().requires_grad_(),))
    cl = x.detach().float()[0].contiguous(memory_format=torch.channels_last)  # [2, 3, 7, 9] in NHWC
    torch.testing.assert_close(box_filter3(cl), reference(cl), rtol=1e-6, atol=1e-7)


def test_decoder_padding_in_bf16_changes_no_value():
    """Padding in the input's precision under autocast gives the same disparities as padding in float32."""
    torch.manual_seed(0)
    net = DepthNet(pretrained=None)
    images = torch.rand(1, 3, 64, 96)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        fast = net(images)
    for m in net.modules():  # back to autocast's float32 padding
        if isinstance(m, torch.nn.ReflectionPad2d):  # the decoder's pads, which pad in the input's precision
            m.forward = lambda x, m=m: torch.nn.ReflectionPad2d.forward(m, x)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        slow = net(images)
    for a, b in zip(fast, slow, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_decoder_padding_backward_equals_reflection_pad_backward():
    from dipe.padding import reflect_pad1

    g = torch.Generator().manual_seed(0)
    for shape in ((2, 3, 5, 7), (1, 2, 2, 3)):
        x = torch.rand(shape, dtype=torch.float64, generator=g).requires_grad_()
        upstream = torch.rand(shape[0], shape[1], shape[2] + 2, shape[3] + 2, dtype=torch.float64, generator=g)
        fast = reflect_pad1(x)
        slow = F.pad(x, (1, 1, 1, 1), mode="reflect")
        torch.testing.assert_close(fast, slow, rtol=0, atol=0)
        (g_fast,) = torch.autograd.grad(fast, x, upstream)
        (g_slow,) = torch.autograd.grad(slow, x, upstream)
        torch.testing.assert_close(g_fast, g_slow, rtol=0, atol=1e-14)
        assert torch.autograd.gradcheck(reflect_pad1, (x,))


def test_compiled_objective_gives_the_eager_loss_and_gradients():
    """``trainer.compile: objective`` (the fastest CPU setting) changes no value beyond float rounding."""
    import shutil

    if shutil.which("g++") is None:
        pytest.skip("torch.compile on the CPU needs a C++ compiler (g++)")
    frames, K = _batch(B=1, H=64, W=64)
    results = []
    for fn in (dipe_objective, torch.compile(dipe_objective, dynamic=False)):
        disps = [
            (torch.rand(1, 1, 64 >> r, 64 >> r, generator=torch.Generator().manual_seed(r)) * 0.3 + 0.02)
            .requires_grad_()
            for r in range(4)
        ]
        T = torch.eye(4).repeat(1, 2, 1, 1)
        T[:, :, 0, 3] = torch.tensor([0.05, -0.05])
        T.requires_grad_()
        loss = fn(image_pyramid(frames, 4), OFFSETS, disps, T, K[:1], ObjectiveConfig()).loss
        loss.backward()
        results.append((loss.detach(), disps[0].grad, T.grad))
    (eager, g_eager, t_eager), (compiled, g_compiled, t_compiled) = results
    assert abs(compiled.item() - eager.item()) <= 1e-5 * abs(eager.item())
    torch.testing.assert_close(g_compiled, g_eager, rtol=1e-4, atol=1e-7)
    torch.testing.assert_close(t_compiled, t_eager, rtol=1e-4, atol=1e-7)
