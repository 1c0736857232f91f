"""Evaluate the decomposer with SuperDec's protocol and time it end to end through the CLI.

For every object: its 4096 input points (a point cloud subsampled, or a mesh sampled area-uniformly,
fixed seed) are decomposed; in the object's normalised frame (bounding-box centre, radius 0.5) we
sample 4096 points on the union of the primitives' meshes and report Chamfer L1 and L2 (x100),
each ``0.5 * (accuracy + completeness)``, the number of primitives and the seconds per object.

Methods: ``net`` (network only), ``net+lm`` (network then Levenberg-Marquardt, the paper's
pipeline), ``kmeans+lm`` (LM from an 8-way k-means split, no network), ``full`` (the library
default: the network's start (its best of 6 views) and an 8-way k-means start refined together with
growing and pruning, the best L2 Chamfer proxy kept per object and polished on 4096 points), ``gated`` (the default
behind the network gate: network + ``--gate-iterations`` LM iterations first, kept where its L2
proxy is at most ``--gate``, the full search only for the others; the summary gives the share of
objects that fell back) and ``scene`` (the ``"large-scene"`` preset that ``decompose_scene`` uses
for more than one object: one 12-way k-means start refined on 1024 points). Per object the rows
show the fit's L2 proxy (what the gate compares). Sets: a held-out procedural set (a seed never
used in training: furniture and random compositions, or with ``--organic`` animals and vessels;
upright, or with ``--turned`` each in a random axis-aligned orientation) and the real objects of
``--objects`` (evaluation only, never used to train).
Then ``sq2img decompose`` is timed end to end (fresh Python, imports, model load, writing) on one
object (the armchair example) and on scenes of 8 and 50 procedural objects of 4096 points (the
large-scene preset). Every figure is printed with the date, the load average and the torch
thread count.

Usage::

    python benchmarks/eval_decompose.py [--objects ../shared/data/objects] [--procedural 24]
        [--methods net,net+lm,kmeans+lm,full,gated,scene] [--gate 0.0004] [--gate-iterations 10]
        [--network-views 1|6|24] [--turned] [--organic]
        [--cli 1,8,50] [--threads N] [--device cpu] [--weights FILE]
"""

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from timing import run_timed  # noqa: E402  (benchmarks/ is the script's folder, first on the path)

from sq2img.decompose import PRESETS, decompose_object  # noqa: E402
from sq2img.decompose.fit.geometry import axis_aligned_rotations  # noqa: E402
from sq2img.decompose.inputs.read import read_points  # noqa: E402
from sq2img.decompose.network import data  # noqa: E402
from sq2img.devices import set_threads  # noqa: E402

EVAL_POINTS = 4096


def chamfer(points, primitives, seed=0):
    """SuperDec Chamfer L1 and L2 between points and primitives, both in the normalised frame.

    Parameters
    ----------
    points : (N, 3) ndarray
        Normalised input points.
    primitives : list of sq2img.scene.Primitive
        Normalised-frame primitives.

    Returns
    -------
    l1, l2 : float
        ``0.5 * (acc + comp)`` with Euclidean and squared Euclidean distances.
    """
    import trimesh
    from scipy.spatial import cKDTree

    mesh = trimesh.util.concatenate([p.mesh(32) for p in primitives])
    samples, _ = trimesh.sample.sample_surface(mesh, EVAL_POINTS, seed=seed)
    acc, _ = cKDTree(samples).query(points)
    comp, _ = cKDTree(points).query(samples)
    return 0.5 * (acc.mean() + comp.mean()), 0.5 * ((acc**2).mean() + (comp**2).mean())


def normalised_primitives(result):
    """The result's primitives mapped into the normalised frame of its decomposition."""
    from sq2img.scene import Primitive

    out = []
    for p in result.primitives:
        out.append(
            Primitive.from_arrays(
                np.asarray(p.scale) * result.factor,
                p.exponents,
                p.rotation,
                (np.asarray(p.translation) - result.centre) * result.factor,
            )
        )
    return out


def real_objects(folder):
    """(name, 4096 points) of every readable object in ``folder``, sampled with seed 0."""
    items = []
    for path in sorted(Path(folder).iterdir()):
        if path.suffix.lower() not in {".ply", ".obj", ".stl", ".off", ".xyz", ".npy"}:
            continue
        points, _, _ = read_points(path, count=EVAL_POINTS, seed=0)
        if len(points) != EVAL_POINTS:
            rng = np.random.default_rng(0)
            points = points[rng.choice(len(points), EVAL_POINTS, replace=len(points) < EVAL_POINTS)]
        items.append((path.stem, points))
    return items


