"""The Gradio page over :mod:`sq2img.app.state` and :class:`~sq2img.app.workspace.Workspace`.

Only layout and wiring live here: every handler calls one library function, and a
:class:`~sq2img.errors.Sq2imgError` becomes the one-line status (``error: ...``) with the page's
state left as it was. Gradio's uploads and cache go into the output folder and only that folder is
served (:func:`launch`), so no other file can be read or written through the page.
"""

import os
from pathlib import Path

from ..cli.common import in_flags
from ..errors import Sq2imgError
from ..render.conditions import CONDITIONS
from ..styles import load_styles
from ..text import terminal_safe
from . import state as edits
from .workspace import ORBIT, RenderSettings, View, Workspace, metadata_text, picked_fields

GRADIO_FOLDER = ".gradio"


def _message(exc):
    text = terminal_safe(in_flags(str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__))
    return "error: " + (text if len(text) <= 400 else text[:400] + "...")


def build(workspace, scene_name=None):
    """The page (a ``gr.Blocks``) over ``workspace``; ``scene_name`` (one of its examples) is loaded on open."""
    import gradio as gr

    try:
        styles = ["(none)", *load_styles()]
    except Sq2imgError:
        styles = ["(none)"]
    examples = workspace.examples()

    with gr.Blocks(title="sq2img") as page:
        state = gr.State(edits.AppState())
        token = gr.State("")
        shown = gr.State(None)  # the last Preview (instance map, for picking)
        gallery_items = gr.State([])
        gr.Markdown("## sq2img: superquadric scenes to images")
        status = gr.Textbox(label="status", elem_id="status", interactive=False, max_lines=1)
        with gr.Row():
            with gr.Column(scale=1, min_width=300):
                with gr.Group():
                    example = gr.Dropdown(
                        examples,
                        value=scene_name or (examples[0] if examples else None),
                        label="example scene",
                        elem_id="example",
                    )
                    load_button = gr.Button("Load example", elem_id="load", variant="primary")
                upload = gr.File(
                    label="or upload a .sq.json, a point cloud or a mesh (decomposed)",
                    file_count="single",
                    elem_id="upload",
                )
                up_axis = gr.Radio(["z", "y"], value="z", label="up axis of an uploaded cloud")
                with gr.Group():
                    camera = gr.Dropdown([ORBIT], value=ORBIT, label="camera", elem_id="camera")
                    azimuth = gr.Slider(-180, 180, value=-60, step=1, label="azimuth")
                    elevation = gr.Slider(-89, 89, value=30, step=1, label="elevation")
                    distance = gr.Slider(0.3, 4, value=1.05, step=0.05, label="distance (x framing)")
                    fov = gr.Slider(10, 120, value=50, step=1, label="fov")
                    size = gr.Textbox("512x512", label="size (WxH, multiples of 8)", elem_id="size")
            with gr.Column(scale=2):
                with gr.Row():
                    preview = gr.Image(
                        label="preview (click an object to pick it)",
                        type="pil",
                        interactive=False,
                        elem_id="preview",
                        height=380,
                    )
                    model3d = gr.Model3D(label="3D view (drag to orbit)", elem_id="model3d", height=380)
                with gr.Row():
                    depth = gr.Image(label="depth", type="pil", interactive=False, height=230)
                    normal = gr.Image(label="normal", type="pil", interactive=False, height=230)
                    seg = gr.Image(label="seg", type="pil", interactive=False, height=230)
        with gr.Row():
            with gr.Column():
                gr.Markdown("### Edit")
                picked = gr.Dropdown([], label="object", elem_id="object")
                with gr.Row():
                    x = gr.Number(label="x", elem_id="x")
                    y = gr.Number(label="y", elem_id="y")
                    z = gr.Number(label="z", elem_id="z")
                    move_button = gr.Button("Move to", elem_id="move")
                with gr.Row():
                    degrees = gr.Slider(-180, 180, value=15, step=1, label="rotate by (degrees)")
                    axis = gr.Radio(list(edits.AXES), value="up", label="about")
                    rotate_button = gr.Button("Rotate", elem_id="rotate")
                with gr.Row():
                    factor = gr.Slider(0.1, 3, value=1.2, step=0.05, label="scale by")
                    scale_button = gr.Button("Scale", elem_id="scale")
                with gr.Row():
                    new_id = gr.Textbox(label="new id (copy / add)", elem_id="new_id")
                    copy_button = gr.Button("Copy (offset x+0.5)", elem_id="copy")
                    delete_button = gr.Button("Delete", elem_id="delete", variant="stop")
                with gr.Accordion("add a primitive", open=False):
                    with gr.Row():
                        new_label = gr.Textbox(label="label")
                        semi_axes = gr.Textbox("0.3 0.3 0.3", label="semi-axes a b c")
                        exponents = gr.Textbox("1 1", label="exponents e1 e2")
                        add_button = gr.Button("Add at x y z", elem_id="add")
                with gr.Row():
                    object_prompt = gr.Textbox(label="object prompt (drawn inside its mask)")
                    describe_button = gr.Button("Set prompt")
                undo_button = gr.Button("Undo", elem_id="undo")
                script = gr.Code(label="edit script (.sqe)", language=None, interactive=False, elem_id="script")
                with gr.Row():
                    script_file = gr.File(label="edit script", interactive=False)
                    scene_file = gr.File(label="edited scene", interactive=False)
            with gr.Column():
                gr.Markdown("### Render")
                prompt = gr.Textbox(label="prompt (default: the scene's)", elem_id="prompt")
                negative = gr.Textbox(label="negative prompt")
                style = gr.Dropdown(styles, value="(none)", label="style preset")
                with gr.Row():
                    random_seed = gr.Checkbox(True, label="random seed")
                    seed = gr.Number(0, label="seed", precision=0, elem_id="seed")
                with gr.Row():
                    steps = gr.Slider(1, 100, value=20, step=1, label="steps", elem_id="steps")
                    guidance = gr.Slider(0, 20, value=7.5, step=0.5, label="guidance scale")
                conditions = gr.CheckboxGroup(list(CONDITIONS), value=["depth"], label="conditions")
                scales = [gr.Slider(0, 2, value=1.0, step=0.05, label=f"{name} scale") for name in CONDITIONS]
                lock = gr.Checkbox(False, label="region lock (redraw only what the edits changed)")
                render_button = gr.Button("Render", variant="primary", elem_id="render")
                gallery = gr.Gallery(label="images", elem_id="gallery", columns=3, height=360)
                metadata = gr.Code(label="metadata of the latest image", language="json", interactive=False)

        view_inputs = [camera, azimuth, elevation, distance, fov, size]
        scene_outputs = [model3d, picked, x, y, z, object_prompt, script, script_file, scene_file, camera]
        view_outputs = [preview, depth, normal, seg, shown]

        def view_of(values):
            return View(values[0] or ORBIT, *values[1:5], size=values[5])

        def looked(app, session, view_values):
            """The outputs of ``view_outputs`` for the current scene."""
            shot = workspace.preview(app, view_of(view_values))
            return [shot.preview, shot.controls["depth"], shot.controls["normal"], shot.controls["seg"], shot]

        def described(app, session, camera_name):
            """The outputs of ``scene_outputs`` for the current scene."""
            glb = workspace.export_glb(app, session)
            sqe, edited = workspace.downloads(app, session)
            fields = picked_fields(app) or (None, None, None, "")
            cameras = [ORBIT, *app.scene.cameras]
            return [
                str(glb) if glb else None,
                gr.update(choices=list(app.scene.ids), value=app.selected),
                *fields,
                app.script,
                str(sqe),
                str(edited),
                gr.update(choices=cameras, value=camera_name if camera_name in cameras else ORBIT),
            ]

        def changed(change, say, tracked=False):
            """A handler applying ``change(app, *args) -> AppState``: every output, or the error alone.

            ``tracked``: the page shows the change's tqdm bars (decomposition) as its progress.
            """

            def handle(app, session, *values):
                view_values, args = values[: len(view_inputs)], values[len(view_inputs) :]
                session = session or workspace.new_token()
                try:
                    new = change(app, *args)
                    outputs = described(new, session, view_values[0]) + looked(new, session, view_values)
                except Sq2imgError as exc:
                    return [app, session, _message(exc)] + [gr.skip()] * (len(scene_outputs) + len(view_outputs))
                return [new, session, say(new)] + outputs

            if not tracked:
                return handle

            def handle_tracked(app, session, *values, progress=gr.Progress(track_tqdm=True)):  # noqa: B008
                return handle(app, session, *values)

            return handle_tracked

        def wire(trigger, change, inputs, say=lambda app: f"{app.lines[-1]}" if app.lines else "ok", tracked=False):
            trigger(
                changed(change, say, tracked),
                inputs=[state, token, *view_inputs, *inputs],
                outputs=[state, token, status, *scene_outputs, *view_outputs],
                show_progress="minimal",
            )

        def loaded_message(app):
            count = sum(len(obj.primitives) for obj in app.scene.objects)
            return f"loaded {app.name}: {len(app.scene.objects)} objects, {count} primitives"

        wire(load_button.click, lambda app, name: workspace.load_example(name), [example], loaded_message)
        if scene_name:
            wire(page.load, lambda app, name: workspace.load_example(name), [example], loaded_message)

        def load_upload(app, file, up):
            if file is None:
                return app
            path = Path(file if isinstance(file, str) else file.name)
            return workspace.load_upload(path, path.name, up)

        wire(upload.upload, load_upload, [upload, up_axis], loaded_message, tracked=True)
        wire(move_button.click, edits.move, [picked, x, y, z])
        wire(rotate_button.click, edits.rotate, [picked, degrees, axis])
        wire(scale_button.click, edits.scale, [picked, factor])
        wire(delete_button.click, edits.delete, [picked])
        wire(copy_button.click, lambda app, chosen, new: edits.copy(app, chosen, new, 0.5, 0, 0), [picked, new_id])

        def add(app, new, label, axes_text, exponents_text, *at):
            return edits.add_primitive(
                app, new, label, _numbers(axes_text, 3, "semi-axes"), _numbers(exponents_text, 2, "exponents"), at
            )

        wire(add_button.click, add, [new_id, new_label, semi_axes, exponents, x, y, z])
        wire(describe_button.click, edits.describe, [picked, object_prompt])
        wire(undo_button.click, edits.undo, [], lambda app: f"undone; {len(app.lines)} edits")
        wire(picked.input, edits.pick, [picked], lambda app: f"picked {app.selected}")

        def pick_at(app, last, event: gr.SelectData):
            chosen = workspace.object_at(last, *event.index)
            if chosen is None:
                return [app, gr.skip(), "background: click an object"] + [gr.skip()] * 4
            app = edits.pick(app, chosen)
            return [app, gr.update(value=chosen), f"picked {chosen}", *picked_fields(app)]

        preview.select(pick_at, inputs=[state, shown], outputs=[state, picked, status, x, y, z, object_prompt])

        def look(app, session, *view_values):
            if app.scene is None:
                return [gr.skip()] * len(view_outputs) + [gr.skip()]
            try:
                return looked(app, session, view_values) + [f"camera {view_values[0]}"]
            except Sq2imgError as exc:
                return [gr.skip()] * len(view_outputs) + [_message(exc)]

        for widget in (azimuth, elevation, distance, fov):
            widget.release(look, inputs=[state, token, *view_inputs], outputs=[*view_outputs, status])
        camera.input(look, inputs=[state, token, *view_inputs], outputs=[*view_outputs, status])
        size.submit(look, inputs=[state, token, *view_inputs], outputs=[*view_outputs, status])

        def render(app, session, items, *values, progress=gr.Progress(track_tqdm=True)):  # noqa: B008
            view_values, values = values[: len(view_inputs)], values[len(view_inputs) :]
            text, negative_text, preset, is_random, seed_value, step_count, cfg, chosen, locked = values[:9]
            unit_scales = dict(zip(CONDITIONS, values[9:], strict=True))
            session = session or workspace.new_token()
            try:
                settings = RenderSettings(
                    prompt=text or "",
                    negative_prompt=negative_text or "",
                    style=None if preset in (None, "(none)") else preset,
                    seed=None if is_random else _whole(seed_value, "seed"),
                    steps=_whole(step_count, "steps"),
                    guidance_scale=float(cfg),
                    conditions={name: float(unit_scales[name]) for name in CONDITIONS if name in (chosen or [])},
                    lock=bool(locked),
                )
                paths, record, used = workspace.render(app, view_of(view_values), settings, session)
            except Sq2imgError as exc:
                return [session, gr.skip(), gr.skip(), gr.skip(), gr.skip(), _message(exc)]
            items = [*[str(p) for p in paths], *items][:24]
            lock_note = f", {record['region_lock']['mode']}" if "region_lock" in record else ""
            message = f"rendered {len(paths)} image{'s' * (len(paths) > 1)} (seed {used}{lock_note})"
            return [session, items, items, metadata_text(record), used, message]

        render_button.click(
            render,
            inputs=[
                state,
                token,
                gallery_items,
                *view_inputs,
                prompt,
                negative,
                style,
                random_seed,
                seed,
                steps,
                guidance,
                conditions,
                lock,
                *scales,
            ],
            outputs=[token, gallery_items, gallery, metadata, seed, status],
        )
        page.load(lambda session: session or workspace.new_token(), inputs=[token], outputs=[token])
    return page


