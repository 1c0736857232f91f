"""How the decomposer's speed holds up when another process keeps one CPU busy, per torch thread count.

For each thread setting (explicit counts and the library default, ``auto``) a fresh Python
decomposes the same procedural objects (library default settings) and reports the seconds of the
decomposition alone (imports and model load excluded): once with the machine as it is, once with a
busy-looping process started beside it. It prints both medians, the slow-down, and the slow-down
relative to the machine's fair share (with one of ``C`` CPUs taken, a job that used all of them
may take ``C / (C - 1)`` times longer; the issue's target is at most 1.5 times that).

Usage::

    python benchmarks/bench_threads.py [--objects 4] [--repeats 3] [--threads 1,2,auto]
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_WORKLOAD = """
import json, sys, time
import numpy as np
from sq2img.decompose import decompose_objects
from sq2img.decompose.network import data
from sq2img.devices import set_threads
threads = set_threads(None if sys.argv[1] == "auto" else int(sys.argv[1]))
pts, _, _ = data.make_pool(int(sys.argv[2]), 2048, seed=777, mix=data.FURNITURE_MIX)
clouds = [p.astype(np.float64) for p in pts]
decompose_objects(clouds[:1], device="cpu", iterations=1, polish_iterations=0)  # model load, warm-up
start = time.perf_counter()
decompose_objects(clouds, device="cpu")
print(json.dumps({"seconds": time.perf_counter() - start, "threads": threads}))
"""


def run_workload(threads, objects):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("SQ2IMG_THREADS", None)
    out = subprocess.run(
        [sys.executable, "-c", _WORKLOAD, threads, str(objects)],
        check=True,
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def busy_process():
    """A process that keeps one CPU busy until killed."""
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", default="1,2,auto", help="comma list of counts and 'auto' (the default)")
    options = parser.parse_args(argv)
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    settings = [t.strip() for t in options.threads.split(",") if t.strip()]
    print(f"{cpus} CPUs, load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    results = {(t, loaded): [] for t in settings for loaded in (False, True)}
    used = {}
    for _ in range(options.repeats):  # interleaved so that changes of the background load hit all alike
        for threads in settings:
            for loaded in (False, True):
                busy = busy_process() if loaded else None
                try:
                    if busy:
                        time.sleep(1.0)
                    report = run_workload(threads, options.objects)
                finally:
                    if busy:
                        busy.kill()
                        busy.wait()
                results[threads, loaded].append(report["seconds"])
                used.setdefault((threads, loaded), set()).add(report["threads"])
    share = cpus / max(cpus - 1, 1)
    print(f"{options.objects} objects, library default settings, median of {options.repeats}:")
    print(f"  {'threads':<8} {'alone s':>8} {'busy s':>8} {'slow-down':>10} {'/ share':>8}  (threads used)")
    for threads in settings:
        alone = statistics.median(results[threads, False])
        busy = statistics.median(results[threads, True])
        counts = f"{sorted(used[threads, False])} / {sorted(used[threads, True])}"
        print(f"  {threads:<8} {alone:8.2f} {busy:8.2f} {busy / alone:9.2f}x {busy / alone / share:7.2f}x  {counts}")
    print(f"fair share with one CPU busy: {share:.2f}x; load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
