"""The ``sq2img decompose`` command (options are declared in :mod:`sq2img.cli.scenes`)."""

import argparse
from collections.abc import Callable

from sq2img.decompose.inputs.read import read_objects, usable_objects
from sq2img.decompose.scenes.scan import (
    ScanSegmentation,
    decompose_clusters,
    decompose_room,
    segment_scan,
    with_shell,
)
from sq2img.decompose.settings import DecomposeSettings, preset_for
from sq2img.devices import set_threads
from sq2img.errors import Sq2imgError
from sq2img.io import check_not_an_input, check_writable
from sq2img.scene import Scene, save_scene


def _say_segmentation(found: ScanSegmentation, say: Callable[[str], object]) -> None:
    """One line on what ``--segment`` found: objects, and the shell planes or their absence."""
    names = [p.label for p in found.planes]
    if names:
        planes = f"; room shell: {', '.join(names)}"
    else:
        planes = "; no floor, ceiling or wall plane (3% of the points, 1 m wide, bounding the room): no room shell"
    say(f"--segment: found {len(found.objects)} objects{planes}")


def settings_from_args(args: argparse.Namespace, objects: int, preset: str | None = None) -> DecomposeSettings:
    """The :class:`DecomposeSettings` the flags ask for, for a run on ``objects`` objects (the one place
    flags map to settings); ``preset`` overrides the choice by the number of objects."""
    changes = {"max_primitives": args.max_primitives}
    if args.network_views is not None:
        changes["network_views"] = args.network_views
    if args.no_refine:  # the network's prediction as it is: no k-means starts, no LM
        changes.update(refine=False, init=("network",))
    preset = preset or preset_for(objects)
    return DecomposeSettings.preset(preset, **changes)


def _checked_physics(scene: Scene, settling: bool, say: Callable[[str], object]) -> tuple[Scene, str]:
    """The scene (settled with ``settling``) and the line saying how many of its objects interpenetrate or float."""
    from sq2img.contact import check_physics, settle

    if settling:
        settled = settle(scene)
        moved = sum(a.primitives != b.primitives for a, b in zip(scene.objects, settled.objects, strict=True))
        say(f"--settle: dropped {moved} floating objects onto what is below them")
        scene = settled
    hint = "" if settling else "; --settle drops floating ones, sq2img validate --physical lists them"
    return scene, f"physics: {check_physics(scene).summary()}{hint}"


def run(args: argparse.Namespace, say: Callable[[str], object] = print) -> int:
    """Execute ``sq2img decompose`` for parsed ``args``; ``say`` prints one progress line.

    Returns
    -------
    int
        Exit status (0).
    """
    from sq2img.decompose.pipeline import decompose_scene  # torch

    if args.segment and args.labels:
        raise Sq2imgError("--segment and --labels both given: use --labels when instances are known, else --segment")
    if args.max_primitives is not None and args.max_primitives < 1:
        raise Sq2imgError(f"--max-primitives {args.max_primitives}: must be at least 1: give a positive count")
    if args.threads is not None and args.threads < 1:
        raise Sq2imgError(f"--threads {args.threads}: must be at least 1: give a positive count")
    check_not_an_input(args.out, {"input": args.input, "--labels": args.labels, "--weights": args.weights})
    check_writable(args.out)  # before the (slow) fit
    set_threads(args.threads)
    objects, is_scene = read_objects(
        args.input,
        labels_path=args.labels,
        as_object=args.as_object or args.segment,
        label_names=args.label_names,
        up=args.up,
    )
    runtime = dict(device=args.device, weights=args.weights, progress=not getattr(args, "quiet", False))
    if args.segment:
        found = segment_scan(objects[0].points, objects[0].normals, up=args.up, shell=not args.no_shell)
        _say_segmentation(found, say)
        objects = usable_objects(found.objects, args.input, say) if found.objects else []
        # A scan's clusters are a scene even when one is found (see decompose_scan).
        settings = settings_from_args(args, max(2, len(objects)))
        scene = with_shell(decompose_clusters(objects, up=args.up, settings=settings, **runtime), found.shell)
    else:
        objects = usable_objects(objects, args.input, say)
        fit = decompose_room if is_scene else decompose_scene  # a room's shell and few primitives
        scene = fit(objects, up=args.up, settings=settings_from_args(args, len(objects)), **runtime)
    if not scene.objects:
        raise Sq2imgError(f"{args.input}: no primitives could be fitted: check the input holds surface points")
    scene, physics = _checked_physics(scene, args.settle, say)
    save_scene(scene, args.out)
    count = sum(len(o.primitives) for o in scene.objects)
    say(f"{args.input}: {len(scene.objects)} objects, {count} primitives")
    say(physics)
    say(f"wrote {args.out}")
    return 0
