"""``sq2img decompose`` end to end, this tree against a git revision, interleaved on the same machine.

On a shared machine wall-clock seconds move with the other work; timing the two trees in turn,
run after run, makes their ratio the figure to trust. The revision is exported with ``git
archive`` into a temporary folder (nothing in this checkout changes) and both run with the same
Python. Inputs are those of ``benchmarks/eval_decompose.py`` (the armchair scan for one object,
procedural objects of 4096 points otherwise). Prints the median wall-clock and CPU seconds per
tree and input, and the load average.

Usage::

    python benchmarks/compare_decompose_cli.py --baseline 2209c84 [--cli 1,50] [--repeats 3] [--threads 1]
"""

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
from eval_decompose import cli_input  # noqa: E402
from timing import medians, run_timed  # noqa: E402


def export(revision, folder):
    """The tree of ``revision`` written into ``folder`` (git archive)."""
    archive = subprocess.run(["git", "archive", revision], cwd=ROOT, check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive, check=True)
    return Path(folder)


def timed(tree, arguments, out, threads):
    """Wall-clock and CPU seconds of ``sq2img decompose ARGUMENTS`` run from ``tree``."""
    command = [sys.executable, "-m", "sq2img", "decompose", *arguments, "-o", str(out), "--threads", str(threads)]
    wall, cpu, _ = run_timed(command, cwd=tree, capture_output=True, env={**os.environ, "PYTHONPATH": str(tree)})
    return wall, cpu


def load():
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", required=True, help="git revision to compare with (e.g. main)")
    parser.add_argument("--cli", default="1,50", help="object counts (1 = the armchair scan)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1, help="torch threads of both (default 1)")
    options = parser.parse_args(argv)
    print(f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}: load average {load()}, threads {options.threads}")
    with tempfile.TemporaryDirectory() as base, tempfile.TemporaryDirectory() as work:
        trees = {options.baseline: export(options.baseline, base), "this tree": ROOT}
        inputs = {}
        for count in (int(c) for c in options.cli.split(",") if c.strip()):
            folder = Path(work) / str(count)
            folder.mkdir()
            inputs[count] = cli_input(count, folder)
        times = {(count, name): [] for count in inputs for name in trees}
        for _ in range(options.repeats):
            for count, arguments in inputs.items():
                for name, tree in trees.items():
                    times[(count, name)].append(timed(tree, arguments, Path(work) / "out.sq.json", options.threads))
    for (count, name), values in times.items():
        wall, cpu, _ = medians(values)
        runs = len(values)
        print(f"  {count:3d} objects  {name:<12} wall median {wall:6.2f} s  CPU median {cpu:6.2f} s  ({runs} runs)")
    print(f"load average {load()}")


if __name__ == "__main__":
    main()
