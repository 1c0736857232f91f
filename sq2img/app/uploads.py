"""An uploaded point cloud or mesh decomposed into a scene, as ``sq2img decompose`` would split it.

The page's choice (:data:`UPLOAD_OBJECTS`) is the command's: its labels or mesh nodes (``--labels``),
or segmented as a room scan (``--segment``); ``auto`` picks by what the file holds.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import Sq2imgError

if TYPE_CHECKING:
    from ..decompose.inputs.read import ObjectCloud
    from ..decompose.scenes.scan import ScanSegmentation
    from ..scene import Scene


UPLOAD_OBJECTS = ("auto", "labels", "segment")
"""How :func:`decompose_file` splits a cloud or mesh into objects: ``"labels"`` as ``sq2img decompose``
(its instance labels or mesh nodes, else one object), ``"segment"`` as ``sq2img decompose --segment``
(room shell and clusters, labels ignored), ``"auto"`` its labels or nodes where it has them, else
segmented when a floor plane is found (a room scan), else one object."""


def decompose_file(path: str | os.PathLike[str], up: str = "z", objects: str = "auto") -> tuple[Scene, str]:
    """A scene decomposed from a point cloud or mesh file, with progress, and how it split (a note).

    Parameters
    ----------
    path : str or PathLike
    up : {"z", "y"}
    objects : str
        One of :data:`UPLOAD_OBJECTS`.

    Returns
    -------
    scene : Scene
    note : str
        E.g. ``"segmented: floor, 3 walls, 9 objects (no labels, a floor plane: a room scan)"``.
    """
    from ..decompose import read_objects
    from ..decompose.command import segment_cloud, unlabelled_cloud

    if up not in ("z", "y"):
        raise Sq2imgError(f"up axis must be z or y, got {str(up)[:10]!r}")
    if objects not in UPLOAD_OBJECTS:
        raise Sq2imgError(f"objects must be one of {', '.join(UPLOAD_OBJECTS)}, got {str(objects)[:20]!r}")
    if objects == "segment":
        notes: list[str] = []
        found = segment_cloud(unlabelled_cloud(str(path), notes.append, up=up), str(path), up)
        why = "" if found.has_floor else " (no floor: decomposed what was found)"
        return _segmented_scene(path, found, up, why, notes)
    read, is_scene = read_objects(path, up=up)
    room = _room_scan(read[0], path, up) if objects == "auto" and not is_scene else None
    if room is not None:
        why = " (no labels, a floor plane: a room scan; choose labels to fit it as one object)"
        return _segmented_scene(path, room, up, why)
    scene = _labelled_scene(path, read, up)
    if is_scene:
        return scene, f"{len(read)} objects from its labels or mesh nodes"
    why = "no floor plane found: not a room scan, choose segment to split it anyway" if objects == "auto" else ""
    return scene, "one object: no labels" + (f", {why}" if why else "")


def _labelled_scene(path: str | os.PathLike[str], read: list[ObjectCloud], up: str) -> Scene:
    """The scene of a file's ``read`` objects, as ``sq2img decompose`` fits them (a room of labelled
    objects or mesh nodes: its shell and few primitives, :func:`sq2img.decompose.decompose_room`)."""
    from ..decompose import DecomposeSettings, decompose_room, usable_objects
    from ..decompose.settings import preset_for

    read = usable_objects(read, Path(path).name, say=lambda line: None)
    settings = DecomposeSettings.preset(preset_for(len(read)))
    scene = decompose_room(read, up=up, settings=settings, progress=True)
    if not scene.objects:
        raise Sq2imgError(f"{Path(path).name}: no primitives could be fitted: check the file holds surface points")
    return scene


def _room_scan(cloud: ObjectCloud, path: str | os.PathLike[str], up: str) -> ScanSegmentation | None:
    """What segmenting ``cloud`` finds when it is a room scan (a floor plane, an object besides it), else None."""
    from ..decompose.command import segment_cloud

    try:
        found = segment_cloud(cloud, str(path), up)
    except Sq2imgError:  # nothing segmentable: no room
        return None
    return found if found.has_floor and found.objects else None


def _segmented_scene(
    path: str | os.PathLike[str], found: ScanSegmentation, up: str, why: str, notes: Sequence[str] = ()
) -> tuple[Scene, str]:
    """``(scene, note)``: what ``found`` holds decomposed as ``sq2img decompose --segment`` does, and
    the note saying what it found, ``why`` and the ``notes`` (on the input, skipped clusters)."""
    from ..decompose.command import decompose_segmented

    said = list(notes)
    scene = decompose_segmented(found, str(path), up, say=said.append, progress=True)
    return scene, "; ".join([f"segmented: {found.summary()}{why}", *said])
