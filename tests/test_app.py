"""`sq2img app`: the functions behind the page's widgets (no browser), with the tiny offline pipeline.

The page itself is tested in a real browser in ``test_app_browser.py``.
"""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from sq2img.app import state as edits
from sq2img.app.workspace import ORBIT, RenderSettings, View, Workspace
from sq2img.cli import main
from sq2img.edit import apply_script, read_script
from sq2img.errors import Sq2imgError
from sq2img.scene import load_scene, scene_to_dict

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
TINY_VIEW = View(camera="front", size="64x64")
pytestmark = pytest.mark.usefixtures("single_torch_thread")


@pytest.fixture
def workspace(tmp_path):
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    shutil.copy(EXAMPLES / "corner.sq.json", scenes)
    shutil.copy(EXAMPLES / "living_room.sq.json", scenes)
    folder = Workspace(scenes, tmp_path / "out", gl="raycast")
    yield folder
    folder.close()


@pytest.fixture
def tiny_workspace(workspace, tiny_pipeline_dir):
    workspace.models = workspace.models.replace(
        model=str(tiny_pipeline_dir / "model"), controlnets={"depth": str(tiny_pipeline_dir / "controlnet")}
    )
    return workspace


@pytest.fixture
def corner(workspace):
    return workspace.load_example("corner.sq.json")


TOKEN = "0123456789abcdef"


def test_examples_are_the_scene_folders_files_and_nothing_else_loads(workspace):
    assert workspace.examples() == ["corner.sq.json", "living_room.sq.json"]
    state = workspace.load_example("corner.sq.json")
    assert state.scene == load_scene(EXAMPLES / "corner.sq.json") and state.lines == () and state.selected == "floor"
    for name in ("../../etc/passwd", "/etc/passwd", str(EXAMPLES / "bedroom.sq.json"), "bedroom.sq.json"):
        with pytest.raises(Sq2imgError, match="unknown example"):
            workspace.load_example(name)


def test_every_edit_is_one_script_line_and_undo_drops_it(corner):
    state = edits.move(corner, "plant", 0.5, 0.25, 0.4)
    assert edits.object_centre(state, "plant") == pytest.approx([0.5, 0.25, 0.4])
    state = edits.rotate(state, "plant", 30, "up")
    state = edits.scale(state, "side_table", 1.25)
    state = edits.copy(state, "plant", "plant_2", 0.5, 0, 0)
    state = edits.add_primitive(state, "ball", "ball", (0.2, 0.2, 0.2), (1, 1), (0, 0, 0.2))
    state = edits.describe(state, "plant", 'a "fern"')
    state = edits.delete(state, "baseboard")
    assert state.lines == (
        "move plant to 0.5 0.25 0.4",
        "rotate plant by 30 about up",
        "scale side_table by 1.25",
        "add plant_2 copy plant offset 0.5 0 0",
        'add ball label "ball" superquadric scale 0.2 0.2 0.2 exponents 1 1 at 0 0 0.2',
        'describe plant "a \\"fern\\""',
        "delete baseboard",
    )
    assert state.scene.object("plant").prompt == 'a "fern"' and "baseboard" not in state.scene.ids
    assert state.selected == "ball"  # a new object is picked; deleting another keeps the pick
    undone = edits.undo(state)
    assert undone.lines == state.lines[:-1] and "baseboard" in undone.scene.ids
    assert edits.undo(edits.undo(undone)).scene == edits.with_lines(corner, state.lines[:4]).scene


