"""Carry: time of :func:`sq2img.edit.carry.carry` at 512x512 (target: <= 50 ms on this CPU), and what it carries.

1. Renders an example scene, then times carrying its preview image into (a) the same view, (b) the
   view after moving and rotating objects and (c) the next orbit view: medians, share carried, load.
2. For every example scene, an edit (move one object, rotate another) and an orbit of 8 views:
   the share of pixels carried (orbit: each frame from the earlier ones, ``all`` = nearest camera
   first then the others filling what is missing, against ``nearest`` only), and the carried
   pixels' error against an independent reprojection (scipy's bilinear ``map_coordinates`` of the
   source at the reprojected positions, away from silhouette edges), in 0-255 levels.
3. Carry time against generation time at the same size with the tiny random pipeline of
   ``tests/conftest.py`` (a real model's generation is far slower; its identity score was not measured:
   no GPU, no weights).

    python benchmarks/bench_carry.py [--size 512] [--repeats 20] [--gl raycast] [--gen-size 128] [--steps 10]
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


def reprojection_error(image, source, target, motions, carried):
    """Mean and max |carried - independent bilinear reprojection| (0-255) over carried pixels away from edges."""
    import numpy as np
    from scipy.ndimage import binary_erosion, map_coordinates

    height, width = target.depth.shape
    v, u = np.mgrid[0:height, 0:width] + 0.5
    x = (u - target.K[0, 2]) / target.K[0, 0] * target.depth
    y = (v - target.K[1, 2]) / target.K[1, 1] * target.depth
    world = np.stack([x, -y, -target.depth, np.ones_like(x)], -1) @ target.camera_to_world.T
    ids = [entry["id"] for entry in target.instance_ids]
    back = np.zeros_like(world)
    for index, name in enumerate(ids, start=1):  # each object's points moved back by its own motion
        if name in motions:
            chosen = target.instances == index
            back[chosen] = world[chosen] @ np.linalg.inv(motions[name]).T
    camera = back @ np.linalg.inv(source.camera_to_world).T
    with np.errstate(divide="ignore", invalid="ignore"):
        su = source.K[0, 0] * camera[..., 0] / -camera[..., 2] + source.K[0, 2]
        sv = source.K[1, 1] * camera[..., 1] / camera[..., 2] + source.K[1, 2]
    interior = binary_erosion(carried.mask, iterations=2)
    for index in range(1, len(ids) + 1):  # away from every silhouette edge, in the target
        interior &= ~(binary_erosion(target.instances == index, iterations=2) ^ (target.instances == index))
    if not interior.any():
        return float("nan"), float("nan")
    coords = [sv[interior] - 0.5, su[interior] - 0.5]
    expected = np.stack([map_coordinates(image[..., c].astype(float), coords, order=1) for c in range(3)], -1)
    error = np.abs(carried.image[interior].astype(float) - expected)
    return float(error.mean()), float(error.max())


def measure_scene(scene, name, renderer, size):
    """Print the share carried and the error for an edit and an 8-view orbit of ``scene``."""
    import numpy as np

    from sq2img.camera import orbit_cameras
    from sq2img.edit.carry import carry, object_motions

    (_, source, _, target, edited) = carry_cases(scene, renderer, size)[1]
    carried = carry(source.color, source, scene, target, edited)
    mean, worst = reprojection_error(source.color, source, target, object_motions(scene, edited), carried)
    print(f"{name}: edit carried {100 * carried.share:.1f}%, error mean {mean:.3f} max {worst:.0f} levels")
    views = [renderer.render(scene, camera) for camera in orbit_cameras(scene.bounds(), scene.up, 8, size, size)]
    motions = object_motions(scene, scene)
    shares = {"all": [], "nearest": []}
    errors = []
    for k in range(1, len(views)):
        here = views[k].camera_to_world[:3, 3]
        order = sorted(range(k), key=lambda i: (np.linalg.norm(views[i].camera_to_world[:3, 3] - here), i))
        filled = np.zeros(views[k].depth.shape, bool)
        for rank, i in enumerate(order):
            found = carry(views[i].color, views[i], scene, views[k], scene)
            if rank == 0:
                shares["nearest"].append(found.share)
                errors.append(reprojection_error(views[i].color, views[i], views[k], motions, found)[0])
            filled |= found.mask
        shares["all"].append(filled.mean())
    print(
        f"{name}: orbit of 8, frames 1-7 carried (mean) all {100 * np.mean(shares['all']):.1f}%,"
        f" nearest only {100 * np.mean(shares['nearest']):.1f}%; error from the nearest mean"
        f" {np.nanmean(errors):.3f} levels"
    )


def time_against_generation(scene, renderer, args):
    """Median seconds of a carry and of one tiny-pipeline generation at ``--gen-size``."""
    import tempfile

    from sq2img.edit.carry import carry
    from sq2img.generation import load_generator
    from sq2img.render import control_image

    sys.path.insert(0, str(ROOT / "tests"))
    from conftest import build_tiny_pipeline

    folder = Path(tempfile.mkdtemp(prefix="bench_carry_"))
    build_tiny_pipeline(folder)
    generator = load_generator(folder / "model", folder / "controlnet", device="cpu", progress=False)
    _, source, source_scene, target, target_scene = carry_cases(scene, renderer, args.gen_size)[1]
    control = control_image(target.depth)
    gen = median_time(lambda: generator.generate(control, "a room", steps=args.steps, seed=0), 3)
    seconds = median_time(lambda: carry(source.color, source, source_scene, target, target_scene), args.repeats)
    print(
        f"at {args.gen_size}x{args.gen_size}: carry {1000 * seconds:.1f} ms, tiny-pipeline generation"
        f" ({args.steps} steps) {gen:.2f} s: carry is {100 * seconds / gen:.2f}% of it"
    )


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--gl", default="raycast", help="render backend (auto, osmesa, egl, raycast)")
    parser.add_argument("--scene", type=Path, default=ROOT / "examples" / "living_room.sq.json")
    parser.add_argument("--gen-size", type=int, default=128, help="image size of the generation timing")
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)

    from sq2img.render import Renderer
    from sq2img.scene import load_scene

    scene = load_scene(args.scene)
    with Renderer(args.gl) as renderer:
        cases = carry_cases(scene, renderer, args.size)
    print(f"carry at {args.size}x{args.size}, {args.scene.name}, median of {args.repeats} (target <= 50 ms at 512):")
    time_carries(cases, args.repeats)
    with Renderer(args.gl) as renderer:
        for path in sorted((ROOT / "examples").glob("*.sq.json")):
            measure_scene(load_scene(path), path.name, renderer, args.size)
        time_against_generation(load_scene(args.scene), renderer, args)
    print("identity score of moved objects with real weights (DINO/CLIP crops): not measured (no GPU, no weights)")
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
