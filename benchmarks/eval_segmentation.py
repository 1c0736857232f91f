"""Segmentation alone on the procedural room corpus: clusters of ``--segment`` against ground truth.

No decomposition and no rendering, so it takes seconds per room: the quick loop for tuning
:func:`sq2img.decompose.scenes.segment.segment_scene`. For every room of a split, the scan (its
seed's scan mode) is segmented and each ground-truth object with at least 30 scan points is
matched one to one to a cluster by point IoU >= 0.5 (as ``benchmarks/eval_rooms.py`` matches
decomposed objects). Printed per room: furniture recovered, clusters, and the failures by name:
``merged`` (a cluster holding most of the points of two or more objects: ``bed+nightstand``),
``split`` (an object whose points are spread over clusters, none with IoU >= 0.5), ``lost`` (an
object whose points mostly went to the shell or noise) and ``extra`` clusters (over-splitting,
which the recovered share does not penalise: clusters matched to no ground-truth object and
holding most of the points of none: a rug's scrap, a slice of a table's top, a piece of a wall;
each with its point count and the object most of its points belong to: ``rug:70``); then the
means per split and room kind.

Usage::

    python benchmarks/eval_segmentation.py [--split tuning|held-out|both] [--seeds 0,7] [--examples]

``--examples`` segments the example scans instead: ``examples/point_clouds/living_room_scan.ply``
(ground truth in its ``_instances.npy`` and ``_names.json``) and the scans of
``examples/{living_room,corner,bedroom}.sq.json`` that ``benchmarks/eval_scene_fidelity.py``
segments (its generator and seed).
"""

import argparse
import os
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from eval_rooms import MIN_SEEN, match_objects  # noqa: E402

from sq2img.camera import UP_VECTORS  # noqa: E402
from sq2img.decompose.scenes import rooms  # noqa: E402
from sq2img.decompose.scenes.segment import segment_scene  # noqa: E402


def failures(instance, labels, names, furniture):
    """Names of the merged, split and lost furniture of one room (lists of str)."""
    merged, split, lost = defaultdict(list), [], []
    matched = match_objects(instance, labels)
    for k in furniture:
        mine = labels[instance == k]
        if (mine < 0).mean() > 0.5:
            lost.append(names[k])
            continue
        ids, counts = np.unique(mine[mine >= 0], return_counts=True)
        if counts.max() > 0.5 * len(mine):
            merged[int(ids[counts.argmax()])].append(names[k])
        elif k not in matched:
            split.append(names[k])
    return ["+".join(sorted(v)) for v in merged.values() if len(v) > 1], split, lost


def extra_clusters(instance, labels, matched, names):
    """The clusters (ids of ``labels`` (N,)) that match no ground-truth object and hold most of the
    points of none (a cluster of two merged objects is counted as merged, not here), largest
    first, as ``name:points`` (``name`` of the ground-truth ``instance`` (N,) most of its points
    belong to)."""
    homes = {p for p, _ in matched.values()}
    for k in np.unique(instance[instance >= 0]):
        ids, counts = np.unique(labels[instance == k], return_counts=True)
        if ids[counts.argmax()] >= 0 and counts.max() > 0.5 * counts.sum():
            homes.add(int(ids[counts.argmax()]))
    extra = []
    for p in range(int(labels.max()) + 1):
        mine = instance[labels == p]
        if p in homes or len(mine) == 0:
            continue
        ids, counts = np.unique(mine, return_counts=True)
        owner = int(ids[counts.argmax()])
        extra.append((len(mine), f"{names[owner] if owner >= 0 else 'none'}:{len(mine)}"))
    return [name for _, name in sorted(extra, reverse=True)]


def evaluate_cloud(points, instance, names, up):
    """The figures of one segmented cloud against its ground truth: ``instance`` (N,) ids into
    ``names`` (the objects' labels; ``floor`` and ``wall`` are the shell)."""
    labels, _ = segment_scene(points, up=UP_VECTORS[up])
    seen = [k for k in range(len(names)) if (instance == k).sum() >= MIN_SEEN]
    furniture = [k for k in seen if names[k] not in rooms.SHELL_LABELS]
    shell = np.isin(instance, [k for k in seen if k not in furniture])
    matched = match_objects(np.where(shell, -1, instance), labels)
    merged, split, lost = failures(instance, labels, names, furniture)
    return {
        "furniture": 100.0 * sum(k in matched for k in furniture) / max(len(furniture), 1),
        "count": len(furniture),
        "clusters": int(labels.max()) + 1,
        "shell_as_object": 100.0 * float((labels[shell] >= 0).mean()) if shell.any() else 0.0,
        "merged": merged,
        "split": split,
        "lost": lost,
        "extra": extra_clusters(instance, labels, matched, names),
    }


