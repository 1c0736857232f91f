"""Scene fidelity: scan or mesh -> decomposed scene -> depth control image, against the original.

For every example scene (``examples/*.sq.json``; ``bedroom`` is tuned on by no default), three
paths through the CLI, each timed end to end in a fresh Python:

* ``mesh``: ``sq2img export`` to GLB, then ``sq2img decompose scene.glb`` (one object per node);
* ``labelled``: a scan-like cloud of every object (the generator of
  ``examples/point_clouds/make_point_clouds.py``: outer surfaces, floor and walls seen from inside,
  3 mm noise) with ``instance`` and ``label`` properties, ``sq2img decompose scan.ply``;
* ``segment``: the same cloud without labels, ``sq2img decompose scan.ply --segment``.

Each decomposed scene is rendered from the original's cameras with the same renderer and compared
per pixel with the original's depth: ``holes`` (original hit, decomposed missed), ``extra``
(decomposed hit where the original is empty) and ``wrong`` (both hit, |depth difference| > 5 % of
the original's depth), each as % of the pixels the original covers. A contact sheet (original
control image | decomposed control image | difference: red holes, blue extra, yellow wrong depth)
is written for a person to look at.

Usage::

    python benchmarks/eval_scene_fidelity.py [--scenes living_room,corner,bedroom] [--paths mesh,labelled,segment]
        [--gl raycast|osmesa] [--size 256] [--out fidelity] [--threads 2] [--scan-seed 2026]
"""

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sq2img.io import atomic_write_bytes  # noqa: E402
from sq2img.metadata import save_image  # noqa: E402
from sq2img.scene import load_scene  # noqa: E402

PATHS = ("mesh", "labelled", "segment")
WRONG_DEPTH = 0.05


