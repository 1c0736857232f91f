"""Validation of scene documents (the parsed JSON of a ``.sq.json`` file), problem by problem.

Every problem is reported with its JSON path (``objects[3].primitives[0].scale[1]``) so a user can
fix a whole file in one pass. The rules mirror ``schema/scene.schema.json``; this module adds what
JSON Schema cannot say well: finite numbers, non-zero quaternions, unique ids, readable messages.
"""

import math
from numbers import Real
from typing import Any

from . import limits

FORMAT_NAME = "sq2img.scene"
FORMAT_VERSION = 1
EXPONENT_RANGE = (0.02, 4.0)
UNITS = ("m", "cm", "mm")
UP_AXES = ("z", "y")
MAX_NAME_LENGTH = 100
"""Longest object id or camera name: they become parts of file names."""
MOUNTS = ("floor", "wall", "ceiling")
"""What an object's ``mount`` may name: what holds it up (see :mod:`sq2img.contact`)."""

_TOP_KEYS = {"format", "version", "units", "up", "prompt", "negative_prompt", "seed", "objects", "cameras"}
_OBJECT_KEYS = {"id", "label", "color", "prompt", "mount", "primitives"}
_PRIMITIVE_KEYS = {"scale", "exponents", "rotation", "translation"}
_CAMERA_KEYS = {"position", "look_at", "fov_deg", "width", "height", "up"}
_BIG = 1e300
_COORDINATE = {"minimum": -limits.MAX_COORDINATE, "maximum": limits.MAX_COORDINATE}


def _describe(value):
    if isinstance(value, float) and not math.isfinite(value):
        return str(value).replace("inf", "Infinity").replace("nan", "NaN")
    if isinstance(value, (list, dict)):
        return type(value).__name__
    if isinstance(value, bool):
        return str(value).lower()
    return limits.short_repr(value)


def _is_number(value):
    return isinstance(value, Real) and not isinstance(value, bool)


def _number(value, path, problems, *, minimum=None, exclusive=False, maximum=None, integer=False):
    """Check one number; append a problem and return False when it is not acceptable."""
    if integer and not (isinstance(value, int) and not isinstance(value, bool)):
        problems.append(f"{path}: must be an integer, got {_describe(value)}")
        return False
    if not _is_number(value):
        problems.append(f"{path}: must be a number, got {_describe(value)}")
        return False
    if isinstance(value, int) and abs(value) > 1e300:  # math.isfinite and :g would overflow on it
        problems.append(f"{path}: must be a number of at most {_BIG:g}, got {_describe(value)}")
        return False
    if not math.isfinite(value):
        problems.append(f"{path}: must be a finite number, got {_describe(value)}")
        return False
    if minimum is not None and (value <= minimum if exclusive else value < minimum):
        problems.append(f"{path}: must be {'>' if exclusive else '>='} {minimum:g}, got {value:g}")
        return False
    if maximum is not None and value > maximum:
        problems.append(f"{path}: must be <= {maximum:g}, got {value:g}")
        return False
    return True


def _vector(value, path, problems, length, **limits):
    """Check a list of ``length`` numbers; True when every entry passed."""
    if not isinstance(value, list) or len(value) != length:
        problems.append(
            f"{path}: must be a list of {length} numbers, got {_describe(value)}"
            + (f" of length {len(value)}" if isinstance(value, list) else "")
        )
        return False
    results = [_number(v, f"{path}[{i}]", problems, **limits) for i, v in enumerate(value)]
    return all(results)


def _unknown_keys(data, allowed, path, problems):
    for key in sorted(set(data) - allowed):
        where = f"{path}.{key}" if path else key
        problems.append(f"{where}: unknown field (allowed: {', '.join(sorted(allowed))})")


def _string(value, path, problems, *, required=True):
    if not isinstance(value, str) or (required and not value.strip()):
        problems.append(f"{path}: must be a non-empty string, got {_describe(value)}")
        return False
    return True


