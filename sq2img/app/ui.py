"""The Gradio page over :mod:`sq2img.app.state` and :class:`~sq2img.app.workspace.Workspace`.

Only layout and wiring live here: every handler calls one library function, and a
:class:`~sq2img.errors.Sq2imgError` becomes the one-line status (``error: ...``) with the page's
state left as it was. Gradio's uploads and cache go into the output folder and only that folder is
served (:func:`launch`), so no other file can be read or written through the page.
"""

import os
from pathlib import Path
from typing import Any

from ..cli.common import in_flags
from ..errors import Sq2imgError
from ..generation.options import SamplingOptions
from ..sampler_names import SAMPLERS
from ..styles import load_styles
from ..text import terminal_safe
from . import state as edits
from .progress import Stopped
from .uploads import UPLOAD_OBJECTS
from .workspace import (
    ORBIT,
    RenderSettings,
    View,
    Workspace,
    metadata_text,
    model3d_camera,
    picked_fields,
)

GRADIO_FOLDER = ".gradio"
SLIDER_ENTER_JS = """() => {
  // Enter in a slider's number box applies it as Tab does (Gradio's sliders act on blur, not Enter)
  document.addEventListener("keydown", (event) => {
    const box = event.target;
    if (event.key !== "Enter" || !(box instanceof HTMLInputElement) || box.type !== "number") return;
    if (box.closest(".block")?.querySelector("input[type=range]")) box.blur();
  });
}"""
PROGRESS_SECONDS = 0.25
"""How often a render's status line is brought up to date."""


def _message(exc):
    text = terminal_safe(in_flags(str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__))
    return "error: " + (text if len(text) <= 400 else text[:400] + "...")


