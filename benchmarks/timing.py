"""Timing helper shared by the benchmark scripts (run as ``python benchmarks/NAME.py``)."""

import statistics
import time


def median_time(function, repeats):
    """Median wall-clock seconds of ``repeats`` calls of ``function()``."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def run_timed(command, **options):
    """Run ``command`` (``subprocess.run`` with ``check=True`` and ``options``): its wall-clock and CPU
    (user + system) seconds and the completed process. On a busy machine the CPU seconds are the
    steadier figure."""
    import resource
    import subprocess

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    run = subprocess.run(command, check=True, **options)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), run


def medians(values):
    """Median wall-clock and CPU seconds of ``(wall, cpu)`` pairs, and the fastest wall-clock."""
    wall, cpu = zip(*values, strict=True)
    return statistics.median(wall), statistics.median(cpu), min(wall)
