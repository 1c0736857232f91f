"""Physics checks: time of ``sq2img.contact.check_physics`` (all pairs: interpenetration and floating).

Prints, per scene, the medians of N runs of the whole check (sampling every primitive, pruning pairs by
their bounding boxes, penetration depths, gaps below), wall-clock and CPU, with the primitives' surface
samples computed afresh (cold) and cached (warm, as edit steps find them), and the problems found: the
example scenes, and a generated room of 50 objects (tables with books and vases on them, chairs,
cabinets, lamps, plants, a rug and paintings, every one resting where it should) whose all-pairs check
has a target of at most 200 ms. Also ``drop`` of one object in that room, and the load average.

    python benchmarks/bench_contact.py [--repeats 5] [--objects 50]
"""

import argparse
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

BOX, ROUND, CYLINDER = (0.1, 0.1), (1.0, 1.0), (0.1, 1.0)


def _object(object_id, label, parts):
    from sq2img.scene import Primitive, SceneObject

    return SceneObject(
        object_id, label, tuple(Primitive(tuple(s), e, (1.0, 0.0, 0.0, 0.0), tuple(t)) for s, e, t in parts)
    )


def _table(object_id, x, y, height=0.74, half=(0.5, 0.35)):
    top = ((half[0], half[1], 0.02), BOX, (x, y, height - 0.02))
    legs = [
        (
            (0.025, 0.025, (height - 0.04) / 2),
            CYLINDER,
            (x + sx * (half[0] - 0.05), y + sy * (half[1] - 0.05), (height - 0.04) / 2),
        )
        for sx in (-1, 1)
        for sy in (-1, 1)
    ]
    return _object(object_id, "table", [top, *legs])


def _chair(object_id, x, y):
    seat = ((0.22, 0.22, 0.025), BOX, (x, y, 0.445))
    back = ((0.22, 0.02, 0.25), BOX, (x, y + 0.2, 0.72))
    legs = [((0.02, 0.02, 0.21), CYLINDER, (x + sx * 0.19, y + sy * 0.19, 0.21)) for sx in (-1, 1) for sy in (-1, 1)]
    return _object(object_id, "chair", [seat, back, *legs])


def room(count=50, seed=0):
    """A 10 m x 8 m room with ``count`` objects in all (shell included), each resting on what is below it."""
    from sq2img.scene import Scene

    rng = np.random.default_rng(seed)
    shell = [
        _object("floor", "floor", [((5.0, 4.0, 0.05), BOX, (0.0, 0.0, -0.05))]),
        _object("wall_back", "wall", [((5.0, 0.05, 1.4), BOX, (0.0, 4.05, 1.4))]),
        _object("wall_left", "wall", [((0.05, 4.0, 1.4), BOX, (-5.05, 0.0, 1.4))]),
        _object("rug", "rug", [((1.5, 1.0, 0.004), BOX, (0.0, 0.0, 0.004))]),
    ]
    objects = list(shell)
    cells = [
        (x, y) for x in np.arange(-4.2, 4.3, 1.2) for y in np.arange(-3.2, 3.3, 1.3) if abs(x) > 1.7 or abs(y) > 1.2
    ]
    rng.shuffle(cells)
    kinds = ["table", "chair", "cabinet", "lamp", "plant"]
    paintings = min(3, max(0, count - len(objects)))
    while len(objects) < count - paintings and cells:
        x, y = cells.pop()
        kind = kinds[len(cells) % len(kinds)]
        n = len(objects)
        if kind == "table":
            objects.append(_table(f"table_{n}", x, y))
            if len(objects) < count - paintings:
                objects.append(_object(f"books_{n}", "books", [((0.12, 0.09, 0.04), BOX, (x - 0.2, y, 0.78))]))
            if len(objects) < count - paintings:
                vase = [
                    ((0.06, 0.06, 0.1), CYLINDER, (x + 0.2, y, 0.84)),
                    ((0.09, 0.09, 0.09), ROUND, (x + 0.2, y, 1.02)),
                ]
                objects.append(_object(f"vase_{n}", "vase", vase))
        elif kind == "chair":
            objects.append(_chair(f"chair_{n}", x, y))
        elif kind == "cabinet":
            height = rng.uniform(0.4, 0.9)
            objects.append(_object(f"cabinet_{n}", "cabinet", [((0.4, 0.25, height), (0.2, 0.2), (x, y, height))]))
        elif kind == "lamp":
            lamp = [
                ((0.15, 0.15, 0.02), CYLINDER, (x, y, 0.02)),
                ((0.015, 0.015, 0.7), CYLINDER, (x, y, 0.74)),
                ((0.2, 0.2, 0.15), (0.5, 1.0), (x, y, 1.59)),
            ]
            objects.append(_object(f"lamp_{n}", "lamp", lamp))
        else:
            plant = [((0.15, 0.15, 0.15), CYLINDER, (x, y, 0.15)), ((0.3, 0.3, 0.35), ROUND, (x, y, 0.65))]
            objects.append(_object(f"plant_{n}", "plant", plant))
    for k in range(count - len(objects)):  # paintings on the back wall (mounted by label)
        objects.append(_object(f"painting_{k}", "painting", [((0.4, 0.01, 0.3), BOX, (-4.0 + 0.9 * k, 3.99, 1.6))]))
    return Scene(objects=tuple(objects))


