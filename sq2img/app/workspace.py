"""What the app does beside editing: loading scenes, views, control images, GLB, downloads, rendering.

A :class:`Workspace` is the app's server side: the folder it lists scenes from, the one output
folder it writes (renders, downloads, the GLB shown, and Gradio's own uploads and cache, see
:mod:`sq2img.app.ui`; one subfolder per page session, :mod:`sq2img.app.sessions`), the model
options it was started with, one renderer and the process-wide generator. Its methods are the
functions behind the page's widgets, over :class:`AppState` values, and need no browser.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import secrets
import threading
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar, cast

import numpy as np

from ..camera import gltf_from_scene, view_from_angles
from ..edit import Step
from ..edit.lock import DEFAULT_MARGIN, mask_picture
from ..edit.session import RenderedStep, layer_path, render_step
from ..errors import Sq2imgError
from ..generation import check_size, condition_images, load_generator, round_size
from ..generation.options import ControlUnit, ModelSpec, SamplingOptions
from ..interop import export_scene
from ..io import atomic_path
from ..limits import SEED_RANGE, check_number, denoising_steps
from ..metadata import METADATA_KEY, file_sha256, save_image
from ..record import read_record
from ..render import Renderer, parse_size
from ..render.conditions import CONDITIONS
from ..scene import dumps_scene, load_scene, save_scene
from ..styles import get_style
from ..text import terminal_safe
from ..views import draw, job_fields, prepare, save_images, view_jobs
from . import KEEP_HOURS
from .progress import RenderProgress
from .sessions import Sessions
from .state import AppState, object_centre, selector, with_lines
from .uploads import decompose_file

if TYPE_CHECKING:
    from concurrent.futures import Future

    from ..camera import Camera
    from ..scene import Scene

_T = TypeVar("_T")

PREVIEW_CONDITIONS = ("depth", "normal", "seg")
ORBIT = "orbit"
"""The camera choice of the azimuth / elevation / distance / fov sliders (beside the scene's cameras)."""
MAX_APP_SIDE = 2048
"""Largest image side the page renders (an interactive view; bigger ones are for ``sq2img render``)."""
SCENE_SUFFIX = ".sq.json"
MAX_SESSIONS = 16
"""Pages whose last render is kept for the region lock."""
"""Default age after which a session folder nobody used is removed (``sq2img app --keep-sessions``)."""
RENDER_THREADS = 4
"""Renders a server runs or holds at once (one draws, the others wait their turn, each stoppable)."""


@dataclass(frozen=True)
class View:
    """Where the page looks from: a scene camera's name or :data:`ORBIT` with its angles."""

    camera: str = ORBIT
    azimuth: float = -60.0
    elevation: float = 30.0
    distance: float = 1.05
    fov: float = 50.0
    size: str = "512x512"


@dataclass(frozen=True)
class RenderSettings:
    """The render panel: what :class:`sq2img.views.Job` gets beside the scene and camera."""

    prompt: str = ""
    negative_prompt: str = ""
    style: str | None = None
    seed: int | None = None  # None: a random one, shown after the render
    steps: int = SamplingOptions.steps
    guidance_scale: float = SamplingOptions.guidance_scale
    conditions: dict = field(default_factory=lambda: {"depth": 1.0})  # condition -> ControlNet strength
    lock: bool = False
    carry: bool = False  # region lock that also carries the moved objects' pixels (sq2img edit --carry)
    sampler: str = SamplingOptions.sampler
    num_images: int = SamplingOptions.num_images
    control_start: float = ControlUnit.start  # the window of every unit not in control_windows
    control_end: float = ControlUnit.end
    control_windows: dict = field(default_factory=dict)  # condition -> (start, end): a unit's own window
    init_image: str | None = None  # a file to start from (img2img)
    strength: float | None = None  # its denoising strength (None: the default)


@dataclass(frozen=True)
class Restored:
    """The settings an sq2img PNG records, as the page's fields (:meth:`Workspace.restore_image`).

    ``state`` is the recorded scene (an example, or an example with the recorded app edits
    replayed), checked by SHA-256; None when the page has no such scene, and ``scene_note`` says
    which one it needs.
    """

    state: AppState | None
    scene_note: str
    prompt: str
    negative_prompt: str
    seed: int
    sampler: str
    steps: int
    guidance_scale: float
    size: str
    camera: str
    conditions: dict  # condition -> strength
    control_windows: dict  # condition -> (start, end)


@dataclass
class Preview:
    """One view of the current scene: the shaded preview, control images and the instance map (for picking)."""

    camera_name: str
    camera: object
    preview: object  # PIL.Image
    controls: dict  # condition -> PIL.Image
    instances: np.ndarray  # (H, W) uint16, 0 background, k: instance_ids[k - 1]
    instance_ids: list[str]


def _random_seed():
    return secrets.randbelow(SEED_RANGE[1] - 64)


class Workspace:
    """The app's folders, model options, renderer and generator.

    Parameters
    ----------
    scenes : path
        Folder whose ``*.sq.json`` files the page offers as examples.
    out : path
        The only folder the app writes (one subfolder per page session).
    models : ModelSpec, optional
        The base model, the ControlNet of each condition that has one chosen (others: the
        family's default), LoRAs, device, dtype, offload (:class:`~sq2img.generation.options.ModelSpec`).
        A render uses the spec's ControlNets of its conditions.
    gl : str or None
        The renderer's backend (:class:`sq2img.render.Renderer`).
    keep_hours : float
        Age after which a page session's folder nobody used is removed (:attr:`sessions`).
    """

    def __init__(
        self,
        scenes: str | os.PathLike[str],
        out: str | os.PathLike[str],
        models: ModelSpec | None = None,
        gl: str | None = None,
        keep_hours: float = KEEP_HOURS,
    ) -> None:
        self.scenes = Path(scenes).resolve()
        self.out = Path(out).resolve()
        self.models = models or ModelSpec()
        self.gl = gl
        self._renderer: Renderer | None = None
        # GL contexts belong to a thread: every render runs in this one thread, one at a time
        self._gl = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sq2img-app-gl")
        self.generator = None  # the last one used (the process-wide one of load_generator)
        self._loading = threading.Lock()  # one pipeline load at a time (the warm-up's or a render's)
        # session token -> the last render (edit.session.RenderedStep), latest last
        self._previous: OrderedDict = OrderedDict()
        self._drawing = threading.Lock()  # one render draws at a time (one pipeline); the others wait, stoppable
        self._renders = ThreadPoolExecutor(max_workers=RENDER_THREADS, thread_name_prefix="sq2img-app-render")
        self._running: dict = {}  # session token -> RenderProgress of its render
        self._clients: dict = {}  # Gradio session (a browser tab) -> the session token it renders for
        self._running_lock = threading.Lock()
        self.sessions = Sessions(self.out, keep_hours, busy=lambda: list(self._running))

    # -- files -------------------------------------------------------------------------------
    def conditions(self) -> list[str]:
        """The conditions the page offers: depth (its default ControlNet) and those given a ControlNet."""
        return [c for c in CONDITIONS if c == "depth" or self.models.controlnets.get(c)]

    def examples(self) -> list[str]:
        """The scene files offered, by file name."""
        if not self.scenes.is_dir():
            return []
        return sorted(p.name for p in self.scenes.iterdir() if p.name.endswith(SCENE_SUFFIX) and p.is_file())

    # -- loading -----------------------------------------------------------------------------
    def load_example(self, name: str | None) -> AppState:
        """The state of a scene of :meth:`examples` (``name`` must be one of them: nothing else is read)."""
        if not name:
            raise Sq2imgError(f"choose an example scene in the list first ({', '.join(self.examples())})")
        if name not in self.examples():
            raise Sq2imgError(f"unknown example {str(name)[:80]!r}; choose one of {', '.join(self.examples())}")
        return AppState.loaded(load_scene(self.scenes / name), name)

    def load_upload(
        self,
        path: str | os.PathLike[str] | None,
        original_name: str | None = None,
        up: str = "z",
        objects: str = "auto",
    ) -> AppState:
        """The state of an uploaded file: a ``.sq.json`` scene, or a point cloud / mesh decomposed into one.

        Decomposition shows tqdm progress (the page mirrors it); ``up`` is the cloud's up axis and
        ``objects`` (one of :data:`~sq2img.app.uploads.UPLOAD_OBJECTS`) how it splits into objects; the state's ``note``
        says how it did.
        """
        if not path:
            raise Sq2imgError("no file uploaded")
        path = Path(path)
        name = Path(original_name or path.name).name
        try:
            if name.endswith(SCENE_SUFFIX) or path.name.endswith(SCENE_SUFFIX):
                scene = load_scene(path)
                return AppState.loaded(scene, name if name.endswith(SCENE_SUFFIX) else path.name)
            scene, note = decompose_file(path, up, objects)
            return AppState.loaded(scene, Path(name).stem + SCENE_SUFFIX, note.replace(str(path), name))
        except Sq2imgError as exc:  # said with the file's name, not the server's upload path
            raise Sq2imgError(str(exc).replace(str(path), name)) from None

    def restore_image(self, path: str | Path, original_name: str | None = None) -> Restored:
        """The :class:`Restored` settings of a PNG that sq2img drew (its record: :func:`sq2img.record.read_record`)."""
        name = Path(original_name or path).name
        try:
            record = read_record(path)
        except Sq2imgError as exc:  # said with the file's name, not the server's upload path
            raise Sq2imgError(str(exc).replace(str(path), name)) from None
        options = record.options
        state, note = self._recorded_state(record)
        camera = (record.camera or {}).get("name")
        units = record.units()
        return Restored(
            state=state,
            scene_note=note,
            prompt=record.prompt,
            negative_prompt=record.negative_prompt,
            seed=int(options["seed"]),
            sampler=options.get("sampler") or SamplingOptions.sampler,
            steps=int(options["steps"]),
            guidance_scale=float(options["guidance_scale"]),
            size=f"{options['width']}x{options['height']}",
            camera=cast(str, camera) if state is not None and camera in state.scene.cameras else ORBIT,
            conditions={unit.condition: unit.scale for unit in units},
            control_windows={unit.condition: (unit.start, unit.end) for unit in units},
        )

    def _recorded_state(self, record):
        """``(AppState or None, note)``: the image's scene among the examples, by SHA-256, edits replayed."""
        scene = record.scene or {}
        if not scene.get("sha256"):
            return None, "it was drawn from control images, not a scene"

        def digest(scene):  # the app draws a scene as save_scene writes it
            return hashlib.sha256(dumps_scene(scene).encode()).hexdigest()

        wanted, examples = scene["sha256"], self.examples()
        for example in sorted(examples, key=lambda e: e != scene.get("file")):  # the recorded name first
            if file_sha256(self.scenes / example) == wanted:
                return self.load_example(example), f"scene {example}"
            if example == scene.get("file") and digest((state := self.load_example(example)).base) == wanted:
                return state, f"scene {example}"
        edit = record.edit or {}
        base = edit.get("base")
        if edit.get("app") and base in examples:
            state = self.load_example(base)
            if digest(state.base) == edit.get("base_sha256"):
                try:
                    state = with_lines(state, [str(line) for line in edit.get("commands", [])])
                except Sq2imgError:
                    state = None
                if state is not None and digest(state.scene) == wanted:
                    return state, f"scene {base} with its {len(state.lines)} edits"
        needed = terminal_safe(str(scene.get("file") or "(unnamed)"))
        hint = " (the app's 'edited scene' download of that render)" if edit.get("app") else ""
        return (
            None,
            f"it needs the scene {needed}{hint}, sha256 {wanted[:12]}: upload it or add it to the scenes folder",
        )

    # -- views -------------------------------------------------------------------------------
    def renderer(self) -> Renderer:
        """The app's renderer; only for functions run by :meth:`on_gl_thread`."""
        if self._renderer is None:
            self._renderer = Renderer(self.gl)  # type: ignore[arg-type]  # None: resolve_backend chooses
        return self._renderer

    def on_gl_thread(self, function: Callable[..., _T], *args: Any) -> _T:
        """``function(renderer, *args)`` run in the app's GL thread; its result (or its exception)."""
        return self._gl.submit(lambda: function(self.renderer(), *args)).result()

    def close(self) -> None:
        def release(renderer):
            renderer.close()
            self._renderer = None

        for progress in list(self._running.values()):
            progress.stop()
        self._renders.shutdown(wait=True)
        if self._renderer is not None:
            self.on_gl_thread(release)
        self._gl.shutdown()

    def camera(self, state: AppState, view: View) -> tuple[str, Camera]:
        """``(name, Camera)`` of ``view`` for the current scene, at the view's size (multiples of 8)."""
        scene = state.require_scene()
        width, height = parse_size(view.size)
        if max(width, height) > MAX_APP_SIDE:
            raise Sq2imgError(f"image size {width}x{height}: the app renders at most {MAX_APP_SIDE} pixels a side")
        check_size(width, height)
        if view.camera in scene.cameras:
            return view.camera, scene.cameras[view.camera].with_size(width, height)
        if view.camera != ORBIT:
            raise Sq2imgError(f"unknown camera {str(view.camera)[:80]!r}; use {ORBIT} or one of the scene's cameras")
        frame = state.base if state.base is not None and state.base.objects else scene
        if not frame.objects:
            raise Sq2imgError("the scene has no objects to look at: add one, or choose a scene camera")
        azimuth = check_number(view.azimuth, "azimuth", -360, 360)
        elevation = check_number(view.elevation, "elevation", -89, 89)
        distance = check_number(view.distance, "distance", 0.2, 10)
        fov = check_number(view.fov, "fov", 5, 120)
        camera = view_from_angles(frame.bounds(), scene.up, azimuth, elevation, width, height, fov, distance)
        return ORBIT, camera

    def preview(self, state: AppState, view: View) -> Preview:
        """A :class:`Preview` of the current scene from ``view``."""
        from PIL import Image

        name, camera = self.camera(state, view)
        result = self.on_gl_thread(lambda renderer: renderer.render(state.scene, camera))
        controls = condition_images(result, PREVIEW_CONDITIONS)
        ids = [entry["id"] for entry in result.instance_ids]
        return Preview(name, camera, Image.fromarray(result.color), controls, result.instances, ids)

    @staticmethod
    def object_at(preview: Preview | None, x: float, y: float) -> str | None:
        """The id of the object drawn at pixel ``(x, y)`` of a preview, or None for the background."""
        if preview is None:
            return None
        height, width = preview.instances.shape
        x, y = int(x), int(y)
        if not (0 <= x < width and 0 <= y < height):
            return None
        index = int(preview.instances[y, x])
        return preview.instance_ids[index - 1] if index else None

    def export_glb(self, state: AppState, token: str) -> Path | None:
        """The current scene as a GLB in the session folder (for the 3D view); None for an empty scene."""
        scene = state.require_scene()
        if not scene.objects:
            return None
        return export_scene(scene, self.sessions.folder(token) / "scene.glb", resolution=24)

    def downloads(self, state: AppState, token: str) -> tuple[Path, Path]:
        """``(script.sqe, scene.sq.json)`` of the current state, written into the session folder."""
        folder = self.sessions.folder(token)
        state.require_scene()
        stem = state.name.removesuffix(SCENE_SUFFIX) or "scene"
        script, edited = folder / f"{stem}_edits.sqe", folder / f"{stem}_edited{SCENE_SUFFIX}"  # edited or not
        with atomic_path(script) as tmp:
            tmp.write_text(state.script, encoding="utf-8")
        save_scene(cast("Scene", state.scene), edited)  # require_scene passed above
        return script, edited

    # -- rendering ---------------------------------------------------------------------------
    def warm_up(self) -> threading.Thread:
        """Load the depth pipeline in a background thread, so the first render does not wait for it.

        A model that cannot be loaded is reported by the render that needs it, in the page.
        """

        def load():
            try:
                self._generator()
            except Exception:  # noqa: BLE001 (said by the first render instead)
                pass

        thread = threading.Thread(target=load, name="sq2img-app-warm-up", daemon=True)
        thread.start()
        return thread

    def _generator(self, job=None):
        """The process-wide generator of ``job`` (placed as :attr:`models` says); None: the depth one."""
        models = self.models
        if job is None:
            spec = models.replace(controlnets={"depth": models.controlnets.get("depth")})
        else:
            spec = job.model_spec(models.device, models.dtype, models.cpu_offload, models.offline)
        with self._loading:
            self.generator = load_generator(spec, progress=False)
        return self.generator

    def start_render(
        self, state: AppState, view: View, settings: RenderSettings, token: str, client: str | None = None
    ) -> tuple[Future[tuple[list[Path], dict[str, Any], int]], RenderProgress]:
        """:meth:`render` in a render thread: ``(Future, RenderProgress)``; one render per session at a time.

        ``client`` is the browser tab's id (Gradio's session hash): :meth:`stop_client` stops its render.
        """
        progress = RenderProgress()
        with self._running_lock:
            if token in self._running:
                raise Sq2imgError("this page's render is still running: wait for it, or press Stop")
            self._running[token] = progress
            if client:
                self._clients[client] = token

        def run():
            try:
                return self.render(state, view, settings, token, progress)
            finally:
                with self._running_lock:
                    self._running.pop(token, None)

        try:
            return self._renders.submit(run), progress
        except RuntimeError:  # shutting down
            self._running.pop(token, None)
            raise Sq2imgError("the app is shutting down") from None

    def stop(self, token: str | None) -> bool:
        """Stop the session's running render (within one denoising step); False when none runs."""
        progress = self._running.get(token)
        if progress is not None:
            progress.stop()
        return progress is not None

    def stop_client(self, client: str | None) -> bool:
        """Stop the render a closed browser tab started (``client``: its Gradio session hash)."""
        token = self._clients.pop(client, None)
        return self.stop(token) if token else False

    def render(
        self,
        state: AppState,
        view: View,
        settings: RenderSettings,
        token: str,
        progress: RenderProgress | None = None,
    ) -> tuple[list[Path], dict[str, Any], int]:
        """Generate images of the current scene from ``view`` with the one view runner (:mod:`sq2img.views`).

        The scene is written to the session folder and planned as a :class:`~sq2img.views.Job`;
        control images and images are written beside it. With ``settings.lock`` a render whose camera,
        prompt, style and seed equal the previous render's redraws only what the edits since changed
        (:mod:`sq2img.edit.lock`). One render draws at a time; ``progress`` (a
        :class:`RenderProgress`) shows its steps, and its :meth:`~RenderProgress.stop` raises
        :class:`Stopped` at the next step, before any image is saved.

        Returns
        -------
        (list of Path, dict, int)
            The images, the first one's metadata and the seed used.
        """
        scene = state.require_scene()
        name, camera = self.camera(state, view)
        seed = _random_seed() if settings.seed is None else settings.seed
        folder = self.sessions.folder(token)
        scene_file = folder / edited_scene_name(state)
        conditions = dict(settings.conditions)
        if not conditions:
            raise Sq2imgError("choose at least one condition (depth, normal, seg, ...)")
        prompt = settings.prompt.strip() or scene.prompt
        if not prompt:
            raise Sq2imgError("no prompt: write what to draw in the prompt box")
        sampling = SamplingOptions(
            prompt=prompt,
            negative_prompt=settings.negative_prompt,
            style=settings.style or None,
            seed=seed,
            steps=settings.steps,
            guidance_scale=settings.guidance_scale,
            sampler=settings.sampler,
            num_images=settings.num_images,
            init_image=settings.init_image or None,
            strength=settings.strength if settings.init_image else None,
        )
        window = (settings.control_start, settings.control_end)
        units = tuple(
            ControlUnit(condition, None, scale, *settings.control_windows.get(condition, window))
            for condition, scale in conditions.items()
        )
        missing = [c for c in conditions if c not in self.conditions()]
        if missing:
            hint = f"start the app with --controlnet-{missing[0]}"
            raise Sq2imgError(f"no ControlNet for {missing[0]!r} was loaded: {hint}")
        if settings.style:
            get_style(settings.style)
        camera = camera.with_size(*round_size(camera.width, camera.height))
        save_scene(scene, scene_file)
        models = self.models.replace(controlnets={c: self.models.controlnets.get(c) for c in conditions})
        (job,) = view_jobs(scene_file, [(name, camera)], **job_fields(models, units, sampling))
        progress = progress or RenderProgress()
        with self._turn(progress):
            progress.phase = "loading the model"
            generator = self._generator(job)
            progress.phase = "rendering the view"
            progress.check()
            view_files = self.on_gl_thread(lambda renderer: prepare(job, renderer, folder))
            view_files.extra["edit"] = edit_record(state, scene_file)
            progress.begin(denoising_steps(job.steps, job.strength if job.init_image else None), job.num_images)
            if settings.lock or settings.carry:
                images, record = self._locked(
                    state, job, camera, view_files, generator, token, progress, settings.carry
                )
            else:
                images, record = draw(view_files, generator, progress), None
            progress.check()  # a stop during the last step's decode: nothing saved either
        paths = save_images(images, job, folder)
        self._previous[token] = RenderedStep(
            self._step(state, job, settings.carry), camera, view_files.result, images, paths
        )
        self._previous.move_to_end(token)
        while len(self._previous) > MAX_SESSIONS:  # the oldest pages' renders: their next render is drawn in full
            self._previous.popitem(last=False)
        metadata = json.loads(images[0].info[METADATA_KEY])
        if record is not None:
            metadata["region_lock"] = record
        return paths, metadata, seed

    @contextlib.contextmanager
    def _turn(self, progress):
        """Hold the drawing lock (one render at a time), waiting for it while watching the stop switch."""
        while not self._drawing.acquire(timeout=0.2):
            progress.check()
        try:
            yield
        finally:
            self._drawing.release()

    @staticmethod
    def _step(state, job, carry=False):
        """The render as an edit :class:`~sq2img.edit.Step`: what the region lock (and carry) compares."""
        return Step(
            1,
            job.name,
            state.scene,
            job.camera,
            job.prompt,
            job.negative_prompt,
            job.style,
            job.style is not None,
            job.seed,
            True,
            (),
            0,
            carry,
        )

    def _locked(self, state, job, camera, view_files, generator, token, progress, carry=False):
        """Images of a render with the region lock on, drawn as ``sq2img edit --lock`` (``--carry``) draws a step.

        A locked render's blend mask is written beside its images (``01_<name>_mask.png``); a
        carried one's layers too (``<image stem>_carried.png``, what it kept of the previous images).
        """
        previous = self._previous.get(token)  # another camera or size: drawn in full ("camera changed")
        step = self._step(state, job, carry)
        view_files.extra["edit"].update(step=1, name=step.name, commands=list(state.lines), lock=True)
        folder = self.sessions.folder(token)
        names = job.image_names()
        images, record, region, layers = render_step(
            generator, step, view_files, camera, previous, None, DEFAULT_MARGIN, image_paths=names, progress=progress
        )
        if record["mode"] == "locked":
            from PIL import Image

            kept = layers[0] if layers else None
            save_image(mask_picture(region, record["feather_px"], kept), folder / record["mask"])
            for layer, name in zip(layers, names if layers else [], strict=True):
                save_image(Image.fromarray(layer), folder / layer_path(name))
        return images, record


def edited_scene_name(state: AppState) -> str:
    """The file name of the scene a render draws: ``<scene>_edited.sq.json`` once edited, else the loaded name.

    It is also the downloaded edited scene's name (:meth:`Workspace.downloads`): the same file, the
    one whose SHA-256 the images record, so ``sq2img reproduce IMAGE --scene`` takes it.
    """
    stem = state.name.removesuffix(SCENE_SUFFIX) or "scene"
    return f"{stem}_edited{SCENE_SUFFIX}" if state.lines else f"{stem}{SCENE_SUFFIX}"


def edit_record(state: AppState, scene_file: str | os.PathLike[str]) -> dict[str, Any]:
    """The images' ``edit`` record of an app render: the start scene, the edit script and the drawn scene.

    ``script`` is the ``.sqe`` text the page offers (replayed on ``base`` it gives the scene drawn),
    ``scene`` and ``scene_sha256`` name and hash the drawn scene file (the downloaded edited scene).
    """
    return {
        "app": True,
        "base": state.name,
        "base_sha256": hashlib.sha256(dumps_scene(cast("Scene", state.base)).encode()).hexdigest(),  # a rendered state
        "script": state.script,
        "commands": list(state.lines),
        "scene": Path(scene_file).name,
        "scene_sha256": file_sha256(scene_file),
    }


def model3d_camera(camera: Camera, scene: Scene) -> tuple[float, float, float] | tuple[None, None, None]:
    """``(alpha, beta, radius)`` of Gradio's 3D view (a Babylon arc-rotate camera, degrees and metres) for ``camera``.

    The view shows the scene's GLB in glTF's frame (:func:`sq2img.camera.gltf_from_scene`); its camera
    orbits the model's centre, so it looks along the camera's direction from the camera's distance
    to its ``look_at`` (the same view when the camera looks at the scene's centre).
    """
    to_gltf = gltf_from_scene(scene.up, scene.metres_per_unit)[:3, :3]
    offset = to_gltf @ (np.asarray(camera.position, float) - np.asarray(camera.look_at, float))
    radius = float(np.linalg.norm(offset))
    if radius == 0.0:
        return None, None, None
    alpha = float(np.degrees(np.arctan2(offset[2], offset[0])))  # Babylon: x = r cos(a) sin(b), z = r sin(a) sin(b)
    beta = float(np.degrees(np.arccos(np.clip(offset[1] / radius, -1.0, 1.0))))  # from +Y (up)
    return round(alpha, 3), round(beta, 3), round(radius, 4)


def metadata_text(metadata: dict[str, Any]) -> str:
    """The images' metadata as indented JSON for the page."""
    return json.dumps(metadata, indent=1, sort_keys=True)


def picked_fields(state: AppState) -> tuple[float | str, ...] | None:
    """``(x, y, z, prompt)`` of the picked object, for the edit fields."""
    centre = object_centre(state)
    if centre is None:
        return None
    obj = state.scene.object(state.selected)  # type: ignore[union-attr, arg-type]  # a centre: both are set
    return (*(round(value, 6) for value in centre), getattr(obj, "prompt", None) or "")


__all__ = [
    "ORBIT",
    "Preview",
    "Restored",
    "model3d_camera",
    "RenderSettings",
    "View",
    "Workspace",
    "selector",
]