def _generator():
    """The scan generator module of ``examples/point_clouds``."""
    path = ROOT / "examples" / "point_clouds" / "make_point_clouds.py"
    spec = importlib.util.spec_from_file_location("make_point_clouds", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def scan_points(scene, seed=2026):
    """A scan-like cloud (N, 3) of every object of ``scene`` and each point's object index (N,)."""
    gen = _generator()
    rng = np.random.default_rng(seed)
    centre = scene.bounds().mean(0)
    clouds = [gen.object_points(obj, rng, centre) for obj in scene.objects]
    return np.concatenate(clouds), np.repeat(np.arange(len(clouds)), [len(c) for c in clouds])


def write_scan(scene, path, seed=2026):
    """A scan-like PLY of every object of ``scene`` with ``instance`` and ``label`` properties."""
    points, instance = scan_points(scene, seed)
    names = [scene.objects[k].label for k in instance]
    atomic_write_bytes(path, _generator().ply_bytes(points, instance, names))
    return len(points)


def decompose(path, out, extra, threads):
    """Run ``sq2img decompose`` in a fresh Python; seconds end to end and its last output line."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), HF_HUB_OFFLINE="1", OMP_NUM_THREADS=str(threads))
    command = [sys.executable, "-m", "sq2img", "decompose", str(path), "-o", str(out), "--device", "cpu", *extra]
    start = time.perf_counter()
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, env=env)
    seconds = time.perf_counter() - start
    if done.returncode:
        raise SystemExit(f"{' '.join(command)} failed: {done.stderr.strip().splitlines()[-1]}")
    return seconds, done.stdout.strip().splitlines()


def compare(original, decomposed):
    """Pixel shares (% of the original's covered pixels) and the difference image (H, W, 3) uint8."""
    hit, got = original > 0, decomposed > 0
    covered = max(int(hit.sum()), 1)
    holes = hit & ~got
    extra = ~hit & got
    both = hit & got
    wrong = np.zeros_like(hit)
    wrong[both] = np.abs(decomposed[both] - original[both]) > WRONG_DEPTH * original[both]
    image = np.full(original.shape + (3,), 40, np.uint8)
    image[both] = 128
    image[wrong] = (230, 200, 40)
    image[holes] = (220, 40, 40)
    image[extra] = (50, 90, 230)
    shares = {k: 100.0 * v.sum() / covered for k, v in (("holes", holes), ("extra", extra), ("wrong", wrong))}
    return shares, image


def contact_sheet(rows, path, label_height=14):
    """Write rows of (title, [images]) as one PNG, each row titled."""
    from PIL import Image, ImageDraw

    width = max(sum(img.shape[1] for img in images) for _, images in rows)
    height = sum(images[0].shape[0] + label_height for _, images in rows)
    sheet = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    y = 0
    for title, images in rows:
        draw.text((4, y + 1), title, fill=(0, 0, 0))
        x, y = 0, y + label_height
        for img in images:
            sheet.paste(Image.fromarray(img), (x, y))
            x += img.shape[1]
        y += images[0].shape[0]
    save_image(sheet, path)  # atomic, with the umask's mode


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", default="living_room,corner,bedroom", help="comma list of examples/NAME.sq.json")
    parser.add_argument("--paths", default=",".join(PATHS), help="comma list of " + ",".join(PATHS))
    parser.add_argument("--gl", default="raycast", help="renderer backend: raycast (no GL), osmesa or egl")
    parser.add_argument("--size", type=int, default=256, help="rendered image side (pixels)")
    parser.add_argument("--out", default="fidelity", help="folder for the sheet, the scenes and results.json")
    parser.add_argument("--threads", type=int, default=2, help="torch threads of the decomposer and the renderer")
    parser.add_argument("--scan-seed", type=int, default=2026, help="seed of the scans' sampling and noise")
    options = parser.parse_args(argv)
    import torch

    torch.set_num_threads(options.threads)
    from sq2img.render import Renderer, control_image

    out = Path(options.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}")
    columns = ("holes%", "extra%", "wrong%", "prims", "s CLI")
    print(f"{'scene':<12} {'path':<9} {'camera':<8} " + " ".join(f"{c:>7}" for c in columns))
    results, rows = [], []
    with Renderer(options.gl) as renderer, tempfile.TemporaryDirectory() as work:
        work = Path(work)
        for name in options.scenes.split(","):
            original = load_scene(ROOT / "examples" / f"{name}.sq.json")
            glb, scan = work / f"{name}.glb", work / f"{name}_scan.ply"
            subprocess.run(
                [sys.executable, "-m", "sq2img", "export", str(ROOT / "examples" / f"{name}.sq.json"), str(glb)],
                cwd=ROOT,
                check=True,
                capture_output=True,
                env=dict(os.environ, PYTHONPATH=str(ROOT)),
            )
            write_scan(original, scan, seed=options.scan_seed)
            inputs = {"mesh": (glb, []), "labelled": (scan, []), "segment": (scan, ["--segment"])}
            cameras = [(c, cam.with_size(options.size, options.size)) for c, cam in original.cameras.items()]
            truth = {c: renderer.render(original, cam, preview=False).depth for c, cam in cameras}
            for path in options.paths.split(","):
                source, extra = inputs[path]
                result_path = out / f"{name}_{path}.sq.json"
                seconds, _ = decompose(source, result_path, extra, options.threads)
                decomposed = load_scene(result_path)
                prims = sum(len(o.primitives) for o in decomposed.objects)
                for camera, cam in cameras:
                    depth = renderer.render(decomposed, cam, preview=False).depth
                    shares, diff = compare(truth[camera], depth)
                    row = {"scene": name, "path": path, "camera": camera, **shares, "primitives": prims}
                    row["seconds"] = seconds
                    results.append(row)
                    print(
                        f"{name:<12} {path:<9} {camera:<8} {shares['holes']:7.2f} {shares['extra']:7.2f}"
                        f" {shares['wrong']:7.2f} {prims:6d} {seconds:7.1f}",
                        flush=True,
                    )
                    title = f"{name} / {path} / {camera}: holes {shares['holes']:.1f}%  wrong {shares['wrong']:.1f}%"
                    rows.append((title, [control_image(truth[camera]), control_image(depth), diff]))
    print("mean per path (over scenes and cameras); seconds: mean per scene")
    for path in options.paths.split(","):
        mine = [r for r in results if r["path"] == path]
        if mine:
            mean = {k: np.mean([r[k] for r in mine]) for k in ("holes", "extra", "wrong", "seconds")}
            worst = max(r["seconds"] for r in mine)
            print(
                f"  {path:<9} holes {mean['holes']:.2f}%  extra {mean['extra']:.2f}%  wrong {mean['wrong']:.2f}%"
                f"  {mean['seconds']:.1f} s (slowest {worst:.1f} s)"
            )
    sheet = out / "contact_sheet.png"
    contact_sheet(rows, sheet)
    atomic_write_bytes(out / "results.json", json.dumps(results, indent=1).encode())
    print(f"wrote {sheet} and {out / 'results.json'}")


if __name__ == "__main__":
    main()
