"""Choosing the views to render: named scene cameras, all of them, an auto view or an orbit.

Shared by every command that renders (``depth``, ``generate``, ``edit``), so ``--camera``,
``--all-cameras``, ``--view``, ``--orbit`` and ``--size`` mean the same everywhere.
"""

from __future__ import annotations

import difflib
import re
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from ..camera import Camera, auto_camera, inside_orbit_cameras, orbit_cameras, room_interior
from ..errors import Sq2imgError
from ..io import StrPath, check_file_name
from ..limits import MAX_IMAGE_SIDE, MAX_VIEWS, check_size
from ..text import terminal_safe

if TYPE_CHECKING:
    from ..scene import Scene

VIEWS = ("auto",)
MAX_SIZE = MAX_IMAGE_SIDE
DEFAULT_SIZE = (512, 512)


def parse_size(text: str) -> tuple[int, int]:
    """``"WxH"`` -> ``(width, height)`` in pixels (each 1 .. 8192)."""
    match = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", str(text))
    if not match:
        raise Sq2imgError(f"bad image size {text!r}; write it as WIDTHxHEIGHT, e.g. 512x512")
    if len(match[1]) > 6 or len(match[2]) > 6:
        raise Sq2imgError(f"image size {text[:20]!r} is out of range; each side must be 1 to {MAX_SIZE} pixels")
    width, height = int(match[1]), int(match[2])
    if not (1 <= width <= MAX_SIZE and 1 <= height <= MAX_SIZE):
        raise Sq2imgError(f"image size {width}x{height} is out of range; each side must be 1 to {MAX_SIZE} pixels")
    return check_size(width, height)


def _unknown_camera(name, scene, source):
    where = f"{source}: " if source else ""
    names = list(scene.cameras)
    close = difflib.get_close_matches(name, names, n=1, cutoff=0.5)
    hint = f"did you mean {close[0]!r}? " if close else ""
    listed = ", ".join(names) if names else "none"
    return Sq2imgError(
        f"{where}unknown camera {name!r}; {hint}the scene's cameras are: {listed} (or use --view auto / --orbit N)"
    )


def _framing_box(scene, source):
    if not scene.objects:
        where = f"{source}: " if source else ""
        raise Sq2imgError(f"{where}the scene has no objects to frame; add objects or name a camera")
    return scene.bounds()


WALL_LABEL = "wall"  # objects so labelled bound a room (the decomposer's shell names its walls so too)
ORBITS = ("auto", "inside", "outside")


def _orbit(scene, source, count, width, height, orbit_from="auto"):
    """``--orbit N`` views: from inside a room (a scene with walls) unless ``orbit_from`` is "outside".

    Outside a room the orbit would see mostly the backs of its walls; inside, each view looks at
    the furniture (the objects that are not walls, floor or ceiling) from the room's inner ellipse.
    """
    if orbit_from not in ORBITS:
        raise Sq2imgError(f"`orbit_from` must be one of {', '.join(ORBITS)}, got {orbit_from!r}")
    walls = [o.id for o in scene.objects if o.label == WALL_LABEL]
    if orbit_from == "outside" or (orbit_from == "auto" and not walls):
        return orbit_cameras(_framing_box(scene, source), scene.up, count, width, height)
    if not walls:
        raise Sq2imgError(f"{source or 'the scene'}: orbit from inside needs walls (objects labelled 'wall')")
    interior = room_interior(scene.bounds(), [scene.bounds([wall]) for wall in walls], scene.up)
    furniture = [o.id for o in scene.objects if o.label not in (WALL_LABEL, "floor", "ceiling")]
    # the furniture's middle: the median of its centres (a baseboard along two walls does not pull it)
    centres = np.array([scene.bounds([o]).mean(axis=0) for o in furniture]) if furniture else interior
    middle = np.median(centres, axis=0)
    return inside_orbit_cameras(interior, np.stack([middle, middle]), scene.up, count, width, height)


