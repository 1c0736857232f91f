"""Time batched Levenberg-Marquardt with exact pose columns against all-finite-difference Jacobians.

LM in ``sq2img.decompose.fit.refine`` differentiates the 5 shape parameters by forward differences and
the 6 pose parameters (rotation increment, shift) in closed form. This script times it against the
previous Jacobian (11 forward differences) on the same batch, in one run, interleaved, and prints
the medians, their ratio and the Chamfer proxy each reaches (the fits should agree).

Usage::

    python benchmarks/bench_lm.py [--objects 50] [--points 1024] [--iterations 10] [--repeats 5]
"""

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sq2img.decompose.fit import refine  # noqa: E402
from sq2img.decompose.fit.kmeans import kmeans_starts  # noqa: E402
from sq2img.decompose.network import data  # noqa: E402


def differences_only(ctx, base, step=1e-6):
    """The previous Jacobian: forward differences in all 11 parameters."""
    eye = torch.eye(11, dtype=base[0].dtype, device=base[0].device)
    moved = refine._residuals((eye * step).reshape(11, 1, 1, 11), ctx)
    return [torch.movedim((m - r) / step, 0, -1) for m, r in zip(moved, base, strict=True)]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=50)
    parser.add_argument("--points", type=int, default=1024)
    parser.add_argument("--iterations", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    options = parser.parse_args(argv)
    torch.set_num_threads(options.threads)
    pts, _, _ = data.make_pool(options.objects, options.points, seed=777, mix=data.FURNITURE_MIX)
    batch = torch.as_tensor(pts, dtype=torch.float32)
    (start,) = kmeans_starts(batch, [6])
    exact = refine._jacobian
    variants = {"exact pose": exact, "differences": differences_only}
    times = {name: [] for name in variants}
    proxies = {}
    for _ in range(options.repeats):
        for name, jacobian in variants.items():
            refine._jacobian = jacobian
            t0 = time.perf_counter()
            fit = refine.levenberg_marquardt(batch, start, iterations=options.iterations, dtype=torch.float32)
            times[name].append(time.perf_counter() - t0)
            proxies[name] = fit.chamfer.mean().item()
    refine._jacobian = exact
    print(f"LM, {options.objects} objects x 6 primitives, {options.points} points, {options.iterations} iterations:")
    for name in variants:
        median = statistics.median(times[name])
        print(f"  {name:<12} median {median:6.3f} s over {options.repeats}  mean L2 proxy {proxies[name]:.3e}")
    ratio = statistics.median(times["differences"]) / statistics.median(times["exact pose"])
    print(f"  speed-up of exact pose columns: {ratio:.2f}x")


if __name__ == "__main__":
    main()
