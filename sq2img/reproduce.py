"""Regenerating an image from the metadata recorded in its PNG.

Everything the record says is checked first (:meth:`sq2img.record.ImageRecord.read`), and every file
name in it stays a plain name inside the output folder (writing) or the image's folder (reading).
"""

import dataclasses
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from .edit.carry import recorded_layer
from .edit.lock import locked_start, regenerate
from .errors import Sq2imgError, gather, raise_problems
from .generation import checkpoints
from .generation.controls import as_control_image
from .generation.fingerprints import local_sha256
from .generation.generator import load_generator
from .generation.img2img import InitImage
from .generation.lora import Lora, lora_file
from .generation.models import (
    CONTROLNET_ENV,
    MODEL_ENV,
    check_model_choices,
    saved_controlnets,
)
from .generation.options import ModelSpec
from .generation.regional import RegionalPrompts
from .io import StrPath, atomic_write_bytes, contained, output_folder, refuse_existing
from .metadata import (
    METADATA_KEY,
    attach_metadata,
    file_sha256,
    image_sha256,
    open_image,
    save_image,
)
from .record import ImageRecord, read_record
from .render import Renderer
from .render.outputs import control_file_name, region_map_name
from .scene import load_scene
from .text import terminal_safe
from .views import CAMERA_KEYS, Job, View, draw, render_scene_view

if TYPE_CHECKING:
    from .generation import Generator


def _recorded_scene(record, image_path, scene_file, missing):
    """The scene file to re-render from: ``scene_file``, else the recorded name beside the image; checked by hash."""
    recorded = record.scene or {}
    if scene_file is None and recorded.get("file"):
        candidate = contained(image_path.parent, recorded["file"], "recorded scene file")
        scene_file = candidate if candidate.is_file() else None
    if scene_file is None or not Path(scene_file).is_file() or file_sha256(scene_file) != recorded.get("sha256"):
        name = terminal_safe(recorded.get("file") or "(none recorded)")
        state = "missing" if scene_file is None or not Path(scene_file).is_file() else "changed"
        raise Sq2imgError(
            f"{image_path}: its {terminal_safe(missing)} is not beside it and the scene file {name} is {state}, so it"
            f" cannot be re-rendered; {_scene_hint(record, name)}"
        )
    return scene_file


def _scene_hint(record, name):
    """How to get the scene an image needs: an app render's edited scene is the page's download."""
    edit = record.edit or {}
    if edit.get("app") and edit.get("commands"):
        base = terminal_safe(str(edit.get("base") or "the loaded scene"))
        return (
            f"it was drawn from the app's edited scene {name} ({base} with {len(edit['commands'])} edits), which the"
            " page offered as the 'edited scene' download: pass that file with `scene_file`"
        )
    return "restore it, or pass the unchanged scene with `scene_file`"


def _rerendered(record, image_path, conditions, missing, scene_file=None):
    """The control images of ``conditions`` and the regions, re-rendered from the unchanged scene and the camera."""
    scene_file = _recorded_scene(record, image_path, scene_file, missing)
    seg_map = record.render.get("seg_map")
    if seg_map and "seg" in conditions:
        raise Sq2imgError(
            f"{image_path}: its seg image is not beside it and was made with the seg map {terminal_safe(seg_map)},"
            " which is not recorded; restore the seg image"
        )
    camera, view = record.view_camera(), record.camera
    scene, encoding = load_scene(scene_file), record.render["encoding"]
    with Renderer(record.render["backend"]) as renderer:
        rendered = render_scene_view(
            scene, camera, view.get("name"), scene_file, renderer, conditions, encoding, preview=False
        )
    return rendered.controls, rendered.regions


