"""The app's scene state and its edits: every edit is one edit-language line appended to a script.

An :class:`AppState` is immutable: each callback returns a new one, so a refused edit (a
:class:`~sq2img.errors.Sq2imgError`) leaves the page's state as it was. The scene shown is always
the loaded scene with the script replayed by :func:`sq2img.edit.apply_script`, so the downloaded
``.sqe`` applied to the downloaded start scene gives the shown scene exactly.

>>> state = AppState.loaded(load_scene("examples/corner.sq.json"), "corner.sq.json")
>>> state = move(state, "plant", 0.5, 0.2, 0.0)
>>> state.lines
('move plant to 0.5 0.2 0',)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, cast

from ..edit import apply_script
from ..errors import Sq2imgError

if TYPE_CHECKING:
    from ..scene import Scene

SCRIPT_HEADER = "# sq2img app: edits of {name}\n"
AXES = ("up", "x", "y", "z")


@dataclass(frozen=True)
class AppState:
    """One page's scene, its edit script and the object picked.

    Attributes
    ----------
    base : Scene or None
        The scene as loaded (None before anything is loaded).
    name : str
        Its file name (``living_room.sq.json``), the script's header and the downloads' names.
    lines : tuple of str
        The edit script, one edit-language command per line, in the order applied.
    scene : Scene or None
        ``base`` with ``lines`` applied.
    selected : str or None
        The picked object's id.
    note : str
        How the loaded scene was made, for the status line (an upload's objects: its labels, or
        segmented), or empty.
    """

    base: Scene | None = None
    name: str = ""
    lines: tuple[str, ...] = ()
    scene: Scene | None = None
    selected: str | None = None
    note: str = ""

    @classmethod
    def loaded(cls, scene: Scene, name: str, note: str = "") -> AppState:
        """The state of a freshly loaded scene: no edits, its first object picked."""
        return cls(scene, name, (), scene, scene.ids[0] if scene.objects else None, note)

    def require_scene(self) -> Scene:
        if self.scene is None:
            raise Sq2imgError("no scene loaded: load an example or upload a .sq.json file first")
        return self.scene

    @property
    def script(self) -> str:
        """The edit script as ``.sqe`` text (a comment naming the start scene, then the lines)."""
        return SCRIPT_HEADER.format(name=self.name or "a scene") + "".join(line + "\n" for line in self.lines)


def with_lines(state: AppState, lines: Sequence[str], selected: str | None = None) -> AppState:
    """``state`` with the script ``lines``: the scene is the loaded one with every line replayed."""
    state.require_scene()
    # base and scene are set together (``loaded``), so base is a Scene once require_scene passed
    scene = apply_script(cast("Scene", state.base), "\n".join(lines), source="edit")
    picked = selected if selected is not None else state.selected
    if picked not in scene.ids:
        picked = scene.ids[0] if scene.objects else None
    return replace(state, lines=tuple(lines), scene=scene, selected=picked)


def apply_line(state: AppState, line: str, selected: str | None = None) -> AppState:
    """``state`` with one more edit line; an invalid line raises and changes nothing.

    Errors are located in the new line (``edit:N:C: ...``), where N counts the script's lines.
    """
    return with_lines(state, (*state.lines, line), selected)


# -- writing edit-language lines ------------------------------------------------------------------
def number(value: object, what: str = "value") -> str:
    """A number as the edit language writes it (7 significant digits); refuses NaN and infinities."""
    try:
        value = float(value)  # type: ignore[arg-type]  # any input; a non-number is refused below
    except (TypeError, ValueError):
        raise Sq2imgError(f"{what} must be a number, got {value!r}") from None
    if not math.isfinite(value):
        raise Sq2imgError(f"{what} must be a finite number, got {value}")
    text = f"{value:.7g}"
    return "0" if text == "-0" else text


def selector(state: AppState, object_id: str | None) -> str:
    """``object_id`` as an edit-language selection matching exactly that object."""
    scene = state.require_scene()
    if not object_id:
        raise Sq2imgError("no object picked: choose one in the object list (or click it in the preview)")
    if object_id not in scene.ids:
        raise Sq2imgError(f"unknown object {str(object_id)[:80]!r}; the scene's objects: {', '.join(scene.ids[:20])}")
    if not new_id_ok(object_id) or scene.select(object_id) != [object_id]:
        raise Sq2imgError(f"object id {object_id!r} cannot be named in an edit script; rename it in the scene file")
    return object_id


def new_id_ok(text: str | None) -> bool:
    import re

    return bool(re.fullmatch(r"[A-Za-z0-9_][A-Za-z0-9_.\-]*", text or ""))


def _new_id(state, new_id):
    new_id = (new_id or "").strip()
    if not new_id_ok(new_id):
        raise Sq2imgError(f"new object id {new_id[:80]!r}: use letters, digits, '_', '.' or '-', e.g. plant_2")
    if new_id in state.require_scene().ids:
        raise Sq2imgError(f"an object with id {new_id!r} already exists; choose another id")
    return new_id


def _quoted(text):
    return '"' + str(text).replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n").replace("\t", "\\t") + '"'


def _point(values, what):
    return " ".join(number(v, what) for v in values)


# -- the edits ------------------------------------------------------------------------------------
def move(state: AppState, object_id: str | None, x: float, y: float, z: float) -> AppState:
    """Put the object's bounds centre at ``(x, y, z)`` (``move ID to X Y Z``)."""
    return apply_line(state, f"move {selector(state, object_id)} to {_point((x, y, z), 'position')}")


