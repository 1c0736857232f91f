"""Which objects own a room's wrong depth, and which fit the per-object choice kept for each.

For every room of the corpus (:mod:`sq2img.decompose.scenes.rooms`), the labelled scan and/or the
same scan segmented are decomposed in-process, as ``sq2img decompose scan.ply [--segment]`` does
(:func:`sq2img.decompose.scenes.scan.choose_fits` for the objects), and rendered from the room's
cameras; at the WORST camera every pixel whose depth is off by > 5 % goes to the ground-truth object
that the original shows there. One table per room and path: the objects with the most wrong pixels
(% of the pixels the original covers), the decomposed object that shows most of them, the fit it
kept (whole / one part / box parts) with its primitives, and every tried fit's score (view
disagreement + primitive cost). The figures match ``benchmarks/eval_rooms.py``'s wrong % (the same
decomposition, minus the CLI).

Usage::

    python benchmarks/diagnose_room_choice.py [--seeds 0,7] [--paths labelled,segment] [--top 6] [--threads 1]
"""

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from eval_scene_fidelity import compare  # noqa: E402

from sq2img.decompose.scenes import rooms  # noqa: E402
from sq2img.io import atomic_write_bytes  # noqa: E402

WRONG = 0.05  # eval_scene_fidelity's wrong depth: off by more than this share of the original's


def decomposed(room, path, work):
    """The decomposed scene of ``room``'s scan through ``path`` and each object id's ClusterChoice."""
    from sq2img.decompose.inputs.read import read_objects, usable_objects
    from sq2img.decompose.scenes.scan import choose_fits, labelled_shell, segment_scan, wall_samples, with_shell
    from sq2img.scene import Scene, SceneObject

    points, instance, _ = rooms.room_scan(room)
    scan = work / f"{room.name}_scan.ply"
    atomic_write_bytes(scan, rooms.scan_ply_bytes(points, instance, [room.truth[k].label for k in instance]))
    quiet = dict(say=lambda _: None)
    if path == "labelled":
        objects, _ = read_objects(scan)
        shell, rest = labelled_shell(usable_objects(objects, scan, **quiet))
        occluding = wall_samples(shell)
    else:
        found = segment_scan(read_objects(scan, as_object=True)[0][0].points)
        shell, rest, occluding = found.shell, usable_objects(found.objects, scan, **quiet), wall_samples(found.shell)
    chosen = choose_fits(rest, occluding=occluding, progress=False)
    kept = [SceneObject(o.id, o.label, c.primitives) for o, c in zip(rest, chosen, strict=True) if c.primitives]
    scene = with_shell(Scene(objects=tuple(kept), up="z"), shell)
    return scene, {o.id: c for o, c in zip(rest, chosen, strict=True)}


def attribute(room, scene, choices, renderer, size, top):
    """The worst camera's wrong % and the table rows (strings) of the objects owning most wrong pixels."""
    worst = None
    for cam in room.scene.cameras.values():
        cam = cam.with_size(size, size)
        truth, got = renderer.render(room.scene, cam, preview=False), renderer.render(scene, cam, preview=False)
        shares, _ = compare(truth.depth, got.depth)
        if worst is None or shares["wrong"] > worst[0]:
            worst = (shares["wrong"], truth, got)
    share, truth, got = worst
    hit, both = truth.depth > 0, (truth.depth > 0) & (got.depth > 0)
    wrong = both & (np.abs(got.depth - truth.depth) > WRONG * truth.depth)
    rows = []
    owners = truth.instances[wrong]
    for index in np.argsort(-np.bincount(owners, minlength=len(truth.instance_ids) + 1))[:top]:
        mine = wrong & (truth.instances == index)
        if index == 0 or not mine.any():
            continue
        gt = truth.instance_ids[index - 1]
        shown = np.bincount(got.instances[mine]).argmax()
        ident = got.instance_ids[shown - 1]["id"] if shown else "-"
        choice = choices.get(ident)
        kind = f"{choice.kind} ({len(choice.primitives)})" if choice else "shell" if shown else "-"
        scores = " ".join(f"{k}={v:.3f}" for k, v in choice.scores.items()) if choice else ""
        rows.append(f"  {gt['id']:<16} {100.0 * mine.sum() / hit.sum():6.2f}  {ident:<16} {kind:<16} {scores}")
    return share, rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default=",".join(map(str, rooms.TUNING_SEEDS)), help="comma list of room seeds")
    parser.add_argument("--paths", default="labelled", help="comma list of labelled,segment")
    parser.add_argument("--top", type=int, default=6, help="objects listed per room")
    parser.add_argument("--size", type=int, default=192, help="rendered image side (pixels)")
    parser.add_argument("--gl", default="raycast", help="renderer backend: raycast (no GL), osmesa or egl")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    options = parser.parse_args(argv)
    import torch

    torch.set_num_threads(options.threads)
    from sq2img.render import Renderer

    print(f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}; {options.threads} thread(s)")
    means = {}
    with Renderer(options.gl) as renderer, tempfile.TemporaryDirectory() as work:
        for seed in [int(s) for s in options.seeds.split(",")]:
            room = rooms.room(seed)
            for path in options.paths.split(","):
                scene, choices = decomposed(room, path, Path(work))
                share, rows = attribute(room, scene, choices, renderer, options.size, options.top)
                means.setdefault(path, []).append(share)
                print(f"{room.name} / {path}: wrong {share:.2f} % (worst camera); object, wrong %, shown by, fit kept")
                print("\n".join(rows), flush=True)
    for path, shares in means.items():
        print(f"mean wrong % {path}: {np.mean(shares):.2f} over {len(shares)} rooms")


if __name__ == "__main__":
    main()