def evaluate(seed):
    """One room's row: recovered share of its furniture, clusters, failures, extra clusters."""
    room = rooms.room(seed)
    points, instance, _ = rooms.room_scan(room)
    row = evaluate_cloud(points, instance, [t.label for t in room.truth], room.scene.up)
    return {"room": room.name, "kind": room.kind, "scan": room.scan_mode, **row}


def example_rows():
    """Rows of the example scans: the shipped ``living_room_scan.ply`` (its instances and names
    beside it) and the scans ``eval_scene_fidelity.py`` segments of the example scenes."""
    import json

    from eval_scene_fidelity import scan_points

    from sq2img.decompose.inputs.ply import read_vertex_ply
    from sq2img.scene import load_scene

    folder = ROOT / "examples" / "point_clouds"
    names = json.loads((folder / "living_room_scan_names.json").read_text())
    labels = [names[str(k)].split(".")[0] for k in range(len(names))]
    vertices = read_vertex_ply(folder / "living_room_scan.ply")
    points = np.stack([vertices[a] for a in "xyz"], 1).astype(np.float64)
    instance = np.load(folder / "living_room_scan_instances.npy")
    rows = [{"room": "living_room_scan", "kind": "example", "scan": "shipped"}]
    rows[0].update(evaluate_cloud(points, instance, labels, "z"))
    for name in ("living_room", "corner", "bedroom"):
        scene = load_scene(ROOT / "examples" / f"{name}.sq.json")
        points, instance = scan_points(scene)
        row = evaluate_cloud(points, instance, [o.label for o in scene.objects], scene.up)
        rows.append({"room": name, "kind": "example", "scan": "fidelity", **row})
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", default="both", choices=("tuning", "held-out", "both"))
    parser.add_argument("--seeds", default=None, help="comma list of seeds instead (each reported with its split)")
    parser.add_argument(
        "--examples",
        action="store_true",
        help="the example scans instead (examples/: the shipped scan and the scenes' scans)",
    )
    options = parser.parse_args(argv)
    splits = {"tuning": rooms.TUNING_SEEDS, "held-out": rooms.HELD_OUT_SEEDS}
    chosen = splits if options.split == "both" else {options.split: splits[options.split]}
    if options.seeds:
        wanted = [int(s) for s in options.seeds.split(",")]
        chosen = {name: [s for s in seeds if s in wanted] for name, seeds in splits.items()}
    print(f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    if options.examples:
        chosen = {"examples": None}
    for name, seeds in chosen.items():
        rows = example_rows() if seeds is None else [evaluate(seed) for seed in seeds]
        for r in rows:
            print(
                f"{r['room']:<18} {r['scan']:<8} furniture {r['furniture']:5.1f}% of {r['count']:2d}"
                f"  clusters {r['clusters']:2d}  shell as object {r['shell_as_object']:4.1f}%"
                f"  merged {r['merged']}  split {r['split']}  lost {r['lost']}"
                f"  extra {len(r['extra'])} {r['extra']}"
            )
        if not rows:
            continue
        total = sum(r["count"] for r in rows)
        pooled = sum(r["furniture"] * r["count"] for r in rows) / 100.0 / max(total, 1)
        extra = [int(e.rsplit(":", 1)[1]) for r in rows for e in r["extra"]]
        print(
            f"-- {name}: furniture recovered {100 * pooled:.1f}% of {total} (pooled); clusters "
            f"{sum(r['clusters'] for r in rows)}, extra clusters {len(extra)} ({sum(extra)} points, "
            f"{sum(n < 200 for n in extra)} of them under 200 points); per kind:"
        )
        for kind in rooms.ROOM_KINDS:
            theirs = [r for r in rows if r["kind"] == kind]
            if theirs:
                print(f"  {kind:<12} {np.mean([r['furniture'] for r in theirs]):5.1f}%")


if __name__ == "__main__":
    main()
