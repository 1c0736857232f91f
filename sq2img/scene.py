"""Scenes of superquadric objects, the ``.sq.json`` file format, and geometric edits.

A :class:`Scene` is immutable: every edit (:meth:`Scene.move`, :meth:`Scene.rotate`, ...) returns a
new scene, so edit sequences keep every intermediate state and primitives can key caches.
The file format is documented in ``docs/scene-format.md``.
"""

from __future__ import annotations

import dataclasses
import difflib
import fnmatch
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import ArrayLike

from . import limits, superquadric
from .camera import UP_VECTORS, Camera
from .errors import Sq2imgError
from .io import StrPath, atomic_write_text, read_input
from .rotation import axis_angle_quaternion, matrix_to_quaternion, quaternion_multiply, quaternion_to_matrix
from .validate import FORMAT_NAME, FORMAT_VERSION, check_scene_document

if TYPE_CHECKING:
    import trimesh

METRES_PER_UNIT = {"m": 1.0, "cm": 0.01, "mm": 0.001}
AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


class SceneFormatError(Sq2imgError):
    """A scene document with problems; ``problems`` lists each as ``"<file>: <path>: <message>"``."""

    def __init__(self, problems: Iterable[str]) -> None:
        self.problems = list(problems)
        more = f" (and {len(self.problems) - 1} more problems)" if len(self.problems) > 1 else ""
        super().__init__(self.problems[0] + more)


class SelectionError(Sq2imgError):
    """A selection that matches no object."""


def _floats(values):
    return tuple(float(v) for v in values)


@dataclass(frozen=True)
class Primitive:
    """One placed superquadric (11 numbers: scale 3, exponents 2, rotation 3 DoF, translation 3).

    Attributes
    ----------
    scale : tuple of 3 float
        Semi-axes ``a1, a2, a3`` in scene units, > 0.
    exponents : tuple of 2 float
        ``e1`` (latitude, z) and ``e2`` (longitude, xy).
    rotation : tuple of 4 float
        Unit quaternion ``w, x, y, z`` mapping local to world.
    translation : tuple of 3 float
        Centre in the world.
    """

    scale: tuple
    exponents: tuple
    rotation: tuple = (1.0, 0.0, 0.0, 0.0)
    translation: tuple = (0.0, 0.0, 0.0)

    @classmethod
    def from_arrays(
        cls,
        scale: ArrayLike,
        exponents: ArrayLike,
        rotation: ArrayLike | None = None,
        translation: ArrayLike = (0.0, 0.0, 0.0),
    ) -> Primitive:
        """Build from arrays; ``rotation`` is a (3, 3) matrix, a (4,) quaternion or None."""
        quaternion: ArrayLike
        if rotation is None:
            quaternion = (1.0, 0.0, 0.0, 0.0)
        else:
            rotation = np.asarray(rotation, dtype=np.float64)
            quaternion = (
                matrix_to_quaternion(rotation) if rotation.shape == (3, 3) else rotation / np.linalg.norm(rotation)
            )
        return cls(_floats(scale), _floats(exponents), _floats(quaternion), _floats(translation))

    @property
    def rotation_matrix(self) -> np.ndarray:
        """(3, 3) local-to-world rotation."""
        return quaternion_to_matrix(self.rotation)

    @property
    def transform(self) -> np.ndarray:
        """(4, 4) local-to-world transform."""
        pose = np.eye(4)
        pose[:3, :3] = self.rotation_matrix
        pose[:3, 3] = self.translation
        return pose

    def mesh(self, resolution: int = 32) -> trimesh.Trimesh:
        """Watertight world-space mesh (see :func:`sq2img.superquadric.mesh`)."""
        return superquadric.mesh(self.scale, self.exponents, self.rotation_matrix, self.translation, resolution)

    def bounds(self) -> np.ndarray:
        """(2, 3) axis-aligned world bounds."""
        return superquadric.bounds(self.scale, self.exponents, self.rotation_matrix, self.translation)

    def transformed(
        self,
        rotation_quaternion: ArrayLike,
        pivot: ArrayLike,
        factors: ArrayLike = (1.0, 1.0, 1.0),
        offset: ArrayLike = (0.0, 0.0, 0.0),
    ) -> Primitive:
        """This primitive scaled by world-axis ``factors`` and rotated about ``pivot``, then moved.

        Non-uniform factors scale each local axis by how much the factors stretch it, which is exact
        when the primitive's axes are aligned with the world's (the usual case) and a close
        superquadric approximation otherwise.
        """
        pivot = np.asarray(pivot, dtype=np.float64)
        factors = np.asarray(factors, dtype=np.float64)
        local_stretch = np.linalg.norm(factors[:, None] * self.rotation_matrix, axis=0)
        centre = pivot + factors * (np.asarray(self.translation) - pivot)
        turn = quaternion_to_matrix(rotation_quaternion)
        centre = pivot + turn @ (centre - pivot) + np.asarray(offset, dtype=np.float64)
        quaternion = quaternion_multiply(rotation_quaternion, self.rotation)
        quaternion = quaternion / np.linalg.norm(quaternion)
        return Primitive(
            _floats(np.asarray(self.scale) * local_stretch), self.exponents, _floats(quaternion), _floats(centre)
        )