def _check_primitive(data, path, problems):
    if not isinstance(data, dict):
        problems.append(f"{path}: must be an object with {', '.join(sorted(_PRIMITIVE_KEYS))}")
        return
    _unknown_keys(data, _PRIMITIVE_KEYS, path, problems)
    for key in sorted(_PRIMITIVE_KEYS - set(data) - {"rotation"}):
        problems.append(f"{path}.{key}: missing")
    if "scale" in data:
        low, high = limits.SCALE_RANGE
        _vector(data["scale"], f"{path}.scale", problems, 3, minimum=low, maximum=high)
    if "exponents" in data:
        low, high = EXPONENT_RANGE
        if _vector(data["exponents"], f"{path}.exponents", problems, 2):
            for i, e in enumerate(data["exponents"]):
                if not low <= e <= high:
                    problems.append(f"{path}.exponents[{i}]: must be in [{low:g}, {high:g}], got {e:g}")
    if "translation" in data:
        _vector(data["translation"], f"{path}.translation", problems, 3, **_COORDINATE)
    big = limits.MAX_QUATERNION_COMPONENT
    if "rotation" in data and _vector(data["rotation"], f"{path}.rotation", problems, 4, minimum=-big, maximum=big):
        if math.sqrt(sum(v * v for v in data["rotation"])) < 1e-9:
            problems.append(f"{path}.rotation: quaternion [w, x, y, z] must not be zero; use [1, 0, 0, 0] for none")


def _check_object(data, path, problems, seen_ids):
    if not isinstance(data, dict):
        problems.append(f"{path}: must be an object with id, label and primitives")
        return
    _unknown_keys(data, _OBJECT_KEYS, path, problems)
    if "id" not in data:
        problems.append(f"{path}.id: missing")
    elif _string(data["id"], f"{path}.id", problems):
        if data["id"] in seen_ids:
            problems.append(f"{path}.id: duplicate id {data['id']!r} (first used at {seen_ids[data['id']]})")
        else:
            seen_ids[data["id"]] = path
    if "label" in data:
        _string(data["label"], f"{path}.label", problems)
    if "color" in data:
        _vector(data["color"], f"{path}.color", problems, 3, minimum=0, maximum=1)
    if "prompt" in data:
        _string(data["prompt"], f"{path}.prompt", problems)
    if "mount" in data and data["mount"] not in MOUNTS:
        allowed = ", ".join(f'"{m}"' for m in MOUNTS)
        problems.append(f"{path}.mount: must be one of {allowed}, got {_describe(data['mount'])}")
    primitives = data.get("primitives")
    if not isinstance(primitives, list) or not primitives:
        problems.append(f"{path}.primitives: must be a non-empty list of primitives, got {_describe(primitives)}")
        return
    for i, primitive in enumerate(primitives):
        _check_primitive(primitive, f"{path}.primitives[{i}]", problems)


def _check_camera(data, path, problems):
    if not isinstance(data, dict):
        problems.append(f"{path}: must be an object with position and look_at")
        return
    _unknown_keys(data, _CAMERA_KEYS, path, problems)
    for key in ("position", "look_at"):
        if key not in data:
            problems.append(f"{path}.{key}: missing")
    ok = [_vector(data[k], f"{path}.{k}", problems, 3, **_COORDINATE) for k in ("position", "look_at") if k in data]
    view = None
    if len(ok) == 2 and all(ok):
        view = [b - a for a, b in zip(data["position"], data["look_at"], strict=True)]
        if math.sqrt(sum(v * v for v in view)) < limits.MIN_CAMERA_DISTANCE:
            problems.append(f"{path}.look_at: must differ from position (by at least {limits.MIN_CAMERA_DISTANCE:g})")
            view = None
    if "fov_deg" in data:
        _number(data["fov_deg"], f"{path}.fov_deg", problems, minimum=0, exclusive=True, maximum=179)
    sides = [
        _number(data[key], f"{path}.{key}", problems, minimum=8, maximum=limits.MAX_IMAGE_SIDE, integer=True)
        for key in ("width", "height")
        if key in data
    ]
    if len(sides) == 2 and all(sides) and data["width"] * data["height"] > limits.MAX_PIXELS:
        problems.append(
            f"{path}: {data['width']}x{data['height']} is more than {limits.MAX_PIXELS} pixels; choose a smaller size"
        )
    if "up" in data and _vector(data["up"], f"{path}.up", problems, 3, **_COORDINATE):
        norm = math.sqrt(sum(v * v for v in data["up"]))
        if norm < 1e-9:
            problems.append(f"{path}.up: must not be the zero vector")
        elif view is not None and _angle_deg(view, data["up"]) < limits.MIN_UP_ANGLE_DEG:
            problems.append(f"{path}.up: is parallel to the view direction (position to look_at); tilt it or drop it")


