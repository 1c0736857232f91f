"""Carry: time of :func:`sq2img.edit.carry.carry` at 512x512 (target: <= 50 ms on this CPU).

Renders an example scene, then times carrying its preview image into (a) the same view, (b) the
view after moving and rotating objects and (c) the next orbit view, and prints the medians, the
share of pixels carried and the load average.

    python benchmarks/bench_carry.py [--size 512] [--repeats 20] [--gl raycast] [--scene examples/living_room.sq.json]
"""

import argparse
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from timing import median_time  # noqa: E402


def carry_cases(scene, renderer, size):
    """``[(name, source render, source scene, target render, target scene)]`` of the timed carries."""
    from sq2img.camera import orbit_cameras

    camera = next(iter(scene.cameras.values())).with_size(size, size)
    movable = [obj.id for obj in scene.objects if not obj.id.startswith(("floor", "wall"))]
    edited = scene.move(movable[0], by=(0.3, 0.0, 0.0)).rotate(movable[1], 30)
    orbit = orbit_cameras(scene.bounds(), scene.up, 8, size, size)
    source = renderer.render(scene, camera)
    first = renderer.render(scene, orbit[0])
    return [
        ("identity", source, scene, source, scene),
        (f"edit (move {movable[0]}, rotate {movable[1]})", source, scene, renderer.render(edited, camera), edited),
        ("orbit frame 0 -> 1", first, scene, renderer.render(scene, orbit[1]), scene),
    ]


def time_carries(cases, repeats):
    from sq2img.edit.carry import carry

    for name, source, source_scene, target, target_scene in cases:
        image = source.color
        seconds = median_time(lambda: carry(image, source, source_scene, target, target_scene), repeats)  # noqa: B023
        carried = carry(image, source, source_scene, target, target_scene)
        print(f"  {name:42} median {1000 * seconds:6.1f} ms   carried {100 * carried.share:5.1f}% of pixels")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--gl", default="raycast", help="render backend (auto, osmesa, egl, raycast)")
    parser.add_argument("--scene", type=Path, default=ROOT / "examples" / "living_room.sq.json")
    args = parser.parse_args(argv)

    from sq2img.render import Renderer
    from sq2img.scene import load_scene

    scene = load_scene(args.scene)
    with Renderer(args.gl) as renderer:
        cases = carry_cases(scene, renderer, args.size)
    print(f"carry at {args.size}x{args.size}, {args.scene.name}, median of {args.repeats} (target <= 50 ms at 512):")
    time_carries(cases, args.repeats)
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