@dataclass(frozen=True)
class SceneObject:
    """A named object made of one or more primitives.

    Attributes
    ----------
    id : str
        Unique within its scene.
    label : str
        Category, e.g. ``"sofa"``; several objects may share it.
    primitives : tuple of Primitive
    color : tuple of 3 float or None
        RGB in [0, 1] for previews and exports.
    prompt : str or None
        The object's own description (e.g. ``"green velvet sofa"``), which generation applies inside
        the object's mask; None leaves the object to the scene's prompt.
    mount : {"floor", "wall", "ceiling"} or None
        What holds the object up: ``"wall"`` and ``"ceiling"`` exempt it from the floating check,
        ``"floor"`` subjects it to it whatever its label; None decides by the label (see
        :mod:`sq2img.contact`).
    """

    id: str
    label: str
    primitives: tuple
    color: tuple | None = None
    prompt: str | None = None
    mount: str | None = None

    def bounds(self) -> np.ndarray:
        """(2, 3) axis-aligned world bounds of all primitives."""
        boxes = np.stack([p.bounds() for p in self.primitives])
        return np.stack([boxes[:, 0].min(axis=0), boxes[:, 1].max(axis=0)])

    def mesh(self, resolution: int = 32) -> trimesh.Trimesh:
        """One trimesh with every primitive's mesh (primitives may overlap; not a boolean union)."""
        import trimesh

        return cast("trimesh.Trimesh", trimesh.util.concatenate([p.mesh(resolution) for p in self.primitives]))