def _recorded_regions(record, image_path, scene_file=None):
    """The per-object prompt regions an image was made with (None when it had none), and the map's file.

    The label map beside the image is used when its pixels match the recorded hash; else it is
    re-rendered from the scene file like the control images.
    """
    if not record.regions:
        return None, None
    name = record.region_map
    path = contained(image_path.parent, name, "recorded region map") if name else None
    prompts = tuple(region["prompt"] for region in record.regions)
    objects = tuple(region["object"] for region in record.regions)
    if path is not None and path.is_file():
        with open_image(path, "region map") as opened:
            labels = np.asarray(opened.convert("L"))
        regions = RegionalPrompts(labels, prompts, objects)
        if image_sha256(regions.image()) != record.region_map_sha256:
            raise Sq2imgError(f"{path}: labels differ from those {image_path.name} was made with; restore it")
        return regions, path
    _, regions = _rerendered(record, image_path, [], f"region map {name or '(none recorded)'}", scene_file)
    return regions, None


def _recorded_controls(record, image_path, scene_file=None):
    """The control image of each unit: the file saved beside the image, else re-rendered from the scene.

    Returns ``{condition: (PIL.Image, path or None)}`` in unit order.
    """
    names = record.control_images
    controls, missing = {}, []
    for unit in record.controlnets:
        condition, name = unit["condition"], names.get(unit["condition"])
        path = contained(image_path.parent, name, "recorded control image") if name else None
        if path is None or not path.is_file():
            missing.append(condition)
            controls[condition] = None
            continue
        control = as_control_image(path)
        if image_sha256(control) != unit["control_sha256"]:
            raise Sq2imgError(f"{path}: pixels differ from those {image_path.name} was made with; restore it")
        controls[condition] = (control, path)
    if missing:
        first = f"control image {names.get(missing[0]) or f'({missing[0]}: none recorded)'}"
        for condition, image in _rerendered(record, image_path, missing, first, scene_file)[0].items():
            controls[condition] = (image, None)
    return controls


def _recorded_init_image(record, image_path, init_image=None):
    """The init image an img2img image started from and its file (None, None for other images), its pixels checked.

    ``init_image`` (a path) when given, else the recorded file name beside the image. A recorded
    path (``record_paths``) is never opened: metadata anyone can write must not make reproduce read
    arbitrary files, and every way the recorded name can fail (missing, not an image, other pixels)
    is one message, so a crafted record learns nothing about the file system.
    """
    recorded = record.init_image
    if recorded is None:
        if init_image is not None:
            raise Sq2imgError(f"{image_path}: was not made from an init image; leave out `init_image`")
        return None, None
    name = terminal_safe(recorded.get("file") or "(pixels, no file)")
    if init_image is not None:
        init = InitImage.from_file(init_image)
        if image_sha256(init.image) != recorded["image_sha256"]:
            raise Sq2imgError(
                f"{init_image}: pixels differ from the init image {image_path.name} was made from ({name})"
            )
        return init, Path(init_image)
    if recorded.get("file"):
        path = contained(image_path.parent, recorded["file"], "recorded init image")
        try:
            init = InitImage.from_file(path)
        except Sq2imgError:
            init = None
        if init is not None and image_sha256(init.image) == recorded["image_sha256"]:
            return init, path
    raise Sq2imgError(
        f"{image_path}: made from the init image {name} (img2img), which is not beside it (missing, unreadable"
        " or other pixels); pass that image with `init_image`"
    )


def environment_model(variable: str) -> list[str]:
    """``[the model $variable names]`` (``SQ2IMG_MODEL``, ``SQ2IMG_CONTROLNET``), or ``[]`` when unset."""
    value = os.environ.get(variable, "").strip()
    return [value] if value else []


def controlnet_candidates(base: str | None, condition: str) -> list[str]:
    """Where a ControlNet recorded by name may be: saved in the ``base`` model folder, or for depth
    the one ``$SQ2IMG_CONTROLNET`` names (list of str)."""
    saved = saved_controlnets(base) if base else []
    return saved + (environment_model(CONTROLNET_ENV) if condition == "depth" else [])


