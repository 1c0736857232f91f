"""Writing an edit sequence: per ``render`` step a control image, generated images and the scene file.

Layout of the output folder (``NN`` is the step's 1-based index)::

    NN_<name>_control.png      depth control image
    NN_<name>_<condition>.png  control images of the other ControlNet units (seg, normal, ...)
    NN_<name>.png              generated image (NN_<name>_<k>.png when several per step)
    NN_<name>_mask.png         blend weights of a region-locked step (0: previous pixels kept exactly)
    NN_<name>_carried.png      pixels a carried step kept from the previous image (RGBA; per image)
    NN_<name>_regions.png      per-object prompt regions (labels), when described objects are in view
    steps/NN_<name>.sq.json    the scene at that step
    contact_sheet.png          every step side by side
    <save paths>               files of the script's ``save`` commands

:func:`write_edit_sequence` takes a plan from :func:`sq2img.edit.check_script`, so a script is
checked in full before the first file is written.
"""

import contextlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from ..camera import Camera
from ..errors import Sq2imgError
from ..generation import round_size
from ..generation.options import ControlUnit, ModelSpec, SamplingOptions, units_for
from ..io import StrPath, atomic_path, inside, output_folder, refuse_existing
from ..limits import MAX_TILE_WIDTH, MIN_TILE_WIDTH, check_integer, check_seed
from ..metadata import METADATA_KEY, attach_metadata, image_sha256
from ..render import Renderer, select_cameras
from ..render.outputs import control_file_name, region_map_name
from ..render.segmentation import SegMap
from ..scene import Scene, save_scene
from ..styles import Style
from ..views import (
    Job,
    View,
    draw,
    job_fields,
    prepare,
    render_scene_view,
    save_images,
    view_jobs,
    view_request,
    write_controls,
)
from . import lock
from .carry import carried_layer, carry, carry_record, check_strength
from .lock import DEFAULT_MARGIN, check_margin, mask_picture
from .script import SaveAction, Step
from .sheet import contact_sheet, outlined

if TYPE_CHECKING:
    import numpy as np
    from PIL import Image

    from ..generation import Generator
    from ..render import RenderResult

CONTACT_SHEET = "contact_sheet.png"
STEPS_FOLDER = "steps"


@dataclass
class StepFiles:
    """What one step wrote (paths inside the output folder)."""

    step: Step
    camera: str
    scene: Path
    control: Path
    images: list = field(default_factory=list)
    lock: dict | None = None
    """Region lock of a generated step: ``mode`` (locked, unchanged, full), ``reason``, ``regenerated_fraction``
    (and ``carried_fraction`` when carried)."""
    mask: Path | None = None
    layers: list = field(default_factory=list)
    """A carried step's layers (``NN_<name>_carried.png``), one per image."""


def resolve_cameras(
    scene: Scene,
    default: tuple[str, Camera] | None = None,
    size: tuple[int, int] | str | None = None,
    multiple: int = 1,
) -> tuple[dict[str, Camera], str]:
    """The cameras an edit script may name, and the name of the default one.

    Parameters
    ----------
    scene : Scene
        The input scene: its named cameras, plus ``auto`` (framing the input scene, so the view stays
        fixed while objects move) unless the scene names a camera ``auto`` itself.
    default : (str, Camera), optional
        The view for steps before any ``camera`` command (one of
        :func:`sq2img.render.select_cameras`); default the scene's first camera, else ``auto``.
    size : (int, int) or "WxH", optional
        Image size for every camera instead of their own.
    multiple : int
        Round sizes to this multiple (8 when generating).

    Returns
    -------
    (dict of str to Camera, str)
    """
    cameras = dict(select_cameras(scene, all_cameras=True, view="auto" if scene.objects else None, size=size))
    if default is None:
        default = select_cameras(scene, size=size)[0]
    name, camera = default
    cameras.setdefault(name, camera)
    if multiple > 1:
        cameras = {key: cam.with_size(*round_size(cam.width, cam.height, multiple)) for key, cam in cameras.items()}
    return cameras, name


def step_scene(step: Step) -> Scene:
    """The step's scene with its prompt, negative prompt and seed, so ``sq2img render`` can redo the step.

    A free-text style is part of the prompt; a preset style is not a scene field (pass ``--style``).
    """
    return step.scene.replace(
        prompt=step.free_text_prompt() or None, negative_prompt=step.negative or None, seed=step.seed
    )