def _medians(function, repeats, before=None):
    """Median wall-clock and CPU (this process) seconds of ``repeats`` calls, ``before()`` untimed first."""
    import statistics
    import time

    wall, cpu = [], []
    for _ in range(repeats):
        if before is not None:
            before()
        start, start_cpu = time.perf_counter(), time.process_time()
        function()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return statistics.median(wall), statistics.median(cpu)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="timed runs of each measurement (default 5)")
    parser.add_argument("--objects", type=int, default=50, help="objects in the generated room (default 50)")
    args = parser.parse_args()

    from sq2img.contact import check_physics, clear_sample_cache, drop
    from sq2img.scene import load_scene

    scenes = {path.stem.removesuffix(".sq"): load_scene(path) for path in sorted((ROOT / "examples").glob("*.sq.json"))}
    generated = room(args.objects)
    scenes[f"room of {len(generated.objects)}"] = generated
    print(f"load average {', '.join(f'{v:.2f}' for v in os.getloadavg())} (1, 5, 15 min); {os.cpu_count()} CPUs")
    print(
        f"medians of {args.repeats}: cold = primitives sampled afresh (a new scene), warm = samples cached (edit steps)"
    )
    for name, scene in scenes.items():
        report = check_physics(scene)
        check = lambda scene=scene: check_physics(scene)  # noqa: E731
        cold, cold_cpu = _medians(check, args.repeats, before=clear_sample_cache)
        warm, warm_cpu = _medians(check, args.repeats)
        primitives = sum(len(obj.primitives) for obj in scene.objects)
        target = " (target: <= 200 ms)" if scene is generated else ""
        print(
            f"{name}: {len(scene.objects)} objects, {primitives} primitives: check cold {cold * 1000:.0f} ms"
            f" (CPU {cold_cpu * 1000:.0f} ms), warm {warm * 1000:.0f} ms (CPU {warm_cpu * 1000:.0f} ms){target};"
            f" found {len(report.interpenetrations)} interpenetrating pairs, {len(report.floating)} floating"
        )
    chair = next(i for i in generated.ids if i.startswith("chair"))
    lifted = generated.translate([chair], (0.0, 0.0, 0.3))
    seconds, cpu = _medians(lambda: drop(lifted, [chair]), args.repeats)
    print(f"drop of {chair} (lifted 30 cm) in the room: {seconds * 1000:.0f} ms (CPU {cpu * 1000:.0f} ms)")
    print(f"load average {', '.join(f'{v:.2f}' for v in os.getloadavg())} after")


if __name__ == "__main__":
    main()