def test_drop_and_place_on_are_script_lines_next_to_move(corner):
    state = edits.drop(edits.move(corner, "plant", -0.3, 0.1, 1.0), "plant")
    assert state.lines[-1] == "drop plant"
    assert state.scene.object("plant").bounds()[0][2] == pytest.approx(0.0, abs=1e-3)  # on the floor
    state = edits.place_on(state, "plant", " side_table ")
    assert state.lines[-1] == "place plant on side_table"
    top = state.scene.object("side_table").bounds()[1][2]
    assert state.scene.object("plant").bounds()[0][2] == pytest.approx(top, abs=1e-3)
    with pytest.raises(Sq2imgError, match="'plant' cannot be placed on itself"):
        edits.place_on(state, "plant", "plant")
    with pytest.raises(Sq2imgError, match="type its id in 'place on'"):
        edits.place_on(state, "plant", "")
    assert edits.undo(state).lines == state.lines[:-1]


def test_the_downloaded_script_replayed_by_the_cli_gives_the_downloaded_scene(workspace, corner, tmp_path):
    state = edits.move(corner, "plant", -0.3, 0.1, 0.45)
    state = edits.rotate(edits.copy(state, "plant", "plant_2", 0.4, 0, 0), "plant_2", -45, "z")
    state = edits.scale(edits.delete(state, "baseboard"), "side_table", 0.8)
    script, scene = workspace.downloads(state, TOKEN)
    assert script.read_text().splitlines()[1:] == list(state.lines)
    assert scene_to_dict(load_scene(scene)) == scene_to_dict(state.scene)
    # the library on the script's text ...
    assert apply_script(load_scene(EXAMPLES / "corner.sq.json"), read_script(script)) == state.scene
    # ... and `sq2img edit` with a save at the end
    replay = tmp_path / "replay.sqe"
    replay.write_text(script.read_text() + 'save "final.sq.json"\n')
    assert (
        main(["edit", str(EXAMPLES / "corner.sq.json"), str(replay), "-o", str(tmp_path / "edit"), "--depth-only"]) == 0
    )
    assert json.loads((tmp_path / "edit" / "final.sq.json").read_text()) == json.loads(scene.read_text())


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda s: edits.move(s, "plnt", 0, 0, 0), "unknown object 'plnt'"),
        (lambda s: edits.move(s, "plant", float("nan"), 0, 0), "finite number"),
        (lambda s: edits.move(s, "plant", "one", 0, 0), "must be a number"),
        (lambda s: edits.scale(s, "plant", 1e300), "invalid"),
        (lambda s: edits.scale(s, "plant", -1), "positive"),
        (lambda s: edits.rotate(s, "plant", 10, "w"), "unknown axis"),
        (lambda s: edits.copy(s, "plant", "floor"), "already exists"),
        (lambda s: edits.copy(s, "plant", "bad id"), "new object id"),
        (lambda s: edits.pick(s, "*"), "unknown object"),
        (lambda s: edits.undo(edits.undo(s)), "nothing to undo"),
        (lambda s: edits.delete(s, None), "no object picked"),
    ],
    ids=["unknown", "nan", "text", "huge", "negative", "axis", "taken", "bad-id", "glob", "undo", "none"],
)
def test_a_refused_edit_is_one_line_and_changes_nothing(corner, change, message):
    before = edits.move(corner, "plant", 0.1, 0.1, 0.4)
    with pytest.raises(Sq2imgError, match=message) as caught:
        change(before)
    assert "\n" not in str(caught.value)
    assert (
        before.lines == ("move plant to 0.1 0.1 0.4",) and before.scene == edits.with_lines(corner, before.lines).scene
    )


def test_malformed_uploads_are_refused(workspace, tmp_path):
    bad = tmp_path / "bad.sq.json"
    bad.write_text('{"format": "sq2img.scene", "version": 1, "objects": [{"id": "a"}]}')
    with pytest.raises(Sq2imgError, match="primitives"):
        workspace.load_upload(bad, "bad.sq.json")
    broken = tmp_path / "broken.sq.json"
    broken.write_text("{not json")
    with pytest.raises(Sq2imgError, match="^broken.sq.json") as caught:
        workspace.load_upload(broken, "broken.sq.json")
    assert str(tmp_path) not in str(caught.value)  # the server's paths stay out of the page