def step_paths(step: Step, num_images: int) -> tuple[Path, Path, list[Path]]:
    """``(scene, control, images)`` relative paths of a step's files."""
    images = (
        [Path(f"{step.stem}.png")] if num_images == 1 else [Path(f"{step.stem}_{k}.png") for k in range(num_images)]
    )
    return Path(STEPS_FOLDER) / f"{step.stem}.sq.json", Path(f"{step.stem}_control.png"), images


def regions_path(step: Step) -> Path:
    """Relative path of a step's per-object prompt regions, ``NN_<name>_regions.png``."""
    return Path(region_map_name(step.stem))


def mask_path(step: Step) -> Path:
    """Relative path of a region-locked step's mask, ``NN_<name>_mask.png``."""
    return Path(f"{step.stem}_mask.png")


def layer_path(image_path: StrPath) -> Path:
    """Relative path of a carried step's layer for one of its images: ``<image stem>_carried.png``."""
    return Path(image_path).with_name(f"{Path(image_path).stem}_carried.png")


def control_paths(step: Step, conditions: Iterable[str]) -> dict[str, Path]:
    """``{condition: relative path}`` of a step's control images (``NN_<name>_control.png`` for depth)."""
    return {condition: Path(control_file_name(step.stem, condition)) for condition in conditions}


def _planned_outputs(plan, num_images, conditions):
    paths = [Path(CONTACT_SHEET)]
    for item in plan:
        if isinstance(item, Step):
            scene_path, _, images = step_paths(item, num_images)
            controls = control_paths(item, conditions).values()
            locking = item.lock or item.carry
            paths += [scene_path, *controls, *images] + ([mask_path(item)] if locking else [])
            paths += [layer_path(image) for image in images] if item.carry else []
            if any(getattr(obj, "prompt", None) for obj in item.scene.objects):
                paths.append(regions_path(item))
        else:
            paths.append(item.path)
    return paths


def check_outputs(
    plan: Sequence[Step | SaveAction],
    outdir: Path,
    protected: Iterable[StrPath] = (),
    num_images: int = 1,
    conditions: Iterable[str] = ("depth",),
) -> None:
    """Refuse a plan that would overwrite a ``protected`` file (the input scene) or write one file twice."""
    outdir = Path(outdir)
    keep = {Path(p).resolve() for p in protected}
    seen: dict[Path, Path] = {}
    for relative in _planned_outputs(plan, num_images, conditions):
        target = inside(outdir, relative).resolve()  # no symbolic link in OUT (OUT/steps too) leads elsewhere
        if target in keep:
            raise Sq2imgError(f"{outdir / relative}: would overwrite the input file; choose another -o or save name")
        if target in seen:
            raise Sq2imgError(f"{outdir / relative}: written twice (also as {seen[target]}); rename the save")
        seen[target] = relative


def check_new_images(plan: Sequence[Step | SaveAction], outdir: Path, num_images: int = 1) -> None:
    """Refuse a plan whose step images (``NN_<name>.png``) an earlier run wrote into ``outdir``.

    Control images, step scenes and the contact sheet are rewritten; images are kept unless the
    caller passes ``overwrite`` (as ``sq2img render`` keeps its ``_seed<n>.png``).
    """
    steps = [item for item in plan if isinstance(item, Step)]
    refuse_existing([Path(outdir) / path for step in steps for path in step_paths(step, num_images)[2]], "outdir")


def check_prompts(plan: Sequence[Step | SaveAction], source: str = "<script>") -> None:
    """Refuse a plan with a step that has nothing to generate from (no prompt and no free-text style)."""
    for item in plan:
        if isinstance(item, Step) and not item.free_text_prompt():
            raise Sq2imgError(
                f'{source}:{item.line}: render {item.name!r} has no prompt; add a line prompt "..." before it,'
                " pass --prompt or set one in the scene (or use --depth-only)"
            )


def check_seeds(plan: Sequence[Step | SaveAction], source: str = "<script>", num_images: int = 1) -> None:
    """Refuse a step whose seeds ``seed .. seed + num_images - 1`` leave :data:`sq2img.limits.SEED_RANGE`."""
    for item in plan:
        if isinstance(item, Step):
            try:
                check_seed(item.seed, num_images)
            except Sq2imgError as exc:
                raise Sq2imgError(f"{source}:{item.line}: render {item.name!r}: {exc}") from None


