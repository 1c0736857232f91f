"""``sq2img edit SCENE SCRIPT -o OUTDIR`` end to end: depth-only and with the tiny pipeline."""

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from sq2img.camera import Camera
from sq2img.cli import main
from sq2img.edit.session import CONTACT_SHEET
from sq2img.metadata import read_metadata
from sq2img.scene import Primitive, Scene, SceneObject, load_scene, save_scene

SCRIPT = """\
camera front
render original
move plant by 0.4 0 0
render moved
add plant2 copy plant offset -0.8 0 0
save "duplicated.sq.json"
render duplicated
delete label:plant
render removed
"""


@pytest.fixture
def scene_file(tmp_path):
    """A small scene (table, plant of two primitives) with a 64x48 camera, written to disk."""

    def thing(object_id, label, *primitives):
        return SceneObject(object_id, label, tuple(Primitive(s, (0.5, 0.5), translation=t) for s, t in primitives))

    scene = Scene(
        objects=(
            thing("floor", "floor", ((2.0, 2.0, 0.05), (0.0, 0.0, -0.05))),
            thing("table", "table", ((0.3, 0.3, 0.2), (0.0, 0.0, 0.2))),
            thing("plant", "plant", ((0.1, 0.1, 0.1), (0.0, 0.0, 0.5)), ((0.15, 0.15, 0.2), (0.0, 0.0, 0.75))),
        ),
        cameras={"front": Camera((0.0, -3.0, 1.2), (0.0, 0.0, 0.4), fov_deg=45, width=64, height=48)},
        prompt="a plant on a table",
        seed=5,
    )
    path = tmp_path / "scene.sq.json"
    save_scene(scene, path)
    return path


