"""Rendering speed: ms per frame (renderer and meshes reused), condition images, cold start, ray caster, edits.

Run from the repository root::

    python benchmarks/bench_render.py                # OSMesa (or $SQ2IMG_GL), 512x512, 30 frames
    python benchmarks/bench_render.py --gl egl --frames 100

Figures depend on the machine's load, so the load average is printed with them.
"""

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sq2img.camera import Camera  # noqa: E402
from sq2img.render import Renderer  # noqa: E402
from sq2img.render.conditions import CONDITIONS, condition_array  # noqa: E402
from sq2img.scene import Primitive, Scene, SceneObject, load_scene  # noqa: E402


def synthetic_scene(objects=50, primitives_per_object=6, seed=0):
    """``objects`` clusters of ``primitives_per_object`` random superquadrics on a 9 m x 9 m floor."""
    rng = np.random.default_rng(seed)
    built = []
    for index in range(objects):
        centre = rng.uniform([-4.5, -4.5, 0.3], [4.5, 4.5, 1.0])
        prims = tuple(
            Primitive.from_arrays(
                rng.uniform(0.08, 0.4, 3),
                rng.uniform(0.1, 1.5, 2),
                rng.normal(size=4),
                centre + rng.uniform(-0.35, 0.35, 3),
            )
            for _ in range(primitives_per_object)
        )
        built.append(SceneObject(f"object_{index:02d}", "thing", prims))
    return Scene(objects=tuple(built))


def median_ms(function, frames):
    """Median wall-clock ms of ``function`` over ``frames`` calls, after one warm-up call."""
    return timings(function, frames)[0]


def timings(function, frames):
    """``(median wall ms, mean CPU ms)``; CPU time counts every thread of this process (llvmpipe's
    included), so it estimates the idle-machine cost when other processes share the cores."""
    function()  # warm: meshes, uploads, framebuffers
    times = []
    cpu = time.process_time()
    for _ in range(frames):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times), 1e3 * (time.process_time() - cpu) / frames


def cold_start(backend, scene_path, size):
    """Seconds from a fresh interpreter to the first depth frame (import, context, meshing, render)."""
    code = (
        "import time; t = time.perf_counter()\n"
        "from sq2img.render import Renderer\nfrom sq2img.scene import load_scene\n"
        f"s = load_scene({str(scene_path)!r}); c = next(iter(s.cameras.values())).with_size({size}, {size})\n"
        f"r = Renderer({backend!r}); r.render(s, c, preview=False)\n"
        "print(time.perf_counter() - t)"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gl", default=os.environ.get("SQ2IMG_GL", "osmesa"), help="GL backend (default osmesa)")
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--raycast-frames", type=int, default=3)
    parser.add_argument(
        "--raycast-threads", type=int, default=1, help="torch threads (default 1: on a loaded machine more is slower)"
    )
    args = parser.parse_args()

    import torch

    size = args.size
    room = load_scene(ROOT / "examples" / "living_room.sq.json")
    room_camera = room.cameras["front"].with_size(size, size)
    synthetic = synthetic_scene()
    synthetic_camera = Camera((0.0, -9.0, 5.0), (0.0, 0.0, 0.5), 50.0, size, size)
    count = lambda scene: sum(len(o.primitives) for o in scene.objects)  # noqa: E731
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs; torch threads {torch.get_num_threads()}")

    renderer = Renderer(args.gl)
    print(f"backend {renderer.backend}, {size}x{size}, median of {args.frames} frames, renderer and meshes reused")
    for name, scene, camera in (
        ("living room", room, room_camera),
        ("synthetic 50 objects", synthetic, synthetic_camera),
    ):
        depth_ms, cpu_ms = timings(
            lambda s=scene, c=camera: renderer.render(s, c, preview=False, normals=False), args.frames
        )
        normal_ms, normal_cpu_ms = timings(lambda s=scene, c=camera: renderer.render(s, c, preview=False), args.frames)
        full_ms = median_ms(lambda s=scene, c=camera: renderer.render(s, c), max(args.frames // 3, 5))
        print(
            f"  {name} ({count(scene)} primitives): {depth_ms:.1f} ms depth + instances (CPU {cpu_ms:.1f} ms),"
            f" {normal_ms:.1f} ms with normals (CPU {normal_cpu_ms:.1f} ms), {full_ms:.1f} ms with normals and preview"
        )
    result = renderer.render(room, room_camera, preview=False)
    costs = ", ".join(
        f"{name} {median_ms(lambda n=name: condition_array(result, n), args.frames):.1f} ms" for name in CONDITIONS
    )
    print(f"  condition images of the living room from one render: {costs}")
    renderer.close()
    with Renderer(args.gl, level_of_detail=False) as full:
        ms, cpu_ms = timings(
            lambda: full.render(synthetic, synthetic_camera, preview=False, normals=False), args.frames
        )
        print(f"  synthetic 50 objects, no level of detail (all at resolution 32): {ms:.1f} ms (CPU {cpu_ms:.1f} ms)")
    renderer = Renderer(args.gl)

    # edits: re-rendering after moving one object meshes only that object's primitives
    renderer.render(synthetic, synthetic_camera, preview=False, normals=False)
    before = renderer.meshings
    edited = synthetic.move("object_07", by=(0.0, 0.0, 0.001))
    start = time.perf_counter()
    renderer.render(edited, synthetic_camera, preview=False, normals=False)
    edit_ms = 1e3 * (time.perf_counter() - start)
    moved = len(synthetic.object("object_07").primitives)
    print(
        f"  edit: moved object_07 ({moved} primitives) -> {renderer.meshings - before} primitives re-meshed,"
        f" first frame after the edit {edit_ms:.1f} ms"
    )
    renderer.close()

    print(
        f"cold start ({args.gl}, fresh process to first living-room frame): "
        f"{cold_start(args.gl, ROOT / 'examples' / 'living_room.sq.json', size):.2f} s"
    )

    torch.set_num_threads(args.raycast_threads)
    with Renderer("raycast") as ray:
        for name, scene, camera in (
            ("living room", room, room_camera),
            ("synthetic 50 objects", synthetic, synthetic_camera),
        ):
            ms = median_ms(lambda s=scene, c=camera: ray.render(s, c, preview=False), args.raycast_frames)
            print(
                f"raycast {name}: {ms:.0f} ms per {size}x{size} frame (float64, {args.raycast_threads} torch threads)"
            )
        median, p99 = normal_agreement(result, ray.render(room, room_camera, preview=False))
        print(
            f"normals, {renderer.backend} vs raycast, living room (pixels inside objects): median {median:.3f} deg,"
            f" 99th percentile {p99:.3f} deg"
        )


def normal_agreement(a, b):
    """Median and 99th percentile angle (degrees) between two renders' normals where both see the same
    object and so do the 4 neighbours (seams between objects and silhouettes left out)."""
    same = (a.instances == b.instances) & (a.instances > 0)
    inner = same.copy()
    inner[1:-1, 1:-1] &= same[:-2, 1:-1] & same[2:, 1:-1] & same[1:-1, :-2] & same[1:-1, 2:]
    cos = np.clip((a.normals[inner].astype(np.float64) * b.normals[inner]).sum(-1), -1.0, 1.0)
    angles = np.degrees(np.arccos(cos))
    return float(np.median(angles)), float(np.percentile(angles, 99))


if __name__ == "__main__":
    main()
