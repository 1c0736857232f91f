"""Batch throughput: images per minute on the local engine (one image per call, then batched) vs Ray
workers, and the runner's per-job overhead.

One run, the tiny random pipeline of the tests (CPU, offline), a sweep of the living room:
``--jobs`` orbit views at ``--size`` with ``--steps`` denoising steps, one image each.

* local engine: this process, ``--threads`` torch threads (default 1, the engines' default), one
  image per diffusers call, then ``--batch-size`` images per call;
* ray engine: ``--workers`` actors (default 2) of ``--threads`` threads each, on a local Ray; its
  start (Ray itself, then every worker loading the pipeline) is timed apart from the run.

Per job of the local run it splits the time into the diffusers pipeline call, the depth/instance
render, and the rest (the runner: job check, scene lookup, condition images, PNG + metadata writes,
resume records) and prints the rest as a fraction of the job. It checks that both engines wrote
identical pixels, and how far the batched images are from one at a time. The load average is
printed before and after (the machine is shared: figures are only comparable within one run).

    python benchmarks/bench_batch.py [--jobs 12] [--size 128] [--steps 8] [--workers 2] [--threads 1]
        [--batch-size 4]
"""

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from tests.conftest import build_tiny_pipeline  # noqa: E402  (sets HF_HUB_OFFLINE=1)

SCENE = ROOT / "examples" / "living_room.sq.json"


class Stopwatch:
    """Accumulates the seconds spent inside a wrapped method, per call."""

    def __init__(self, owner, name):
        self.calls, original = [], getattr(owner, name)

        def timed(*args, **kwargs):
            start = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                self.calls.append(time.perf_counter() - start)

        setattr(owner, name, timed)


def run_engine(name, jobs, out, settings):
    """(start seconds, run seconds, outcomes) of one engine over ``jobs``; the start includes loading pipelines."""
    from sq2img.engines import get_engine

    start = time.perf_counter()
    engine = get_engine(name, out, settings)
    engine.warm_up(jobs[0])  # every worker loads its pipeline
    started = time.perf_counter()
    try:
        outcomes = list(engine.run(jobs))
    finally:
        engine.close()
    return started - start, time.perf_counter() - started, outcomes


def load():
    import os

    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def images(folder):
    import numpy as np
    from PIL import Image

    return {path.name: np.asarray(Image.open(path)).astype(int) for path in sorted(Path(folder).glob("*.png"))}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=12)
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--steps", type=int, default=8)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1, help="torch threads per worker, both engines")
    parser.add_argument("--batch-size", type=int, default=4, help="images per diffusers call, local batched run")
    args = parser.parse_args()

    import datetime
    import os

    from sq2img.engines import EngineSettings, get_engine
    from sq2img.generation import Generator
    from sq2img.render import Renderer
    from sq2img.views import plan

    cpus = os.cpu_count()
    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    print(f"{now}; load average {load()}; {cpus} CPUs")
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        tiny = build_tiny_pipeline(folder / "tiny")
        jobs = plan(
            SCENE,
            cameras=[f"orbit {args.jobs}"],
            prompts=["a cosy living room"],
            size=(args.size, args.size),
            steps=args.steps,
            model=str(tiny / "model"),
            controlnets={"depth": str(tiny / "controlnet")},
        )
        print(f"{len(jobs)} jobs, {args.size}x{args.size}, {args.steps} steps, tiny pipeline, ray-cast depth")

        diffusers_call = Stopwatch(Generator, "draw")
        rendering = Stopwatch(Renderer, "render")
        local = EngineSettings(gl="raycast", threads=args.threads)
        run_engine("local", jobs[:1], folder / "warm", local)  # loads the pipeline, fills caches
        diffusers_call.calls.clear()
        rendering.calls.clear()
        job_times = []
        engine = get_engine("local", folder / "local", local)
        start = time.perf_counter()
        for job in jobs:
            begin = time.perf_counter()
            (outcome,) = engine.worker.run([job.to_dict()])
            job_times.append(time.perf_counter() - begin)
            assert outcome.error is None, outcome.error
        local_seconds = time.perf_counter() - start
        engine.close()
        rest = [t - d - r for t, d, r in zip(job_times, diffusers_call.calls, rendering.calls, strict=True)]
        job_ms, diffusers_ms = statistics.median(job_times) * 1e3, statistics.median(diffusers_call.calls) * 1e3
        render_ms, rest_ms = statistics.median(rendering.calls) * 1e3, statistics.median(rest) * 1e3
        local_rate = 60 * len(jobs) / local_seconds
        print(
            f"local ({args.threads} torch threads, 1 image per call): {local_rate:.1f} images/minute"
            f" ({local_seconds:.2f} s)"
        )
        print(
            f"  per job (median): {job_ms:.1f} ms = diffusers call {diffusers_ms:.1f} ms + render {render_ms:.1f} ms"
            f" + runner {rest_ms:.1f} ms; runner overhead {100 * rest_ms / job_ms:.1f} % of the job"
            f" ({100 * (rest_ms + render_ms) / job_ms:.1f} % with the render)"
        )

        batched = EngineSettings(gl="raycast", threads=args.threads, batch_size=args.batch_size)
        _, batched_seconds, outcomes = run_engine("local", jobs, folder / "batched", batched)
        assert all(outcome.error is None for outcome in outcomes), [o.error for o in outcomes if o.error]
        batched_rate = 60 * len(jobs) / batched_seconds
        one, many = images(folder / "local" / "images"), images(folder / "batched" / "images")
        worst = max(abs(one[name] - many[name]).max() for name in one)
        moved = sum((one[name] != many[name]).sum() for name in one) / sum(one[name].size for name in one)
        print(
            f"local, {args.batch_size} images per call: {batched_rate:.1f} images/minute ({batched_seconds:.2f} s;"
            f" {batched_rate / local_rate:.2f} x one per call); against one per call: max |difference| {worst}"
            f" levels, {100 * moved:.3f} % of values differ"
        )

        try:
            import ray  # noqa: F401
        except ImportError:
            print("ray: not installed (pip install -e '.[ray]'); skipped")
            return
        ray_settings = EngineSettings(gl="raycast", threads=args.threads, workers=args.workers)
        startup, ray_seconds, outcomes = run_engine("ray", jobs, folder / "ray", ray_settings)
        assert all(outcome.error is None for outcome in outcomes), [o.error for o in outcomes if o.error]
        ray_rate = 60 * len(jobs) / ray_seconds
        print(
            f"ray ({args.workers} workers x {args.threads} threads, 1 image per call): {ray_rate:.1f} images/minute"
            f" ({ray_seconds:.2f} s; start {startup:.1f} s not counted; {60 * len(jobs) / (ray_seconds + startup):.1f}"
            " with it)"
        )
        ideal = min(args.workers, max(cpus // args.threads, 1))
        print(
            f"ratio ray / local: {ray_rate / local_rate:.2f} (at best {ideal} on {cpus} CPUs: {args.workers} workers x"
            f" {args.threads} threads, minus what other processes take: load average now {load()})"
        )
        ray_images = images(folder / "ray" / "images")
        same = all((one[name] == ray_images[name]).all() for name in one)
        print(f"identical pixels on both engines (1 image per call, {args.threads} threads): {same}")


if __name__ == "__main__":
    main()
