"""Segmentation alone on the procedural room corpus: clusters of ``--segment`` against ground truth.

No decomposition and no rendering, so it takes seconds per room: the quick loop for tuning
:func:`sq2img.decompose.scenes.segment.segment_scene`. For every room of a split, the scan (its
seed's scan mode) is segmented and each ground-truth object with at least 30 scan points is
matched one to one to a cluster by point IoU >= 0.5 (as ``benchmarks/eval_rooms.py`` matches
decomposed objects). Printed per room: furniture recovered, clusters, and the failures by name:
``merged`` (a cluster holding most of the points of two or more objects: ``bed+nightstand``),
``split`` (an object whose points are spread over clusters, none with IoU >= 0.5), ``lost`` (an
object whose points mostly went to the shell or noise); then the means per split and room kind.

Usage::

    python benchmarks/eval_segmentation.py [--split tuning|held-out|both] [--seeds 0,7]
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


def failures(instance, labels, room, furniture):
    """Names of the merged, split and lost furniture of one room (lists of str)."""
    merged, split, lost = defaultdict(list), [], []
    matched = match_objects(instance, labels)
    for k in furniture:
        mine = labels[instance == k]
        if (mine < 0).mean() > 0.5:
            lost.append(room.truth[k].label)
            continue
        ids, counts = np.unique(mine[mine >= 0], return_counts=True)
        if counts.max() > 0.5 * len(mine):
            merged[int(ids[counts.argmax()])].append(room.truth[k].label)
        elif k not in matched:
            split.append(room.truth[k].label)
    return ["+".join(sorted(v)) for v in merged.values() if len(v) > 1], split, lost


def evaluate(seed):
    """One room's row: recovered share of its furniture and of all its objects, failures."""
    room = rooms.room(seed)
    points, instance, _ = rooms.room_scan(room)
    labels, _ = segment_scene(points, up=UP_VECTORS[room.scene.up])
    seen = [k for k in range(len(room.truth)) if (instance == k).sum() >= MIN_SEEN]
    furniture = [k for k in seen if room.truth[k].label not in rooms.SHELL_LABELS]
    shell = np.isin(instance, [k for k in seen if k not in furniture])
    matched = match_objects(np.where(shell, -1, instance), labels)
    merged, split, lost = failures(instance, labels, room, furniture)
    return {
        "room": room.name,
        "kind": room.kind,
        "scan": room.scan_mode,
        "furniture": 100.0 * sum(k in matched for k in furniture) / max(len(furniture), 1),
        "count": len(furniture),
        "clusters": int(labels.max()) + 1,
        "shell_as_object": 100.0 * float((labels[shell] >= 0).mean()) if shell.any() else 0.0,
        "merged": merged,
        "split": split,
        "lost": lost,
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", default="both", choices=("tuning", "held-out", "both"))
    parser.add_argument("--seeds", default=None, help="comma list of seeds instead (each reported with its split)")
    options = parser.parse_args(argv)
    splits = {"tuning": rooms.TUNING_SEEDS, "held-out": rooms.HELD_OUT_SEEDS}
    chosen = splits if options.split == "both" else {options.split: splits[options.split]}
    if options.seeds:
        wanted = [int(s) for s in options.seeds.split(",")]
        chosen = {name: [s for s in seeds if s in wanted] for name, seeds in splits.items()}
    print(f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    for name, seeds in chosen.items():
        rows = [evaluate(seed) for seed in seeds]
        for r in rows:
            print(
                f"{r['room']:<18} {r['scan']:<8} furniture {r['furniture']:5.1f}% of {r['count']:2d}"
                f"  clusters {r['clusters']:2d}  shell as object {r['shell_as_object']:4.1f}%"
                f"  merged {r['merged']}  split {r['split']}  lost {r['lost']}"
            )
        if not rows:
            continue
        total = sum(r["count"] for r in rows)
        pooled = sum(r["furniture"] * r["count"] for r in rows) / 100.0 / max(total, 1)
        print(f"-- {name}: furniture recovered {100 * pooled:.1f}% of {total} (pooled); per kind:")
        for kind in rooms.ROOM_KINDS:
            theirs = [r for r in rows if r["kind"] == kind]
            if theirs:
                print(f"  {kind:<12} {np.mean([r['furniture'] for r in theirs]):5.1f}%")


if __name__ == "__main__":
    main()
