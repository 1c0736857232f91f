"""The one set of limits every entry point checks before any work: CLI, edit scripts, metadata, Python API.

Each bound is what the renderer and the generator can use on an ordinary machine; values beyond
them used to validate and then crash (NaN cameras, ``MemoryError``, hour-long runs with no output).
The ``check_*`` functions raise :class:`Sq2imgError` naming the parameter (``steps``, ``seed``); the
CLI passes its flag names through ``names`` where they differ. The bounds are stated in
``docs/scene-format.md``.
"""

import math
from collections.abc import Mapping, Sequence
from numbers import Integral, Real
from typing import Any

from .errors import Sq2imgError
from .text import terminal_safe

Names = Mapping[str, str] | None
"""How an error names each parameter where it differs from its own name (the CLI's flags)."""

MAX_IMAGE_SIDE = 8192
"""Largest width or height of a rendered or generated image, pixels."""
MAX_PIXELS = 4096 * 4096
"""Largest width x height (a 4096x4096 depth map is 64 MiB of float32; SD at that size needs a large GPU)."""
MAX_STEPS = 1000
"""Most denoising steps per image (schedulers are trained on 1000 timesteps)."""
MAX_IMAGES = 64
"""Most images per control image and call (``num_images``)."""
MAX_VIEWS = 360
"""Most generated orbit views per call."""
MIN_TILE_WIDTH, MAX_TILE_WIDTH = 16, 2048
"""Contact sheet column width, pixels."""
MAX_PRIMITIVES = 8192
"""Most primitives in one scene (``validate`` and every renderer refuse more); the mesh cache holds
two levels of detail of each, so a view meshes each primitive once for depth and once for the preview."""
PROGRESS_PRIMITIVES = 500
"""Meshing shows a progress bar above this many primitives to mesh."""
MIN_RESOLUTION, MAX_RESOLUTION = 8, 512
"""Mesh vertices around each primitive's equator."""
SEED_RANGE = (0, 2**32 - 1)
"""Seeds torch.Generator and A1111 both take; image ``i`` of a call uses ``seed + i``, which must fit too."""
MAX_PROMPT_CHUNKS = 16
"""Most 75-token chunks of a prompt (1200 tokens): keeps a pasted document from a huge text-encoder pass."""
MAX_PROMPT_CHARS = 20_000
"""Longest prompt or negative prompt, characters, refused when read: far above what :data:`MAX_PROMPT_CHUNKS`
lets through (a token is a few characters), so only a pasted document is refused before tokenizing it."""
MAX_PROMPT_NESTING = 32
"""Deepest nesting of weighting brackets, ``(((word)))``, in a prompt (each level multiplies by 1.1)."""
MAX_GUIDANCE_SCALE = 100.0
MAX_CONTROLNET_SCALE = 10.0
MAX_COORDINATE = 1e6
"""Largest absolute translation, camera position / look-at, and point coordinate, scene units."""
SCALE_RANGE = (1e-6, 1e6)
"""Semi-axis lengths, scene units."""
MAX_QUATERNION_COMPONENT = 1e6
"""Largest absolute quaternion component before normalisation (larger ones overflow their norm)."""
MIN_CAMERA_DISTANCE = 1e-6
"""Smallest distance between a camera's position and look-at point."""
MIN_UP_ANGLE_DEG = 0.01
"""Smallest angle between a camera's explicit ``up`` and its view direction."""
MIN_OBJECT_POINTS = 32
"""Fewest points an object needs to be decomposed."""
MAX_OBJECTS = 512
"""Most objects one decomposition fits (instances of at least :data:`MIN_OBJECT_POINTS` points, or mesh
nodes): each costs a fit of seconds, so 2000 instance ids in a 1.3 MB scan meant minutes and gigabytes."""
MAX_INSTANCE_IDS = 65536
"""Most distinct instance ids in one labels array, counting those of objects too small to fit (skipped)."""
MAX_TEXT_FILE_BYTES = 64 * 2**20
"""Largest scene, edit script, seg map, label names, style or config file read, bytes (a scene of
:data:`MAX_PRIMITIVES` primitives is a few megabytes)."""
MAX_JOB_FILE_BYTES = 512 * 2**20
"""Largest batch job file (and dataset ``metadata.jsonl``) read, bytes: a full job line is about 1 kB."""
MAX_IMAGE_FILE_BYTES = 256 * 2**20
"""Largest PNG/JPEG read (init images, images to reproduce, control images), bytes."""
MAX_POINTS_FILE_BYTES = 2 * 2**30
"""Largest point cloud, mesh, labels or SuperDec file read (PLY, OBJ, glTF, NPY/NPZ, text), bytes."""
MAX_LOCK_MARGIN = 0.5
"""Largest region-lock margin, as a fraction of the image's shorter side (half of it covers the image)."""