def drop(state: AppState, object_id: str | None) -> AppState:
    """Lower the object until it rests on what is below it, or the floor (``drop ID``)."""
    return apply_line(state, f"drop {selector(state, object_id)}")


def place_on(state: AppState, object_id: str | None, target_id: str | None) -> AppState:
    """Rest the object on the top of another (``place ID on TARGET``): where it stands over it, else centred."""
    target_id = (target_id or "").strip()
    if not target_id:
        raise Sq2imgError("no object to place it on: type its id in 'place on'")
    return apply_line(state, f"place {selector(state, object_id)} on {selector(state, target_id)}")


def rotate(state: AppState, object_id: str | None, degrees: float, axis: str = "up") -> AppState:
    """Turn the object about its bounds centre (``rotate ID by DEG about AXIS``)."""
    if axis not in AXES:
        raise Sq2imgError(f"unknown axis {str(axis)[:20]!r}; use one of {', '.join(AXES)}")
    return apply_line(state, f"rotate {selector(state, object_id)} by {number(degrees, 'angle')} about {axis}")


def scale(state: AppState, object_id: str | None, factor: float) -> AppState:
    """Scale the object about its centre (``scale ID by F``)."""
    if not float(factor) > 0:
        raise Sq2imgError(f"scale factor must be positive, got {factor}")
    return apply_line(state, f"scale {selector(state, object_id)} by {number(factor, 'scale factor')}")


def delete(state: AppState, object_id: str | None) -> AppState:
    """Remove the object (``delete ID``)."""
    return apply_line(state, f"delete {selector(state, object_id)}")


def copy(
    state: AppState,
    object_id: str | None,
    new_id: str | None,
    dx: float = 0.0,
    dy: float = 0.0,
    dz: float = 0.0,
) -> AppState:
    """Duplicate the object under ``new_id``, offset (``add NEW copy ID offset X Y Z``); the copy is picked."""
    source, new_id = selector(state, object_id), _new_id(state, new_id)
    line = f"add {new_id} copy {source} offset {_point((dx, dy, dz), 'offset')}"
    return apply_line(state, line, selected=new_id)


def add_primitive(
    state: AppState,
    new_id: str | None,
    label: str | None,
    size: Sequence[float],
    exponents: Sequence[float],
    at: Sequence[float],
) -> AppState:
    """A new one-superquadric object: semi-axes ``size`` (3), ``exponents`` (2), centre ``at`` (3); picked."""
    new_id = _new_id(state, new_id)
    label = (label or "").strip()
    named = f" label {_quoted(label)}" if label else ""
    line = (
        f"add {new_id}{named} superquadric scale {_point(size, 'semi-axis')}"
        f" exponents {_point(exponents, 'exponent')} at {_point(at, 'position')}"
    )
    return apply_line(state, line, selected=new_id)


def describe(state: AppState, object_id: str | None, prompt: str | None) -> AppState:
    """The object's own prompt, drawn inside its mask (``describe ID "TEXT"``)."""
    return apply_line(state, f"describe {selector(state, object_id)} {_quoted(prompt or '')}")


def undo(state: AppState) -> AppState:
    """The state before the last edit."""
    if not state.lines:
        raise Sq2imgError("nothing to undo")
    return with_lines(state, state.lines[:-1])


def pick(state: AppState, object_id: str | None) -> AppState:
    """Pick an object by id."""
    return replace(state, selected=selector(state, object_id))


def object_centre(state: AppState, object_id: str | None = None) -> list[float] | None:
    """The bounds centre (3,) of an object (default the picked one), as ``move`` places it; None if none."""
    scene, object_id = state.scene, object_id or state.selected
    if scene is None or object_id not in scene.ids:
        return None
    bounds = scene.bounds([object_id])
    return [float(v) for v in (bounds[0] + bounds[1]) / 2]
