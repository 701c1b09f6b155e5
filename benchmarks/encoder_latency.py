"""Benchmark: per-decision latency of the shared temporal encoder on CPU (target <= 1 ms).

One decision = one ``SharedTemporalEncoder`` forward at batch 1 on a window of T IMU samples plus
the context token, with the LSTM state carried from the previous call (as deployed), in eval mode
under ``torch.inference_mode``. T = 20 and T = 100 (200 Hz IMU over 0.5 s between keyframes);
without a mask (fast path) and with 10 % of the samples masked (packed-LSTM path); with one
intra-op thread and with torch's default. Usage::

    python benchmarks/encoder_latency.py [--calls 1000] [--imu-dim 6] [--context-dim 16]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from adaptive_slam.modules import SharedTemporalEncoder


def _time_calls(
    encoder: SharedTemporalEncoder,
    steps: int,
    masked: bool,
    calls: int,
    imu_dim: int,
    context_dim: int,
) -> list[float]:
    gen = torch.Generator().manual_seed(0)
    imu = torch.randn(1, steps, imu_dim, generator=gen)
    context = torch.randn(1, context_dim, generator=gen)
    mask = None
    if masked:
        mask = torch.ones(1, steps, dtype=torch.bool)
        mask[0, ::10] = False  # every 10th sample missing
    state = encoder.init_state(1)
    times = []
    with torch.inference_mode():
        for _ in range(50):  # warm-up: allocator, oneDNN/MKL kernels
            state = encoder(imu, context, mask, state).state
        for _ in range(calls):
            t0 = time.perf_counter()
            state = encoder(imu, context, mask, state).state
            times.append((time.perf_counter() - t0) * 1e3)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--calls", type=int, default=1000)
    parser.add_argument("--imu-dim", type=int, default=6)
    parser.add_argument("--context-dim", type=int, default=16)
    args = parser.parse_args()
    torch.manual_seed(0)
    encoder = SharedTemporalEncoder(args.imu_dim, args.context_dim).eval()
    default_threads = torch.get_num_threads()
    print(
        f"torch {torch.__version__}, batch 1, d_model 64, 4 heads, {args.calls} calls, "
        f"carried LSTM state, eval + inference_mode"
    )
    print("| threads | T | mask | median ms | p90 ms |")
    print("|---|---|---|---|---|")
    for threads in (1, default_threads):
        torch.set_num_threads(threads)
        for steps in (20, 100):
            for masked in (False, True):
                times = sorted(
                    _time_calls(encoder, steps, masked, args.calls, args.imu_dim, args.context_dim)
                )
                p90 = times[int(0.9 * (len(times) - 1))]
                label = "10% masked" if masked else "none"
                print(
                    f"| {threads} | {steps} | {label} | {statistics.median(times):.3f} "
                    f"| {p90:.3f} |"
                )
    torch.set_num_threads(default_threads)


if __name__ == "__main__":
    main()