def test_an_uploaded_point_cloud_is_decomposed(workspace, tmp_path):
    rng = np.random.default_rng(0)
    points = rng.uniform(-1, 1, size=(3000, 3)) * [0.4, 0.3, 0.2]
    axis = rng.integers(0, 3, size=len(points))
    points[np.arange(len(points)), axis] = np.sign(rng.uniform(-1, 1, len(points))) * np.array([0.4, 0.3, 0.2])[axis]
    np.save(tmp_path / "box.npy", points + [1.0, 0.0, 0.2])
    state = workspace.load_upload(tmp_path / "box.npy", "box.npy")
    assert state.name == "box.sq.json" and len(state.scene.objects) == 1
    assert edits.object_centre(state) == pytest.approx([1.0, 0.0, 0.2], abs=0.05)


def _room_scan(labelled=False):
    """A floor and two boxes standing on it (a tiny room's scan), and its per-point instance ids."""
    import trimesh

    rng = np.random.default_rng(0)
    floor = np.c_[rng.uniform(-2, 2, (3000, 2)), np.zeros(3000)]
    box = trimesh.creation.box((0.5, 0.5, 0.5))
    a = trimesh.sample.sample_surface(box, 800, seed=1)[0] + [-1.0, 0.0, 0.25]
    b = trimesh.sample.sample_surface(box, 800, seed=2)[0] + [1.0, 0.5, 0.25]
    return np.vstack([floor, a, b]), np.repeat([0, 1, 2], [len(floor), len(a), len(b)])


def test_an_unlabelled_room_scan_upload_is_segmented_unless_asked_not_to(workspace, tmp_path):
    np.save(tmp_path / "scan.npy", _room_scan()[0])
    state = workspace.load_upload(tmp_path / "scan.npy", "scan.npy")  # auto: no labels, a floor: a room scan
    assert sorted(o.label for o in state.scene.objects) == ["floor", "object", "object"]
    assert state.note.startswith("segmented: floor, 0 walls, 2 objects (no labels, a floor plane: a room scan")
    whole = workspace.load_upload(tmp_path / "scan.npy", "scan.npy", objects="labels")  # as sq2img decompose
    assert len(whole.scene.objects) == 1 and whole.note == "one object: no labels"


def test_a_labelled_upload_keeps_its_labels_unless_segmented(workspace, tmp_path):
    points, labels = _room_scan()
    properties = "".join(f"property float {axis}\n" for axis in "xyz") + "property int label\n"
    header = f"ply\nformat ascii 1.0\nelement vertex {len(points)}\n{properties}end_header\n"
    body = "\n".join(f"{x} {y} {z} {k}" for (x, y, z), k in zip(points, labels, strict=True))
    (tmp_path / "upload_1234.ply").write_text(header + body + "\n")
    state = workspace.load_upload(tmp_path / "upload_1234.ply", "room.ply")
    assert len(state.scene.objects) == 3 and state.note == "3 objects from its labels or mesh nodes"
    state = workspace.load_upload(tmp_path / "upload_1234.ply", "room.ply", objects="segment")
    assert sorted(o.label for o in state.scene.objects) == ["floor", "object", "object"]
    assert "room.ply: its 3 labelled instances are ignored" in state.note and str(tmp_path) not in state.note


def test_an_uploaded_object_stays_one_object_and_segmenting_it_says_what_it_found(workspace, tmp_path):
    import trimesh

    np.save(tmp_path / "box.npy", trimesh.sample.sample_surface(trimesh.creation.box((0.5, 0.4, 0.3)), 2000, seed=0)[0])
    state = workspace.load_upload(tmp_path / "box.npy", "box.npy")
    assert len(state.scene.objects) == 1 and "no floor plane found: not a room scan" in state.note
    state = workspace.load_upload(tmp_path / "box.npy", "box.npy", objects="segment")
    assert state.note.startswith("segmented: no floor plane (0 walls, 1 object)")
    np.save(tmp_path / "few.npy", np.random.default_rng(0).normal(size=(10, 3)))
    with pytest.raises(Sq2imgError, match="^few.npy: segment_scan: nothing segmentable in 10 points"):
        workspace.load_upload(tmp_path / "few.npy", "few.npy", objects="segment")
    with pytest.raises(Sq2imgError, match="objects must be one of auto, labels, segment"):
        workspace.load_upload(tmp_path / "box.npy", "box.npy", objects="rooms")