def _recorded_model(name, digest, role, override, image_path, condition=None, candidates=()):
    """The model to load: ``override``, else the recorded hub id or local folder or file.

    A local one is found by its recorded absolute path, else among ``candidates`` (the ControlNets
    saved in the base model's folder, the models ``$SQ2IMG_MODEL`` and ``$SQ2IMG_CONTROLNET``
    name), when its SHA-256 (a folder's config, a file's bytes) still is the recorded one.
    """
    if override:
        return override
    if digest is None:
        return name  # a hub id
    filename = "model_index.json" if role == "model" else "config.json"
    recorded = Path(name)
    for candidate in ([recorded] if recorded.is_absolute() else []) + [Path(path) for path in candidates]:
        if local_sha256(candidate, filename) == digest:
            return str(candidate)
    parameter = "`model`" if condition is None else f"`controlnets[{condition!r}]`"
    raise Sq2imgError(
        f"{image_path}: made with the local {role} {terminal_safe(recorded.name)!r}, whose path is not recorded"
        f" (or which changed since); set {parameter} to it"
    )


def recorded_job(record: ImageRecord, generator: "Generator", image_path: Path, init_path: Path | None = None) -> Job:
    """The recorded generation as a :class:`sq2img.views.Job` of the loaded models (one image).

    The prompts are the recorded ones with any style already applied, so a changed style preset
    cannot change the pixels. An image made from control images alone (no scene) has a job with
    ``scene`` None and only a size for a camera; an img2img image's job starts from ``init_path``.
    """
    sampling = record.sampling(init_image=init_path)
    scene = record.scene or {}
    camera = {key: value for key, value in (record.camera or {}).items() if key in CAMERA_KEYS}
    camera.update(width=sampling.width, height=sampling.height)
    job = Job.of(
        scene=scene.get("file"),
        scene_sha256=scene.get("sha256"),
        camera=(record.camera or {}).get("name") or "recorded",
        camera_record=camera,
        models=generator.spec.replace(model=str(generator.model), controlnets=dict(generator.controlnets)),
        units=record.units(),
        sampling=sampling,
        encoding=(record.render or {}).get("encoding", "disparity"),
    )
    return job.check(str(image_path))


def _recorded_config(recorded, override):
    """The config source of a single-file checkpoint: ``override``, else the recorded hub id (``owner/name``)
    or existing absolute folder; None (inferred again) for a folder recorded by name only."""
    if override or not isinstance(recorded, str):
        return override or None
    path = Path(recorded)
    usable = path.is_dir() if path.is_absolute() else "/" in recorded
    return recorded if usable else None


def _recorded_loras(record, override, image_path):
    """The LoRAs to load: ``override`` (a list, possibly empty), else the recorded ones.

    A local LoRA is found by its recorded absolute path when its file's SHA-256 is the recorded one;
    hub ones (``owner/repo``) load by id.
    """
    if override is not None:
        return list(override)
    recorded = record.model.get("loras") or []
    if not isinstance(recorded, list):
        raise Sq2imgError(f"{image_path}: sq2img metadata model.loras must be a list; the image was altered")
    loras = []
    for index, entry in enumerate(recorded):
        fields = ("model", "sha256", "name")
        if not isinstance(entry, dict) or not all(isinstance(entry.get(key), str) for key in fields):
            raise Sq2imgError(f"{image_path}: sq2img metadata model.loras[{index}] is not a LoRA record; altered")
        lora = Lora(entry["model"], entry.get("weight", 1.0))
        path = Path(entry["model"])
        if path.is_absolute() and path.exists() and checkpoints.file_sha256(lora_file(lora)) == entry["sha256"]:
            loras.append(lora)
        elif not path.is_absolute() and "/" in entry["model"]:
            loras.append(lora)  # a hub id
        else:
            raise Sq2imgError(
                f"{image_path}: made with the local LoRA {terminal_safe(entry['name'])!r}, whose path is not recorded"
                " (or which changed since); set `loras` to it (and its weight)"
            )
    return loras


