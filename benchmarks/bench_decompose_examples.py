"""The README's ``sq2img decompose`` commands on the shipped examples, timed end to end as a user runs them.

Each command runs ``--repeats`` times as its own process (start-up, reading, fitting, writing), in
turn, with the default threads unless ``--threads`` is given; prints the median and fastest
wall-clock and the median CPU seconds per command, the objects and primitives written, and the
load average before and after (figures from a loaded machine say little about an idle one).

Usage::

    python benchmarks/bench_decompose_examples.py [--repeats 3] [--threads N]
"""

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from timing import medians, run_timed  # noqa: E402

CLOUDS = ROOT / "examples" / "point_clouds"
CASES = {
    "armchair.ply (one object)": [str(CLOUDS / "armchair.ply")],
    "living_room_labelled.ply": [str(CLOUDS / "living_room_labelled.ply")],
    "living_room_scan.ply --segment": [str(CLOUDS / "living_room_scan.ply"), "--segment"],
    "living_room.glb (sq2img export)": ["{glb}"],
}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, help="passed as --threads (default: the command's own default)")
    args = parser.parse_args()
    env = {**os.environ, "PYTHONPATH": str(ROOT), "HF_HUB_OFFLINE": "1"}
    sq2img = [sys.executable, "-m", "sq2img"]
    threads = ["--threads", str(args.threads)] if args.threads else []
    print(f"load average before: {os.getloadavg()[0]:.2f}, {os.cpu_count()} CPUs")
    with tempfile.TemporaryDirectory() as folder:
        glb = Path(folder) / "living_room.glb"
        run_timed([*sq2img, "export", str(ROOT / "examples" / "living_room.sq.json"), str(glb)], env=env)
        for name, inputs in CASES.items():
            out = Path(folder) / "out.sq.json"
            command = [*sq2img, "decompose", *[a.format(glb=glb) for a in inputs], "-o", str(out), "-q", *threads]
            runs = [run_timed(command, env=env, capture_output=True)[:2] for _ in range(args.repeats)]
            wall, cpu, fastest = medians(runs)
            scene = json.loads(out.read_text())
            primitives = sum(len(o["primitives"]) for o in scene["objects"])
            print(
                f"{name}: median {wall:.2f} s (fastest {fastest:.2f} s, CPU {cpu:.2f} s) over {args.repeats} runs;"
                f" {len(scene['objects'])} objects, {primitives} primitives"
            )
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