def _write(tmp_path, text, name="edits.sqe"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_depth_only_writes_every_step_and_the_contact_sheet(scene_file, tmp_path):
    script, out = _write(tmp_path, SCRIPT), tmp_path / "out"
    before = scene_file.read_bytes()
    argv = ["edit", str(scene_file), str(script), "-o", str(out), "--depth-only", "--gl", "raycast"]
    argv += ["--tile-width", "80"]
    assert main(argv) == 0
    stems = ["01_original", "02_moved", "03_duplicated", "04_removed"]
    controls = [np.asarray(Image.open(out / f"{stem}_control.png")) for stem in stems]
    assert all(c.shape == (48, 64, 3) for c in controls)
    assert not np.array_equal(controls[0], controls[1]) and not np.array_equal(controls[2], controls[3])
    assert not list(out.glob("0?_*[!l].png")), "depth-only wrote generated images"
    steps = [load_scene(out / "steps" / f"{stem}.sq.json") for stem in stems]
    assert steps[0].ids == ["floor", "table", "plant"] and steps[2].ids[-1] == "plant2"
    assert steps[3].ids == ["floor", "table"]
    assert load_scene(out / "duplicated.sq.json").ids == steps[2].ids
    sheet = Image.open(out / CONTACT_SHEET)
    assert sheet.width == 4 * 80 and sheet.height > 60  # one 80x60 row under the captions
    assert scene_file.read_bytes() == before


def test_failing_script_exits_2_with_the_location_and_writes_nothing(scene_file, tmp_path, capsys):
    script = _write(tmp_path, 'render original\nsave "early.sq.json"\nmove plnt by 1 0 0\nrender moved\n')
    out = tmp_path / "out"
    assert main(["edit", str(scene_file), str(script), "-o", str(out), "--depth-only", "--gl", "raycast"]) == 2
    error = capsys.readouterr().err.strip()
    assert error == f"sq2img: error: {script}:3:6: unknown object 'plnt' (did you mean 'plant'?)"
    assert not out.exists()


def test_three_typos_are_three_lines_of_one_run(scene_file, tmp_path, capsys):
    script = _write(tmp_path, "camera frnt\nrender original\nmvoe plant by 1 0 0\nmove plnt by 1 0 0\nrender moved\n")
    out = tmp_path / "out"
    assert main(["edit", str(scene_file), str(script), "-o", str(out), "--depth-only", "--gl", "raycast"]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"sq2img: error: {script}:1:8: unknown camera 'frnt' (did you mean 'front'?)",
        f"sq2img: error: {script}:3:1: unknown command 'mvoe' (did you mean 'move'?)",
        f"sq2img: error: {script}:4:6: unknown object 'plnt' (did you mean 'plant'?)",
        f"sq2img: error: {script}: 3 errors; fix them and run again",
    ]
    assert not out.exists()


def test_add_brings_an_object_from_a_scene_beside_the_script(scene_file, tmp_path, capsys):
    folder = tmp_path / "scripts"
    folder.mkdir()
    chair = SceneObject("chair", "chair", (Primitive((0.2, 0.2, 0.25), (0.1, 0.1), translation=(5.0, 5.0, 0.25)),))
    save_scene(Scene(objects=(chair,)), folder / "furniture.sq.json")
    script = _write(folder, "render original\nadd furniture.sq.json#chair as chair1 at 0.6 0 0.25\nrender added\n")
    out = tmp_path / "out"
    argv = ["edit", str(scene_file), str(script), "-o", str(out), "--depth-only", "--gl", "raycast", "-q"]
    assert main(argv) == 0
    added = load_scene(out / "steps" / "02_added.sq.json").object("chair1")
    assert added.label == "chair" and np.allclose(added.primitives[0].translation, (0.6, 0.0, 0.25))
    first, second = (np.asarray(Image.open(out / name)) for name in ("01_original_control.png", "02_added_control.png"))
    assert not np.array_equal(first, second)  # the chair is in view
    script.write_text("add ../scene.sq.json#plant as p\nrender a\n")
    assert main(argv) == 2
    assert "must be relative to the script's folder" in capsys.readouterr().err


def test_save_onto_the_input_scene_is_refused(scene_file, tmp_path, capsys):
    script = _write(tmp_path, f'save "{scene_file.name}"\n')
    assert main(["edit", str(scene_file), str(script), "-o", str(tmp_path), "--depth-only", "--gl", "raycast"]) == 2
    assert "would overwrite the input file" in capsys.readouterr().err
    assert load_scene(scene_file).ids == ["floor", "table", "plant"]


def test_unknown_camera_option(scene_file, tmp_path, capsys):
    script = _write(tmp_path, "render a\n")
    argv = ["edit", str(scene_file), str(script), "-o", str(tmp_path / "o"), "--depth-only", "--camera", "fornt"]
    assert main(argv) == 2
    assert "unknown camera 'fornt'" in capsys.readouterr().err


def test_tiny_pipeline_generates_each_step_with_the_same_seed(scene_file, tmp_path, tiny_pipeline_args):
    script = _write(tmp_path, 'render original\nmove plant by 0.3 0 0\nstyle "pink room"\nrender moved\n')
    out = tmp_path / "gen"
    argv = ["edit", str(scene_file), str(script), "-o", str(out), "--gl", "raycast", "--steps", "2", "--device", "cpu"]
    assert main(argv + tiny_pipeline_args) == 0
    records = [read_metadata(out / f"{stem}.png") for stem in ("01_original", "02_moved")]
    assert [r["options"]["seed"] for r in records] == [5, 5]
    assert records[0]["prompt"] == "a plant on a table" and records[1]["prompt"] == "a plant on a table, pink room"
    assert records[1]["edit"]["commands"] == ["move plant by 0.3 0 0", 'style "pink room"']
    assert records[1]["control_images"] == {"depth": "02_moved_control.png"}
    assert Image.open(out / "01_original.png").size == (64, 48)
    sheet = Image.open(out / CONTACT_SHEET)
    assert sheet.width == 2 * 256 and sheet.height > 2 * 192  # control above generated image
    step_file = json.loads((out / "steps" / "02_moved.sq.json").read_text())
    assert step_file["objects"][2]["id"] == "plant" and step_file["seed"] == 5
    assert step_file["prompt"] == "a plant on a table, pink room"  # the step can be redone with `sq2img render`
    again = tmp_path / "again"  # the record names its control image, so `reproduce` works on edit outputs
    argv = ["reproduce", str(out / "02_moved.png"), "-o", str(again), "--quiet", "--device", "cpu"]
    assert main(argv + tiny_pipeline_args) == 0  # local model folders are recorded by name only
    assert np.array_equal(np.asarray(Image.open(again / "02_moved.png")), np.asarray(Image.open(out / "02_moved.png")))


def test_example_script_runs_depth_only(tmp_path):
    root = Path(__file__).resolve().parent.parent
    scene, script, out = (
        root / "examples" / "corner.sq.json",
        root / "examples" / "edits" / "corner_plant.sqe",
        tmp_path,
    )
    argv = ["edit", str(scene), str(script), "-o", str(out), "--depth-only", "--gl", "raycast", "--size", "48x48", "-q"]
    assert main(argv) == 0
    assert sorted(p.name for p in out.glob("*_control.png")) == [
        "01_original_control.png", "02_moved_control.png", "03_duplicated_control.png", "04_removed_control.png",
    ]  # fmt: skip
    assert "plant2" in load_scene(out / "duplicated.sq.json").ids


def test_missing_prompt_is_reported_before_any_model_is_loaded(scene_file, tmp_path, capsys):
    scene = load_scene(scene_file).replace(prompt=None)
    save_scene(scene, scene_file)
    script = _write(tmp_path, "render a\n")
    argv = ["edit", str(scene_file), str(script), "-o", str(tmp_path / "o"), "--model", str(tmp_path / "no_model")]
    assert main(argv) == 2
    assert capsys.readouterr().err.strip() == (
        f"sq2img: error: {script}:1: render 'a' has no prompt; add a line prompt \"...\" before it,"
        " pass --prompt or set one in the scene (or use --depth-only)"
    )
    assert not (tmp_path / "o").exists()


def test_missing_script_file(scene_file, tmp_path, capsys):
    assert main(["edit", str(scene_file), str(tmp_path / "nope.sqe"), "-o", str(tmp_path), "--depth-only"]) == 2
    assert capsys.readouterr().err.strip() == f"sq2img: error: {tmp_path / 'nope.sqe'}: no such edit script"


def test_one_view_per_step_and_the_auto_camera(scene_file, tmp_path, capsys):
    script, out = _write(tmp_path, "render first\ncamera auto\nrender framed\n"), tmp_path / "views"
    base = ["edit", str(scene_file), str(script), "-o", str(out), "--depth-only", "--gl", "raycast", "-q"]
    assert main([*base, "--camera", "front", "--view", "auto"]) == 2
    assert "edit renders one view per step but 2 were chosen" in capsys.readouterr().err
    assert main([*base, "--size", "40x30"]) == 0
    assert Image.open(out / "01_first_control.png").size == (40, 30)
    assert Image.open(out / "02_framed_control.png").size == (40, 30)


def test_an_edit_that_makes_an_object_float_warns_and_fails_with_strict_physics(scene_file, tmp_path, capsys):
    script = _write(tmp_path, "render original\nmove plant by 0 0 0.3\nrender lifted\ndrop plant\nrender dropped\n")
    argv = ["edit", str(scene_file), str(script), "--depth-only", "--gl", "raycast", "--size", "32x24", "-q"]
    assert main([*argv, "-o", str(tmp_path / "out")]) == 0
    assert capsys.readouterr().err.splitlines() == [
        f"sq2img: warning: {script}:2:1: plant floats 30.0 cm above 'table' (more than the 1.0 cm tolerance);"
        ' drop it, or give it "mount": "wall" or "ceiling" if it hangs (at render \'lifted\')'
    ]
    dropped = load_scene(tmp_path / "out" / "steps" / "03_dropped.sq.json")
    assert dropped.object("plant").bounds()[0][2] == pytest.approx(0.4, abs=1e-3)
    assert main([*argv, "-o", str(tmp_path / "strict"), "--strict-physics"]) == 2
    assert capsys.readouterr().err == (
        f"sq2img: error: {script}:2:1: plant floats 30.0 cm above 'table' (more than the 1.0 cm tolerance);"
        ' drop it, or give it "mount": "wall" or "ceiling" if it hangs (at render \'lifted\')\n'
    )
    assert not (tmp_path / "strict").exists()
    assert main([*argv, "-o", str(tmp_path / "loose"), "--float-tolerance", "0.5"]) == 0
    assert capsys.readouterr().err == ""