def _relocked(generator, record, controls, regions, locked, carried=None):
    """A region-locked edit step made again (``locked`` from :func:`sq2img.edit.lock.locked_start`): its
    region redrawn over the previous image, or for an unchanged step that image itself. A carried step
    (``carried`` from :func:`sq2img.edit.carry.recorded_layer`) pastes its layer first, as it was made."""
    from PIL import Image

    if locked is None:  # a carried view: everything it did not carry was drawn, over nothing
        layer = carried[0]
        locked = ("locked", Image.new("RGB", layer.shape[1::-1]), np.ones(layer.shape[:2], bool), [])
        feather_px = 0
    else:
        feather_px = record.region_lock["feather_px"]
    mode, previous, region, _ = locked
    if mode == "unchanged":
        return attach_metadata(previous.copy(), record.to_json())
    pictures = {condition: control for condition, (control, _) in controls.items()}
    carry = {}
    if carried is not None:  # the mask is 0 on the carried pixels: the step's region is both
        layer = carried[0]
        region = region | (layer[..., 3] > 0)
        carry = {"layers": [layer], "carry_strength": record.carry["strength"]}
    sampling, units = record.sampling(), record.units()
    return regenerate(
        generator, [previous], pictures, region, sampling, units=units, feather_px=feather_px, regions=regions, **carry
    )[0]


