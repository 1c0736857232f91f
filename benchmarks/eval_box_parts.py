"""Box parts of labelled room objects against their ground-truth parts (no fitting, no rendering).

For every piece of furniture of the rooms of a split (:mod:`sq2img.decompose.scenes.rooms`, each
room's own scan mode), :func:`sq2img.decompose.scenes.boxparts.box_parts` cuts its scan points as
``decompose_clusters`` does (upright, within 1.25 point spacings) and the parts are compared with
the ground truth's (one primitive per part). Figures per object kind and overall:

* ``GT``: ground-truth parts (primitives), ``seen``: those with at least 30 scan points
  (``box_parts``' smallest piece), and ``parts``: parts found;
* ``IoU``: mean over the seen ground-truth parts of the best point IoU with a found part;
* ``pure``: share of the points whose part's majority ground-truth part is their own (1: no part
  holds two ground-truth parts' points);
* ``off``: share of the points farther than the tolerance from their part's box;
* ``extra``: share of the parts' box surfaces (sampled) farther than 3 tolerances from every
  point and not inside another part's box: box faces that a camera would see where nothing is;
* ``s``: seconds of ``box_parts`` per object (the machine's load is printed).

Usage::

    python benchmarks/eval_box_parts.py [--split tuning|held-out] [--seeds 0,7] [--worst 10]
"""

import argparse
import os
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sq2img.camera import UP_VECTORS  # noqa: E402
from sq2img.decompose.fit.boxfit import box_surface_distance  # noqa: E402
from sq2img.decompose.scenes import rooms  # noqa: E402
from sq2img.decompose.scenes.boxparts import box_parts, upright_frame  # noqa: E402
from sq2img.decompose.scenes.segment import point_spacing  # noqa: E402

MIN_PART = 30  # scan points of a ground-truth part for it to count as seen (box_parts' min_points)
PART_TOLERANCE = 1.25  # point spacings, as decompose_clusters


def part_boxes(points, labels, up):
    """Per part: (frame (3, 3), centre (3,) in the frame, half sizes (3,)) of its robust upright box."""
    boxes = []
    for k in range(labels.max() + 1):
        piece = points[labels == k]
        frame = upright_frame(piece, up)
        local = piece @ frame
        lo, hi = np.percentile(local, [0.5, 99.5], axis=0)
        boxes.append((frame, 0.5 * (lo + hi), np.maximum(0.5 * (hi - lo), 1e-4)))
    return boxes


def box_samples(frame, centre, half, spacing):
    """Samples (M, 3) of a box's six faces, about one per ``spacing`` squared."""
    faces = []
    for axis in range(3):
        a, b = [i for i in range(3) if i != axis]
        na, nb = (max(int(2 * half[i] / spacing), 2) for i in (a, b))
        ua, ub = np.meshgrid(np.linspace(-1, 1, na), np.linspace(-1, 1, nb))
        for sign in (-1.0, 1.0):
            local = np.zeros((ua.size, 3))
            local[:, a], local[:, b], local[:, axis] = ua.ravel() * half[a], ub.ravel() * half[b], sign * half[axis]
            faces.append(local)
    return (np.concatenate(faces) + centre) @ frame.T


def extra_share(points, boxes, tolerance, spacing):
    """Share of the boxes' outer surface samples farther than 3 tolerances from every point."""
    from scipy.spatial import cKDTree

    samples = np.concatenate([box_samples(*box, spacing) for box in boxes])
    owner = np.concatenate([np.full(len(box_samples(*box, spacing)), k) for k, box in enumerate(boxes)])
    outer = np.ones(len(samples), bool)
    for k, (frame, centre, half) in enumerate(boxes):  # inside another box: hidden in the union
        local = samples @ frame - centre
        outer &= ~((owner != k) & (np.abs(local) < half - tolerance).all(1))
    far = cKDTree(points).query(samples[outer])[0] > 3 * tolerance
    return float(far.mean()) if outer.any() else 0.0


def score(points, truth_parts, labels, tolerance, up, spacing, primitives):
    """Figures of one object's parts (dict); ``primitives``: its ground-truth part count."""
    counts = np.bincount(truth_parts)
    visible = np.flatnonzero(counts >= MIN_PART)
    found = labels.max() + 1
    ious = []
    for g in visible:
        mine = truth_parts == g
        ious.append(max(np.sum(mine & (labels == k)) / np.sum(mine | (labels == k)) for k in range(found)))
    pure = sum(np.bincount(truth_parts[labels == k]).max() for k in range(found)) / len(points)
    boxes = part_boxes(points, labels, up)
    off = 0
    for k, (frame, centre, half) in enumerate(boxes):
        local = points[labels == k] @ frame - centre
        off += int(np.sum(box_surface_distance(local, half) > tolerance))
    return {
        "GT": primitives,
        "seen": len(visible),
        "parts": found,
        "IoU": float(np.mean(ious)) if ious else 1.0,
        "pure": float(pure),
        "off": off / len(points),
        "extra": extra_share(points, boxes, tolerance, spacing),
    }


def evaluate(seed):
    """Rows (dicts) of one room's furniture."""
    room = rooms.room(seed)
    up = UP_VECTORS[room.scene.up]
    points, instance, part = rooms.room_scan(room)
    rows = []
    for k, truth in enumerate(room.truth):
        mine = instance == k
        if truth.label in rooms.SHELL_LABELS or mine.sum() < MIN_PART:
            continue
        spacing = point_spacing(points[mine])
        tolerance = PART_TOLERANCE * spacing
        start = time.perf_counter()
        labels = box_parts(points[mine], tolerance, up)
        seconds = time.perf_counter() - start
        row = score(points[mine], part[mine], labels, tolerance, up, spacing, truth.primitive_count)
        rows.append({"room": room.name, "id": truth.id, "kind": truth.label, "s": seconds, **row})
    return rows


FIGURES = ("GT", "seen", "parts", "IoU", "pure", "off", "extra", "s")


def line(name, rows):
    means = {f: np.mean([r[f] for r in rows]) for f in FIGURES}
    return f"{name:18s} {len(rows):4d} " + " ".join(f"{means[f]:6.3f}" for f in FIGURES)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", default="tuning", choices=("tuning", "held-out"))
    parser.add_argument("--seeds", default=None, help="comma list of seeds instead")
    parser.add_argument("--worst", type=int, default=10, help="objects listed with the lowest IoU")
    args = parser.parse_args(argv)
    seeds = rooms.TUNING_SEEDS if args.split == "tuning" else rooms.HELD_OUT_SEEDS
    if args.seeds:
        seeds = tuple(int(s) for s in args.seeds.split(","))
    rows = [row for seed in seeds for row in evaluate(seed)]
    print(f"load average {os.getloadavg()[0]:.2f}; {len(seeds)} rooms")
    print(f"{'kind':18s} {'n':>4s} " + " ".join(f"{f:>6s}" for f in FIGURES))
    by_kind = defaultdict(list)
    for r in rows:
        by_kind[r["kind"]].append(r)
    for kind in sorted(by_kind, key=lambda k: -len(by_kind[k])):
        print(line(kind, by_kind[kind]))
    print(line("ALL", rows))
    print("worst by IoU:")
    for r in sorted(rows, key=lambda r: r["IoU"])[: args.worst]:
        print(f"  {r['room']:16s} {r['id']:18s} GT {r['GT']} seen {r['seen']} parts {r['parts']} IoU {r['IoU']:.2f}")


if __name__ == "__main__":
    main()