def procedural_objects(count, seed=12345, turned=False, organic=False):
    """(name, 4096 points) of held-out procedural objects (training uses seed 1000): furniture and
    random compositions, or ``organic`` ones (animals, vessels); ``turned``: each in a random
    axis-aligned orientation (upright is what training sees; meshes often come y-up)."""
    categories = data.ORGANIC if organic else data.FURNITURE_MIX
    pts, nrm, labels = data.make_pool(count, 2 * EVAL_POINTS, seed=seed, categories=list(categories))
    rng = np.random.default_rng(seed)
    turns = axis_aligned_rotations(24, torch.float64).numpy()
    items = []
    for k in range(count):
        view, _ = data.augment(pts[k], nrm[k], EVAL_POINTS, rng, partial_prob=0.0, noise_max=0.0)
        view = view.astype(np.float64)
        if turned:
            view = view @ turns[rng.integers(len(turns))].T
        items.append((f"{labels[k]}_{k}", view))
    return items


PLAIN = {"grow_threshold": None, "prune_tolerance": None}
DEFAULT = PRESETS["default"]
METHODS = {
    # the network alone, then the paper's network + LM
    "net": DEFAULT.replace(init="network", refine=False),
    "net+lm": DEFAULT.replace(init="network", **PLAIN),
    # the optimisation-only baseline: LM from an 8-way k-means split
    "kmeans+lm": DEFAULT.replace(init="kmeans", kmeans_k=8, **PLAIN),
    # the library default: network and k-means starts, LM, growing, pruning, best proxy kept
    "full": DEFAULT,
    # the default behind the network gate (threshold and iterations from the command line)
    "gated": DEFAULT,
    # what decompose_scene uses for scenes of several objects, one object at a time
    "scene": PRESETS["large-scene"],
}


def method_settings(method, options):
    """The settings of ``method`` with the command line's overrides (``--points`` not for "scene")."""
    tuning = {"max_primitives": options.max_primitives}
    if options.iterations:
        tuning["iterations"] = options.iterations
    if method != "scene":
        tuning["points_per_object"] = options.points
    if options.network_views:
        tuning["network_views"] = options.network_views
    if method == "gated":
        tuning.update(network_fallback=options.gate, network_fallback_iterations=options.gate_iterations)
    return METHODS[method].replace(**tuning)


def evaluate(items, methods, options):
    """Print per-object rows and per-method means; return {method: (l1, l2, prims, seconds, finite,
    fallback)}, ``fallback`` the share of objects the network gate sent to the full search (None
    for methods without the gate)."""
    summary = {}
    for method in methods:
        rows = []
        settings = method_settings(method, options)
        for name, points in items:
            start = time.perf_counter()
            result = decompose_object(points, settings=settings, device=options.device, weights=options.weights)
            seconds = time.perf_counter() - start
            normalised = (points - result.centre) * result.factor
            l1, l2 = chamfer(normalised, normalised_primitives(result))
            finite = all(np.isfinite(np.r_[p.scale, p.rotation, p.translation]).all() for p in result.primitives)
            rows.append((l1, l2, len(result.primitives), seconds, finite, result.fallback))
            flag = "" if finite else "  NON-FINITE"
            flag += {None: "", False: "  network kept", True: "  fell back"}[result.fallback]
            print(
                f"  {method:<10} {name:<24} L1x100 {100 * l1:7.3f}  L2x100 {100 * l2:7.4f}"
                f"  prims {len(result.primitives):2d}  proxy {result.chamfer:.6f}  {seconds:6.2f} s{flag}"
            )
        arr = np.array([r[:4] for r in rows], dtype=np.float64)
        mean = arr.mean(0)
        gated = [r[5] for r in rows if r[5] is not None]
        fallback = float(np.mean(gated)) if gated else None
        summary[method] = (mean[0], mean[1], mean[2], mean[3], all(r[4] for r in rows), fallback)
    print(f"  {'method':<10} {'mean L1x100':>12} {'mean L2x100':>12} {'prims':>6} {'s/object':>9} finite fallback")
    for method, (l1, l2, prims, sec, finite, fallback) in summary.items():
        share = "-" if fallback is None else f"{100 * fallback:.0f}%"
        print(f"  {method:<10} {100 * l1:12.3f} {100 * l2:12.4f} {prims:6.2f} {sec:9.2f} {finite!s:<6} {share}")
    return summary


def cli_seconds(arguments, options, folder):
    """Wall-clock and CPU seconds of ``sq2img decompose ARGUMENTS`` in a fresh Python, and its summary line."""
    command = [sys.executable, "-m", "sq2img", "decompose", *arguments, "-o", str(folder / "out.sq.json")]
    command += ["--device", options.device, "--threads", str(options.threads)]
    if options.weights:
        command += ["--weights", options.weights]
    wall, cpu, run = run_timed(command, cwd=ROOT, capture_output=True, text=True)
    return wall, cpu, run.stdout.strip().splitlines()[0]