def _name(parameter, names):
    return (names or {}).get(parameter, parameter)


def _is_integer(value):
    return isinstance(value, Integral) and not isinstance(value, bool)


def _is_real(value):
    return isinstance(value, Real) and not isinstance(value, bool)


def check_integer(value: Any, parameter: str, low: int, high: int, names: Names = None) -> int:
    """``value`` as an int in ``[low, high]``, else :class:`Sq2imgError` naming ``parameter``.

    Accepts ints and integral floats (``30.0`` from JSON); refuses bools, strings, NaN and huge
    values without converting them (a 5000-digit int is never formatted in full).
    """
    whole = _is_integer(value)
    if not whole and _is_real(value) and math.isfinite(value):
        whole = value == int(value)
    if not (whole and low <= value <= high):
        raise Sq2imgError(
            f"{_name(parameter, names)} must be a whole number from {low} to {high}, got {short_repr(value)}"
        )
    return int(value)


def check_number(value: Any, parameter: str, low: float, high: float, names: Names = None) -> float:
    """``value`` as a finite float in ``[low, high]``, else :class:`Sq2imgError` naming ``parameter``."""
    name = _name(parameter, names)
    if not _is_real(value):
        raise Sq2imgError(f"{name} must be a number from {low:g} to {high:g}, got {short_repr(value)}")
    if _is_integer(value) and not low <= value <= high:  # before float(): a huge int would overflow
        raise Sq2imgError(f"{name} must be a number from {low:g} to {high:g}, got {short_repr(value)}")
    value = float(value)
    if not (math.isfinite(value) and low <= value <= high):
        raise Sq2imgError(f"{name} must be a finite number from {low:g} to {high:g}, got {short_repr(value)}")
    return value


def check_positive(options: object, fields: Sequence[str]) -> None:
    """Raise :class:`Sq2imgError` naming ``options``' class and the first of its ``fields`` that is not
    a number > 0 (the settings of a frozen options value, in its ``__post_init__``)."""
    for field in fields:
        value = getattr(options, field)
        if not (_is_real(value) and value > 0):
            raise Sq2imgError(f"{type(options).__name__}: {field}={short_repr(value)}: must be > 0")


def short_repr(value: Any, length: int = 40) -> str:
    """``repr(value)`` cut to ``length`` characters (a 5000-digit number or a huge string stays one short line)."""
    if _is_integer(value) and abs(value) > 10**length:  # str() of over 4300 digits raises: count them from bits
        if value.bit_length() < 14000:
            return f"a {len(str(abs(value)))}-digit number"
        return f"a number of about {int(value.bit_length() * 0.30103)} digits"
    text = repr(value)
    return terminal_safe(text if len(text) <= length else text[: length - 3] + "...")


