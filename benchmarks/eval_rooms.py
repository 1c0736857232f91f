"""Scene fidelity on the procedural room corpus (:mod:`sq2img.decompose.scenes.rooms`), tuning and held-out seeds.

For every room, three paths through the CLI (each timed end to end in a fresh Python, as
``benchmarks/eval_scene_fidelity.py`` does):

* ``mesh``: ``sq2img export`` to GLB, then ``sq2img decompose room.glb``;
* ``labelled``: the room's scan (its seed's scan mode: every outer surface, or only what three
  scanner positions see) with ``instance`` and ``label`` properties, ``sq2img decompose scan.ply``;
* ``segment``: the same scan without its labels, ``sq2img decompose scan.ply --segment``.

Figures per room and path: ``holes`` and ``wrong`` depth (> 5 %) as % of the pixels the original
covers, at the room's WORST camera (of ``open_left`` and ``open_right``); ``recovered``: share of
the room's objects (with at least 30 scan points) matched one to one to a decomposed object by
point overlap (each scan point goes to the decomposed object whose surface lies nearest, within
3 cm; IoU >= 0.5); ``furniture``: the same without floor and walls; ``prims`` and ``GT``: mean
primitives per matched piece of furniture, decomposed and in the ground truth; ``s``: seconds of
the CLI. Then the means per split, path and room kind, and a contact sheet per split (original |
decomposed | difference: red holes, blue extra, yellow wrong depth).

Usage::

    python benchmarks/eval_rooms.py [--split tuning|held-out|both] [--rooms 6] [--seeds 0,7]
        [--paths mesh,labelled,segment] [--threads 1] [--out rooms_eval] [--gl raycast] [--rescore]
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from eval_scene_fidelity import compare, contact_sheet, decompose  # noqa: E402

from sq2img.decompose.scenes import rooms  # noqa: E402
from sq2img.io import atomic_write_bytes  # noqa: E402
from sq2img.scene import load_scene, save_scene  # noqa: E402

PATHS = ("mesh", "labelled", "segment")
MATCH_IOU = 0.5
NEAR = 0.03  # metres: a scan point farther than this from every primitive belongs to no object
MIN_SEEN = 30  # scan points of an object for it to count


def nearest_object(points, scene, near=NEAR, spacing=0.015):
    """Index (N,) of the object of ``scene`` whose surface lies nearest each point, -1 beyond ``near``
    (metres; the surfaces sampled every ``spacing`` metres)."""
    from scipy.spatial import cKDTree

    from sq2img import superquadric

    samples, owners = [], []
    for k, obj in enumerate(scene.objects):
        for prim in obj.primitives:
            count = int(np.clip(prim.mesh(16).area / spacing**2, 64, 300000))
            local = superquadric.sample_surface(prim.scale, prim.exponents, count, seed=k, resolution=48)
            samples.append(local @ prim.rotation_matrix.T + np.asarray(prim.translation))
            owners.append(np.full(len(local), k))
    distance, index = cKDTree(np.concatenate(samples)).query(points)
    owner = np.concatenate(owners)[index]
    owner[distance > near] = -1
    return owner


def match_objects(truth, predicted):
    """One-to-one matches (greedy by IoU >= MATCH_IOU) of ground-truth ids (N,) and predicted ids (N,).

    Returns
    -------
    dict
        Ground-truth id -> (predicted id, IoU) for the matched ones; objects with fewer than
        ``MIN_SEEN`` points are left out.
    """
    pairs = []
    for g in np.unique(truth):
        mine = truth == g
        if mine.sum() < MIN_SEEN:
            continue
        for p in np.unique(predicted[mine]):
            if p < 0:
                continue
            theirs = predicted == p
            iou = (mine & theirs).sum() / (mine | theirs).sum()
            if iou >= MATCH_IOU:
                pairs.append((iou, int(g), int(p)))
    matched, used = {}, set()
    for iou, g, p in sorted(pairs, reverse=True):
        if g not in matched and p not in used:
            matched[g] = (p, float(iou))
            used.add(p)
    return matched


def write_inputs(room, work):
    """The room's scene JSON, GLB (through ``sq2img export``) and scan PLY; the scan's points and instances."""
    scene_path, glb, scan = work / f"{room.name}.sq.json", work / f"{room.name}.glb", work / f"{room.name}_scan.ply"
    save_scene(room.scene, scene_path)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    subprocess.run(
        [sys.executable, "-m", "sq2img", "export", str(scene_path), str(glb)],
        cwd=ROOT,
        check=True,
        capture_output=True,
        env=env,
    )
    points, instance, _ = rooms.room_scan(room)
    names = [room.truth[k].label for k in instance]
    atomic_write_bytes(scan, rooms.scan_ply_bytes(points, instance, names))
    return {"mesh": (glb, []), "labelled": (scan, []), "segment": (scan, ["--segment"])}, points, instance


def evaluate_room(room, renderer, paths, threads, out, work, size, timed=None):
    """Rows (one per path) of figures for ``room`` and the contact-sheet rows of its worst camera.

    With ``timed`` (``(room name, path) -> seconds`` of an earlier run in ``out``), a decomposition
    already in ``out`` is scored again, not run again (the cameras or the scoring changed; seconds
    nan where the earlier run did not finish)."""
    from sq2img.render import control_image

    inputs, points, instance = write_inputs(room, work)
    cameras = [(c, cam.with_size(size, size)) for c, cam in room.scene.cameras.items()]
    truth = {c: renderer.render(room.scene, cam, preview=False).depth for c, cam in cameras}
    seen = [k for k in range(len(room.truth)) if (instance == k).sum() >= MIN_SEEN]
    furniture = [k for k in seen if room.truth[k].label not in rooms.SHELL_LABELS]
    rows, sheet = [], []
    for path in paths:
        source, extra = inputs[path]
        result = out / f"{room.name}_{path}.sq.json"
        if timed is not None and result.exists():
            seconds = timed.get((room.name, path), float("nan"))
        else:
            seconds, _ = decompose(source, result, extra, threads)
        decomposed = load_scene(result)
        views = []
        for camera, cam in cameras:
            depth = renderer.render(decomposed, cam, preview=False).depth
            shares, diff = compare(truth[camera], depth)
            views.append((shares["wrong"], shares, camera, [control_image(truth[camera]), control_image(depth), diff]))
        worst = max(views, key=lambda v: (v[0], v[1]["holes"]))
        matched = match_objects(instance, nearest_object(points, decomposed))
        found = [k for k in furniture if k in matched]
        prims = [len(decomposed.objects[matched[k][0]].primitives) for k in found]
        row = {
            "room": room.name,
            "kind": room.kind,
            "seed": room.seed,
            "scan": room.scan_mode,
            "path": path,
            "camera": worst[2],
            "holes": worst[1]["holes"],
            "wrong": worst[1]["wrong"],
            "recovered": 100.0 * sum(k in matched for k in seen) / max(len(seen), 1),
            "furniture": 100.0 * len(found) / max(len(furniture), 1),
            "prims": float(np.mean(prims)) if prims else float("nan"),
            "gt_prims": float(np.mean([room.truth[k].primitive_count for k in found])) if found else float("nan"),
            "objects": len(decomposed.objects),
            "truth_objects": len(seen),
            "seconds": seconds,
        }
        rows.append(row)
        print(_line(row), flush=True)
        counts = f"objects {len(matched)}/{len(seen)}"
        shares = f"holes {row['holes']:.1f}%  wrong {row['wrong']:.1f}%"
        title = f"{room.name} ({room.scan_mode}) / {path} / {worst[2]}: {shares}  {counts}"
        sheet.append((title, worst[3]))
    return rows, sheet


COLUMNS = ("holes%", "wrong%", "recov%", "furn%", "prims", "GT", "s CLI")


def _line(row, name=None):
    values = (
        row["holes"],
        row["wrong"],
        row["recovered"],
        row["furniture"],
        row["prims"],
        row["gt_prims"],
        row["seconds"],
    )
    return f"{name or row['room']:<18} {row['path']:<9} " + " ".join(f"{v:7.2f}" for v in values)


def summary(rows, split, paths):
    """Print the means per path, and per path and room kind."""
    print(f"-- {split}: mean over rooms (worst camera each); slowest room")
    for path in paths:
        mine = [r for r in rows if r["path"] == path]
        if not mine:
            continue
        mean = {
            k: float(np.nanmean([r[k] for r in mine]))
            for k in ("holes", "wrong", "recovered", "furniture", "prims", "gt_prims", "seconds")
        }
        print(_line({**mean, "path": path}, f"{split} mean") + f"   slowest {max(r['seconds'] for r in mine):.1f} s")
        for kind in rooms.ROOM_KINDS:
            theirs = [r for r in mine if r["kind"] == kind]
            if theirs:
                mean = {k: float(np.nanmean([r[k] for r in theirs])) for k in mean}
                print(_line({**mean, "path": path}, f"  {kind}"))


def spread(seeds):
    """``seeds`` reordered so that the first six are the six room kinds, scan modes alternating
    (full-surface bedroom, living room seen by scanners, full-surface office...), then the rest."""
    kinds = len(rooms.ROOM_KINDS)
    first = [seeds[k + kinds * (k % 2)] for k in range(kinds) if k + kinds * (k % 2) < len(seeds)]
    return first + [s for s in seeds if s not in first]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", default="both", choices=("tuning", "held-out", "both"))
    parser.add_argument(
        "--rooms",
        type=int,
        default=6,
        help="rooms per split: the first of its seeds in spread() order (6: every kind, both scan modes)",
    )
    parser.add_argument("--seeds", default=None, help="comma list of seeds instead (each reported with its split)")
    parser.add_argument("--paths", default=",".join(PATHS), help="comma list of " + ",".join(PATHS))
    parser.add_argument("--gl", default="raycast", help="renderer backend: raycast (no GL), osmesa or egl")
    parser.add_argument("--size", type=int, default=192, help="rendered image side (pixels)")
    parser.add_argument("--out", default="rooms_eval", help="folder for the sheets, the scenes and results.json")
    parser.add_argument("--threads", type=int, default=1, help="torch threads of the decomposer and the renderer")
    parser.add_argument(
        "--rescore",
        action="store_true",
        help="score the decompositions an earlier run left in --out again (its seconds kept), running only the missing",
    )
    options = parser.parse_args(argv)
    import torch

    torch.set_num_threads(options.threads)
    from sq2img.render import Renderer

    splits = {"tuning": rooms.TUNING_SEEDS, "held-out": rooms.HELD_OUT_SEEDS}
    chosen = [options.split] if options.split != "both" else list(splits)
    seeds = {s: spread(splits[s])[: options.rooms] for s in chosen}
    if options.seeds:
        wanted = [int(s) for s in options.seeds.split(",")]
        seeds = {s: [w for w in wanted if w in splits[s]] for s in splits}
    paths = options.paths.split(",")
    out = Path(options.out)
    out.mkdir(parents=True, exist_ok=True)
    timed = None
    if options.rescore:  # seconds of the earlier run where it finished (results.json), else nan
        earlier = json.loads((out / "results.json").read_text()) if (out / "results.json").exists() else []
        timed = {(r["room"], r["path"]): r["seconds"] for r in earlier}
    print(f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}; {options.threads} thread(s)")
    print(f"{'room':<18} {'path':<9} " + " ".join(f"{c:>7}" for c in COLUMNS))
    results = []
    with Renderer(options.gl) as renderer, tempfile.TemporaryDirectory() as work:
        for split, chosen_seeds in seeds.items():
            rows, sheet = [], []
            for seed in chosen_seeds:
                got, pictures = evaluate_room(
                    rooms.room(seed), renderer, paths, options.threads, out, Path(work), options.size, timed
                )
                rows += [{**r, "split": split} for r in got]
                sheet += pictures
            if rows:
                summary(rows, split, paths)
                contact_sheet(sheet, out / f"contact_sheet_{split}.png")
                results += rows
    print(f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    atomic_write_bytes(out / "results.json", json.dumps(results, indent=1).encode())
    print(f"wrote {out}/contact_sheet_*.png and {out / 'results.json'}")


if __name__ == "__main__":
    main()