@dataclass(frozen=True)
class Scene:
    """An immutable scene: objects, named cameras and generation defaults.

    Attributes
    ----------
    objects : tuple of SceneObject
    cameras : dict of str to Camera
    units : {"m", "cm", "mm"}
    up : {"z", "y"}
    prompt, negative_prompt : str or None
    seed : int or None
    """

    objects: tuple = ()
    cameras: dict = field(default_factory=dict)
    units: str = "m"
    up: str = "z"
    prompt: str | None = None
    negative_prompt: str | None = None
    seed: int | None = None

    # -- queries -----------------------------------------------------------------------------
    @property
    def ids(self) -> list[str]:
        """Object ids in file order."""
        return [obj.id for obj in self.objects]

    @property
    def up_vector(self) -> np.ndarray:
        """(3,) unit up vector."""
        return np.array(UP_VECTORS[self.up])

    @property
    def metres_per_unit(self) -> float:
        """Length of one scene unit in metres."""
        return METRES_PER_UNIT[self.units]

    def object(self, object_id: str) -> SceneObject:
        """The object with ``object_id``; :class:`SelectionError` with suggestions if absent."""
        for obj in self.objects:
            if obj.id == object_id:
                return obj
        raise SelectionError(f"unknown object {object_id!r}{self._suggest(object_id)}")

    def bounds(self, ids: Iterable[str] | None = None) -> np.ndarray:
        """(2, 3) bounds of the objects ``ids`` (all by default)."""
        chosen = [self.object(i) for i in ids] if ids is not None else list(self.objects)
        if not chosen:
            return np.zeros((2, 3))
        boxes = np.stack([obj.bounds() for obj in chosen])
        return np.stack([boxes[:, 0].min(axis=0), boxes[:, 1].max(axis=0)])

    def _suggest(self, name):
        close = difflib.get_close_matches(name, self.ids, n=1, cutoff=0.6)
        return f" (did you mean {close[0]!r}?)" if close else f" (objects: {', '.join(self.ids[:8]) or 'none'})"

    def select(self, selection: str) -> list[str]:
        """Object ids matched by a selection, in scene order.

        Parameters
        ----------
        selection : str
            An id, a glob over ids (``chair*``), ``label:NAME`` (every object with that label), or a
            comma-separated list of these.

        Raises
        ------
        SelectionError
            When any part of the selection matches nothing.
        """
        chosen = set()
        for part in (p.strip() for p in selection.split(",")):
            if not part:
                raise SelectionError(f"empty name in selection {selection!r}")
            chosen |= self._select_one(part)
        return [i for i in self.ids if i in chosen]

    def _select_one(self, part):
        if part.startswith("label:"):
            label = part[len("label:") :].strip()
            found = {obj.id for obj in self.objects if obj.label == label}
            if not found:
                labels = sorted({obj.label for obj in self.objects})
                close = difflib.get_close_matches(label, labels, n=1, cutoff=0.6)
                hint = f" (did you mean 'label:{close[0]}'?)" if close else f" (labels: {', '.join(labels) or 'none'})"
                raise SelectionError(f"no object has label {label!r}{hint}")
            return found
        if any(c in part for c in "*?["):
            found = {i for i in self.ids if fnmatch.fnmatchcase(i, part)}
            if not found:
                raise SelectionError(f"no object id matches {part!r} (objects: {', '.join(self.ids[:8]) or 'none'})")
            return found
        return {self.object(part).id}

    # -- edits (each returns a new Scene) ------------------------------------------------------
    def replace(self, **changes: Any) -> Scene:
        """A copy with fields replaced (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)

    def _map_objects(self, ids, change):
        ids = set(ids)
        return self.replace(objects=tuple(change(obj) if obj.id in ids else obj for obj in self.objects))

    def _transform(self, selection, rotation=(1.0, 0.0, 0.0, 0.0), factors=(1.0, 1.0, 1.0), offset=(0.0, 0.0, 0.0)):
        ids = self.select(selection)
        pivot = self.bounds(ids).mean(axis=0)

        def change(obj):
            prims = tuple(p.transformed(rotation, pivot, factors, offset) for p in obj.primitives)
            return dataclasses.replace(obj, primitives=prims)

        return self._map_objects(ids, change)

    def move(self, selection: str, by: ArrayLike | None = None, to: ArrayLike | None = None) -> Scene:
        """Translate the selection ``by`` a vector, or so that its bounds centre lands ``to`` a point."""
        if (by is None) == (to is None):
            raise Sq2imgError("move needs exactly one of 'by' (a vector) or 'to' (a point)")
        if to is not None:
            by = np.asarray(to, dtype=np.float64) - self.bounds(self.select(selection)).mean(axis=0)
        return self._transform(selection, offset=_floats(by))

    def rotate(self, selection: str, degrees: float, axis: str | ArrayLike = "up") -> Scene:
        """Rotate the selection by ``degrees`` about ``axis`` (up|x|y|z or a vector) through its centre."""
        if isinstance(axis, str):
            if axis != "up" and axis not in AXES:
                raise Sq2imgError(f"unknown rotation axis {axis!r}; use up, x, y or z")
            axis = self.up_vector if axis == "up" else AXES[axis]
        return self._transform(selection, rotation=_floats(axis_angle_quaternion(axis, degrees)))

    def scale(self, selection: str, factor: float | Sequence[float] | np.ndarray) -> Scene:
        """Scale the selection about its centre by one factor or three per-axis factors (> 0)."""
        factors = np.broadcast_to(np.asarray(factor, dtype=np.float64), (3,))
        if not np.all(np.isfinite(factors)) or np.any(factors <= 0):
            raise Sq2imgError(f"scale factors must be finite and > 0, got {factor}")
        return self._transform(selection, factors=_floats(factors))

    def add(self, obj: SceneObject) -> Scene:
        """Append ``obj``; its id must be new."""
        if obj.id in self.ids:
            raise Sq2imgError(f"an object with id {obj.id!r} already exists; choose another id")
        return self.replace(objects=self.objects + (obj,))

    def copy(self, source_id: str, new_id: str, offset: ArrayLike = (0.0, 0.0, 0.0)) -> Scene:
        """Add a duplicate of ``source_id`` named ``new_id``, translated by ``offset``."""
        return self.add(dataclasses.replace(_translated(self.object(source_id), offset), id=new_id))

    def translate(self, ids: Iterable[str], by: ArrayLike) -> Scene:
        """Translate the objects ``ids`` (exact ids, not a selection pattern) by the vector ``by``."""
        for object_id in ids:
            self.object(object_id)  # an unknown id fails here, with a suggestion
        return self._map_objects(ids, lambda obj: _translated(obj, by))

    def describe(self, selection: str, prompt: str | None) -> Scene:
        """Give every object of the selection its own ``prompt`` (None removes it)."""
        if prompt is not None and (not isinstance(prompt, str) or not prompt.strip()):
            raise Sq2imgError(f"an object's prompt must be a non-empty string or None, got {prompt!r}")
        return self._map_objects(self.select(selection), lambda obj: dataclasses.replace(obj, prompt=prompt))

    def delete(self, selection: str) -> Scene:
        """Remove every object of the selection."""
        ids = set(self.select(selection))
        return self.replace(objects=tuple(obj for obj in self.objects if obj.id not in ids))


def _translated(obj, offset):
    """``obj`` with every primitive moved by ``offset``."""
    offset = _floats(offset)
    moved = tuple(p.transformed((1.0, 0.0, 0.0, 0.0), p.translation, offset=offset) for p in obj.primitives)
    return dataclasses.replace(obj, primitives=moved)


# -- file format ---------------------------------------------------------------------------------
def _normalised(quaternion):
    # Leave already-unit quaternions bit-for-bit so load -> save -> load is exact.
    norm = math.sqrt(sum(v * v for v in quaternion))
    return _floats(quaternion) if abs(norm - 1.0) < 1e-12 else _floats(v / norm for v in quaternion)


def _camera_from_dict(data):
    return Camera(
        position=_floats(data["position"]),
        look_at=_floats(data["look_at"]),
        fov_deg=float(data.get("fov_deg", 50.0)),
        width=int(data.get("width", 512)),
        height=int(data.get("height", 512)),
        up=_floats(data["up"]) if "up" in data else None,
    )


def scene_from_dict(data: Any, source: str = "<dict>") -> Scene:
    """Build a :class:`Scene` from a parsed document, validating it first.

    Raises
    ------
    SceneFormatError
        Listing every problem as ``"<source>: <json path>: <message>"``.
    """
    problems = check_scene_document(data)
    if problems:
        raise SceneFormatError([f"{source}: {p}" for p in problems])
    objects = tuple(
        SceneObject(
            id=obj["id"],
            label=obj.get("label", obj["id"]),
            color=_floats(obj["color"]) if "color" in obj else None,
            prompt=obj.get("prompt"),
            mount=obj.get("mount"),
            primitives=tuple(
                Primitive(
                    _floats(p["scale"]),
                    _floats(p["exponents"]),
                    _normalised(p.get("rotation", (1.0, 0.0, 0.0, 0.0))),
                    _floats(p["translation"]),
                )
                for p in obj["primitives"]
            ),
        )
        for obj in data["objects"]
    )
    return Scene(
        objects=objects,
        cameras={name: _camera_from_dict(c) for name, c in data.get("cameras", {}).items()},
        units=data.get("units", "m"),
        up=data.get("up", "z"),
        prompt=data.get("prompt"),
        negative_prompt=data.get("negative_prompt"),
        seed=data.get("seed"),
    )


def camera_to_dict(camera: Camera) -> dict[str, Any]:
    """The JSON form of a :class:`~sq2img.camera.Camera` (as in a scene's ``cameras``)."""
    out = {
        "position": list(camera.position),
        "look_at": list(camera.look_at),
        "fov_deg": camera.fov_deg,
        "width": camera.width,
        "height": camera.height,
    }
    if camera.up is not None:
        out["up"] = list(camera.up)
    return out


def scene_to_dict(scene: Scene) -> dict[str, Any]:
    """The JSON document of a scene (inverse of :func:`scene_from_dict`)."""
    out: dict[str, Any] = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "units": scene.units, "up": scene.up}
    for key in ("prompt", "negative_prompt", "seed"):
        if getattr(scene, key) is not None:
            out[key] = getattr(scene, key)
    out["objects"] = []
    for obj in scene.objects:
        entry = {"id": obj.id, "label": obj.label}
        if obj.color is not None:
            entry["color"] = list(obj.color)
        if obj.prompt is not None:
            entry["prompt"] = obj.prompt
        if obj.mount is not None:
            entry["mount"] = obj.mount
        entry["primitives"] = [
            {
                "scale": list(p.scale),
                "exponents": list(p.exponents),
                "rotation": list(p.rotation),
                "translation": list(p.translation),
            }
            for p in obj.primitives
        ]
        out["objects"].append(entry)
    out["cameras"] = {name: camera_to_dict(c) for name, c in scene.cameras.items()}
    return out