def test_views_cameras_sizes_and_picking(workspace, corner):
    name, camera = workspace.camera(corner, View(ORBIT, azimuth=20, elevation=10, fov=40, size="96x64"))
    assert name == ORBIT and (camera.width, camera.height, camera.fov_deg) == (96, 64, 40)
    assert workspace.camera(corner, TINY_VIEW)[1].position == corner.scene.cameras["front"].position
    shot = workspace.preview(corner, View(size="64x48"))
    assert set(shot.controls) == {"depth", "normal", "seg"} and shot.preview.size == (64, 48)
    assert all(image.size == (64, 48) for image in shot.controls.values())
    ys, xs = np.nonzero(shot.instances == 1 + shot.instance_ids.index("plant"))
    assert workspace.object_at(shot, xs[len(xs) // 2], ys[len(ys) // 2]) == "plant"
    assert workspace.object_at(shot, 0, 0) in (None, *corner.scene.ids) and workspace.object_at(shot, -1, 999) is None
    moved = workspace.preview(edits.move(corner, "plant", 0.6, -0.6, 0.5), View(size="64x48"))
    assert not np.array_equal(moved.instances, shot.instances)  # the orbit view frames the loaded scene


@pytest.mark.parametrize(
    ("view", "message"),
    [
        (View(size="9000x9000"), "out of range"),
        (View(size="4000x4000"), "at most 2048"),
        (View(size="big"), "WIDTHxHEIGHT"),
        (View(camera="nope"), "unknown camera"),
        (View(fov=500), "fov"),
    ],
    ids=["huge", "app-limit", "malformed", "camera", "fov"],
)
def test_bad_views_are_one_line_errors(workspace, corner, view, message):
    with pytest.raises(Sq2imgError, match=message):
        workspace.preview(corner, view)


def test_glb_of_the_current_scene(workspace, corner):
    import trimesh

    path = workspace.export_glb(edits.delete(corner, "plant"), TOKEN)
    assert path.parent == workspace.out / TOKEN
    loaded = trimesh.load(path)
    assert set(loaded.graph.nodes_geometry) == set(corner.scene.ids) - {"plant"}


def test_render_writes_images_with_metadata_and_reuses_the_pipeline(tiny_workspace, corner):
    settings = RenderSettings(prompt="a corner", steps=2, seed=7)
    paths, metadata, seed = tiny_workspace.render(corner, TINY_VIEW, settings, TOKEN)
    assert seed == 7 and metadata["options"]["base_seed"] == 7 and metadata["options"]["prompt"] == "a corner"
    assert all(p.is_file() and p.parent == tiny_workspace.out / TOKEN for p in paths)
    first = tiny_workspace.generator
    moved = edits.move(corner, "plant", 0.3, 0.0, 0.4)
    again, _, random_seed = tiny_workspace.render(moved, TINY_VIEW, RenderSettings(prompt="a corner", steps=2), TOKEN)
    assert tiny_workspace.generator is first  # one pipeline across clicks
    assert isinstance(random_seed, int) and again[0].name.endswith(f"_seed{random_seed}.png") and again != paths


def test_region_lock_redraws_only_what_an_edit_changed(tiny_workspace, corner):
    from PIL import Image

    settings = RenderSettings(prompt="a corner", steps=2, seed=3, lock=True)
    view = TINY_VIEW
    (first,), record, _ = tiny_workspace.render(corner, view, settings, TOKEN)
    assert record["region_lock"] == {"mode": "full", "reason": "first step"}
    moved = edits.move(corner, "plant", 0.2, 0.1, 0.45)
    (second,), record, _ = tiny_workspace.render(moved, view, settings, TOKEN)
    lock = record["region_lock"]
    assert lock["mode"] == "locked" and 0 < lock["regenerated_fraction"] < 0.5
    assert (tiny_workspace.out / TOKEN / lock["mask"]).is_file()
    before, after = (np.asarray(Image.open(p).convert("RGB")) for p in (first, second))
    assert 0 < (before != after).any(axis=2).mean() <= lock["regenerated_fraction"]


def test_carry_keeps_the_moved_objects_pixels_from_the_previous_image(tiny_workspace, corner):
    from PIL import Image

    settings = RenderSettings(prompt="a corner", steps=2, seed=3, carry=True)
    (first,), record, _ = tiny_workspace.render(corner, TINY_VIEW, settings, TOKEN)
    assert record["region_lock"] == {"mode": "full", "reason": "first step"}
    moved = edits.move(corner, "plant", 0.2, 0.1, 0.45)
    (second,), record, _ = tiny_workspace.render(moved, TINY_VIEW, settings, TOKEN)
    lock, carried = record["region_lock"], record["carry"]
    assert lock["mode"] == "locked" and lock["carried_fraction"] > 0 and carried["sources"] == [[str(first)]]
    layer = tiny_workspace.out / TOKEN / carried["layers"][0]
    assert layer.is_file() and (tiny_workspace.out / TOKEN / lock["mask"]).is_file()
    kept = np.asarray(Image.open(layer))[..., 3] > 0  # the carried pixels are the layer's, not redrawn
    assert kept.any()
    after = np.asarray(Image.open(second).convert("RGB")).astype(int)
    assert np.abs(after[kept] - np.asarray(Image.open(layer).convert("RGB"))[kept]).max() <= 2


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        (RenderSettings(prompt="x", steps=0, seed=1), "steps"),
        (RenderSettings(prompt="x", seed=-5), "seed"),
        (RenderSettings(prompt="x", seed=1, style="industrail"), "did you mean 'industrial'"),
        (RenderSettings(prompt="x", seed=1, conditions={}), "at least one condition"),
    ],
    ids=["steps", "seed", "style", "conditions"],
)
def test_bad_render_settings_are_refused_before_anything_is_written(tiny_workspace, corner, settings, message):
    with pytest.raises(Sq2imgError, match=message):
        tiny_workspace.render(corner, TINY_VIEW, settings, TOKEN)
    assert not (tiny_workspace.out / TOKEN).exists()