def _angle_deg(a, b):
    """Angle (degrees, 0..90) between the lines along vectors ``a`` and ``b`` (both non-zero)."""
    dot = abs(sum(x * y for x, y in zip(a, b, strict=True)))
    norms = math.sqrt(sum(x * x for x in a)) * math.sqrt(sum(y * y for y in b))
    return math.degrees(math.acos(min(1.0, dot / norms)))


def check_camera_document(data: object, path: str = "camera") -> list[str]:
    """All problems of one camera's JSON (as in a scene's ``cameras`` or an image's metadata record)."""
    problems: list[str] = []
    _check_camera(data, path, problems)
    return problems


def check_scene_document(data: object) -> list[str]:
    """All problems of a parsed scene document.

    Parameters
    ----------
    data : object
        The result of ``json.load`` on a ``.sq.json`` file.

    Returns
    -------
    list of str
        ``"<json path>: <message>"`` entries; empty when the document is valid.
    """
    problems: list[str] = []
    if not isinstance(data, dict):
        return [f'(top level): must be a JSON object with "format": "{FORMAT_NAME}", got {_describe(data)}']
    if data.get("format") != FORMAT_NAME:
        problems.append(f'format: must be "{FORMAT_NAME}", got {_describe(data.get("format"))}')
    version: Any = data.get("version")
    if _number(version, "version", problems, minimum=1, integer=True) and version > FORMAT_VERSION:
        problems.append(f"version: {version} is newer than this sq2img reads ({FORMAT_VERSION}); upgrade sq2img")
    _unknown_keys(data, _TOP_KEYS, "", problems)
    if "units" in data and data["units"] not in UNITS:
        problems.append(f"units: must be one of {', '.join(UNITS)}, got {_describe(data['units'])}")
    if "up" in data and data["up"] not in UP_AXES:
        problems.append(f'up: must be "z" or "y", got {_describe(data["up"])}')
    for key in ("prompt", "negative_prompt"):
        if key in data and not isinstance(data[key], str):
            problems.append(f"{key}: must be a string, got {_describe(data[key])}")
    if "seed" in data:
        low, high = limits.SEED_RANGE
        _number(data["seed"], "seed", problems, minimum=low, maximum=high, integer=True)
    objects = data.get("objects")
    if not isinstance(objects, list):
        problems.append(f"objects: must be a list of objects, got {_describe(objects)}")
    else:
        seen_ids: dict = {}
        for i, obj in enumerate(objects):
            _check_object(obj, f"objects[{i}]", problems, seen_ids)
        lists = [o.get("primitives") for o in objects if isinstance(o, dict)]
        count = sum(len(p) for p in lists if isinstance(p, list))
        if count > limits.MAX_PRIMITIVES:
            problems.append(
                f"objects: {count} primitives in all, more than the {limits.MAX_PRIMITIVES} sq2img renders;"
                " merge or drop small ones"
            )
    cameras = data.get("cameras", {})
    if not isinstance(cameras, dict):
        problems.append(f"cameras: must be an object mapping camera names to cameras, got {_describe(cameras)}")
    else:
        for name, camera in cameras.items():
            if not name.strip():
                problems.append("cameras: camera names must be non-empty")
            elif len(name) > MAX_NAME_LENGTH:
                problems.append(f"cameras.{name[:20]}...: camera names may have at most {MAX_NAME_LENGTH} characters")
            _check_camera(camera, f"cameras.{name}", problems)
    return problems