def _reject_constant(name):
    # JSON has no NaN/Infinity, but Python's parser accepts them; keep them so validation names the path.
    return float(name.replace("Infinity", "inf"))


def read_scene_document(path: StrPath) -> Any:
    """Parse a scene file's JSON, turning I/O and syntax errors into one-line :class:`Sq2imgError`."""
    path = Path(path)
    if not path.exists():
        raise Sq2imgError(f"{path}: no such file")
    data = read_input(
        path, "scene file", limits.MAX_TEXT_FILE_BYTES
    )  # a regular file, bounded: not /dev/zero or a FIFO
    try:
        text = data.decode("utf-8-sig")  # a UTF-8 byte-order mark (Windows editors) is accepted
    except UnicodeDecodeError as exc:
        raise Sq2imgError(
            f"{path}: not UTF-8 text (byte {exc.start} cannot be decoded); save the scene file as UTF-8"
        ) from None
    return parse_json(text, path)


def _parse_int(text):
    if len(text) > MAX_DIGITS:  # int() of thousands of digits is slow, and refused past 4300
        raise _HugeNumber(len(text.lstrip("-")))
    return int(text)


class _HugeNumber(ValueError):
    def __init__(self, digits):
        super().__init__(digits)
        self.digits = digits


MAX_DIGITS = 1000


