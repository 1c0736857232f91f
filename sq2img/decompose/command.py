"""The ``sq2img decompose`` command (options are declared in :mod:`sq2img.cli.scenes`)."""

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sq2img.decompose.inputs.read import SCENE_SUFFIXES, ObjectCloud, read_objects, usable_objects
from sq2img.decompose.scenes.scan import (
    ScanSegmentation,
    decompose_clusters,
    decompose_room,
    segment_scan,
    wall_samples,
    with_shell,
)
from sq2img.decompose.settings import DecomposeSettings, preset_for
from sq2img.devices import set_threads
from sq2img.errors import Sq2imgError
from sq2img.io import check_not_an_input, check_writable
from sq2img.scene import Scene, save_scene

MESH_SCENE_SUFFIXES = SCENE_SUFFIXES | {".obj"}
"""Inputs whose nodes are objects (:func:`read_objects`); in other files, instance labels are."""


def _segmentation_line(found: ScanSegmentation, shell: bool = True) -> str:
    """The line saying what ``--segment`` found (``segmented: floor, 3 walls, 9 objects``) and what of it is kept."""
    line = f"segmented: {found.summary()}" + ("" if shell or not found.planes else " (room shell not kept)")
    if found.has_floor:
        return line
    single = "; a single object needs no --segment" if len(found.objects) == 1 else ""
    return f"{line}: decomposing what was found, with no floor{single}; a room scan needs its floor (check --up)"


def unlabelled_cloud(path: str, say: Callable[[str], object], as_object: bool = False, **read: Any) -> ObjectCloud:
    """The whole cloud of the input ``path`` for :func:`segment_scan`; its instance labels or mesh
    nodes, where it has them, are said to be ignored. ``read``: as for :func:`read_objects`."""
    if not as_object:
        try:
            objects, is_scene = read_objects(path, **read)
        except Sq2imgError:  # e.g. more instance ids than sq2img splits: ignored anyway; a bad file fails below
            is_scene = False
        else:
            if not is_scene:
                return objects[0]
            kind = "mesh nodes" if Path(path).suffix.lower() in MESH_SCENE_SUFFIXES else "labelled instances"
            say(f"{path}: its {len(objects)} {kind} are ignored: segmenting all its points as one unlabelled scan")
    return read_objects(path, as_object=True, **read)[0][0]


def segment_cloud(cloud: ObjectCloud, source: str, up: str = "z", shell: bool = True) -> ScanSegmentation:
    """:func:`segment_scan` of the cloud of ``source`` (a file name), its errors saying the file's name."""
    try:
        return segment_scan(cloud.points, cloud.normals, up=up, shell=shell)
    except Sq2imgError as exc:
        raise Sq2imgError(f"{source}: {exc}") from None


def decompose_segmented(
    found: ScanSegmentation,
    source: str,
    up: str = "z",
    settings: DecomposeSettings | None = None,
    say: Callable[[str], object] = print,
    **runtime: Any,
) -> Scene:
    """The scene of what :func:`segment_scan` found in ``source``: its usable clusters decomposed
    (:func:`decompose_clusters` with ``settings``), its room shell first, cameras framing the room.

    Raises
    ------
    Sq2imgError
        When it found no object besides the room's planes.
    """
    if not found.objects:
        raise Sq2imgError(
            f"{source}: segmenting found {found.summary()}: no object to decompose besides the room's planes: "
            "decompose the cloud as one object instead, or give a scan with furniture"
        )
    objects = usable_objects(found.objects, source, say)
    scene = decompose_clusters(objects, up=up, settings=settings, occluding=wall_samples(found.shell), **runtime)
    return with_shell(scene, found.shell)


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
    read = dict(as_object=args.as_object, label_names=args.label_names, up=args.up)
    runtime = dict(device=args.device, weights=args.weights, progress=not getattr(args, "quiet", False))
    if args.segment:
        cloud = unlabelled_cloud(args.input, say, **read)
        found = segment_cloud(cloud, args.input, args.up, shell=not args.no_shell)
        say(_segmentation_line(found, not args.no_shell))
        # A scan's clusters are a scene even when one is found (see decompose_scan): never the 1-object preset.
        scene = decompose_segmented(found, args.input, args.up, settings_from_args(args, 2), say, **runtime)
    else:
        objects, is_scene = read_objects(args.input, labels_path=args.labels, **read)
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