def _save_png(image, path):
    from PIL import Image

    with atomic_path(path) as tmp:
        (image if isinstance(image, Image.Image) else Image.fromarray(image)).save(tmp, format="PNG")


def step_job(
    step: Step,
    scene_file: StrPath,
    camera_name: str,
    camera: Camera,
    units: tuple,
    encoding: str,
    sampling: SamplingOptions,
    models: ModelSpec | None = None,
) -> Job:
    """The step's view as a :class:`sq2img.views.Job`: the step's scene file, prompt, negative prompt,
    style and seed over ``sampling`` (steps, guidance, sampler, images, init image), at the camera's size."""
    step_sampling = sampling.replace(
        prompt=step.free_text_prompt() or "",
        negative_prompt=step.negative or "",
        style=step.style if step.style_preset else None,
        seed=step.seed if step.seed is not None else sampling.seed,
        width=None,
        height=None,
    )
    fields = job_fields(models or ModelSpec(controlnets={unit.condition: None for unit in units}), units, step_sampling)
    fields.update(prompt=step.free_text_prompt(), seed=step.seed)  # None: the step scene's (view_jobs)
    (job,) = view_jobs(scene_file, [(camera_name, camera)], stem=lambda _: step.stem, encoding=encoding, **fields)
    return job


def _seg_map_name(seg_map, conditions):
    """The seg map's file name for metadata when a custom one made the seg condition, else None."""
    if seg_map is not None and "seg" in conditions and seg_map.source != SegMap().source:
        return Path(seg_map.source).name
    return None


def _preset(step, styles):
    """The step's preset style from ``styles`` (None: the ``prompts/`` preset of its name, or no preset)."""
    if step.style is None or not step.style_preset or not styles:
        return None
    return styles.get(step.style)


@dataclass
class RenderedStep:
    """The previous generated step, what region locking compares against."""

    step: Step
    camera: Camera
    render: "RenderResult"
    images: list
    paths: list


def _reused(previous, extra):
    """Copies of the previous images (same pixels), their metadata updated to this step's."""
    import json

    images = []
    for image in previous.images:
        record = {**json.loads(image.info[METADATA_KEY]), **extra}
        images.append(attach_metadata(image.copy(), record))
    return images


def _carried_layers(previous, view, step, region, image_paths, strength):
    """A carried step's layers (what it keeps of the previous images inside ``region``) and its carry record."""
    import numpy as np

    layers = []
    for image in previous.images:
        pixels = np.asarray(image.convert("RGB"))
        layers.append(
            carried_layer(carry(pixels, previous.render, previous.step.scene, view.result, step.scene), region)
        )
    sources = [[str(path)] for path in previous.paths]
    hashes = [[image_sha256(image)] for image in previous.images]
    names = [str(layer_path(path)) for path in image_paths]
    return layers, carry_record(sources, hashes, layers, names, strength)


def render_step(
    generator: "Generator",
    step: Step,
    view: View,
    camera: Camera,
    previous: RenderedStep | None,
    styles: dict[str, Style] | None,
    margin: float,
    carry_strength: float = 0.0,
    image_paths: Sequence[Path] = (),
    progress: object = None,
) -> "tuple[list[Image.Image], dict[str, Any], np.ndarray | None, list[np.ndarray]]":
    """A step's images (regenerated in full by :func:`sq2img.views.draw`, region-locked, carried or
    reused), its lock record, region and carried layers (empty unless carried).

    ``margin`` is a fraction of the image's shorter side; the record keeps it and its pixels.
    ``progress`` (tqdm-like) advances once per denoising step, as for :func:`sq2img.views.draw`.
    """
    extra = view.extra
    record: dict[str, Any]
    reason = lock.full_regeneration_reason(previous and previous.step, step, previous and previous.camera, camera)  # type: ignore[arg-type]  # a RenderedStep is truthy
    if reason is not None:
        record = {"mode": "full", "reason": reason}
        extra["edit"]["region_lock"] = record
        return draw(view, generator, progress, style=_preset(step, styles)), record, None, []
    previous = cast(RenderedStep, previous)  # not None: a first step is regenerated in full
    objects = lock.edited_objects(previous.step.scene, step.scene)
    pixels = lock.margin_pixels(margin, camera.width, camera.height)
    region = lock.change_region(previous.render, view.result, pixels, objects=objects)
    record = {"mode": "locked", "reason": None, "margin": margin, "margin_px": pixels, "feather_px": pixels}
    record.update(regenerated_fraction=float(region.mean()), previous_images=[str(p) for p in previous.paths])
    record["previous_sha256"] = [image_sha256(image) for image in previous.images]  # what reproduce starts from
    if not region.any():
        record["mode"] = "unchanged"
        extra["edit"]["region_lock"] = record
        return _reused(previous, extra), record, region, []
    layers = []
    if step.carry:
        layers, extra["carry"] = _carried_layers(previous, view, step, region, image_paths, carry_strength)
        kept = layers[0][..., 3] > 0
        record.update(regenerated_fraction=float((region & ~kept).mean()), carried_fraction=float(kept.mean()))
    record["mask"] = str(mask_path(step))
    record["mask_sha256"] = image_sha256(lock.mask_picture(region, pixels, layers[0] if layers else None))
    extra["edit"]["region_lock"] = record
    sampling, units = view_request(view, generator, _preset(step, styles))
    images = lock.regenerate(
        generator,
        previous.images,
        view.controls,
        region,
        sampling,
        units=units,
        feather_px=pixels,
        extra_metadata=extra,
        regions=view.regions,
        layers=layers or None,
        carry_strength=carry_strength,
        progress=progress,
    )
    return images, record, region, layers