def loads_bounded(text: str | bytes, what: str = "scene") -> Any:
    """``json.loads(text)`` for text anyone can write (scenes, job lines, seg maps), NaN/Infinity kept for
    validation; :class:`json.JSONDecodeError` passes through (callers say where).

    Raises
    ------
    Sq2imgError
        For an integer of more than :data:`MAX_DIGITS` digits (``int()`` of thousands is slow, and
        refused past 4300) or nesting too deep for the parser, naming ``what`` the text should be.
    """
    try:
        return json.loads(text, parse_constant=_reject_constant, parse_int=_parse_int)
    except _HugeNumber as exc:
        raise Sq2imgError(
            f"a {exc.digits}-digit integer; {what} numbers are far smaller (see docs/scene-format.md#bounds)"
        ) from None
    except RecursionError:
        raise Sq2imgError(f"JSON nested too deeply to be a {what}; check the file") from None


def parse_json(text: str | bytes, source: object, what: str = "scene") -> Any:
    """:func:`loads_bounded` of ``text``; errors become one line naming ``source``."""
    try:
        return loads_bounded(text, what)
    except json.JSONDecodeError as exc:
        raise Sq2imgError(f"{source}:{exc.lineno}:{exc.colno}: invalid JSON: {exc.msg}") from None
    except Sq2imgError as exc:
        raise Sq2imgError(f"{source}: {exc}") from None


def load_scene(path: StrPath) -> Scene:
    """Read and validate a ``.sq.json`` file.

    Raises
    ------
    Sq2imgError
        For unreadable files or invalid JSON (with line and column).
    SceneFormatError
        For documents that break the format (with JSON paths).
    """
    return scene_from_dict(read_scene_document(path), source=str(path))


def dumps_scene(scene: Scene) -> str:
    """The scene as formatted JSON text (what :func:`save_scene` writes)."""
    return json.dumps(scene_to_dict(scene), indent=2, allow_nan=False) + "\n"


def save_scene(scene: Scene, path: StrPath) -> None:
    """Write ``scene`` to ``path`` atomically (temp file + rename), after checking it is a valid scene.

    Raises
    ------
    Sq2imgError
        When the scene breaks the format's bounds (e.g. a fit or an edit produced a 1e300 scale):
        nothing is written, as a file ``sq2img validate`` refuses would only fail later.
    """
    document = scene_to_dict(scene)
    problems = check_scene_document(document)
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise Sq2imgError(f"{path}: the scene to write is out of range: {problems[0]}{more}")
    atomic_write_text(path, json.dumps(document, indent=2, allow_nan=False) + "\n")
