"""The training step with both networks on two threads against two single-thread streams, in one process.

On 2 cores the networks run with intra-op parallelism at about 78% efficiency (BENCHMARKS.md). The
alternative measured here: the depth network on one core and the pose network on the other, each a
single-thread stream, forward and backward; the objective between them keeps both threads. The
backward is split at the networks' outputs (``torch.autograd.grad`` of the loss with respect to the
disparities and the poses, then one ``backward`` per network, each in its own thread), so the weights'
gradients are the same sums as the ordinary step's, up to the single-thread kernels' summation order.

Both set-ups are stepped in turn on the same case, so a machine whose speed drifts affects both alike.
Prints the medians, the minima, the ratio and the relative gradient difference, with the CPU.

    python bench/two_streams.py [--size 160x64] [--batch 8] [--rounds 8] [--steps 3] [--pose-downsample 1]
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import train_step  # noqa: E402  (the bench's own case builder: the same networks, batch and step)


def _single_thread_pool():
    """Two worker threads, each set to one intra-op thread (OpenMP's thread count is per calling thread)."""
    import threading

    import torch

    main_threads = torch.get_num_threads()
    pool = ThreadPoolExecutor(2, initializer=torch.set_num_threads, initargs=(1,))
    barrier = threading.Barrier(2)

    def count():
        barrier.wait()  # both workers at once, so each reports itself
        return threading.get_ident(), torch.get_num_threads()

    seen = [f.result() for f in [pool.submit(count) for _ in range(2)]]
    if len({ident for ident, _ in seen}) != 2 or any(n != 1 for _, n in seen):
        raise RuntimeError(f"worker threads did not each keep one intra-op thread: {seen}")
    if torch.get_num_threads() != main_threads:
        raise RuntimeError(f"the main thread lost its intra-op threads: {main_threads} -> {torch.get_num_threads()}")
    torch.set_num_threads(main_threads)  # the workers also wrote torch's global default, which new threads read
    return pool


def make_two_stream_step(case: dict, cfg, pool):
    import torch

    from dipe.objective import image_pyramid

    batch, depth_net, pose_net, opt = case["batch"], case["depth_net"], case["pose_net"], case["opt"]
    frames = batch.network_frames
    target = frames[:, batch.target_index]

    def step():
        fd = pool.submit(depth_net, target)
        fp = pool.submit(pose_net, frames, batch.offsets)
        disps, pose = fd.result(), fp.result()
        T = pose.T_target_to_source
        pyramid = image_pyramid(batch.frames, cfg.num_scales)
        objective = case["objective_fn"](pyramid, batch.offsets, disps, T, batch.K_norm, cfg)
        opt.zero_grad(set_to_none=True)
        grads = torch.autograd.grad(objective.loss, [*disps, T])
        bd = pool.submit(torch.autograd.backward, disps, grads[:-1])
        bp = pool.submit(torch.autograd.backward, [T], [grads[-1]])
        bd.result(), bp.result()
        opt.step()
        return objective.loss.detach()

    return step


def _grads(case: dict) -> list:
    return [p.grad.clone() for p in case["opt"].param_groups[0]["params"]]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    train_step.add_in_process_arguments(p, rounds=8)
    p.add_argument("--coarse-conv", default="im2col", choices=["native", "im2col"])
    p.add_argument("--pose-downsample", type=int, default=1)
    args = p.parse_args(argv)

    from dipe.objective import ObjectiveConfig

    cfg = ObjectiveConfig(multiscale="weighted", outlier_mask=True)
    pool = _single_thread_pool()
    settings = {"coarse_conv": args.coarse_conv, "pose_downsample": args.pose_downsample}
    cases = {name: train_step.in_process_case(args, **settings) for name in ("two threads", "two streams")}
    steps = {
        "two threads": train_step.make_step(cases["two threads"], cfg),
        "two streams": make_two_stream_step(cases["two streams"], cfg, pool),
    }
    # The same weights and batch: the first step's gradients must agree up to summation order.
    losses = {name: float(step()) for name, step in steps.items()}
    pairs = list(zip(_grads(cases["two streams"]), _grads(cases["two threads"]), strict=True))
    diff = sum(float((a - b).norm() ** 2) for a, b in pairs) ** 0.5 / sum(float(b.norm() ** 2) for _, b in pairs) ** 0.5
    times = train_step.alternate(steps, args.rounds, args.steps, warmup=1)  # the first step was above
    note = f", coarse_conv {args.coarse_conv}, pose_downsample {args.pose_downsample}; main thread"
    train_step.print_comparison(args, times, "set-up", "two threads", note=note)
    print(f"\nfirst-step loss {losses['two threads']:.7f} / {losses['two streams']:.7f}; gradient difference "
          f"(norm over all weights, relative): {diff:.1e}, one- against two-thread kernels' rounding")
    pool.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