def test_a_missing_model_is_the_clis_one_line_message(workspace, corner, tmp_path, capsys):
    from sq2img.app.ui import _message

    workspace.models = workspace.models.replace(model="sq2img-tests/not-downloaded", offline=True)
    with pytest.raises(Sq2imgError) as caught:
        workspace.render(corner, TINY_VIEW, RenderSettings(prompt="x", steps=2, seed=1), TOKEN)
    argv = ["render", str(EXAMPLES / "corner.sq.json"), "-o", str(tmp_path / "cli"), "--gl", "raycast", "--size"]
    argv += ["64x64", "--offline", "--model", "sq2img-tests/not-downloaded", "--camera", "front", "--quiet"]
    assert main(argv) == 2
    assert "sq2img: " + _message(caught.value) == capsys.readouterr().err.strip()


def test_session_folders_are_hex_tokens_only(workspace):
    for token in ("", "../x", "0123456789ABCDEF", "/etc", None, "0" * 17):
        with pytest.raises(Sq2imgError, match="session"):
            workspace.sessions.folder(token)
    assert workspace.sessions.folder(workspace.sessions.new_token()).parent == workspace.out


def test_without_gradio_the_command_says_how_to_install_it(monkeypatch, capsys):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "gradio" else real(name, *a))
    assert main(["app"]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "pip install -e '.[app]'" in error


def test_a_render_says_its_steps_and_stop_ends_it_before_anything_is_saved(tiny_workspace, corner):
    import time

    from sq2img.app.progress import RenderProgress, Stopped

    settings = RenderSettings(prompt="a corner", steps=200, seed=1)
    running, progress = tiny_workspace.start_render(corner, TINY_VIEW, settings, TOKEN)
    with pytest.raises(Sq2imgError, match="still running"):  # one render per page at a time
        tiny_workspace.start_render(corner, TINY_VIEW, settings, TOKEN)
    deadline = time.monotonic() + 120
    while progress.done < 2 and not running.done():
        assert time.monotonic() < deadline
        time.sleep(0.05)
    assert progress.text.startswith("image 1/1, step ") and progress.text.endswith("/200")
    assert tiny_workspace.stop(TOKEN)
    with pytest.raises(Stopped, match="stopped"):
        running.result(timeout=60)
    assert progress.done < 200 and not list((tiny_workspace.out / TOKEN).glob("*_seed*.png"))
    assert not tiny_workspace.stop(TOKEN)  # nothing runs now: the next render may start
    again, _ = tiny_workspace.start_render(corner, TINY_VIEW, RenderSettings(prompt="a corner", steps=2, seed=1), TOKEN)
    assert again.result(timeout=120)[0][0].is_file()
    count = RenderProgress()
    count.begin(3, 2)
    count.update(4)
    assert count.text == "image 2/2, step 1/3"


def test_a_session_is_restored_from_its_folder_and_old_ones_are_removed(workspace, corner):
    import os
    import time

    state = edits.move(corner, "plant", 0.2, 0.1, 0.45)
    image = workspace.out / TOKEN / "a_seed1.png"
    image.parent.mkdir(parents=True)
    image.write_bytes(b"png")
    workspace.sessions.save(TOKEN, state, [image, "/etc/passwd"])
    restored, gallery = workspace.sessions.restore(TOKEN)
    assert restored.lines == state.lines and restored.scene == state.scene and restored.name == "corner.sq.json"
    assert gallery == [image]  # only the session folder's own files
    workspace.sessions.save(TOKEN, edits.undo(state))  # no gallery given: the saved one is kept
    assert workspace.sessions.restore(TOKEN)[0].lines == () and workspace.sessions.restore(TOKEN)[1] == [image]
    assert workspace.sessions.restore("fedcba9876543210") is None and workspace.sessions.restore("../x") is None
    other = workspace.out / "fedcba9876543210"
    other.mkdir()
    old = time.time() - 25 * 3600
    for path in (other, workspace.out / TOKEN, *(workspace.out / TOKEN).iterdir()):
        os.utime(path, (old, old))
    os.utime(image, None)  # used an hour ago or now: kept
    assert workspace.sessions.remove_old() == ["fedcba9876543210"] and (workspace.out / TOKEN).is_dir()


def test_an_edited_render_records_its_script_and_the_downloaded_scene(tiny_workspace, corner):
    from sq2img.metadata import file_sha256

    moved = edits.move(corner, "plant", 0.3, 0.0, 0.4)
    (image,), metadata, _ = tiny_workspace.render(
        moved, TINY_VIEW, RenderSettings(prompt="a corner", steps=2, seed=1), TOKEN
    )
    _, edited = tiny_workspace.downloads(moved, TOKEN)
    assert edited.name == "corner_edited.sq.json" == metadata["scene"]["file"] == metadata["edit"]["scene"]
    assert metadata["scene"]["sha256"] == metadata["edit"]["scene_sha256"] == file_sha256(edited)
    assert metadata["edit"]["script"] == moved.script and metadata["edit"]["base"] == "corner.sq.json"


def test_reproduce_of_an_edited_render_takes_the_downloaded_scene_or_names_it(
    tiny_workspace, corner, tmp_path, tiny_pipeline_args, capsys
):
    from sq2img.cli import main

    moved = edits.move(corner, "plant", 0.3, 0.0, 0.4)
    (image,), _, _ = tiny_workspace.render(moved, TINY_VIEW, RenderSettings(prompt="a corner", steps=2, seed=1), TOKEN)
    _, edited = tiny_workspace.downloads(moved, TOKEN)
    alone = tmp_path / "alone"  # the image downloaded alone: no control images beside it
    alone.mkdir()
    shutil.copy(image, alone / image.name)
    again = tmp_path / "again"
    argv = ["reproduce", str(alone / image.name), "-o", str(again), "-q", *tiny_pipeline_args]
    capsys.readouterr()
    assert main([*argv, "--scene", str(EXAMPLES / "corner.sq.json")]) == 2
    message = capsys.readouterr().err.strip()
    assert len(message.splitlines()) == 1
    assert "corner_edited.sq.json" in message and "edited scene" in message and "download" in message
    assert main(argv) == 2 and "corner_edited.sq.json" in capsys.readouterr().err
    assert main([*argv, "--scene", str(edited)]) == 0
    assert (again / image.name).is_file()


def test_a_units_own_guidance_window_reaches_the_image_record(tiny_workspace, corner):
    settings = RenderSettings(prompt="a corner", steps=2, seed=1, control_windows={"depth": (0.0, 0.5)})
    _, metadata, _ = tiny_workspace.render(corner, TINY_VIEW, settings, TOKEN)
    (unit,) = metadata["controlnets"]
    assert (unit["condition"], unit["start"], unit["end"]) == ("depth", 0.0, 0.5)


def test_the_3d_view_looks_along_the_chosen_camera(corner):
    from sq2img.app.workspace import model3d_camera
    from sq2img.camera import Camera

    scene = corner.scene  # z-up: glTF's (x, y, z) is the scene's (x, z, -y)
    from_front = Camera(position=(0.0, -2.0, 0.5), look_at=(0.0, 0.0, 0.5))
    assert model3d_camera(from_front, scene) == pytest.approx((90.0, 90.0, 2.0))
    from_side_above = Camera(position=(1.0, 0.0, 1.0), look_at=(0.0, 0.0, 0.0))
    assert model3d_camera(from_side_above, scene) == pytest.approx((0.0, 45.0, 2**0.5), abs=1e-3)


def test_a_png_restores_its_settings_and_scene_with_its_edits(tiny_workspace, corner, tmp_path):
    moved = edits.move(corner, "plant", 0.3, 0.0, 0.4)
    settings = RenderSettings(prompt="a corner", steps=3, seed=41, sampler="Euler a")
    (image,), _, _ = tiny_workspace.render(moved, TINY_VIEW, settings, TOKEN)
    restored = tiny_workspace.restore_image(image)
    assert (restored.prompt, restored.seed, restored.steps, restored.sampler) == ("a corner", 41, 3, "Euler a")
    assert restored.size == TINY_VIEW.size and restored.camera == "front" and restored.conditions == {"depth": 1.0}
    assert restored.state.lines == moved.lines and restored.state.scene == moved.scene
    assert "2 edits" not in restored.scene_note and "1 edits" in restored.scene_note
    (plain,), _, _ = tiny_workspace.render(corner, TINY_VIEW, settings, TOKEN)
    again = tiny_workspace.restore_image(plain)
    assert again.state.name == "corner.sq.json" and not again.state.lines
    (tiny_workspace.scenes / "corner.sq.json").unlink()  # the page no longer has the scene
    lost = tiny_workspace.restore_image(image)
    assert lost.state is None and lost.seed == 41
    assert "corner_edited.sq.json" in lost.scene_note and "edited scene" in lost.scene_note
    not_png = tmp_path / "x.png"
    not_png.write_bytes(b"nope")
    with pytest.raises(Sq2imgError, match="x.png"):
        tiny_workspace.restore_image(not_png)
