"""The view runner: one rendered-and-generated view as a plain, serialisable :class:`Job`.

Every command that turns a scene view into images goes through here: ``render`` plans jobs from
its options, ``batch`` reads them from a job file, engines (:mod:`sq2img.engines`) ship them to
workers as dicts, ``edit`` makes one per step (of the step's scene file; the region lock is its
own) and ``reproduce`` one from an image's metadata (its control images given, not rendered).
A job is named by its hash (:attr:`Job.hash`, SHA-256 of its canonical JSON),
so reruns find their outputs and know whether they are still the job's.

>>> jobs = plan("room.sq.json", cameras=["front", "orbit 4"], prompts=["a cosy room"], seeds=[0, 1])
>>> with Renderer() as renderer:
...     view = prepare(jobs[0], renderer, "out")          # control images, written
...     images = draw(view, load_generator())              # the diffusers call
"""

import dataclasses
import functools
import hashlib
import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from .camera import Camera
from .edit.carry import carried_layer, carry, carry_record, check_strength
from .edit.lock import regenerate
from .errors import Sq2imgError
from .generation import check_size, condition_images, load_generator, render_controls, round_size
from .generation.img2img import InitImage
from .generation.options import ControlUnit, ModelSpec, SamplingOptions
from .generation.prompts import parse_weights
from .io import MAX_NAME_BYTES, StrPath, check_plain_name, contained, refuse_existing
from .limits import check_prompt
from .metadata import file_sha256, image_sha256, open_image, save_image
from .record import ImageRecord, read_record
from .render import Renderer, file_stem, select_cameras, write_outputs
from .render.conditions import get_condition
from .render.outputs import control_file_name, read_outputs, region_map_name
from .sampler_names import DEFAULT_SAMPLER
from .scene import camera_to_dict, load_scene
from .text import terminal_safe
from .validate import check_camera_document

if TYPE_CHECKING:
    from PIL import Image

    from .generation import Generator
    from .generation.regional import RegionalPrompts
    from .render import RenderResult
    from .render.segmentation import SegMap
    from .scene import Scene

CAMERA_KEYS = ("position", "look_at", "fov_deg", "width", "height", "up")
LATER_FIELDS = (  # hashed when set
    "loras",
    "model_config",
    "controlnet_config",
    "init_image_sha256",
    "strength",
    "carry_from",
    "carry_strength",
    "control_windows",
)


