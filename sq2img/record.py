"""The image record: what a generated PNG says about how it was made, as one versioned value.

An :class:`ImageRecord` is written by :class:`sq2img.generation.Generator` into each image's
``sq2img`` text chunk (JSON, :mod:`sq2img.metadata`) and read back by ``reproduce``, ``edit`` and
the dataset tools. :meth:`ImageRecord.read` checks a record from a file field by field before
anything uses it, and reads the records written before records had a ``record_version`` (version
0: one depth ControlNet under ``control_image`` / ``control_sha256`` / ``model.controlnet`` and its
scale and window in ``options``) as the current form.

>>> record = read_record("out/room_front_seed1.png")
>>> record.units()[0].scale, record.sampling().seed
(1.0, 1)
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import limits
from .camera import Camera
from .devices import DEVICES, DTYPES
from .errors import Sq2imgError
from .generation.options import ControlUnit, SamplingOptions, parameter_names
from .limits import check_strength
from .metadata import file_sha256, read_metadata
from .render.outputs import ENCODINGS
from .render.platform import BACKENDS
from .sampler_names import sampler_name
from .scene import Scene, camera_to_dict, dumps_scene
from .validate import check_camera_document

RECORD_VERSION = 1
"""The record format written now (the JSON's ``record_version``; ``version`` is sq2img's own version).
Records without one are version 0 and read as this one (:meth:`ImageRecord.read`)."""


OPTIONAL_FIELDS = (
    "scene",
    "camera",
    "render",
    "regions",
    "region_map",
    "region_map_sha256",
    "init_image",
    "edit",
    "carry",
)
"""The record's fields a JSON record holds only when set."""


