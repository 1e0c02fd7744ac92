"""Profile one training step with torch.profiler and print the top operators by self CPU time.

    python bench/profile_step.py [--size 640x192] [--batch 4] [--precision 32|bf16-mixed] [--mode weighted]
                                 [--no-channels-last] [--coarse-conv native|im2col] [--pose-downsample 2]
                                 [--rows 20] [--sort self_cpu_time_total|cpu_time_total]
"""

from __future__ import annotations

import argparse
import sys

import torch
from torch.profiler import ProfilerActivity, profile

from dipe.data.sample import Batch
from dipe.models import DepthNet, PoseNet
from dipe.models.coarse_conv import use_coarse_conv
from dipe.objective import ObjectiveConfig
from dipe.training.step import compute_losses


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--size", default="640x192")
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--precision", default="32", choices=["32", "bf16-mixed"])
    p.add_argument("--mode", default="weighted")
    p.add_argument("--no-channels-last", action="store_true")
    p.add_argument("--coarse-conv", default="native", choices=["native", "im2col"], help="trainer.coarse_conv")
    p.add_argument("--pose-downsample", type=int, default=1, help="model.pose_downsample (the demo's: 2)")
    p.add_argument("--rows", type=int, default=20)
    p.add_argument("--sort", default="self_cpu_time_total", help="a torch.profiler key_averages column")
    args = p.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    torch.manual_seed(0)
    depth_net = DepthNet(pretrained=None, validate=False)
    pose_net = PoseNet(
        mode="pairs", num_frames=3, pretrained=None, validate=False, input_downsample=args.pose_downsample
    )
    if not args.no_channels_last:
        depth_net.to(memory_format=torch.channels_last)
        pose_net.to(memory_format=torch.channels_last)
    if args.coarse_conv == "im2col":  # as the trainer: after the memory format
        for net in (depth_net, pose_net):
            use_coarse_conv(net.encoder)
    opt = torch.optim.Adam([*depth_net.parameters(), *pose_net.parameters()], lr=1e-4, fused=True)  # as optim.fused
    B = args.batch
    frames = torch.nn.functional.interpolate(
        torch.rand(B * 3, 3, height // 8, width // 8), size=(height, width), mode="bilinear"
    ).view(B, 3, 3, height, width)
    K = torch.tensor([[0.58, 0, 0.5], [0, 1.92, 0.5], [0, 0, 1.0]]).repeat(B, 1, 1)
    batch = Batch(frames=frames, offsets=(0, -1, 1), K_norm=K)
    cfg = ObjectiveConfig(multiscale=args.mode)
    bf16 = args.precision == "bf16-mixed"

    def step() -> None:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            out = compute_losses(batch, depth_net, pose_net, cfg)
        opt.zero_grad(set_to_none=True)
        out.loss.backward()
        opt.step()

    for _ in range(2):
        step()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        step()
    print(prof.key_averages().table(sort_by=args.sort, row_limit=args.rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