@dataclass(frozen=True)
class Job:
    """One view of one scene to generate: everything that decides its pixels, as plain values.

    Parameters
    ----------
    scene : str or None
        The scene file (.sq.json); ``scene_sha256`` is its content's hash when planned, checked
        when run (a scene edited since planning fails the job instead of drawing something else).
        None only for a job whose control images are given (``reproduce`` of an image made from
        control images): it is drawn, never rendered, and ``camera_record`` is just its size.
    camera : str
        The view's name (a scene camera, ``auto`` or ``orbit_NN``); ``camera_record`` is the
        camera itself (as in a scene file's ``cameras``: position, look_at, fov_deg, width, height).
    prompt, negative_prompt, style, seed, num_images, steps, guidance_scale, control_start, control_end, sampler
        As :meth:`sq2img.generation.Generator.generate`; image ``i`` uses seed ``seed + i``.
    conditions : dict of str to float
        ControlNet units in order: condition name (:mod:`sq2img.render.conditions`) -> scale.
    control_windows : dict of str to [float, float]
        Units whose guidance window is their own: condition -> ``[start, end]`` (fractions of the
        denoising); the others use ``control_start`` / ``control_end``. Empty (the usual case) when
        every unit has the same window, which keeps the names of jobs planned before it existed.
    controlnets : dict of str to str
        ControlNet hub id or folder by condition; a condition not named uses the default one.
    model : str or None
        Base model, hub id, folder or single-file checkpoint (None: the default).
    loras : list of str
        LoRAs on the base model, each ``PATH_OR_ID[:WEIGHT]`` (:mod:`sq2img.generation.lora`).
    model_config, controlnet_config : str or None
        Config sources of a single-file base model / single-file ControlNets (None: inferred).
    encoding : {"disparity", "linear"}
        The depth condition's encoding.
    stem : str or None
        Output file prefix; None: ``<scene>_<camera>_<hash[:12]>``.
    init_image : str or None
        An image to start from (ControlNet img2img, :mod:`sq2img.generation.img2img`); like the
        scene, ``init_image_sha256`` is its file's hash when planned, checked when run.
    strength : float or None
        With ``init_image``, its denoising strength (None: the default, 0.75).
    carry_from : list of str
        Hashes of the jobs of its carry group drawn before it (:func:`carry_jobs`), in plan order:
        the job keeps what their images show of its surfaces and draws only the pixels seen for
        the first time (:func:`draw_carried`). Empty: drawn from noise alone.
    carry_strength : float
        With ``carry_from``, 0 to 1: how far the carried pixels are re-noised (0: pasted exactly).

    The fields are the job file's (flat JSON, named by its hash); :meth:`of` builds a job from the
    option values, and :meth:`model_spec`, :meth:`units` and :meth:`sampling` give them back, which
    is also how :meth:`check` checks them.
    """

    scene: str | None  # None: a job whose control images are given (reproduce), never rendered
    scene_sha256: str | None
    camera: str
    camera_record: dict
    prompt: str
    negative_prompt: str = ""
    style: str | None = None
    seed: int = 0
    num_images: int = SamplingOptions.num_images
    steps: int = SamplingOptions.steps
    guidance_scale: float = SamplingOptions.guidance_scale
    control_start: float = ControlUnit.start
    control_end: float = ControlUnit.end
    conditions: dict = field(default_factory=lambda: {"depth": ControlUnit.scale})
    controlnets: dict = field(default_factory=dict)
    control_windows: dict = field(default_factory=dict)
    model: str | None = None
    encoding: str = "disparity"
    stem: str | None = None
    loras: list = field(default_factory=list)
    model_config: str | None = None
    controlnet_config: str | None = None
    sampler: str = DEFAULT_SAMPLER
    init_image: str | None = None
    init_image_sha256: str | None = None
    strength: float | None = None
    carry_from: list = field(default_factory=list)
    carry_strength: float = 0.0

    @classmethod
    def of(
        cls,
        scene: str | None,
        scene_sha256: str | None,
        camera: str,
        camera_record: dict,
        models: ModelSpec,
        units: tuple,
        sampling: SamplingOptions,
        encoding: str = "disparity",
        stem: str | None = None,
    ) -> "Job":
        """A job from option values (not yet checked: :meth:`check`); an init image must be a file."""
        fields = job_fields(models, units, sampling)
        if sampling.init_image is not None:
            fields["init_image_sha256"] = file_sha256(fields["init_image"])
        return cls(scene, scene_sha256, camera, camera_record, encoding=encoding, stem=stem, **fields)

    def units(self) -> tuple[ControlUnit, ...]:
        """The job's ControlNet units, in order (checked)."""
        windows = {c: self.control_windows.get(c, (self.control_start, self.control_end)) for c in self.conditions}
        return tuple(
            ControlUnit(condition, self.controlnets.get(condition), scale, *windows[condition])
            for condition, scale in self.conditions.items()
        )

    def model_spec(
        self,
        device: str = "auto",
        dtype: str = "auto",
        cpu_offload: bool = False,
        offline: bool | None = None,
        record_paths: bool = False,
    ) -> ModelSpec:
        """What a worker must load to run the job, placed on ``device`` in ``dtype`` (checked)."""
        controlnets = {condition: self.controlnets.get(condition) for condition in self.conditions}
        return ModelSpec(
            self.model,
            controlnets,
            device,
            dtype,
            cpu_offload,
            offline,
            loras=tuple(self.loras),
            model_config=self.model_config,
            controlnet_config=self.controlnet_config,
            record_paths=record_paths,
        )

    def sampling(self, record_paths: bool = False) -> SamplingOptions:
        """The job's request at its camera's size, its init image read and checked (:func:`job_init_image`)."""
        return self._sampling(job_init_image(self, record_paths) if self.init_image is not None else None)

    def _sampling(self, init_image):
        return SamplingOptions(
            prompt=self.prompt,
            negative_prompt=self.negative_prompt,
            style=self.style,
            steps=self.steps,
            guidance_scale=self.guidance_scale,
            sampler=self.sampler,
            seed=self.seed,
            width=self.camera_record.get("width"),
            height=self.camera_record.get("height"),
            num_images=self.num_images,
            init_image=init_image,
            strength=self.strength,
        )

    def to_dict(self) -> dict[str, Any]:
        """The job as JSON-ready values (inverse of :meth:`from_dict`)."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "job") -> "Job":
        """A checked job from a dict (a job file line, a worker's message); errors name ``source`` and the key."""
        if not isinstance(data, dict):
            raise Sq2imgError(f"{source}: a job is a JSON object, got {type(data).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise Sq2imgError(f"{source}: unknown job key {unknown[0]!r}; known keys: {', '.join(sorted(known))}")
        required = ("scene", "scene_sha256", "camera", "camera_record", "prompt")
        missing = [name for name in required if data.get(name) is None]  # a job file's jobs render a scene
        if missing:
            raise Sq2imgError(f"{source}: the job has no {missing[0]!r}")
        job = cls(**data)
        job.check(source)
        return job

    def check(self, source: str = "job") -> "Job":
        """Refuse values the runner cannot use, naming the key; returns the job."""

        def fail(key, problem):
            raise Sq2imgError(f"{source}: `{key}` {problem}")

        for key in ("scene", "scene_sha256", "camera", "prompt"):
            value = getattr(self, key)
            if (value is not None or key in ("camera", "prompt")) and (not isinstance(value, str) or not value):
                fail(key, "must be a non-empty string")
        if not isinstance(self.camera_record, dict) or set(self.camera_record) - set(CAMERA_KEYS):
            fail("camera_record", f"must be a camera object with keys among {', '.join(CAMERA_KEYS)}")
        if self.scene is not None and "position" not in self.camera_record:
            fail("camera_record", "needs a position and look_at to render the scene from")
        if "position" in self.camera_record:  # checked as a scene's camera is: finite, bounded, whole sizes
            record = {k: v for k, v in self.camera_record.items() if not (k == "up" and v is None)}
            problems = check_camera_document(record, "camera_record")
            if problems:
                raise Sq2imgError(f"{source}: {problems[0]}")
        if self.style is not None and not isinstance(self.style, str):
            fail("style", f"must be a style preset's name or null, got {type(self.style).__name__}")
        if not isinstance(self.conditions, dict) or not self.conditions:
            fail("conditions", 'must map condition names to scales, e.g. {"depth": 1.0}')
        if (
            not isinstance(self.controlnets, dict)
            or set(self.controlnets) - set(self.conditions)
            or not all(value is None or isinstance(value, str) for value in self.controlnets.values())
        ):
            fail("controlnets", "must map conditions of `conditions` to ControlNet ids or folders")
        windows = self.control_windows
        if not isinstance(windows, dict) or set(windows) - set(self.conditions):
            fail("control_windows", 'must map conditions of `conditions` to [start, end], e.g. {"seg": [0.0, 0.5]}')
        if any(not isinstance(window, list | tuple) or len(window) != 2 for window in windows.values()):
            fail("control_windows", "must give each condition a [start, end] pair")
        if self.encoding not in ("disparity", "linear"):
            fail("encoding", f"must be disparity or linear, got {self.encoding!r}")
        if not isinstance(self.loras, list) or not all(isinstance(lora, str) for lora in self.loras):
            fail("loras", 'must be a list of "PATH_OR_ID[:WEIGHT]" strings')
        for key in ("model_config", "controlnet_config"):
            if getattr(self, key) is not None and not isinstance(getattr(self, key), str):
                fail(key, "must be a hub id or folder (a string)")
        if self.init_image is None and (self.strength is not None or self.init_image_sha256 is not None):
            fail("strength" if self.strength is not None else "init_image_sha256", "needs an `init_image`")
        for key in ("init_image", "init_image_sha256") if self.init_image is not None else ():
            if not isinstance(getattr(self, key), str) or not getattr(self, key):
                fail(key, "must be a non-empty string")
        if self.stem is not None:
            self._check_stem(fail)
        if "width" not in self.camera_record or "height" not in self.camera_record:
            fail("camera_record", "needs the image's width and height")
        self._check_carry(fail)
        try:
            for name in self.conditions:
                get_condition(name)
            self.units()
            self._sampling(self.init_image)  # the file is read when the job runs (job_init_image)
            for key in ("prompt", "negative_prompt"):
                parse_weights(check_prompt(getattr(self, key), key))  # type: ignore[arg-type]  # str: allow_none is off
            if "position" in self.camera_record:
                self.camera_object()
            self.model_spec()
        except (Sq2imgError, TypeError, ValueError) as exc:
            raise Sq2imgError(f"{source}: {exc}") from None
        return self

    def _check_stem(self, fail):
        """An output prefix is a plain file name: a job file's ``stem`` never writes outside OUT."""
        try:
            shown = check_plain_name(self.stem, "`stem`")
        except Sq2imgError:
            fail(
                "stem",
                f"{terminal_safe(repr(self.stem)[:80])} must be a plain file name (no folder, no control"
                " characters): images are written as OUT/images/<stem>_seed<n>.png",
            )
        longest = len(self.image_names()[-1].encode("utf-8", "surrogatepass")) if isinstance(self.seed, int) else 0
        if longest > MAX_NAME_BYTES:
            fail("stem", f"{shown} is too long: image file names may have at most {MAX_NAME_BYTES} bytes")

    def _check_carry(self, fail):
        hashes = self.carry_from
        if not isinstance(hashes, list) or not all(isinstance(h, str) and len(h) == 64 for h in hashes):
            fail("carry_from", "must list the hashes (64 hex digits) of the jobs it carries from")
        if len(set(hashes)) != len(hashes):
            fail("carry_from", "names a job twice")
        if hashes and self.init_image is not None:
            fail("carry_from", "and `init_image` do not combine: a carried view inpaints over earlier views")
        try:
            strength = check_strength(self.carry_strength, self.steps)
        except Sq2imgError as exc:
            fail("carry_strength", str(exc).removeprefix("carry_strength "))
        if strength and not hashes:
            fail("carry_strength", "needs `carry_from` (the jobs it carries from)")

    @functools.cached_property  # frozen: computed once
    def hash(self) -> str:
        """SHA-256 of the canonical JSON of everything that decides the pixels (not the scene's path)."""
        record = self.to_dict()
        record.pop("scene")  # the content hash stands for it: moving the scene folder keeps the names
        record.pop("init_image")  # so does the init image's
        for key in LATER_FIELDS:  # fields added later count only when set, so earlier jobs keep their names
            if not record[key]:
                record.pop(key)
        if record["sampler"] == DEFAULT_SAMPLER:
            record.pop("sampler")  # jobs planned before samplers could be chosen keep their names
        canonical = json.dumps(record, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
        return hashlib.sha256(canonical.encode()).hexdigest()

    @property
    def name(self) -> str:
        """The output file prefix."""
        return self.stem or f"{file_stem(self.scene, self.camera)}_{self.hash[:12]}"  # type: ignore[arg-type]  # a job without a scene file (an edit step) has a stem

    @property
    def view_name(self) -> str:
        """The prefix of the view's condition images: ``<scene>_<camera>_<hash[:12]>`` of scene, camera, encoding.

        Jobs that differ only in prompt, seed or sampling share their view's files.
        """
        record = [self.scene_sha256, self.camera_record, self.encoding]
        digest = hashlib.sha256(json.dumps(record, sort_keys=True).encode()).hexdigest()
        return f"{file_stem(self.scene, self.camera)}_{digest[:12]}"  # type: ignore[arg-type]  # views are of scene files

    @property
    def model_key(self) -> tuple:
        """What a worker must have loaded to run the job (jobs with one key share a pipeline)."""
        controlnets = tuple(sorted((k, v or "") for k, v in self.controlnets.items()))
        return (
            self.model,
            tuple(self.conditions),
            controlnets,
            tuple(self.loras),
            self.model_config,
            self.controlnet_config,
        )

    def camera_object(self) -> Camera:
        record = dict(self.camera_record)
        for key in ("position", "look_at", "up"):
            if record.get(key) is not None:
                record[key] = tuple(float(v) for v in record[key])
        camera = Camera(**record)
        check_size(int(camera.width), int(camera.height))
        return camera

    def image_names(self) -> list[str]:
        """The images' file names: ``<name>_seed<seed + i>.png``."""
        return [f"{self.name}_seed{self.seed + index}.png" for index in range(self.num_images)]


# -- planning ------------------------------------------------------------------------------------
def _shown(value, length=60):
    """``repr(value)`` escaped and cut for an error line."""
    text = repr(value)
    return terminal_safe(text if len(text) <= length else text[: length - 3] + "...")


def parse_camera_spec(spec: object) -> dict[str, Any]:
    """``"front"`` / ``"auto"`` / ``"all"`` / ``"orbit 8"`` -> keyword arguments of :func:`select_cameras`."""
    text = str(spec).strip()
    words = text.split()
    if len(words) == 2 and words[0] == "orbit":
        try:
            return {"orbit": int(words[1])}
        except ValueError:
            pass
        raise Sq2imgError(f"camera {_shown(spec)}: 'orbit N' needs a whole number of views, e.g. 'orbit 8'")
    if text == "auto":
        return {"view": "auto"}
    if text == "all":
        return {"all_cameras": True}
    if not text or len(words) != 1:
        raise Sq2imgError(f"camera {_shown(spec)}: use a scene camera's name, 'all', 'auto' or 'orbit N'")
    return {"names": [text]}


def plan(
    scenes: str | Path | Sequence[str | Path],
    cameras: Sequence[str | None] = (None,),
    prompts: Sequence[str | None] = (None,),
    styles: Sequence[str | None] = (None,),
    seeds: Sequence[int | None] = (None,),
    conditions: Sequence[dict[str, float]] = ({"depth": ControlUnit.scale},),
    size: tuple[int, int] | str | None = None,
    stem: Callable[..., str] | None = None,
    **options: Any,
) -> list[Job]:
    """The jobs of a grid: scenes x cameras x prompts x styles x seeds x condition sets, in that order.

    Parameters
    ----------
    scenes : str, Path or sequence of them
        Scene files; each is read (and hashed) once.
    cameras : sequence of str or None
        Each a scene camera name, ``all``, ``auto`` or ``orbit N`` (see :func:`parse_camera_spec`);
        None: the scene's first camera (the auto view when it has none).
    prompts, styles, seeds : sequences
        None entries take the scene's prompt / no style / the scene's seed (else 0).
    conditions : sequence of dict
        ControlNet unit sets, each ``{condition: scale}``.
    size : (width, height) or "WxH", optional
        Every view's size (multiples of 8); default each camera's rounded to a multiple of 8.
    stem : str, optional
        Output prefix for a plan of one scene and camera name per view (``render``): ``stem`` is
        then a function ``(scene_file, camera_name) -> str``.
    **options
        Further :class:`Job` fields (steps, guidance_scale, num_images, model, controlnets, ...).
        ``controlnets`` (condition -> id or folder) applies to each unit set that has the
        condition; a condition no set has is refused.

    Returns
    -------
    list of Job
    """
    if isinstance(scenes, (str, Path)):
        scenes = [scenes]
    controlnets = options.pop("controlnets", {})
    if isinstance(controlnets, dict):  # anything else is refused by Job.check, naming the key
        unused = sorted(set(controlnets) - {name for units in conditions for name in units})
        if unused:
            raise Sq2imgError(f"`controlnets` names {unused[0]!r}, which no set of `conditions` has")
    jobs = []
    for scene_file in scenes:
        scene, _ = scene_and_hash(scene_file)
        views: dict[str, Any] = {}
        for spec in cameras:
            chosen = parse_camera_spec(spec) if spec is not None else {}
            for name, camera in select_cameras(scene, size=size, source=str(scene_file), **chosen):
                views.setdefault(name, camera if size else camera.with_size(*round_size(camera.width, camera.height)))
        for prompt in prompts:
            for style in styles:
                for seed in seeds:
                    for units in conditions:
                        jobs += view_jobs(
                            scene_file,
                            views.items(),
                            prompt=prompt,
                            style=style,
                            seed=seed,
                            conditions=units,
                            controlnets=unit_controlnets(controlnets, units),
                            stem=stem and (lambda name, scene_file=scene_file: stem(scene_file, name)),
                            **options,
                        )
    return jobs


def unit_controlnets(controlnets: object, units: Iterable[str]) -> object:
    """The entries of ``controlnets`` (condition -> id or folder) for the conditions of ``units``;
    anything but a dict is returned as it is, for :meth:`Job.check` to refuse."""
    if not isinstance(controlnets, dict):
        return controlnets
    return {condition: choice for condition, choice in controlnets.items() if condition in units}


def view_jobs(
    scene_file: StrPath,
    views: Iterable[tuple[str, Camera]],
    prompt: str | None = None,
    seed: int | None = None,
    stem: Callable[[str], str | None] | None = None,
    **fields: Any,
) -> list[Job]:
    """One :class:`Job` per ``(camera name, Camera)`` of ``views`` (sizes as given), each checked.

    ``prompt``, ``negative_prompt`` and ``seed`` default to the scene's (seed 0 when unset);
    ``stem`` is None or a function of the camera name; ``fields`` are further :class:`Job` fields.
    """
    scene, digest = scene_and_hash(scene_file)
    prompt = prompt if prompt is not None else scene.prompt
    if not prompt:
        raise Sq2imgError(f'no prompt: pass `prompt` or set "prompt" in {scene_file}')
    seed = seed if seed is not None else (scene.seed if scene.seed is not None else 0)
    fields = {k: v for k, v in fields.items() if v is not None}
    fields.setdefault("negative_prompt", scene.negative_prompt or "")
    if fields.get("init_image") is not None:
        fields["init_image"] = str(fields["init_image"])
        fields["init_image_sha256"] = InitImage.from_file(fields["init_image"]).sha256  # readable, and its hash
    jobs = []
    for name, camera in views:
        check_size(camera.width, camera.height)
        job = Job(
            scene=str(scene_file),
            scene_sha256=digest,
            camera=name,
            camera_record=camera_to_dict(camera),
            prompt=prompt,
            seed=int(seed),
            stem=stem(name) if stem else None,
            **fields,
        )
        jobs.append(job.check(f"{scene_file} camera {name}"))
    return jobs


# -- running -------------------------------------------------------------------------------------
@dataclass
class View:
    """A job's rendered view: what :func:`draw` needs beside the generator."""

    job: Job | None  # None for an edit step's view
    result: "RenderResult"
    controls: dict  # condition -> PIL.Image, as written
    extra: dict  # the scene/camera/files part of the images' metadata
    regions: "RegionalPrompts | None"


def scene_and_hash(path: StrPath) -> "tuple[Scene, str]":
    """``(Scene, sha256)`` of a scene file, parsed once per file version (jobs of one scene share it)."""
    import os

    try:
        stat = os.stat(path)
    except OSError:
        stat = None  # load_scene says what is wrong
    key = (str(Path(path).resolve()), stat and (stat.st_mtime_ns, stat.st_size, stat.st_ino))
    return _parsed_scene(key, str(path))


@functools.lru_cache(maxsize=8)
def _parsed_scene(key, path):
    return load_scene(path), file_sha256(path)


def load_job_scene(job: Job) -> "Scene":
    """The job's scene, refusing a file whose content changed since the job was planned."""
    if job.scene is None or job.scene_sha256 is None:
        raise Sq2imgError("the job has no scene file to render (its control images were given)")
    scene, digest = scene_and_hash(job.scene)
    if digest != job.scene_sha256:
        raise Sq2imgError(
            f"{job.scene}: the scene changed since the job was planned (sha256 differs); plan the jobs again"
        )
    return scene


def render_scene_view(
    scene: "Scene",
    camera: Camera,
    camera_name: str,
    scene_file: StrPath | None,
    renderer: Renderer,
    conditions: Iterable[str],
    encoding: str = "disparity",
    seg_map: "SegMap | StrPath | dict[str, Any] | None" = None,
    **options: Any,
) -> View:
    """A :class:`View` (``job`` None) of one scene view: :func:`sq2img.generation.render_controls`."""
    return View(
        None,
        *render_controls(scene, camera, camera_name, scene_file, renderer, conditions, encoding, seg_map, **options),
    )


def render_view(
    job: Job,
    renderer: Renderer,
    seg_map: "SegMap | StrPath | dict[str, Any] | None" = None,
    record_paths: bool = False,
    preview: bool = True,
) -> View:
    """Render the job's view into its control images (nothing written): a :class:`View`."""
    scene = load_job_scene(job)
    view = render_scene_view(
        scene,
        job.camera_object(),
        job.camera,
        job.scene,
        renderer,
        job.conditions,
        job.encoding,
        seg_map,
        record_paths=record_paths,
        preview=preview,
    )
    view.job = job
    view.extra["job"] = {"sha256": job.hash, "name": job.name}
    return view


def prepare(
    job: Job,
    renderer: Renderer,
    out: StrPath,
    seg_map: "SegMap | StrPath | dict[str, Any] | None" = None,
    seg_map_name: str | None = None,
    record_paths: bool = False,
    view_files: bool = True,
) -> View:
    """Render the job's view and write its files into ``out``: a :class:`View`.

    ``view_files``: every file of the view (``render``'s flat layout, :func:`sq2img.render.write_outputs`:
    depth, instances, camera, conditions); False: its control images and region map only (an edit step).
    """
    view = render_view(job, renderer, seg_map, record_paths, preview=view_files)
    if view_files:
        write_outputs(view.result, out, job.name, job.encoding, tuple(job.conditions), seg_map)
        view.extra["control_images"] = {
            condition: control_file_name(job.name, condition) for condition in job.conditions
        }
    else:
        write_controls(view, out, job.name)
    view.extra["render"]["seg_map"] = seg_map_name if "seg" in job.conditions else None
    if view.regions is not None:  # per-object prompts: the label map goes beside the images
        view.extra["region_map"] = region_map_name(job.name)
        save_image(view.regions.image(), Path(out) / view.extra["region_map"])
    return view


def write_controls(view: View, out: StrPath, stem: str) -> dict[str, str]:
    """Write a view's control images as ``OUT/<stem>_control.png`` (depth), ``OUT/<stem>_<condition>.png``;
    their names, also recorded in the view's metadata (``control_images``)."""
    names = {condition: control_file_name(stem, condition) for condition in view.controls}
    for condition, name in names.items():
        save_image(view.controls[condition], Path(out) / name)
    view.extra["control_images"] = names
    return names


def job_init_image(job: Job, record_paths: bool = False) -> InitImage:
    """The job's init image (:class:`~sq2img.generation.InitImage`), refusing a file changed since planning."""
    init = InitImage.from_file(job.init_image, record_paths)  # type: ignore[arg-type]  # called for a job with one
    if init.sha256 != job.init_image_sha256:
        raise Sq2imgError(
            f"{job.init_image}: the init image changed since the job was planned (sha256 differs); plan the jobs again"
        )
    return init


def view_request(
    view: View, generator: "Generator", style: object = None
) -> tuple[SamplingOptions, tuple[ControlUnit, ...]]:
    """The job's request for a prepared view: ``(SamplingOptions, units)`` of :meth:`Generator.generate
    <sq2img.generation.Generator.generate>` (its init image read; ``style`` instead of the job's)."""
    job = cast(Job, view.job)  # a job's view: an edit step's (no job) is drawn by the edit session
    if tuple(generator.conditions) != tuple(job.conditions):
        raise Sq2imgError(
            f"the generator's ControlNets ({', '.join(generator.conditions)}) are not the job's"
            f" `conditions` ({', '.join(job.conditions)}); load one for them"
        )
    sampling = job.sampling(generator.record_paths)
    return (sampling.replace(style=style) if style else sampling), job.units()


def draw(view: View, generator: "Generator", progress: object = None, style: object = None) -> list:
    """The diffusers call of a prepared view: its images (PIL, with metadata attached).

    ``style``: a :class:`~sq2img.styles.Style` to use for the job's ``style`` name (default: the preset
    of that name in ``prompts/``).
    """
    sampling, units = view_request(view, generator, style)
    return generator.generate(
        view.controls, sampling, units=units, progress=progress, extra_metadata=view.extra, regions=view.regions
    )


def draw_many(views: list, generator: "Generator", batch_size: int = 1, progress: object = None) -> list:
    """The images of several prepared views (a list per view), up to ``batch_size`` images per diffusers
    call (:meth:`sq2img.generation.Generator.draw_calls`)."""
    calls = [
        generator.image_calls(view.controls, *view_request(view, generator), view.extra, None, view.regions)
        for view in views
    ]
    images = iter(generator.draw_calls([call for view_calls in calls for call in view_calls], progress, batch_size))
    return [[next(images) for _ in view_calls] for view_calls in calls]


def check_new_images(jobs: Iterable[Job], out: StrPath) -> None:
    """Refuse jobs whose images (``OUT/<name>_seed<n>.png``) an earlier run wrote: they are not replaced silently."""
    refuse_existing([Path(out) / name for job in jobs for name in job.image_names()])


def save_images(
    images: "Sequence[Image.Image]", job: Job, out: StrPath, names: Sequence[StrPath] | None = None
) -> list[Path]:
    """Write a job's images as ``OUT/<name>_seed<n>.png`` (or ``names``), atomically; their paths."""
    names = names or job.image_names()
    paths = [contained(out, str(name), "image name") for name in names]  # never outside OUT, even for a hand-made job
    return [save_image(image, path) for image, path in zip(images, paths, strict=True)]


def run(
    job: Job,
    renderer: Renderer,
    generator: "Generator",
    out: StrPath,
    progress: object = None,
    seg_map: "SegMap | StrPath | dict[str, Any] | None" = None,
) -> list[Path]:
    """Render, write the control images, generate and save one job into ``out``; the image paths."""
    view = prepare(job, renderer, out, seg_map)
    return save_images(draw(view, generator, progress), job, out)


def job_generator(
    job: Job,
    device: str = "auto",
    dtype: str = "auto",
    cpu_offload: bool = False,
    offline: bool | None = None,
    progress: bool = True,
) -> "Generator":
    """The process-wide generator a job needs (:func:`sq2img.generation.load_generator`)."""
    return load_generator(job.model_spec(device, dtype, cpu_offload, offline), progress=progress)


# -- views that agree: carrying earlier views' images into later ones ----------------------------
CARRY_SOURCES = ("all", "nearest")
"""Which earlier views a view carries from: ``all`` (nearest camera first, the others filling only
what is still missing) or ``nearest`` (the nearest camera's only)."""


@dataclass(frozen=True)
class CarrySource:
    """Images drawn before over one render, to carry into later views.

    Attributes
    ----------
    result : RenderResult
        The render they were drawn over (``depth``, ``instances``, ``instance_ids``, ``K``,
        ``camera_to_world``), or its files read back (:func:`sq2img.render.outputs.read_outputs`).
    scene : sq2img.scene.Scene
        The scene rendered (objects are matched by id, so it may be an earlier version of the target's).
    images : list of PIL.Image
        The images; a view's image ``i`` carries from image ``i`` (from the only one when there is one).
    names : list of str
        Their file names, recorded by the carried images as their sources (which must lie beside them).
    """

    result: "RenderResult"
    scene: object
    images: list
    names: list

    def pick(self, index: int) -> tuple:
        """``(image, name)`` that a view's image ``index`` carries from."""
        index = index if len(self.images) > 1 else 0
        return self.images[index], self.names[index]


def view_source(view: View, images: list, paths: list) -> CarrySource:
    """A drawn view as a :class:`CarrySource`: its render, its job's scene, its images and their file names."""
    return CarrySource(
        view.result, load_job_scene(cast(Job, view.job)), list(images), [Path(path).name for path in paths]
    )


def carry_order(view: View, earlier: "Sequence[View | CarrySource]") -> list[int]:
    """Indices of ``earlier`` views (or :class:`CarrySource` s), nearest camera (by position, metres) first;
    ties keep their order."""
    import numpy as np

    here = np.asarray(view.result.camera_to_world)[:3, 3]
    distances = [float(np.linalg.norm(np.asarray(e.result.camera_to_world)[:3, 3] - here)) for e in earlier]
    return sorted(range(len(earlier)), key=lambda i: (distances[i], i))


def carried_layers(view: View, sources: list, carry_sources: str = CARRY_SOURCES[0]) -> list:
    """What ``view`` carries from ``sources``: per image of its job, its layer and the sources it used.

    Parameters
    ----------
    view : View
        The view to draw (its render, ``view.result``; its job's scene).
    sources : list of CarrySource
        Images drawn before it (:func:`view_source`, :func:`image_carry_sources`).
    carry_sources : {"all", "nearest"}
        See :data:`CARRY_SOURCES`.

    Returns
    -------
    list of ((H, W, 4) uint8 or None, list of int)
        Per image, the carried layer (:func:`sq2img.edit.carry.carried_layer`; None when nothing
        was carried) and the indices into ``sources`` of those that gave it pixels, in the order used.
    """
    import numpy as np

    if carry_sources not in CARRY_SOURCES:
        raise Sq2imgError(f"`carry_sources` must be one of {', '.join(CARRY_SOURCES)}, got {carry_sources!r}")
    scene = load_job_scene(cast(Job, view.job))
    order = carry_order(view, sources)[: 1 if carry_sources == "nearest" else None]
    results = []
    for index in range(cast(Job, view.job).num_images if sources else 0):
        layer, used = None, []
        for number in order:
            source = sources[number]
            pixels = np.asarray(source.pick(index)[0].convert("RGB"))
            found = carried_layer(carry(pixels, source.result, source.scene, view.result, scene))
            fresh = found[..., 3] > 0 if layer is None else (found[..., 3] > 0) & (layer[..., 3] == 0)
            if fresh.any():
                layer = found if layer is None else np.where(fresh[..., None], found, layer)
                used.append(number)
        results.append((layer, used))
    return results


def draw_carried(
    view: View,
    generator: "Generator",
    out: StrPath,
    sources: list,
    strength: float = 0.0,
    carry_sources: str = CARRY_SOURCES[0],
    progress: object = None,
) -> list:
    """A view's images drawn over what it carries from ``sources``: only the pixels none of them showed
    are generated, with the region lock's inpainting (:func:`sq2img.edit.lock.regenerate`).

    Its layers are written as ``OUT/<image stem>_carried.png`` and its record's ``carry`` names the
    sources' images (which must lie beside its images for ``reproduce``). A view that carries
    nothing is drawn as :func:`draw` draws it. ``strength`` in [0, 1] re-noises the carried pixels
    that much (0: pasted exactly; checked by the caller, :func:`sq2img.edit.carry.check_strength`).
    """
    import numpy as np
    from PIL import Image

    carried = carried_layers(view, sources, carry_sources)
    if not any(layer is not None for layer, _ in carried):
        return draw(view, generator, progress=progress)
    job = cast(Job, view.job)  # a job's view (carried views are jobs' views)
    size = (int(job.camera_record["width"]), int(job.camera_record["height"]))
    empty = np.zeros((size[1], size[0], 4), np.uint8)
    layers = [layer if layer is not None else empty for layer, _ in carried]
    picked = [[sources[number].pick(index) for number in used] for index, (_, used) in enumerate(carried)]
    names = [[name for _, name in chosen] for chosen in picked]
    hashes = [[image_sha256(image) for image, _ in chosen] for chosen in picked]
    layer_names = [f"{Path(name).stem}_carried.png" for name in job.image_names()]
    view.extra["carry"] = carry_record(names, hashes, layers, layer_names, strength)
    for layer, name in zip(layers, layer_names, strict=True):
        save_image(Image.fromarray(layer), Path(out) / name)
    sampling, units = view_request(view, generator)
    return regenerate(
        generator,
        [Image.new("RGB", size) for _ in layers],
        view.controls,
        np.ones((size[1], size[0]), bool),
        sampling,
        units=units,
        feather_px=0,
        extra_metadata=view.extra,
        regions=view.regions,
        layers=layers,
        carry_strength=strength,
        progress=progress,
    )


def draw_views(
    views: Sequence[View],
    generator: "Generator",
    out: StrPath,
    progress: object = None,
    carry: bool = False,
    carry_strength: float = 0.0,
    carry_sources: str = "all",
    given: "Sequence[CarrySource]" = (),
) -> list[list[Path]]:
    """Draw and save prepared views in order: the per-view loop of ``render``. Their image paths, a list per view.

    With ``carry``, each view after the first keeps what earlier views' images show of its surfaces
    (:func:`draw_carried`; views of one scene file) and draws only the pixels seen for the first
    time. ``given`` (:class:`CarrySource` s, e.g. :func:`image_carry_sources`) are images drawn
    before, by another run: every view carries from them too (first of all when none is nearer).
    ``carry_strength`` in [0, 1] re-noises the carried pixels that much (0: pasted exactly).
    """
    if carry or given:
        carry_strength = check_strength(carry_strength, cast(Job, views[0].job).steps if views else 1)
    if carry:
        scenes = {cast(Job, view.job).scene for view in views}
        if len(scenes) > 1:
            raise Sq2imgError(f"`carry` carries between views of one scene, got {len(scenes)} scene files")
    written, sources = [], list(given)
    for view in views:
        if sources:
            images = draw_carried(view, generator, out, sources, carry_strength, carry_sources, progress)
        else:
            images = draw(view, generator, progress=progress)
        written.append(save_images(images, cast(Job, view.job), out))
        if carry:
            sources.append(view_source(view, images, written[-1]))
    return written


def carry_group(job: Job) -> str:
    """What the jobs of one carry group share: everything but the camera (and the carry itself).

    One scene version, prompt, style, seed, image count, models, sampling and ControlNet units:
    the views of one scene that should agree. As canonical JSON.
    """
    record = job.to_dict()
    for key in ("scene", "camera", "camera_record", "stem", "carry_from", "carry_strength"):
        record.pop(key)
    return json.dumps(record, sort_keys=True, separators=(",", ":"))


def carry_jobs(jobs: list, strength: float = 0.0) -> list:
    """``jobs`` (in plan order) that carry: each carries from the jobs of its :func:`carry_group` before it.

    The first job of a group is drawn from noise, as without carrying (the same job); each later
    one gets ``carry_from`` (the earlier ones' hashes) and ``carry_strength``. As ``render --carry``
    does for its views, so a batch's views of one scene agree. Repeated jobs stay repeated.
    """
    groups: dict = {}
    carried: dict = {}
    out: list = []
    for job in jobs:
        plain = dataclasses.replace(job, carry_from=[], carry_strength=0.0)
        if plain.hash not in carried:
            earlier = groups.setdefault(carry_group(plain), [])
            carried[plain.hash] = (
                dataclasses.replace(plain, carry_from=list(earlier), carry_strength=strength).check(
                    f"{job.scene} camera {job.camera}"
                )
                if earlier
                else plain
            )
            earlier.append(carried[plain.hash].hash)
        out.append(carried[plain.hash])
    return out


# -- carrying an image drawn earlier (by another run) into a render ------------------------------
def image_carry_sources(
    image_paths: Iterable[StrPath], scene_file: StrPath, sampling: SamplingOptions, parameter: str = "carry_from"
) -> list:
    """Images drawn earlier as :class:`CarrySource` s for views of ``scene_file`` drawn with ``sampling``.

    Each image needs its sq2img record, the scene it was drawn from (``scene_file`` itself when
    unchanged, else the recorded scene file beside the image) and its render: the render's files
    beside it (``<view>_depth.npy``, ``_instances.png``, ``_instances.json``, ``_camera.json``, as
    ``render`` writes them), else re-rendered from that scene and the recorded camera.

    Raises
    ------
    Sq2imgError
        One line naming ``parameter`` and the image: no sq2img metadata; drawn from given control
        images; another style, prompt or negative prompt than ``sampling``'s; its scene not found or
        sharing no object with ``scene_file``'s; its render files not those it was drawn over.
    """
    return [image_carry_source(path, scene_file, sampling, parameter) for path in image_paths]


def image_carry_source(
    image_path: StrPath, scene_file: StrPath, sampling: SamplingOptions, parameter: str = "carry_from"
) -> CarrySource:
    """One image of :func:`image_carry_sources`."""
    path = Path(image_path)
    try:
        record = read_record(path)
    except Sq2imgError as exc:
        raise Sq2imgError(f"{exc}; `{parameter}` takes an image sq2img drew, with its metadata") from None
    if record.scene is None or record.camera is None or record.render is None:
        raise Sq2imgError(
            f"{path}: drawn from given control images, not from a scene, so it has no geometry to carry;"
            f" `{parameter}` takes an image sq2img rendered from a scene"
        )
    check_same_look(record, sampling, path, parameter)
    source_file = _carry_source_scene(record, path, scene_file, parameter)
    source_scene, target_scene = scene_and_hash(source_file)[0], scene_and_hash(scene_file)[0]
    if not set(source_scene.ids) & set(target_scene.ids):
        raise Sq2imgError(
            f"{path}: its scene's objects ({', '.join(list(source_scene.ids)[:4])}) are none of {scene_file}'s"
            f" ({', '.join(list(target_scene.ids)[:4])}), so nothing can be carried; drop `{parameter}` or carry"
            " from an image of this scene"
        )
    with open_image(path, "carry source") as opened:
        image = opened.convert("RGB")
    result = _carry_source_render(record, path, source_scene, image, parameter)
    return CarrySource(result, source_scene, [image], [path.name])


def check_same_look(
    record: ImageRecord, sampling: SamplingOptions, image_path: StrPath, parameter: str = "carry_from"
) -> None:
    """Refuse carrying an image drawn with another style, prompt or negative prompt than ``sampling``'s."""
    options = record.options
    for key, theirs, ours in (
        ("style", options.get("style"), sampling.style_name),
        ("prompt", options.get("prompt") or "", sampling.prompt),
        ("negative prompt", options.get("negative_prompt") or "", sampling.negative_prompt),
    ):
        if (theirs or None) != (ours or None):
            shown = [terminal_safe(repr(value)[:60]) if value else "none" for value in (theirs, ours)]
            raise Sq2imgError(
                f"{image_path}: drawn with {key} {shown[0]}, this render with {shown[1]}: carrying across a"
                f" {key} change mixes two looks; drop `{parameter}` or use the same {key}"
            )


def _carry_source_scene(record, image_path, scene_file, parameter):
    """The scene file a source image was drawn from: ``scene_file`` when it is that scene, else the recorded
    one beside the image."""
    recorded = record.scene
    candidates = [Path(scene_file)]
    if isinstance(recorded.get("file"), str) and recorded["file"]:
        candidates.append(contained(image_path.parent, recorded["file"], "recorded scene file"))
    for candidate in candidates:
        if candidate.is_file() and file_sha256(candidate) == recorded.get("sha256"):
            return candidate
    name = terminal_safe(recorded.get("file") or "(no name recorded)")
    raise Sq2imgError(
        f"{image_path}: drawn from the scene {name} (sha256 {str(recorded.get('sha256'))[:12]}), which is neither"
        f" {scene_file} nor beside the image; put that scene file beside it to use it with `{parameter}`"
    )


def _carry_source_render(record, image_path, scene, image, parameter):
    """A source image's render: its files beside it, else rendered again; checked against the image and record."""
    stem = (record.extra.get("job") or {}).get("name")
    result = None
    if isinstance(stem, str) and stem:
        contained(image_path.parent, f"{stem}_camera.json", "recorded view name")  # a plain name
        result = read_outputs(image_path.parent, stem)
    where = f"its render files {stem}_*" if result is not None else "its view rendered again"
    if result is None:
        with Renderer(record.render.get("backend")) as renderer:
            result = renderer.render(scene, record.view_camera(), preview=False, normals=False)
    shown = [entry["id"] for entry in result.instance_ids]
    if shown != list(scene.ids):
        raise Sq2imgError(
            f"{image_path}: {where} show objects {shown[:4]}, its scene has {list(scene.ids)[:4]}: not the render it"
            f" was drawn over; restore them, or delete them to render the view again, or drop `{parameter}`"
        )
    depth = result.depth.shape
    if depth != (image.height, image.width) or result.instances.shape != depth:
        raise Sq2imgError(
            f"{image_path}: {where} are {depth[1]}x{depth[0]}, the image {image.width}x{image.height}: not the render"
            f" it was drawn over; restore them, or delete them to render the view again, or drop `{parameter}`"
        )
    _check_source_depth(record, result, image_path, where, parameter)
    return result


def _check_source_depth(record, result, image_path, where, parameter):
    """The depth must give the depth control image the image was drawn with (its recorded pixel hash)."""
    unit = next((unit for unit in record.controlnets if unit.get("condition") == "depth"), None)
    if unit is None:
        return  # drawn without a depth unit: the instances and size were checked
    (control,) = condition_images(result, ("depth",), record.render.get("encoding", "disparity")).values()
    if image_sha256(control) != unit.get("control_sha256"):
        raise Sq2imgError(
            f"{image_path}: {where} give another depth than the one it was drawn with (its depth control image"
            f" differs); restore them, or delete them to render the view again, or drop `{parameter}`"
        )


def job_fields(models: ModelSpec, units: tuple, sampling: SamplingOptions) -> dict:
    """The :class:`Job` fields of option values (beside scene, camera, encoding and stem).

    Units with the first unit's guidance window share ``control_start`` / ``control_end``; the
    others' windows are ``control_windows``. The models' placement is the worker's.
    """
    first = units[0]
    windows = {
        unit.condition: [unit.start, unit.end] for unit in units if (unit.start, unit.end) != (first.start, first.end)
    }
    controlnets = {**models.controlnets, **{unit.condition: unit.model for unit in units if unit.model}}
    return {
        "prompt": sampling.prompt,
        "negative_prompt": sampling.negative_prompt,
        "style": sampling.style_name,
        "seed": sampling.seed,
        "num_images": sampling.num_images,
        "steps": sampling.steps,
        "guidance_scale": sampling.guidance_scale,
        "control_start": units[0].start,
        "control_end": units[0].end,
        "conditions": {unit.condition: unit.scale for unit in units},
        "control_windows": windows,
        "controlnets": {condition: str(choice) for condition, choice in controlnets.items() if choice},
        "model": models.model,
        "loras": [f"{lora.source}:{lora.weight}" for lora in models.loras],
        "model_config": models.model_config,
        "controlnet_config": models.controlnet_config,
        "sampler": sampling.sampler,
        **(
            {"init_image": str(sampling.init_image), "strength": sampling.strength}
            if sampling.init_image is not None
            else {}
        ),
    }