def check_size(width: Any, height: Any, names: Names = None) -> tuple[int, int]:
    """``(width, height)`` as ints, each 1 to :data:`MAX_IMAGE_SIDE` and at most :data:`MAX_PIXELS` in all."""
    width = check_integer(width, "width", 1, MAX_IMAGE_SIDE, names)
    height = check_integer(height, "height", 1, MAX_IMAGE_SIDE, names)
    if width * height > MAX_PIXELS:
        raise Sq2imgError(
            f"image size {width}x{height} has {width * height} pixels, more than the {MAX_PIXELS} sq2img renders"
            f" (e.g. 4096x4096); choose a smaller size"
        )
    return width, height


def check_seed(seed: Any, count: int = 1, names: Names = None) -> int:
    """``seed`` as an int such that ``seed .. seed + count - 1`` all lie in :data:`SEED_RANGE`."""
    low, high = SEED_RANGE
    seed = check_integer(seed, "seed", low, high, names)
    if seed + count - 1 > high:
        raise Sq2imgError(
            f"{_name('seed', names)} {seed} + {count} images passes the largest seed {high}; choose a smaller seed"
        )
    return seed


def random_seed(count: int = 1) -> int:
    """A random seed (A1111's seed -1) such that ``seed .. seed + count - 1`` all lie in :data:`SEED_RANGE`."""
    import secrets

    low, high = SEED_RANGE
    return low + secrets.randbelow(high - low - count + 2)


def denoising_steps(steps: int, strength: float | None = None) -> int:
    """The denoising steps a call runs: ``int(steps * strength)`` of ``steps`` for img2img (as diffusers),
    all of them without a ``strength`` (text-to-image)."""
    return steps if strength is None else min(int(steps * strength), steps)


def check_strength(strength: Any, steps: int, names: Names = None) -> float:
    """``strength`` as a float in (0, 1] that leaves at least one denoising step of ``steps``.

    Raises
    ------
    Sq2imgError
        Naming ``strength`` (or its entry in ``names``).
    """
    name = (names or {}).get("strength", "`strength`")
    value = check_number(strength, name, 0.0, 1.0)
    if denoising_steps(steps, value) < 1:
        raise Sq2imgError(
            f"{name} {value:g} of {steps} steps leaves no denoising step (steps x strength < 1); raise it or the steps"
        )
    return value


def check_primitive_count(count: int, source: Any = None) -> None:
    """Refuse a scene of more than :data:`MAX_PRIMITIVES` primitives."""
    if count > MAX_PRIMITIVES:
        where = f"{source}: " if source else ""
        raise Sq2imgError(
            f"{where}the scene has {count} primitives, more than the {MAX_PRIMITIVES} sq2img renders;"
            " merge or drop small ones (sq2img decompose --max-primitives N)"
        )


def check_object_count(objects: int, ids: int = 0, source: Any = None) -> None:
    """Refuse more than :data:`MAX_OBJECTS` objects to decompose or :data:`MAX_INSTANCE_IDS` instance ids,
    before any object is split off or fitted."""
    where = f"{source}: " if source else ""
    if ids > MAX_INSTANCE_IDS:
        raise Sq2imgError(
            f"{where}{ids} distinct instance ids, more than the {MAX_INSTANCE_IDS} sq2img reads; merge small"
            " instances into one id (or 0) first"
        )
    if objects > MAX_OBJECTS:
        raise Sq2imgError(
            f"{where}{objects} objects to decompose, more than the {MAX_OBJECTS} sq2img fits in one run; merge"
            " instances or split the scan into parts and decompose each"
        )


def check_prompt(text: Any, parameter: str = "prompt", allow_none: bool = False) -> str | None:
    """``text`` as a prompt: a string of at most :data:`MAX_PROMPT_CHARS` characters (None when ``allow_none``)."""
    if text is None and allow_none:
        return None
    if not isinstance(text, str):
        raise Sq2imgError(f"`{parameter}` must be text, got {short_repr(text)}")
    if len(text) > MAX_PROMPT_CHARS:
        raise Sq2imgError(
            f"`{parameter}` has {len(text)} characters, more than the {MAX_PROMPT_CHARS} sq2img reads; shorten it"
        )
    return text