@dataclass(frozen=True)
class ImageRecord:
    """One generated image's record (the PNG's ``sq2img`` JSON), by field.

    Attributes
    ----------
    version : str
        The sq2img version that drew the image (infotext ``Version: sq2img ...``).
    prompt, negative_prompt : str
        The prompts as drawn: the style (if any) applied.
    options : dict
        The request's :meth:`SamplingOptions.to_record <sq2img.generation.options.SamplingOptions.to_record>`
        with this image's ``seed`` and ``image_index``; ``sampler`` in A1111's spelling.
    model : dict
        The base model as loaded: ``model`` (hub id, or folder / file name), hashes, ``family``,
        ``pipeline``, ``scheduler``, ``device``, ``dtype``, ``loras``.
    controlnets : tuple of dict
        One entry per ControlNet unit, in order: :meth:`ControlUnit.to_record
        <sq2img.generation.options.ControlUnit.to_record>` plus the ControlNet's ``model``, its
        hashes and ``control_sha256`` (the control image's pixels).
    control_images : dict of str to str
        The control image file saved beside the image, by condition (empty: none saved).
    scene, camera, render : dict or None
        The scene file (name, SHA-256), the camera (as in a scene file, with its ``name``) and the
        renderer (``backend``, ``encoding``, ``seg_map``) of a rendered view; None for an image
        drawn from given control images.
    regions : list of dict or None
        Per-object prompts (``object``, ``prompt``), with ``region_map`` (file name) and
        ``region_map_sha256`` (its pixels).
    region_map, region_map_sha256 : str or None
    init_image : dict or None
        The img2img start (``file``, ``sha256``, ``image_sha256``, size).
    edit : dict or None
        An edit step's ``step``, ``name``, ``commands``, ``lock`` and ``region_lock``; an app render's
        ``app``, ``base`` and ``base_sha256`` (the loaded scene), ``script`` (the ``.sqe`` text),
        ``commands``, ``scene`` and ``scene_sha256`` (the drawn ``<scene>_edited.sq.json``).
    carry : dict or None
        What a carried image kept of earlier images (:mod:`sq2img.edit.carry`): ``layers``,
        ``sources`` and their hashes, ``strength``, ``carried_fraction``.
    extra : dict
        Everything else, kept as written (``job``, ``batch``, ``reproduced_from``, ...).
    record_version : int
        The format the record was read from: :data:`RECORD_VERSION`, or 0 for an older record.
    """

    version: str
    prompt: str
    negative_prompt: str
    options: dict
    model: dict
    controlnets: tuple
    control_images: dict = field(default_factory=dict)
    scene: dict | None = None
    camera: dict | None = None
    render: dict | None = None
    regions: list | None = None
    region_map: str | None = None
    region_map_sha256: str | None = None
    init_image: dict | None = None
    edit: dict | None = None
    carry: dict | None = None
    extra: dict = field(default_factory=dict)
    record_version: int = RECORD_VERSION

    # -- building and writing ----------------------------------------------------------------
    @classmethod
    def of(cls, data: dict) -> ImageRecord:
        """A record from its JSON form as it is (no checks): known keys become fields, others ``extra``."""
        known = {f.name for f in dataclasses.fields(cls)} - {"extra", "record_version"}
        values = {key: value for key, value in data.items() if key in known}
        values["controlnets"] = tuple(values.get("controlnets") or ())
        values["control_images"] = dict(values.get("control_images") or {})
        extra = {key: value for key, value in data.items() if key not in known and key != "record_version"}
        return cls(**values, extra=extra, record_version=data.get("record_version", 0))

    def to_json(self) -> dict:
        """The record as the PNG's JSON holds it (in the current format, with ``record_version``)."""
        data = {
            "record_version": RECORD_VERSION,
            "version": self.version,
            "prompt": self.prompt,
            "negative_prompt": self.negative_prompt,
            "options": self.options,
            "model": self.model,
            "controlnets": list(self.controlnets),
            **({"control_images": self.control_images} if self.control_images else {}),
        }
        for name in (
            "scene",
            "camera",
            "render",
            "regions",
            "region_map",
            "region_map_sha256",
            "init_image",
            "edit",
            "carry",
        ):
            if getattr(self, name) is not None:
                data[name] = getattr(self, name)
        return {**data, **self.extra}

    def merged(self, changes: dict) -> ImageRecord:
        """A copy with ``changes`` (JSON keys, e.g. ``{"batch": ...}``) set over the record's."""
        return ImageRecord.of({**self.to_json(), **changes})

    # -- typed views of it ---------------------------------------------------------------------
    def units(self) -> tuple[ControlUnit, ...]:
        """The ControlNet units the image was drawn with (their recorded models' names as ``model``)."""
        return tuple(ControlUnit.from_record(unit) for unit in self.controlnets)

    def sampling(self, init_image: Any = None) -> SamplingOptions:
        """This image's own request: its (styled) prompts, its seed, one image of its size.

        Drawing it again draws this image. Pass an img2img image's start as ``init_image``.
        """
        options = self.options
        return SamplingOptions(
            prompt=self.prompt,
            negative_prompt=self.negative_prompt,
            steps=options["steps"],
            guidance_scale=options["guidance_scale"],
            sampler=options.get("sampler"),  # type: ignore[arg-type]  # None (records before samplers): UniPC
            seed=options["seed"],
            width=options["width"],
            height=options["height"],
            init_image=init_image,
            strength=options.get("strength") if init_image is not None else None,
        )

    def view_camera(self) -> Camera:
        """The camera of the rendered view (:attr:`camera`, checked by :meth:`read`); needs one."""
        view = self.camera
        if view is None:
            raise Sq2imgError("the image was drawn from given control images: its record has no camera")
        up = tuple(view["up"]) if view.get("up") is not None else None
        size = (view.get("width", 512), view.get("height", 512))
        return Camera(tuple(view["position"]), tuple(view["look_at"]), view.get("fov_deg", 50.0), *size, up)

    @property
    def region_lock(self) -> dict:
        """The region lock of an edit step (``mode``, ``previous_images``, ...); empty for other images."""
        return (self.edit or {}).get("region_lock") or {}

    # -- reading -------------------------------------------------------------------------------
    @classmethod
    def read(cls, data: Any, source: Any) -> ImageRecord:
        """A record from an image's JSON, checked field by field before anything uses it.

        Everything ``reproduce`` reads is checked here: types, the generation options against
        :mod:`sq2img.limits` (through :class:`~sq2img.generation.options.SamplingOptions` and
        :class:`~sq2img.generation.options.ControlUnit`), the camera against the scene format.
        File names stay names: they are joined to folders only through :func:`sq2img.io.contained`.
        A record without ``record_version`` (version 0) is read as the current format.

        Raises
        ------
        Sq2imgError
            ``"<source>: sq2img metadata ...: <what is wrong>"``.
        """
        if not isinstance(data, dict):
            raise Sq2imgError(f"{source}: sq2img metadata must be a JSON object; the image was altered")
        version = data.get("record_version", 0)
        if isinstance(version, bool) or not isinstance(version, int) or not 0 <= version <= RECORD_VERSION:
            raise Sq2imgError(
                f"{source}: sq2img metadata record_version {str(version)[:20]} is not one this sq2img reads"
                f" (0 to {RECORD_VERSION}); use a newer sq2img"
            )
        units = _field(data, "controlnets", list, source, required=False)
        for key, kind in (("prompt", str), ("negative_prompt", str), ("control_sha256", str)):
            _field(data, key, kind, source, required=key == "prompt" or (key == "control_sha256" and units is None))
        _field(data, "control_image", str, source, required=False)
        names = _field(data, "control_images", dict, source, required=False) or {}
        options, model = _field(data, "options", dict, source), _field(data, "model", dict, source)
        _check_units(units, names, source)
        _check_regions(data, source)
        _check_lock(data, source)
        _check_carry(data, source)
        if units is None:  # version 0 before several ControlNets: one depth unit
            _field(model, "controlnet", str, source)
            units = [_legacy_unit(data, options)]
            names = names or ({"depth": data["control_image"]} if data.get("control_image") else {})
        options = {**options, **_checked_options(data, options, units, source)}
        _field(model, "model", str, source)
        for key, allowed in (("device", DEVICES), ("dtype", DTYPES)):
            if model.get(key) not in allowed and not str(model.get(key)).startswith("cuda:"):
                raise Sq2imgError(f"{source}: sq2img metadata model.{key} must be one of {', '.join(allowed)}")
        _check_view(data, source)
        legacy = ("control_image", "control_sha256")  # now in controlnets / control_images
        return cls.of(
            {
                **{key: value for key, value in data.items() if key not in legacy},
                "options": options,
                "controlnets": units,
                "control_images": names,
                "record_version": version,
            }
        )