def build(workspace: Workspace, scene_name: str | None = None) -> Any:
    """The page (a ``gr.Blocks``) over ``workspace``; ``scene_name`` (one of its examples) is loaded on open."""
    import gradio as gr

    try:
        styles = ["(none)", *load_styles()]
    except Sq2imgError:
        styles = ["(none)"]
    examples = workspace.examples()

    keep = int(workspace.sessions.keep_hours * 3600)  # Gradio's uploads and cache go with the sessions' folders
    with gr.Blocks(title="sq2img", fill_width=True, delete_cache=(min(3600, keep), keep)) as page:
        state = gr.State(edits.AppState())
        token = gr.State("")
        saved_token = gr.BrowserState("", storage_key="sq2img-session")  # the session a reload restores
        shown = gr.State(None)  # the last Preview (instance map, for picking)
        gallery_items = gr.State([])
        # one screen (1400x900): the controls in tabs, the preview, the render panel; each panel's own status line
        with gr.Row(equal_height=False):
            with gr.Column(scale=3, min_width=360):
                with gr.Tabs(selected="edit" if scene_name else "scene"):
                    with gr.Tab("Edit", id="edit", elem_id="tab_edit"):
                        edit_status = _status_line("edit_status")
                        picked = gr.Dropdown([], label="object", elem_id="object")
                        with gr.Row():
                            x = gr.Number(label="x", elem_id="x", min_width=60)
                            y = gr.Number(label="y", elem_id="y", min_width=60)
                            z = gr.Number(label="z", elem_id="z", min_width=60)
                            move_button = gr.Button("Move to", elem_id="move", min_width=80)
                        with gr.Row():
                            drop_button = gr.Button("Drop", elem_id="drop", min_width=70)
                            target = gr.Textbox(label="place on (object id)", elem_id="target", min_width=100, scale=2)
                            place_button = gr.Button("Place on", elem_id="place", min_width=70)
                        with gr.Row():
                            degrees = gr.Number(15, label="rotate by (deg)", elem_id="degrees", min_width=80)
                            axis = gr.Dropdown(list(edits.AXES), value="up", label="about", min_width=70)
                            rotate_button = gr.Button("Rotate", elem_id="rotate", min_width=70)
                        with gr.Row():
                            factor = gr.Number(1.2, label="scale by", elem_id="factor", min_width=80)
                            scale_button = gr.Button("Scale", elem_id="scale", min_width=70)
                            undo_button = gr.Button("Undo", elem_id="undo", min_width=70)
                        with gr.Row():
                            new_id = gr.Textbox(label="new id", elem_id="new_id", min_width=100, scale=2)
                            copy_button = gr.Button("Copy (x+0.5)", elem_id="copy", min_width=70)
                            delete_button = gr.Button("Delete", elem_id="delete", variant="stop", min_width=70)
                        with gr.Row():
                            object_prompt = gr.Textbox(label="object prompt (inside its mask)", min_width=140, scale=2)
                            describe_button = gr.Button("Set prompt", min_width=70)
                        with gr.Accordion("add a primitive", open=False):
                            with gr.Row():
                                new_label = gr.Textbox(label="label", min_width=80)
                                semi_axes = gr.Textbox("0.3 0.3 0.3", label="semi-axes a b c", min_width=80)
                                exponents = gr.Textbox("1 1", label="exponents e1 e2", min_width=80)
                            add_button = gr.Button("Add at x y z", elem_id="add")
                    with gr.Tab("Scene", id="scene", elem_id="tab_scene"):
                        scene_status = _status_line("scene_status")
                        example = gr.Dropdown(
                            examples,
                            value=scene_name or (examples[0] if examples else None),
                            label="example scene",
                            elem_id="example",
                        )
                        load_button = gr.Button("Load example", elem_id="load", variant="primary")
                        upload = gr.File(
                            label="or upload a .sq.json, a cloud or mesh (decomposed), or an sq2img PNG (its settings)",
                            file_count="single",
                            elem_id="upload",
                            height=120,
                        )
                        up_axis = gr.Radio(["z", "y"], value="z", label="up axis of an uploaded cloud")
                        upload_objects = gr.Radio(
                            list(UPLOAD_OBJECTS),
                            value="auto",
                            label="objects of an uploaded cloud or mesh",
                            info="labels: its instance labels or mesh nodes, else one object (as sq2img decompose); "
                            "segment: room shell and clusters (as --segment); auto: labels where it has them, "
                            "else segment when a floor is found",
                            elem_id="upload_objects",
                        )
                    with gr.Tab("Camera", id="camera", elem_id="tab_camera") as camera_tab:
                        view_status = _status_line("view_status")
                        camera = gr.Dropdown([ORBIT], value=ORBIT, label="camera", elem_id="camera")
                        azimuth = gr.Slider(-180, 180, value=-60, step=1, label="azimuth", elem_id="azimuth")
                        elevation = gr.Slider(-89, 89, value=30, step=1, label="elevation")
                        distance = gr.Slider(0.3, 4, value=1.05, step=0.05, label="distance (x framing)")
                        fov = gr.Slider(10, 120, value=50, step=1, label="fov")
                        size = gr.Textbox("512x512", label="size (WxH, multiples of 8)", elem_id="size")
                    with gr.Tab("Script", id="script_tab", elem_id="tab_script"):
                        script = gr.Code(
                            label="edit script (.sqe)", language=None, interactive=False, elem_id="script", max_lines=18
                        )
                        script_file = gr.File(label="edit script", interactive=False, height=80)
                        scene_file = gr.File(label="edited scene", interactive=False, height=80)
            with gr.Column(scale=4, min_width=420):
                with gr.Tabs():
                    with gr.Tab("preview"):
                        preview = gr.Image(
                            label="preview (click an object to pick it)",
                            type="pil",
                            interactive=False,
                            elem_id="preview",
                            height=600,
                        )
                    with gr.Tab("3D view"):
                        model3d = gr.Model3D(label="3D view (drag to orbit)", elem_id="model3d", height=600)
                    with gr.Tab("depth"):
                        depth = _control_image("depth")
                    with gr.Tab("normal"):
                        normal = _control_image("normal")
                    with gr.Tab("seg"):
                        seg = _control_image("seg")
            with gr.Column(scale=3, min_width=360):
                prompt = gr.Textbox(label="prompt (default: the scene's)", elem_id="prompt", lines=2, max_lines=4)
                with gr.Row():
                    render_button = gr.Button("Render", variant="primary", elem_id="render", scale=3)
                    stop_button = gr.Button("Stop", variant="stop", elem_id="stop", scale=1)
                render_status = _status_line("render_status")
                gallery = gr.Gallery(label="images", elem_id="gallery", columns=3, height=340)
                send_button = gr.Button("Send the picked image to input (img2img)", elem_id="send", size="sm")
                with gr.Accordion("render settings", open=False, elem_id="settings"):
                    negative = gr.Textbox(label="negative prompt")
                    style = gr.Dropdown(styles, value="(none)", label="style preset")
                    with gr.Row():
                        random_seed = gr.Checkbox(True, label="random seed", elem_id="random_seed")
                        seed = gr.Number(0, label="seed", elem_id="seed")  # 1.5 is refused, not rounded
                    with gr.Row():
                        steps = gr.Number(SamplingOptions.steps, label="steps", elem_id="steps")
                        images = gr.Number(1, label="images", elem_id="num_images")
                        guidance = gr.Slider(0, 20, value=7.5, step=0.5, label="guidance scale")
                    with gr.Row():
                        sampler = gr.Dropdown([SAMPLERS[key][0] for key in SAMPLERS], value="UniPC", label="sampler")
                    offered = workspace.conditions()  # only conditions with a ControlNet loaded
                    conditions = gr.CheckboxGroup(offered, value=["depth"], label="conditions", elem_id="conditions")
                    units = []  # per ControlNet: strength, start, end (fractions of the denoising)
                    for name in offered:
                        with gr.Row():
                            units += [
                                gr.Slider(0, 2, value=1.0, step=0.05, label=f"{name} strength", min_width=90),
                                gr.Slider(0, 1, value=0.0, step=0.05, label=f"{name} start", min_width=70),
                                gr.Slider(0, 1, value=1.0, step=0.05, label=f"{name} end", min_width=70),
                            ]
                    with gr.Row():
                        init_image = gr.Image(
                            label="init image (img2img; empty: from noise)", type="filepath", elem_id="init_image"
                        )
                        strength = gr.Slider(0.05, 1, value=0.75, step=0.05, label="init image strength")
                    with gr.Row():
                        lock = gr.Checkbox(False, label="region lock (redraw only what the edits changed)")
                        carry = gr.Checkbox(
                            False, label="carry from the previous image (keep moved objects' pixels)", elem_id="carry"
                        )
                with gr.Accordion("metadata of the latest image", open=False):
                    metadata = gr.Code(language="json", interactive=False, show_label=False)

        view_inputs = [camera, azimuth, elevation, distance, fov, size]
        orbit_sliders = [azimuth, elevation, distance, fov]  # off for a named camera: it has its own pose
        scene_outputs = [
            model3d,
            picked,
            x,
            y,
            z,
            object_prompt,
            script,
            script_file,
            scene_file,
            camera,
            *orbit_sliders,
        ]
        view_outputs = [preview, depth, normal, seg, shown]
        load_outputs = [prompt, seed, random_seed, example]  # a loaded scene's: as the CLI would draw it

        def view_of(values):
            return View(values[0] or ORBIT, *values[1:5], size=values[5])

        def looked(app, session, view_values):
            """The outputs of ``view_outputs`` for the current scene."""
            shot = workspace.preview(app, view_of(view_values))
            return [shot.preview, shot.controls["depth"], shot.controls["normal"], shot.controls["seg"], shot]

        def shown_3d(app, shot, glb=None):
            """The 3D view's update: looking along the preview's camera (``glb``: a new model too)."""
            position = model3d_camera(shot.camera, app.scene)
            return (
                gr.update(camera_position=position) if glb is None else gr.update(value=glb, camera_position=position)
            )

        def with_3d(app, outputs):
            """``described + looked`` outputs with the 3D view following the preview's camera."""
            return [shown_3d(app, outputs[-1], outputs[0]), *outputs[1:]]

        def described(app, session, camera_name):
            """The outputs of ``scene_outputs`` for the current scene."""
            glb = workspace.export_glb(app, session)
            sqe, edited = workspace.downloads(app, session)
            fields = picked_fields(app) or (None, None, None, "")
            cameras = [ORBIT, *app.scene.cameras]
            chosen = camera_name if camera_name in cameras else ORBIT
            return [
                str(glb) if glb else None,
                gr.update(choices=list(app.scene.ids), value=app.selected),
                *fields,
                app.script,
                str(sqe),
                str(edited),
                gr.update(choices=cameras, value=chosen),
                *orbit_live(chosen),
            ]

        def orbit_live(camera_name):
            """The orbit sliders' updates: live for the orbit view only."""
            return [gr.update(interactive=(camera_name or ORBIT) == ORBIT)] * len(orbit_sliders)

        def changed(change, say, tracked=False, fresh=None):
            """A handler applying ``change(app, *args) -> AppState``: every output, or the error alone (and a toast).

            ``tracked``: the page shows the change's tqdm bars (decomposition) as its progress.
            ``fresh`` ("example" or "upload"): a scene loaded, shown as the CLI would draw it (its first
            camera, prompt and seed) with :data:`load_outputs` too; an upload clears the example list.
            """
            extra = len(load_outputs) if fresh else 0

            def handle(app, session, *values):
                view_values, args = values[: len(view_inputs)], values[len(view_inputs) :]
                session = session or workspace.sessions.new_token()
                try:
                    new = change(app, *args)
                    if fresh:
                        view_values = (first_camera(new), *view_values[1:])
                    outputs = with_3d(new, described(new, session, view_values[0]) + looked(new, session, view_values))
                except Sq2imgError as exc:
                    skipped = len(scene_outputs) + len(view_outputs) + extra
                    return [app, session, _warned(exc)] + [gr.skip()] * skipped
                workspace.sessions.save(session, new)
                if fresh:
                    outputs += [*scene_defaults(new), None if fresh == "upload" else gr.skip()]
                return [new, session, say(new)] + outputs

            if not tracked:
                return handle

            def handle_tracked(app, session, *values, progress=gr.Progress(track_tqdm=True)):  # noqa: B008
                return handle(app, session, *values)

            return handle_tracked

        def wire(trigger, change, inputs, say=None, tracked=False, status=edit_status, fresh=None):
            """``trigger`` applies ``change``; its result or error goes to ``status`` (the panel's line)."""
            trigger(
                changed(change, say or (lambda app: f"{app.lines[-1]}" if app.lines else "ok"), tracked, fresh),
                inputs=[state, token, *view_inputs, *inputs],
                outputs=[state, token, status, *scene_outputs, *view_outputs, *(load_outputs if fresh else [])],
                show_progress="minimal",
            )

        def loaded_message(app):
            count = sum(len(obj.primitives) for obj in app.scene.objects)
            note = f"; {app.note}" if app.note else ""
            return f"loaded {app.name}: {len(app.scene.objects)} objects, {count} primitives{note}"

        load = (lambda app, name: workspace.load_example(name), [example], loaded_message)
        wire(load_button.click, *load, status=scene_status, fresh="example")

        def uploaded(file):
            return None if file is None else Path(file if isinstance(file, str) else file.name)

        def load_upload(app, file, up, objects):
            path = uploaded(file)
            return app if path is None else workspace.load_upload(path, path.name, up, objects)

        load_scene_file = changed(load_upload, loaded_message, fresh="upload")
        settings_outputs = [negative, sampler, steps, guidance, size, conditions, *units]

        def upload_any(app, session, *values, progress=gr.Progress(track_tqdm=True)):  # noqa: B008
            """An uploaded scene, cloud or mesh is loaded; an sq2img PNG restores its settings and scene."""
            path = uploaded(values[len(view_inputs)])
            if path is None or path.suffix.lower() != ".png":
                return load_scene_file(app, session, *values) + [gr.skip()] * len(settings_outputs)
            return restore_png(app, session or workspace.sessions.new_token(), path, values[: len(view_inputs)])

        def restore_png(app, session, path, view_values):
            skipped = [gr.skip()] * (len(scene_outputs) + len(view_outputs))
            try:
                restored = workspace.restore_image(path, path.name)
                new = restored.state or app
                view_values = (restored.camera, *view_values[1:5], restored.size)
                if new.scene is not None:
                    scene_view = with_3d(
                        new, described(new, session, restored.camera) + looked(new, session, view_values)
                    )
                else:
                    scene_view = skipped
            except Sq2imgError as exc:
                return [app, session, _warned(exc), *skipped] + [gr.skip()] * (
                    len(load_outputs) + len(settings_outputs)
                )
            if restored.state is not None:
                workspace.sessions.save(session, new)
            else:
                gr.Warning(f"{path.name}: {restored.scene_note}")
            offered_units = {name: restored.conditions[name] for name in offered if name in restored.conditions}
            missing = [name for name in restored.conditions if name not in offered_units]
            note = f"; no ControlNet loaded for {', '.join(missing)}" if missing else ""
            message = f"restored {path.name} (seed {restored.seed}): {restored.scene_note}{note}"
            if restored.state is None:  # the scene shown stays, and so does the list's choice
                example_value = gr.skip()
            else:
                example_value = new.name if new.name in examples else None
            unit_values = []
            for name in offered:
                window = restored.control_windows.get(name)
                unit_values += [restored.conditions.get(name, gr.skip()), *(window or [gr.skip()] * 2)]
            settings = [
                restored.negative_prompt,
                restored.sampler,
                restored.steps,
                restored.guidance_scale,
                restored.size,
                list(offered_units),
                *unit_values,
            ]
            return [new, session, message, *scene_view, restored.prompt, restored.seed, False, example_value, *settings]

        upload.upload(
            upload_any,
            inputs=[state, token, *view_inputs, upload, up_axis, upload_objects],
            outputs=[state, token, scene_status, *scene_outputs, *view_outputs, *load_outputs, *settings_outputs],
            show_progress="minimal",
        )
        move = (edits.move, [picked, x, y, z])
        wire(move_button.click, *move)
        for box in (x, y, z):  # Enter in a number box applies its row
            wire(box.submit, *move)
        wire(degrees.submit, edits.rotate, [picked, degrees, axis])
        wire(factor.submit, edits.scale, [picked, factor])
        wire(drop_button.click, edits.drop, [picked])
        wire(place_button.click, edits.place_on, [picked, target])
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
            # an object was just picked, so its fields exist
            return [app, gr.update(value=chosen), f"picked {chosen}", *picked_fields(app)]  # type: ignore[misc]

        preview.select(pick_at, inputs=[state, shown], outputs=[state, picked, edit_status, x, y, z, object_prompt])

        def look(app, session, *view_values):
            if app.scene is None:
                return [gr.skip()] * (len(view_outputs) + 2) + orbit_live(view_values[0])
            try:
                outputs = looked(app, session, view_values)
                return [*outputs, f"camera {view_values[0]}", shown_3d(app, outputs[-1]), *orbit_live(view_values[0])]
            except Sq2imgError as exc:
                return [gr.skip()] * len(view_outputs) + [_warned(exc), gr.skip(), *orbit_live(view_values[0])]

        look_outputs = [*view_outputs, view_status, model3d, *orbit_sliders]
        for widget in orbit_sliders:
            widget.release(look, inputs=[state, token, *view_inputs], outputs=look_outputs)
        camera.input(look, inputs=[state, token, *view_inputs], outputs=look_outputs)
        # updates of a hidden tab's sliders can be lost (Gradio renders tabs lazily): set them when shown
        camera_tab.select(orbit_live, inputs=[camera], outputs=orbit_sliders, queue=False)
        size.submit(look, inputs=[state, token, *view_inputs], outputs=look_outputs)

        def render(request: gr.Request, app, session, items, *values):
            """A generator: the render's progress (``image k/n, step N/M``) while it draws, then its images."""
            view_values, values = values[: len(view_inputs)], values[len(view_inputs) :]
            text, negative_text, preset, is_random, seed_value, step_count, cfg, chosen, locked = values[:9]
            picked_sampler, image_count, init, init_strength, carried = values[9:14]
            unit_values = {name: values[14 + 3 * i : 17 + 3 * i] for i, name in enumerate(offered)}  # strength, window
            session = session or workspace.sessions.new_token()
            try:
                settings = RenderSettings(
                    prompt=text or "",
                    negative_prompt=negative_text or "",
                    style=None if preset in (None, "(none)") else preset,
                    seed=None if is_random else _whole(seed_value, "seed"),
                    steps=_whole(step_count, "steps"),
                    guidance_scale=float(cfg),
                    conditions={name: float(unit_values[name][0]) for name in offered if name in (chosen or [])},
                    lock=bool(locked),
                    carry=bool(carried),
                    sampler=picked_sampler or "UniPC",
                    num_images=_whole(image_count, "images"),
                    control_windows={
                        name: (float(unit_values[name][1]), float(unit_values[name][2])) for name in offered
                    },
                    init_image=init or None,
                    strength=float(init_strength) if init else None,
                )
                client = getattr(request, "session_hash", None)
                running, progress = workspace.start_render(app, view_of(view_values), settings, session, client)
            except Sq2imgError as exc:
                yield [session, gr.skip(), gr.skip(), gr.skip(), gr.skip(), _warned(exc)]
                return
            try:
                shown_text = None
                while True:
                    try:
                        paths, record, used = running.result(timeout=PROGRESS_SECONDS)
                        break
                    except TimeoutError:
                        if progress.text != shown_text:
                            shown_text = progress.text
                            yield [session, *[gr.skip()] * 4, shown_text]
            except Stopped as exc:
                gr.Info(str(exc))
                yield [session, *[gr.skip()] * 4, str(exc)]
                return
            except Sq2imgError as exc:
                yield [session, gr.skip(), gr.skip(), gr.skip(), gr.skip(), _warned(exc)]
                return
            finally:  # the page went away (tab closed, reload): its render stops too
                if not running.done():
                    progress.stop()
            items = [*[str(p) for p in paths], *items][:24]
            workspace.sessions.save(session, app, [Path(p) for p in items])
            lock_note = f", {record['region_lock']['mode']}" if "region_lock" in record else ""
            message = f"rendered {len(paths)} image{'s' * (len(paths) > 1)} (seed {used}{lock_note})"
            yield [session, items, items, metadata_text(record), used, message]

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
                sampler,
                images,
                init_image,
                strength,
                carry,
                *units,
            ],
            outputs=[token, gallery_items, gallery, metadata, seed, render_status],
            show_progress="hidden",  # the status line says the step; the gallery stays usable
            concurrency_limit=None,  # the workspace draws one render at a time; the others wait, stoppable
        )

        chosen_image = gr.State(None)

        def picked_image(event: gr.SelectData):
            value = event.value
            return (value.get("image") or {}).get("path") if isinstance(value, dict) else None

        gallery.select(picked_image, outputs=[chosen_image])

        def send(path):
            if not path:
                return gr.skip(), "pick an image in the gallery first"
            return path, "the picked image is the init image (render settings)"

        send_button.click(send, inputs=[chosen_image], outputs=[init_image, render_status])

        def stop(session):
            return "stopping..." if workspace.stop(session) else gr.skip()

        stop_button.click(stop, inputs=[token], outputs=[render_status], queue=False)

        def closed(request: gr.Request):
            workspace.stop_client(getattr(request, "session_hash", None))

        page.unload(closed)

        def open_page(saved, *view_values):
            """A reload (the token kept in the browser) restores its session; a new page loads the scene given."""
            restored = workspace.sessions.restore(saved) if saved else None
            session = saved if restored else workspace.sessions.new_token()
            skipped = [gr.skip()] * (len(scene_outputs) + len(view_outputs) + 2)
            try:
                if restored:
                    app, images = restored
                    items = [str(p) for p in images]
                    message = f"restored {app.name} with {len(app.lines)} edits and {len(items)} images"
                elif scene_name:
                    app, items = workspace.load_example(scene_name), []
                    message = loaded_message(app)
                    view_values = (first_camera(app), *view_values[1:])
                else:
                    return [gr.skip(), session, session, gr.skip(), *skipped, *defaults_skipped]
                outputs = with_3d(app, described(app, session, view_values[0]) + looked(app, session, view_values))
            except Sq2imgError as exc:
                return [gr.skip(), session, session, _warned(exc), *skipped, *defaults_skipped]
            workspace.sessions.save(session, app, [Path(p) for p in items])
            defaults = defaults_skipped if restored else scene_defaults(app)
            return [app, session, session, message, *outputs, items, items, *defaults]

        defaults_skipped = [gr.skip()] * 3
        page.load(
            open_page,
            inputs=[saved_token, *view_inputs],
            outputs=[
                state,
                token,
                saved_token,
                edit_status,
                *scene_outputs,
                *view_outputs,
                gallery_items,
                gallery,
                prompt,
                seed,
                random_seed,
            ],
        )
    return page