def write_edit_sequence(
    plan: Sequence[Step | SaveAction],
    outdir: StrPath,
    *,
    renderer: Renderer,
    cameras: dict[str, Camera],
    default_camera: str,
    encoding: str = "disparity",
    conditions: Sequence[str] | None = None,
    seg_map: SegMap | StrPath | dict[str, Any] | None = None,
    generator: "Generator | None" = None,
    sampling: SamplingOptions | None = None,
    units: Sequence[ControlUnit] | None = None,
    styles: dict[str, Style] | None = None,
    tile_width: int = 256,
    protected: Iterable[StrPath] = (),
    progress: bool = True,
    lock_margin: float = DEFAULT_MARGIN,
    overwrite: bool = False,
    carry_strength: float = 0.0,
) -> list[StepFiles]:
    """Render (and generate) every step of a checked plan and write the output folder.

    A step with ``lock`` on whose camera, prompt, negative prompt, style and seed equal the
    previous step's is region-locked (:mod:`sq2img.edit.lock`): only the pixels its edits changed are
    regenerated, the rest are the previous image's bit for bit, and its mask is written beside it;
    a step that changed nothing reuses the previous images without denoising. A step with
    ``carry`` on is region-locked the same way, and keeps what the previous images show of the
    region's surfaces (:mod:`sq2img.edit.carry`: the moved objects' pixels at their new places),
    writing them as ``NN_<name>_carried.png``: only the rest of the region is drawn.

    Parameters
    ----------
    plan : list of Step and SaveAction
        From :func:`sq2img.edit.check_script`.
    outdir : path
        Output folder (created).
    renderer : sq2img.render.Renderer
    cameras : dict of str to Camera
        The cameras ``camera NAME`` may name; images are rendered at each camera's size.
    default_camera : str
        Camera for steps before any ``camera`` command.
    encoding : str
        Depth control-image encoding (see :func:`sq2img.render.control_image`).
    conditions : tuple of str, optional
        The control images to write per step (:mod:`sq2img.render.conditions`); default the generator's
        ControlNet units, else depth only.
    seg_map : SegMap, optional
        Label table of the seg condition (:func:`sq2img.render.segmentation.resolve_seg_map`).
    generator : sq2img.generation.Generator or None
        None writes control images only (``--depth-only``).
    sampling : SamplingOptions, optional
        Steps, guidance, sampler, number of images, init image and strength of every step (each
        step's prompt, negative prompt, style and seed are its own; default
        :class:`~sq2img.generation.options.SamplingOptions`); the init image applies to the fully
        generated steps (region-locked steps inpaint over the previous images).
    units : tuple of ControlUnit, optional
        The ControlNet units' scales and window, in the generator's order (default scale 1).
    styles : dict of str to Style, optional
    tile_width : int
        Column width of the contact sheet in pixels.
    protected : iterable of path
        Files that must not be overwritten (the input scene).
    progress : bool
        Show a tqdm bar over the steps.
    lock_margin : float
        How far a locked step's change region is dilated (and feathered, inside it), as a fraction
        of the image's shorter side (:data:`sq2img.edit.lock.DEFAULT_MARGIN`: 15 px at 512), in
        [0, :data:`sq2img.limits.MAX_LOCK_MARGIN`].
    overwrite : bool
        Replace step images an earlier run wrote into ``outdir``; by default they are refused
        (:func:`check_new_images`) before anything is written.
    carry_strength : float
        In [0, 1]: 0 pastes a carried step's carried pixels exactly; more re-noises them that much in
        a second inpainting pass (:func:`sq2img.edit.lock.regenerate`), so light and shadow can adjust.

    Returns
    -------
    list of StepFiles
    """
    from tqdm.auto import tqdm

    lock_margin = check_margin(lock_margin)
    if generator is not None and any(item.carry for item in plan if isinstance(item, Step)):
        carry_strength = check_strength(carry_strength, sampling.steps if sampling is not None else 20)
    tile_width = check_integer(tile_width, "tile_width", MIN_TILE_WIDTH, MAX_TILE_WIDTH)
    outdir = Path(outdir)
    sampling = sampling or SamplingOptions()
    num_images = sampling.num_images if generator is not None else 0
    if conditions is None:
        conditions = generator.conditions if generator is not None else ("depth",)
    units = tuple(units) if units is not None else units_for(conditions)
    check_outputs(plan, outdir, protected, max(num_images, 1), conditions)
    if generator is not None:
        check_prompts(plan)
        if not overwrite:
            check_new_images(plan, outdir, num_images)
    steps = [item for item in plan if isinstance(item, Step)]
    written, columns, previous = [], [], None
    bar = tqdm(total=len(steps), desc="edit steps", unit="step", disable=not progress)
    with output_folder(outdir), contextlib.closing(bar):
        for item in plan:
            if not isinstance(item, Step):
                save_scene(item.scene, outdir / item.path)
                continue
            name = item.camera or default_camera
            camera = cameras[name]
            scene_path, _, image_paths = step_paths(item, max(num_images, 1))
            save_scene(step_scene(item), outdir / scene_path)
            if generator is None:  # control images only: any size, no prompt needed
                view = render_scene_view(
                    item.scene,
                    camera,
                    name,
                    outdir / scene_path,
                    renderer,
                    conditions,
                    encoding,
                    seg_map,
                    preview=False,
                )
                write_controls(view, outdir, item.stem)
            else:  # the step's view as a job, through the view runner
                job = step_job(item, outdir / scene_path, name, camera, units, encoding, sampling)
                record_paths = getattr(generator, "record_paths", False)
                seg_map_name = _seg_map_name(seg_map, conditions)
                view = prepare(job, renderer, outdir, seg_map, seg_map_name, record_paths, view_files=False)
            paths = control_paths(item, conditions)
            shown = "depth" if "depth" in view.controls else conditions[0]  # the control image on the contact sheet
            control = view.controls[shown]
            files = StepFiles(item, name, scene_path, paths[shown])
            images: list[Image.Image]
            images, tiles = [], []
            if generator is not None:
                commands = [command.text for command in item.commands_since_previous]
                view.extra["edit"] = {"step": item.index, "name": item.name, "commands": commands, "lock": item.lock}
                images, files.lock, region, layers = render_step(
                    generator, item, view, camera, previous, styles, lock_margin, carry_strength, image_paths
                )
                save_images(images, job, outdir, names=image_paths)
                files.images = list(image_paths)
                if files.lock["mode"] == "locked":
                    files.mask = mask_path(item)
                    kept = layers[0] if layers else None
                    _save_png(mask_picture(region, files.lock["feather_px"], kept), outdir / files.mask)  # type: ignore[arg-type]  # locked: a region
                    files.layers = [layer_path(path) for path in image_paths] if layers else []
                    for layer, path in zip(layers, files.layers, strict=True):
                        _save_png(layer, outdir / path)
                    tiles = [outlined(image, region, tile_width) for image in images]  # type: ignore[arg-type]  # as above
                previous = RenderedStep(item, camera, view.result, images, files.images)
            written.append(files)
            columns.append((item.caption, [control, *(tiles or images)]))
            bar.update(1)
        if columns:
            sheet = contact_sheet(columns, tile_width=tile_width)
            _save_png(sheet, outdir / CONTACT_SHEET)
    return written