def read_record(path: str | Path) -> ImageRecord:
    """The checked :class:`ImageRecord` of a PNG written by sq2img (:meth:`ImageRecord.read`)."""
    return ImageRecord.read(read_metadata(path), path)


# -- the checks of ImageRecord.read -----------------------------------------------------------------
def _field(record, key, kind, source, required=True):
    value = record.get(key)
    if value is None and not required:
        return None
    if not isinstance(value, kind):
        name = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise Sq2imgError(f"{source}: sq2img metadata field {key!r} must be a {name}; the image was altered")
    return value


def _legacy_unit(data, options):
    """The one depth unit of a version-0 record, from its top-level and ``options`` keys."""
    return {
        "condition": "depth",
        "model": data["model"]["controlnet"],
        "scale": options.get("controlnet_scale"),
        "start": options.get("control_start"),
        "end": options.get("control_end"),
        "control_sha256": data["control_sha256"],
    }


OPTION_PATHS = {key: f"options.{key}" for key in ("steps", "guidance_scale", "seed", "width", "height", "strength")}
"""Library parameters of the options and where a record holds them (for its errors)."""


def _checked_options(data, options, units, source):
    """The record's options that :class:`SamplingOptions` and :class:`ControlUnit` check, checked by them."""
    legacy = "controlnets" not in data
    try:
        for index, unit in enumerate(units):
            where = ("options.controlnet_scale", "options.control_start", "options.control_end") if legacy else None
            scale, start, end = where or (f"controlnets[{index}].{key}" for key in ("scale", "start", "end"))
            paths = {f"controlnet_scale[{unit['condition']!r}]": scale, "control_start": start, "control_end": end}
            with parameter_names(paths):
                ControlUnit.from_record(unit)
        with parameter_names(OPTION_PATHS):
            sampling = SamplingOptions(
                steps=options.get("steps"), guidance_scale=options.get("guidance_scale"), seed=options.get("seed")
            )
        limits.check_integer(options.get("num_images", 1), "options.num_images", 1, limits.MAX_IMAGES)
        checked = {key: getattr(sampling, key) for key in ("steps", "guidance_scale", "seed")}
        size = limits.check_size(options.get("width"), options.get("height"), names=OPTION_PATHS)
        checked["width"], checked["height"] = size  # any size: records of other tools' sizes read too
        if options.get("sampler") is not None:
            checked["sampler"] = sampler_name(_field(options, "sampler", str, source))
        if "strength" in options or data.get("init_image") is not None:
            checked["strength"] = check_strength(options.get("strength"), checked["steps"], names=OPTION_PATHS)
    except Sq2imgError as exc:
        raise Sq2imgError(f"{source}: sq2img metadata {exc}; the image was altered") from None
    if "strength" in checked:
        init = _field(data, "init_image", dict, source)
        _field(init, "file", str, source, required=False)
        _field(init, "image_sha256", str, source)
    return checked


def _check_view(data, source):
    """The scene, camera and renderer of a rendered view's record."""
    scene = _field(data, "scene", dict, source, required=False)
    if scene is None:
        return
    _field(scene, "file", str, source, required=False)
    _field(scene, "sha256", str, source)
    camera = {k: v for k, v in _field(data, "camera", dict, source).items() if k != "name"}
    problems = check_camera_document(camera, "camera")
    if problems:
        raise Sq2imgError(f"{source}: sq2img metadata {problems[0]}")
    view = _field(data, "render", dict, source)
    if view.get("backend") not in BACKENDS or view.get("encoding") not in ENCODINGS:
        raise Sq2imgError(f"{source}: sq2img metadata render.backend/encoding are not ones sq2img knows")


