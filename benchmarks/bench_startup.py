"""Start-up time of the CLI: ``sq2img info``, the decomposer's imports + weights, and ``decompose --no-refine``.

Prints the median wall-clock seconds of ``--repeats`` runs of each and their CPU seconds, with the
load average (the machine's other work shows in these figures, less in the CPU seconds).

Usage::

    python benchmarks/bench_startup.py [--repeats 5]
"""

import argparse
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from timing import medians, run_timed  # noqa: E402  (benchmarks/ is the script's folder, first on the path)

# The decomposer's start-up: what `sq2img decompose` imports, reading the example scan (a point-only
# PLY, read by numpy) and loading the shipped weights; then the whole command with the network only.
_ARMCHAIR = "examples/point_clouds/armchair.ply"
_DECOMPOSE_STARTUP = (
    "import torch; torch.set_num_threads(1); from sq2img.decompose import command, pipeline;"
    f" command.read_objects({_ARMCHAIR!r}); pipeline.cached_model(None, torch.device('cpu'))"
)


def commands(folder):
    """Name -> command line of every timed command (outputs go to ``folder``)."""
    network_only = ["decompose", _ARMCHAIR, "-o", str(Path(folder) / "armchair.sq.json"), "--no-refine"]
    return {
        "python alone": [sys.executable, "-c", "pass"],
        "sq2img info": [sys.executable, "-m", "sq2img", "info", "examples/living_room.sq.json"],
        "decompose start-up (imports + weights)": [sys.executable, "-c", _DECOMPOSE_STARTUP],
        "decompose --no-refine (end to end)": [sys.executable, "-m", "sq2img", *network_only, "--threads", "1"],
    }


def timed(command):
    """Wall-clock and CPU seconds of ``command`` (:func:`timing.run_timed`)."""
    wall, cpu, _ = run_timed(command, cwd=ROOT, capture_output=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    return wall, cpu


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    options = parser.parse_args(argv)
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}, {os.cpu_count()} CPUs")
    with tempfile.TemporaryDirectory() as folder:
        timed_commands = commands(folder)
        times = {name: [] for name in timed_commands}
        for _ in range(options.repeats):  # interleaved, so a burst of load hits every command alike
            for name, command in timed_commands.items():
                times[name].append(timed(command))
    for name, values in times.items():
        wall, cpu, fastest = medians(values)
        print(f"  {name:<40} median {wall:6.3f} s  (min {fastest:.3f}, {len(values)} runs; CPU median {cpu:.3f} s)")
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