def _numbers(text, count, what):
    parts = str(text or "").split()
    if len(parts) != count:
        raise Sq2imgError(f"{what}: give {count} numbers separated by spaces, e.g. {' '.join(['1'] * count)}")
    return [edits.number(part, what) for part in parts]


def _whole(value, what):
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise Sq2imgError(f"{what} must be a whole number, got {value!r}") from None
    if not number.is_integer():
        raise Sq2imgError(f"{what} must be a whole number, got {value}")
    return int(number)


def theme():
    """Gradio's default theme with system fonts (the default one fetches Google fonts; the app is offline)."""
    import gradio as gr

    return gr.themes.Default(font=["ui-sans-serif", "system-ui", "sans-serif"], font_mono=["ui-monospace", "monospace"])


def prepare_environment(out):
    """Point Gradio's uploads and cache into ``out`` and turn its analytics off; before Gradio is imported."""
    folder = Path(out).resolve() / GRADIO_FOLDER
    folder.mkdir(parents=True, exist_ok=True)
    os.environ["GRADIO_TEMP_DIR"] = str(folder)
    os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")
    os.environ.setdefault("HF_HUB_DISABLE_TELEMETRY", "1")
    return folder


def launch(workspace, scene_name=None, host="127.0.0.1", port=None, block=True, quiet=False):
    """Serve the page on ``host:port`` (``port`` None: Gradio's first free one from 7860).

    Only ``workspace.out`` is served (Gradio's uploads and cache are in it); everything else is
    blocked, the scene folder included: the page loads examples by name, on the server.

    Returns
    -------
    (app, url)
    """
    prepare_environment(workspace.out)
    page = build(workspace, scene_name)
    page.queue(default_concurrency_limit=1)
    app, url, _ = page.launch(
        server_name=host,
        server_port=port,
        prevent_thread_lock=True,
        allowed_paths=[str(workspace.out)],
        blocked_paths=[str(workspace.out / name) for name in (".sq2img.lock",)],
        show_error=False,
        quiet=quiet,
        ssr_mode=False,
        footer_links=[],
        theme=theme(),
        max_file_size="200mb",
    )
    if block:  # until interrupted (Ctrl-C, or SIGTERM: SystemExit); then the server stops at once
        import time

        try:
            while True:
                time.sleep(0.5)
        finally:
            page.close()
            import gc

            gc.freeze()  # the exit's collection of Gradio's and torch's objects took 12 s; the process ends anyway
    return page, url


__all__ = ["Workspace", "build", "launch", "prepare_environment"]