def cli_input(count, folder):
    """``sq2img decompose`` input arguments of the timed runs: ``examples/point_clouds/armchair.ply``
    for one object; else ``count`` procedural objects of 4096 points each, side by side, written to
    ``folder`` as points + labels files."""
    folder = Path(folder)
    if count == 1:
        return [str(ROOT / "examples" / "point_clouds" / "armchair.ply")]
    pts, _, _ = data.make_pool(count, EVAL_POINTS, seed=777, mix=data.FURNITURE_MIX)
    offsets = np.array([[2.5 * (k % 10), 2.5 * (k // 10), 0.0] for k in range(count)])
    np.save(folder / "scene.npy", (pts.astype(np.float64) + offsets[:, None]).reshape(-1, 3))
    np.save(folder / "labels.npy", np.repeat(np.arange(count), EVAL_POINTS))
    return [str(folder / "scene.npy"), "--labels", str(folder / "labels.npy")]


def cli_timings(counts, options):
    """End-to-end CLI seconds (Python start, imports, model load, decomposition, writing) per scene
    size (inputs: :func:`cli_input`)."""
    import tempfile

    for count in counts:
        with tempfile.TemporaryDirectory() as folder:
            folder = Path(folder)
            seconds, cpu, summary = cli_seconds(cli_input(count, folder), options, folder)
        load = " ".join(f"{x:.2f}" for x in os.getloadavg())
        print(
            f"cli: {count:3d} objects  {seconds:6.2f} s end to end, CPU {cpu:.2f} s  ({summary.split(': ', 1)[-1]};"
            f" load average {load}, threads {options.threads})"
        )


def conditions(options):
    """The load average, CPU count and torch threads the figures were measured with."""
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    return f"{when}: load average {load}, {os.cpu_count()} CPUs, torch threads {options.threads}"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--objects",
        default=str(ROOT.parent / "shared" / "data" / "objects"),
        help="folder of real objects (default ../shared/data/objects)",
    )
    parser.add_argument("--procedural", type=int, default=18, help="held-out procedural objects (0 to skip)")
    parser.add_argument(
        "--methods", default="net,net+lm,kmeans+lm,full,gated,scene", help="comma list of " + ",".join(METHODS)
    )
    parser.add_argument(
        "--points", type=int, default=2048, help="points per object given to the network and LM (scene: 1024)"
    )
    parser.add_argument("--iterations", type=int, default=None, help="LM iterations (default: the library's)")
    parser.add_argument(
        "--network-views",
        type=int,
        default=None,
        help="orientations the network sees: 1, 6 or 24",
    )
    parser.add_argument(
        "--turned", action="store_true", help="procedural objects in random axis-aligned orientations, not upright"
    )
    parser.add_argument("--organic", action="store_true", help="procedural animals and vessels, not furniture")
    parser.add_argument("--max-primitives", type=int, default=None)
    parser.add_argument(
        "--gate",
        type=float,
        default=4e-4,
        help="gated: largest L2 proxy of the network's fit that is kept (the default's fits: 1.4e-4 to 5.9e-4)",
    )
    parser.add_argument("--gate-iterations", type=int, default=10, help="gated: LM iterations of the network's fit")
    parser.add_argument(
        "--cli", default="1,8,50", help="object counts timed end to end through the CLI (empty to skip)"
    )
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--weights", default=None, help="network weights (default: the shipped ones)")
    parser.add_argument(
        "--threads", type=int, default=None, help="torch CPU threads (default: the library's, from the current load)"
    )
    options = parser.parse_args(argv)
    options.threads = set_threads(options.threads)
    print(f"{conditions(options)}; settings per method: {', '.join(options.methods.split(','))}")
    methods = [m for m in options.methods.split(",") if m]
    if options.procedural:
        pose = "in random axis-aligned orientations" if options.turned else "upright"
        kind = "animals and vessels" if options.organic else "furniture and random compositions"
        print(f"held-out procedural set ({options.procedural} {kind}, {pose})")
        items = procedural_objects(options.procedural, turned=options.turned, organic=options.organic)
        evaluate(items, methods, options)
    folder = Path(options.objects)
    if folder.is_dir():
        items = real_objects(folder)
        print(f"real objects ({len(items)} in {folder})")
        evaluate(items, methods, options)
    else:
        print(f"real objects: {folder} not found, skipped")
    counts = [int(c) for c in options.cli.split(",") if c.strip()]
    if counts:
        cli_timings(counts, options)


if __name__ == "__main__":
    main()