def select_cameras(
    scene: Scene,
    names: Sequence[str] = (),
    all_cameras: bool = False,
    view: str | None = None,
    orbit: int = 0,
    size: tuple[int, int] | str | None = None,
    source: str | None = None,
    orbit_from: str = "auto",
) -> list[tuple[str, Camera]]:
    """The ``(name, Camera)`` views a command renders.

    Parameters
    ----------
    scene : Scene
    names : sequence of str
        Scene cameras by name (``--camera``, repeatable), in the order given.
    all_cameras : bool
        Every scene camera, in file order (``--all-cameras``).
    view : {"auto"} or None
        Add a generated 3/4 elevated view framing the whole scene, named ``auto``.
    orbit : int
        Add this many views evenly spaced around the scene, named ``orbit_00`` ...
    orbit_from : {"auto", "inside", "outside"}
        Where orbit views stand: "auto" (default) inside the room when the scene has walls (objects
        labelled ``wall``), else outside, around the whole scene.
    size : (width, height), "WxH" or None
        Override every camera's image size; generated views are 512x512 otherwise.
    source : str, optional
        The scene's file, named in error messages.

    Returns
    -------
    list of (str, Camera)
        Without duplicates. With no option at all: the scene's first camera, or the auto view
        when the scene has none.

    Raises
    ------
    Sq2imgError
        For an unknown camera name (with a suggestion), an unknown view, a negative orbit count or
        a bad size.
    """
    if isinstance(size, str):
        size = parse_size(size)
    elif size is not None:
        if not isinstance(size, (list, tuple)) or len(size) != 2:
            raise Sq2imgError(f'size must be "WxH" or [width, height], got {terminal_safe(repr(size)[:40])}')
        size = check_size(*size)
    if view is not None and view not in VIEWS:
        raise Sq2imgError(f"unknown view {view!r}; use one of {', '.join(VIEWS)}")
    orbit = int(orbit or 0)
    if not 0 <= orbit <= MAX_VIEWS:
        raise Sq2imgError(f"--orbit needs a count from 0 to {MAX_VIEWS}, got {orbit}")
    chosen = []
    for name in names or ():
        if name not in scene.cameras:
            raise _unknown_camera(name, scene, source)
        chosen.append((name, scene.cameras[name]))
    if all_cameras:
        chosen.extend(scene.cameras.items())
    if not chosen and view is None and not orbit:
        if scene.cameras:
            chosen.append(next(iter(scene.cameras.items())))
        else:
            view = "auto"
    width, height = size or DEFAULT_SIZE
    if view == "auto":
        chosen.append(("auto", auto_camera(_framing_box(scene, source), scene.up, width, height)))
    if orbit:
        cameras = _orbit(scene, source, orbit, width, height, orbit_from)
        chosen.extend((f"orbit_{i:02d}", camera) for i, camera in enumerate(cameras))
    unique = list(dict(chosen).items())  # first occurrence wins; names are unique per scene
    if size is not None:
        unique = [(name, camera.with_size(width, height)) for name, camera in unique]
    return unique


def file_stem(scene_path: StrPath, camera_name: str) -> str:
    """``<scene>_<camera>`` with the ``.sq.json`` suffix dropped and unsafe characters replaced."""
    from pathlib import Path

    name = Path(scene_path).name
    for suffix in (".sq.json", ".json"):
        if name.endswith(suffix):
            name = name[: -len(suffix)]
            break
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", f"{name}_{camera_name}")


def view_stems(scene_path: StrPath, camera_names: Iterable[str]) -> dict[str, str]:
    """``{camera name: file stem}`` for the views of one run, refusing two cameras that share a stem.

    ``"x y"`` and ``"x_y"`` both become ``<scene>_x_y``; writing both would silently overwrite one
    view's files with the other's.

    Raises
    ------
    Sq2imgError
        Naming both cameras, or a stem too long for a file name.
    """
    stems: dict[str, str] = {}
    owners: dict[str, str] = {}
    for name in camera_names:
        stem = file_stem(scene_path, name)
        check_file_name(f"{stem}_instances.json", "file name")
        if stem in owners and owners[stem] != name:
            raise Sq2imgError(
                f"{scene_path}: cameras {terminal_safe(repr(owners[stem]))} and {terminal_safe(repr(name))} would both"
                f" be written as {stem}_*; rename one of them"
            )
        owners[stem] = name
        stems[name] = stem
    return stems