def reproduce(
    image_path: StrPath,
    out_dir: StrPath,
    model: StrPath | None = None,
    controlnets: str | Path | dict[str, str | Path] | None = None,
    device: str | None = None,
    dtype: str | None = None,
    cpu_offload: bool = False,
    offline: bool | None = None,
    progress: bool = True,
    scene_file: StrPath | None = None,
    record_paths: bool = False,
    loras: Sequence[Any] | None = None,
    model_config: StrPath | None = None,
    controlnet_config: StrPath | None = None,
    overwrite: bool = False,
    init_image: StrPath | None = None,
) -> tuple[Path, bool]:
    """Regenerate an image written by ``sq2img render`` (or ``edit``) from the metadata in its PNG.

    The control images saved beside it are reused (their pixels are checked against the recorded
    hashes); those that are gone are re-rendered from the unchanged scene file (``scene_file``, else
    the recorded name beside the image) and the recorded camera. Models, device and dtype default to
    the recorded ones; pixels are identical when those match (same model folders or hub revisions,
    device and dtype). Every value read from the metadata is checked first
    (:meth:`sq2img.record.ImageRecord.read`) and every file name in it must stay a plain name inside
    ``out_dir`` (writing) or the image's folder (reading).

    Parameters
    ----------
    image_path, out_dir : path
    model : str or path, optional
    controlnets : str, path or dict of str to (str or path), optional
        ControlNets to use instead of the recorded ones: a dict by condition, or one id or folder
        for the depth unit.
    scene_file : path, optional
        The unchanged scene file, to re-render missing control images.
    record_paths : bool
        Record absolute paths in the new image's metadata (see :class:`~sq2img.generation.Generator`).
    loras : sequence, optional
        LoRAs to use instead of the recorded ones (an empty list: none).
    model_config, controlnet_config : str or path, optional
        Config sources of single-file checkpoints, instead of the recorded ones.
    overwrite : bool
        Replace an image of that name already in ``out_dir`` (by default it is refused).
    init_image : path, optional
        The init image of an img2img image, when it is not beside the image under its recorded
        name; its pixels must be the recorded ones.

    Returns
    -------
    (Path, bool)
        The new image (``out_dir / <same name>``, with its control images beside it) and whether
        its pixels equal the original's.

    Raises
    ------
    Sq2imgError
        For metadata that is missing, altered or out of range, and for every other user error.
    """
    image_path, out_dir = Path(image_path), Path(out_dir)
    record = read_record(image_path)
    if (out_dir / image_path.name).resolve() == image_path.resolve():
        raise Sq2imgError(
            f"{out_dir}: is the folder of {image_path.name}; pass another `out_dir` so the original is kept"
        )
    if not overwrite:
        refuse_existing([out_dir / image_path.name], "out_dir")
    units, names = record.controlnets, record.control_images
    outputs = {}
    for unit in units:
        name = names.get(unit["condition"]) or control_file_name(image_path.stem, unit["condition"])
        outputs[unit["condition"]] = contained(out_dir, name, "recorded control image")
        if outputs[unit["condition"]].name == image_path.name:
            raise Sq2imgError(f"{image_path}: its metadata names the image itself as a control image; it was altered")
    controls = _recorded_controls(record, image_path, scene_file)
    regions, regions_path = _recorded_regions(record, image_path, scene_file)
    _, init_path = _recorded_init_image(record, image_path, init_image)  # its pixels checked
    overrides = {"depth": controlnets} if isinstance(controlnets, (str, Path)) else dict(controlnets or {})
    recorded = record.model
    locked = locked_start(record, image_path)  # a region-locked edit step starts from the previous image
    carried = recorded_layer(record, image_path)  # a carried image needs its sources and layer beside it
    generator = None
    if locked is None or locked[0] == "locked":  # an unchanged step is the previous image: no model needed
        problems: list[str] = []  # every model to give, in one run
        base = gather(
            problems,
            _recorded_model,
            recorded["model"],
            recorded.get("model_config_sha256") or recorded.get("model_sha256"),
            "model",
            model,
            image_path,
            candidates=environment_model(MODEL_ENV),
        )
        chosen = {
            unit["condition"]: gather(
                problems,
                _recorded_model,
                unit["model"],
                unit.get("config_sha256") or unit.get("sha256"),
                "controlnet",
                overrides.get(unit["condition"]),
                image_path,
                unit["condition"],
                controlnet_candidates(base, unit["condition"]),
            )
            for unit in units
        }
        configs = {
            "model_config": _recorded_config(recorded.get("model_config"), model_config),
            "controlnet_config": _recorded_config(
                next((u.get("config") for u in units if u.get("config")), None), controlnet_config
            ),
        }
        chosen_loras = gather(problems, _recorded_loras, record, loras, image_path)
        found = base is not None and all(chosen.values())
        if found:  # the given or found models can be had (configs only), before loading
            gather(problems, check_model_choices, base, chosen, offline, *configs.values())
        placement = (device or recorded["device"], dtype or recorded["dtype"], cpu_offload, offline)
        options = {"loras": chosen_loras or (), "record_paths": record_paths, **configs}
        spec = gather(problems, ModelSpec, base, chosen, *placement, **options) if found else None
        for lora in spec.loras if spec else ():
            gather(problems, lora_file, lora, offline)  # a hub LoRA fetched now, not after the pipeline loaded
        raise_problems(problems)
        generator = load_generator(spec, progress=progress)
    with output_folder(out_dir):
        if locked is None and carried is None:
            job = recorded_job(record, cast("Generator", generator), image_path, init_path)
            given = {condition: control for condition, (control, _) in controls.items()}
            (image,) = draw(View(job, None, given, {}, regions), cast("Generator", generator))  # type: ignore[arg-type]  # no render: drawn from the recorded control images
        else:
            image = _relocked(generator, record, controls, regions, locked, carried)
        fresh = ImageRecord.of(json.loads(image.info[METADATA_KEY])) if generator is not None else record
        source = str(image_path.resolve()) if record_paths else image_path.name
        copy = dataclasses.replace(record, model=fresh.model, controlnets=fresh.controlnets)
        attach_metadata(image, copy.merged({"reproduced_from": source}).to_json())
        out_path = save_image(image, out_dir / image_path.name)
        for condition, (control, path) in controls.items():
            if path is None:
                save_image(control, outputs[condition])
            elif outputs[condition].resolve() != path.resolve():
                atomic_write_bytes(outputs[condition], path.read_bytes())
        files = [*(locked[3] if locked else ()), *(carried[1] if carried else ())]
        copies = {path.name: path for path in files}  # a locked step's previous image, mask; a carried one's layer
        if init_path is not None and record.init_image.get("file"):  # type: ignore[union-attr]  # init_path: it has one
            copies[record.init_image["file"]] = init_path  # type: ignore[index]  # as above
        for name, path in copies.items():  # beside the copy too, so that it reproduces as well
            target = contained(out_dir, name, "recorded file")
            if name != image_path.name and target.resolve() != path.resolve():
                atomic_write_bytes(target, path.read_bytes())
        if regions is not None:
            target = contained(out_dir, record.region_map or region_map_name(image_path.stem), "region map")
            if regions_path is None:
                save_image(regions.image(), target)
            elif target.resolve() != regions_path.resolve():
                atomic_write_bytes(target, regions_path.read_bytes())
    with open_image(image_path) as original:
        identical = np.array_equal(np.asarray(original.convert("RGB")), np.asarray(image.convert("RGB")))
    return out_path, identical