def _check_units(units, names, source):
    """The ControlNet units of a record: each a dict with a condition, a model and a control hash (strings)."""
    for key, name in names.items():
        if not isinstance(key, str) or not isinstance(name, str):
            raise Sq2imgError(f"{source}: sq2img metadata control_images must map names to file names")
    if units is None:
        return
    if not units:
        raise Sq2imgError(f"{source}: sq2img metadata controlnets is empty; the image was altered")
    for unit in units:
        if not isinstance(unit, dict):
            raise Sq2imgError(f"{source}: sq2img metadata controlnets entries must be objects; the image was altered")
        for key in ("condition", "model", "control_sha256"):
            _field(unit, key, str, source)
        for key in ("scale", "start", "end"):
            _field(unit, key, (int, float), source)


def _check_regions(record, source):
    """Per-object prompt regions of a record: a list of {object, prompt} and the label map's name and hash."""
    regions = _field(record, "regions", list, source, required=False)
    if not regions:
        return
    if len(regions) > 254 or not all(isinstance(r, dict) and isinstance(r.get("prompt"), str) for r in regions):
        raise Sq2imgError(f"{source}: sq2img metadata regions must be up to 254 objects with a prompt")
    _field(record, "region_map", str, source, required=False)
    _field(record, "region_map_sha256", str, source)


def _check_lock(record, source):
    """The region lock of a locked edit step's record: what ``reproduce`` reads of it, typed and in range."""
    lock = _field(_field(record, "edit", dict, source, required=False) or {}, "region_lock", dict, source, False)
    if not lock or lock.get("mode") not in ("locked", "unchanged"):
        return
    for key in ("previous_images", "previous_sha256"):
        values = _field(lock, key, list, source, required=False) or []
        if len(values) > limits.MAX_IMAGES or not all(isinstance(value, str) for value in values):
            raise Sq2imgError(f"{source}: sq2img metadata edit.region_lock.{key} must list file names or hashes")
    for key in ("mask", "mask_sha256"):
        _field(lock, key, str, source, required=False)
    try:
        for key in ("feather_px", "margin_px"):
            limits.check_number(lock.get(key), f"edit.region_lock.{key}", 0, limits.MAX_IMAGE_SIDE)  # pixels
        limits.check_number(lock.get("regenerated_fraction"), "edit.region_lock.regenerated_fraction", 0, 1)
        index = record["options"].get("image_index", 0)
        limits.check_integer(index, "options.image_index", 0, limits.MAX_IMAGES - 1)
    except Sq2imgError as exc:
        raise Sq2imgError(f"{source}: sq2img metadata {exc}; the image was altered") from None


def _check_carry(record, source):
    """The ``carry`` entry of a carried image's record: what ``reproduce`` reads of it, typed and in range."""
    carried = _field(record, "carry", dict, source, required=False)
    if not carried:
        return
    for key in ("layers", "layers_sha256", "sources", "sources_sha256"):
        values = _field(carried, key, list, source)
        nested = key.startswith("sources")
        ok = len(values) <= limits.MAX_IMAGES and all(
            isinstance(v, list) and len(v) <= limits.MAX_VIEWS and all(isinstance(x, str) for x in v)
            if nested
            else isinstance(v, str)
            for v in values
        )
        if not ok:
            raise Sq2imgError(
                f"{source}: sq2img metadata carry.{key} must list file names or hashes; the image was altered"
            )
    try:
        limits.check_number(carried.get("strength"), "carry.strength", 0, 1)
        limits.check_number(carried.get("carried_fraction"), "carry.carried_fraction", 0, 1)
    except Sq2imgError as exc:
        raise Sq2imgError(f"{source}: sq2img metadata {exc}; the image was altered") from None


# -- the view part of a record ----------------------------------------------------------------------
def recorded_file(path: str | Path, record_paths: bool = False) -> dict:
    """How a file is recorded in metadata: its name and SHA-256; its absolute path only with ``record_paths``."""
    entry = {"file": Path(path).name, "sha256": file_sha256(path)}
    if record_paths:
        entry["path"] = str(Path(path).resolve())
    return entry


def scene_metadata(
    scene: Scene,
    camera: Camera,
    camera_name: str | None,
    scene_file: str | Path | None,
    backend: str,
    encoding: str,
    record_paths: bool = False,
) -> dict:
    """The scene, camera and rendering part of an image's record (its ``scene``, ``camera``, ``render``).

    The scene file is recorded by name and SHA-256 (no folder: images are shared); ``record_paths``
    adds its absolute path.
    """
    if scene_file is not None:
        scene_entry = recorded_file(scene_file, record_paths)
    else:
        scene_entry = {"file": None, "sha256": hashlib.sha256(dumps_scene(scene).encode()).hexdigest()}
    return {
        "scene": scene_entry,
        "camera": {"name": camera_name, **camera_to_dict(camera)},
        "render": {"backend": backend, "encoding": encoding},
    }
