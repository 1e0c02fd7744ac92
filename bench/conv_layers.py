"""Every convolution of one training step, timed alone in each memory format: where the step's time goes.

Records the input shape of each ``nn.Conv2d`` call of both networks (depth on the target batch, pose on
its pairs), then times forward + backward of each distinct layer in NCHW, in channels_last and as an
unfold + matmul (im2col), the input's gradient included except for the first layer. The totals say what a
per-layer choice of layout could save at most; the CPU is printed with the table.

    python bench/conv_layers.py [--size 160x64] [--batch 8] [--pose-mode pairs] [--reps 5]
"""

from __future__ import annotations

import argparse
import collections
import sys
import time

import torch
import torch.nn.functional as F


def conv_shapes(width: int, height: int, batch: int, pose_mode: str) -> collections.Counter:
    """(input shape, in, out, kernel, stride, padding, bias) -> calls per step, from forward hooks."""
    from dipe.models import DepthNet, PoseNet

    depth_net = DepthNet(pretrained=None, validate=False)
    pose_net = PoseNet(mode=pose_mode, num_frames=3, pretrained=None, validate=False)
    shapes: collections.Counter = collections.Counter()

    def hook(m, inputs):
        key = (tuple(inputs[0].shape), m.in_channels, m.out_channels, m.kernel_size, m.stride, m.padding)
        shapes[key + (m.bias is not None,)] += 1

    convs = [m for n in (depth_net, pose_net) for m in n.modules() if isinstance(m, torch.nn.Conv2d)]
    handles = [m.register_forward_pre_hook(hook) for m in convs]
    with torch.no_grad():
        depth_net(torch.rand(batch, 3, height, width))
        pose_net(torch.rand(batch, 3, 3, height, width), (0, -1, 1))
    for h in handles:
        h.remove()
    return shapes


def _im2col(x, weight, bias, stride, padding):
    n, _, h, w = x.shape
    out_c, _, kh, kw = weight.shape
    cols = F.unfold(x, (kh, kw), padding=padding, stride=stride)
    ho, wo = (h + 2 * padding[0] - kh) // stride[0] + 1, (w + 2 * padding[1] - kw) // stride[1] + 1
    y = weight.reshape(out_c, -1) @ cols
    if bias is not None:
        y = y + bias.view(1, out_c, 1)
    return y.view(n, out_c, ho, wo)


def time_layer(key, layout: str, reps: int) -> float:
    """Milliseconds for one forward + backward of the layer ``key`` in ``layout``."""
    shape, cin, cout, k, s, p, bias = key
    conv = torch.nn.Conv2d(cin, cout, k, s, p, bias=bias)
    x = torch.randn(*shape)
    if layout == "channels_last":
        conv.to(memory_format=torch.channels_last)
        x = x.to(memory_format=torch.channels_last)
    x.requires_grad_(shape[1] not in (3, 6, 9))  # the networks' inputs need no gradient

    def once():
        conv.weight.grad = None
        y = conv(x) if layout != "im2col" else _im2col(x, conv.weight, conv.bias, s, p)
        y.backward(torch.ones_like(y))

    for _ in range(2):
        once()
    t0 = time.perf_counter()
    for _ in range(reps):
        once()
    return (time.perf_counter() - t0) / reps * 1e3


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", default="160x64", help="WIDTHxHEIGHT")
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--pose-mode", default="pairs", choices=["pairs", "all"])
    p.add_argument("--reps", type=int, default=5)
    args = p.parse_args(argv)
    from dipe.system import describe_machine

    width, height = (int(v) for v in args.size.split("x"))
    torch.manual_seed(0)
    layouts = ("nchw", "channels_last", "im2col")
    shapes = conv_shapes(width, height, args.batch, args.pose_mode)
    print(f"Machine: {describe_machine()}, {torch.get_num_threads()} threads; {args.size} batch {args.batch}, "
          f"{args.pose_mode} pose, fp32, forward + backward, mean of {args.reps} after 2.\n")  # fmt: skip
    print("| calls | input | in -> out, kernel, stride | " + " | ".join(f"{n} ms" for n in layouts) + " |")
    print("|---|---|---|" + "---|" * len(layouts))
    totals = dict.fromkeys((*layouts, "best"), 0.0)
    for key, calls in sorted(shapes.items(), key=lambda kv: -kv[0][0][2] * kv[0][0][3]):
        ms = {n: calls * time_layer(key, n, args.reps) for n in layouts}
        for n, v in ms.items():
            totals[n] += v
        totals["best"] += min(ms["nchw"], ms["channels_last"])
        shape, cin, cout, k, s, _, _ = key
        cells = " | ".join(f"{ms[n]:.1f}" for n in layouts)
        print(f"| {calls} | {'x'.join(map(str, shape))} | {cin} -> {cout}, {k[0]}x{k[1]}, /{s[0]} | {cells} |")
    print(f"| | **total** | | {' | '.join(f'{totals[n]:.0f}' for n in layouts)} |")
    print(f"\nthe faster of NCHW and channels_last per layer: {totals['best']:.0f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