def first_camera(state: edits.AppState) -> str:
    """The camera the CLI draws a scene from by default: its first one, else the orbit view."""
    return next(iter(state.scene.cameras), ORBIT) if state.scene is not None else ORBIT


def scene_defaults(state: edits.AppState) -> list[str | int | bool]:
    """``(prompt, seed, random seed)`` of a loaded scene as the CLI takes them: its own, else a random seed."""
    scene = state.scene
    # called once a scene is loaded
    return [scene.prompt or "", scene.seed if scene.seed is not None else 0, scene.seed is None]  # type: ignore[union-attr]


def _warned(exc):
    """The error's status line, also shown as Gradio's warning toast (seen wherever the page is scrolled)."""
    import gradio as gr

    text = _message(exc)
    gr.Warning(text.removeprefix("error: "))
    return text


def _status_line(elem_id):
    """A panel's one-line status: the result or error of the panel's last action."""
    import gradio as gr

    return gr.Textbox(show_label=False, elem_id=elem_id, interactive=False, max_lines=1, placeholder="ready")


def _control_image(condition):
    """A control image as the CLI writes it: PNG downloads, not the browser's WebP."""
    import gradio as gr

    return gr.Image(label=condition, type="pil", format="png", interactive=False, height=600, elem_id=condition)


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


def theme() -> Any:
    """Gradio's default theme with system fonts (the default one fetches Google fonts; the app is offline)."""
    import gradio as gr

    return gr.themes.Default(font=["ui-sans-serif", "system-ui", "sans-serif"], font_mono=["ui-monospace", "monospace"])


def prepare_environment(out: str | os.PathLike[str]) -> Path:
    """Point Gradio's uploads and cache into ``out`` and turn its analytics off; before Gradio is imported."""
    folder = Path(out).resolve() / GRADIO_FOLDER
    folder.mkdir(parents=True, exist_ok=True)
    os.environ["GRADIO_TEMP_DIR"] = str(folder)
    os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")
    os.environ.setdefault("HF_HUB_DISABLE_TELEMETRY", "1")
    return folder


def launch(
    workspace: Workspace,
    scene_name: str | None = None,
    host: str = "127.0.0.1",
    port: int | None = None,
    block: bool = True,
    quiet: bool = False,
) -> tuple[Any, str]:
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
        js=SLIDER_ENTER_JS,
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
