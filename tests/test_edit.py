"""The scene-edit language: parsing, each edit's geometry, settings per step, and located errors."""

import json
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sq2img.camera import Camera
from sq2img.edit import COMMANDS, EditError, EditErrors, check_script, parse_script, run_script
from sq2img.edit.language import MAX_ERRORS, AddCopy, AddImport, Move, SetStyle
from sq2img.scene import Primitive, Scene, SceneObject, load_scene, save_scene
from sq2img.styles import Style

SOURCE = "edits.sqe"


def _object(object_id, label, *centres, scale=(0.1, 0.1, 0.2)):
    return SceneObject(object_id, label, tuple(Primitive(scale, (1.0, 1.0), translation=c) for c in centres))


@pytest.fixture
def scene():
    """A plant of two primitives, two chairs, a table; cameras front and side."""
    return Scene(
        objects=(
            _object("plant", "plant", (1.0, 0.0, 0.2), (1.0, 0.0, 0.6)),
            _object("chair1", "chair", (-1.0, 1.0, 0.3)),
            _object("chair2", "chair", (-1.0, -1.0, 0.3)),
            _object("table", "table", (0.0, 0.0, 0.4), scale=(0.5, 0.3, 0.05)),
        ),
        cameras={
            "front": Camera((0.0, -4.0, 1.5), (0.0, 0.0, 0.4), width=64, height=48),
            "side": Camera((4.0, 0.0, 1.5), (0.0, 0.0, 0.4), width=64, height=48),
        },
        prompt="a room",
        negative_prompt="blurry",
        seed=7,
    )


def _final(scene, script):
    """The scene at the script's only render."""
    (step,) = run_script(scene, script + "\nrender after", source=SOURCE)
    return step.scene


def _translations(scene, object_id):
    return np.array([p.translation for p in scene.object(object_id).primitives])


# -- parsing -------------------------------------------------------------------------------------
def test_parse_every_command_with_positions():
    text = (
        "# the issue's example\n"
        "camera front\n"
        'prompt "a corner of a room"   # comment after a string\n'
        'negative "blurry, lowres"\n'
        "style modern\n"
        "seed 42\n"
        "lock on\n"
        "render original\n"
        "  move plant by 0.5 0 -1e-1\n"
        "move plant to 1.0 0.0 0.4\n"
        "rotate plant by 45 about up\n"
        "scale plant by 1.2\n"
        "scale plant by 1 2 3\n"
        "add plant2 copy plant offset 1 0 0\n"
        'add box1 label "box" superquadric scale 0.2 0.2 0.2 exponents 0.1 0.1 at 0 0 0.2 rotated 30 about z\n'
        "delete plant2, label:box, chair*\n"
        'save "moved.sq.json"'
    )
    commands = parse_script(text, SOURCE)
    assert [type(c).__name__ for c in commands] == [
        "SetCamera", "SetPrompt", "SetNegative", "SetStyle", "SetSeed", "SetLock", "Render", "Move", "Move",
        "Rotate", "Scale", "Scale", "AddCopy", "AddShape", "Delete", "Save",
    ]  # fmt: skip
    move = commands[7]
    assert (move.line, move.column, move.by, move.to) == (9, 3, (0.5, 0.0, -0.1), None)
    assert move.text == "move plant by 0.5 0 -1e-1"
    assert commands[1].prompt == "a corner of a room" and commands[1].text == 'prompt "a corner of a room"'
    assert commands[11].factors == (1.0, 2.0, 3.0) and commands[10].factors == (1.2, 1.2, 1.2)
    shape = commands[13]
    assert (shape.new_id, shape.label, shape.exponents, shape.at, shape.rotation) == (
        "box1", "box", (0.1, 0.1), (0.0, 0.0, 0.2), (30.0, "z"),
    )  # fmt: skip
    parts = commands[14].selection.parts
    assert [(p.text, p.column) for p in parts] == [("plant2", 8), ("label:box", 16), ("chair*", 27)]
    assert commands[15].path == "moved.sq.json"


def test_keywords_are_only_keywords_where_the_syntax_expects_them():
    (move,) = parse_script("move by by 1 2 3")
    assert move.selection.text == "by" and move.by == (1.0, 2.0, 3.0)
    (copy,) = parse_script("add to copy at offset 0 0 1")
    assert isinstance(copy, AddCopy) and (copy.new_id, copy.source.text) == ("to", "at")


def test_style_preset_or_free_text_and_string_escapes():
    preset, free = parse_script('style modern\nstyle "pink \\"living\\" room"')
    assert isinstance(preset, SetStyle) and preset.preset and preset.style == "modern"
    assert not free.preset and free.style == 'pink "living" room'


def test_command_list_matches_the_grammar():
    from sq2img.edit.language import _COMMAND_TERMINALS, _parser

    assert _parser().parse_interactive("").accepts() == set(_COMMAND_TERMINALS) | {"_NL", "$END"}


def test_blank_lines_comments_and_crlf_are_ignored():
    commands = parse_script("\r\n# only a comment\r\n\r\nmove a by 1 0 0 # trailing\r\n   \r\n")
    assert len(commands) == 1 and isinstance(commands[0], Move) and commands[0].line == 4


def test_describe_gives_objects_their_own_prompt(scene, tmp_path):
    (describe,) = parse_script('describe label:chair, table "green velvet, \\"worn\\""')
    assert describe.prompt == 'green velvet, "worn"' and describe.selection.text == "label:chair, table"
    script = 'describe label:chair "oak chair"\nrender a\nmove chair1 by 1 0 0\nrender b\nsave "s.sq.json"'
    first, second = run_script(scene, script, source=SOURCE, outdir=tmp_path)
    assert [o.prompt for o in first.scene.objects] == [None, "oak chair", "oak chair", None]
    assert second.scene.object("chair1").prompt == "oak chair"  # a moved object keeps its description
    assert load_scene(tmp_path / "s.sq.json").object("chair2").prompt == "oak chair"
    assert scene.object("chair1").prompt is None  # the input scene is not modified
    assert scene.describe("plant", "a fern").describe("plant", None).object("plant").prompt is None


# -- geometry through the language ---------------------------------------------------------------
def test_move_by_translates_every_primitive(scene):
    after = _final(scene, "move plant by 0.5 0 -0.1")
    assert np.allclose(_translations(after, "plant"), _translations(scene, "plant") + [0.5, 0.0, -0.1])
    assert after.object("table") == scene.object("table")


def test_move_to_puts_the_bounds_centre_there(scene):
    after = _final(scene, "move plant to 0 2 1")
    assert np.allclose(after.bounds(["plant"]).mean(axis=0), [0.0, 2.0, 1.0])
    offsets = np.diff(_translations(after, "plant"), axis=0)
    assert np.allclose(offsets, np.diff(_translations(scene, "plant"), axis=0))  # rigid


def test_rotate_turns_primitives_about_the_selection_centre(scene):
    after = _final(scene, "rotate chair1, chair2 by 90 about up")
    centre = scene.bounds(["chair1", "chair2"]).mean(axis=0)
    assert np.allclose(after.bounds(["chair1", "chair2"]).mean(axis=0), centre)
    # (-1, 1) and (-1, -1) about (-1, 0): a quarter turn about +z takes +y to -x.
    assert np.allclose(_translations(after, "chair1"), [[-2.0, 0.0, 0.3]])
    assert np.allclose(_translations(after, "chair2"), [[0.0, 0.0, 0.3]])
    turned = after.object("chair1").primitives[0].rotation_matrix
    assert np.allclose(turned @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])


def test_rotate_about_x(scene):
    after = _final(scene, "rotate plant by 90 about x")
    # The plant's primitives are stacked along z through its centre (1, 0, 0.4); about x they lie along y.
    assert np.allclose(_translations(after, "plant"), [[1.0, 0.2, 0.4], [1.0, -0.2, 0.4]])


def test_scale_about_the_centre_uniform_and_per_axis(scene):
    centre = scene.bounds(["plant"]).mean(axis=0)
    before = _translations(scene, "plant")
    uniform = _final(scene, "scale plant by 2")
    assert np.allclose(_translations(uniform, "plant") - centre, 2 * (before - centre))
    assert np.allclose(uniform.object("plant").primitives[0].scale, (0.2, 0.2, 0.4))
    per_axis = _final(scene, "scale plant by 1 2 3")
    assert np.allclose(per_axis.object("plant").primitives[1].scale, (0.1, 0.2, 0.6))
    assert np.allclose(per_axis.bounds(["plant"]).mean(axis=0), centre)


def test_copy_gets_a_new_id_and_the_same_shape(scene):
    after = _final(scene, "add plant2 copy plant offset 1 0 0")
    source, copy = after.object("plant"), after.object("plant2")
    assert after.ids == scene.ids + ["plant2"] and copy.label == source.label == "plant"
    for a, b in zip(source.primitives, copy.primitives, strict=True):
        assert (a.scale, a.exponents, a.rotation) == (b.scale, b.exponents, b.rotation)
        assert np.allclose(np.subtract(b.translation, a.translation), [1.0, 0.0, 0.0])
    assert source == scene.object("plant")


def test_add_superquadric(scene):
    script = 'add box1 label "box" superquadric scale 0.2 0.3 0.4 exponents 0.1 0.5 at 0 0 0.2 rotated 90 about z'
    box = _final(scene, script).object("box1")
    (primitive,) = box.primitives
    assert box.label == "box" and primitive.scale == (0.2, 0.3, 0.4) and primitive.exponents == (0.1, 0.5)
    assert primitive.translation == (0.0, 0.0, 0.2)
    assert np.allclose(primitive.rotation_matrix @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    plain = _final(scene, "add box2 superquadric scale 1 1 1 exponents 1 1 at 0 0 0").object("box2")
    assert plain.label == "box2" and plain.primitives[0].rotation == (1.0, 0.0, 0.0, 0.0)


def test_delete_by_label_glob_and_list(scene):
    assert _final(scene, "delete label:chair").ids == ["plant", "table"]
    assert _final(scene, "delete chair*").ids == ["plant", "table"]
    assert _final(scene, "delete plant, chair2").ids == ["chair1", "table"]


def test_label_selection_moves_every_object_with_the_label(scene):
    after = _final(scene, "move label:chair by 0 0 1")
    for chair in ("chair1", "chair2"):
        assert np.allclose(_translations(after, chair), _translations(scene, chair) + [0, 0, 1])
    assert after.object("plant") == scene.object("plant")


def test_python_api_matches_the_language(scene):
    assert _final(scene, "move plant by 0.5 0 0") == scene.move("plant", by=(0.5, 0, 0))
    assert _final(scene, "rotate label:chair by 30 about up") == scene.rotate("label:chair", 30)


# -- steps and their settings --------------------------------------------------------------------
def test_steps_carry_scene_settings_and_commands_since_previous(scene):
    script = (
        "render original\n"
        "camera side\n"
        "move plant by 0.5 0 0\n"
        "render moved\n"
        'style "pink living room"\n'
        "lock on\n"
        "render pink\n"
        "seed 3\n"
        "style modern\n"
        'prompt "a hall"\n'
        "render modern\n"
    )
    steps = list(run_script(scene, script, source=SOURCE))
    assert [s.stem for s in steps] == ["01_original", "02_moved", "03_pink", "04_modern"]
    assert [s.camera for s in steps] == [None, "side", "side", "side"]
    assert [s.seed for s in steps] == [7, 7, 7, 3]
    assert [s.lock for s in steps] == [False, False, True, True]
    assert steps[0].scene is scene and steps[2].scene is steps[1].scene
    assert steps[1].caption == ["moved", "camera side", "move plant by 0.5 0 0"]
    assert [c.line for c in steps[3].commands_since_previous] == [8, 9, 10]
    assert steps[2].styled_prompts() == ("a room, pink living room", "blurry")
    modern = Style("modern", "{prompt}, modern interior", "cluttered")
    assert steps[3].styled_prompts({"modern": modern}) == ("a hall, modern interior", "blurry, cluttered")


def test_caller_settings_and_seed_default(scene):
    bare = scene.replace(seed=None, prompt=None)
    (step,) = run_script(bare, "render a")
    assert step.seed == 0 and step.prompt is None
    (step,) = run_script(scene, "render a", seed=11, prompt="hall", camera="front")
    assert (step.seed, step.prompt, step.camera) == (11, "hall", "front")


def test_input_scene_is_not_modified(scene):
    before = json.dumps(repr(scene))
    list(run_script(scene, "move plant by 1 0 0\ndelete chair1\nadd c copy table\nrender x"))
    assert json.dumps(repr(scene)) == before


def test_save_writes_the_scene_at_that_line(scene, tmp_path):
    script = 'move plant by 1 0 0\nsave "moved.sq.json"\ndelete plant\nsave "sub/deleted.sq.json"\nrender r'
    steps = list(run_script(scene, script, outdir=tmp_path))
    assert load_scene(tmp_path / "moved.sq.json").object("plant") == scene.move("plant", by=(1, 0, 0)).object("plant")
    assert "plant" not in load_scene(tmp_path / "sub" / "deleted.sq.json").ids
    assert steps[0].scene.ids == ["chair1", "chair2", "table"]


def test_check_happens_before_the_first_step_and_before_any_save(scene, tmp_path):
    script = 'render one\nsave "early.sq.json"\nmove plnt by 1 0 0\nrender two'
    with pytest.raises(EditError, match=r"^edits\.sqe:3:6: unknown object 'plnt' \(did you mean 'plant'\?\)$"):
        run_script(scene, script, source=SOURCE, outdir=tmp_path)  # raises on the call, not on iteration
    assert list(tmp_path.iterdir()) == []


def test_example_scripts_check_against_the_example_scenes():
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    scripts = sorted((root / "examples" / "edits").glob("*.sqe"))
    assert scripts, "examples/edits/*.sqe missing"
    for path in scripts:
        scene_name = path.read_text(encoding="utf-8").splitlines()[0].split("scene:")[-1].strip()
        plan = check_script(load_scene(root / "examples" / scene_name), path)
        assert any(hasattr(item, "stem") for item in plan), path


# -- errors, each located exactly ----------------------------------------------------------------
@pytest.mark.parametrize(
    ("script", "message"),
    [
        ("render a\nmove plnt by 1 0 0", "2:6: unknown object 'plnt' (did you mean 'plant'?)"),
        ("move plant, chiar1 by 1 0 0", "1:13: unknown object 'chiar1' (did you mean 'chair1'?)"),
        ("delete label:chiar", "1:8: no object has label 'chiar' (did you mean 'label:chair'?)"),
        ("delete sofa*", "1:8: no object id matches 'sofa*' (objects: plant, chair1, chair2, table)"),
        ("delete plant\n\nrotate plant by 3 about up", "3:8: object 'plant' was deleted at line 1"),
        ("mvoe plant by 1 0 0", "1:1: unknown command 'mvoe' (did you mean 'move'?)"),
        ("  jump", "1:3: unknown command 'jump' (commands: " + ", ".join(COMMANDS) + ")"),
        ("move plant by 1 0", "1:18: expected a number, got end of line"),
        ("move plant byx 1 0 0", "1:12: expected ',', 'by' or 'to', got 'byx'"),
        ("move plant by 0.5m 0 0", "1:15: expected a number, got '0.5m'"),
        ("rotate plant by 45 about w", "1:26: expected an axis (up, x, y or z), got 'w'"),
        ("scale plant by 0", "1:16: scale factor must be > 0, got 0"),
        ("scale plant by 1 2", "1:19: expected a number, got end of line"),
        (
            "render a\nscale plant by 1e300",
            "2:1: this edit makes object 'plant' invalid: primitives[0].scale[0]: must be a finite number,"
            " got Infinity",
        ),
        ("seed 1.5", "1:6: seed must be a whole number from 0 to 4294967295, got 1.5"),
        ('prompt "unclosed', '1:8: unterminated string; close it with " on the same line'),
        ("lock maybe", "1:6: expected on or off, got 'maybe'"),
        ('describe plnt "a fern"', "1:10: unknown object 'plnt' (did you mean 'plant'?)"),
        ('describe plant "  "', '1:16: empty description; write describe OBJECT "green velvet sofa"'),
        ("describe plant fern", "1:16: expected ',' or a \"quoted string\", got 'fern'"),
        ("add b superquadric scale 1 1 1 exponents 5 1 at 0 0 0", "1:42: exponent must be in [0.02, 4], got 5"),
        ("add b superquadric scale 1 0 1 exponents 1 1 at 0 0 0", "1:28: semi-axis must be > 0, got 0"),
        ("add table copy plant", "1:5: an object with id 'table' already exists; choose another id"),
        ("add c copy chair*", "1:12: copy needs one source object, 'chair*' matches 2 (chair1, chair2); name one id"),
        ("camera fornt", "1:8: unknown camera 'fornt' (did you mean 'front'?)"),
        ("render a\nrender a", "2:8: render name 'a' already used at line 1; choose another name"),
        ('save "../up.sq.json"', "1:6: save path '../up.sq.json' must be relative to the output folder, without '..'"),
        ('save "/abs.sq.json"', "1:6: save path '/abs.sq.json' must be relative to the output folder, without '..'"),
        ('save "scene.png"', "1:6: save path 'scene.png' must end in .sq.json; scenes are written as JSON"),
        (
            'save "a.sq.json"\nsave "./a.sq.json"',
            "2:6: './a.sq.json' is already saved at line 1; choose another file name",
        ),
    ],
)
def test_errors_name_file_line_and_column(scene, tmp_path, script, message):
    with pytest.raises(EditError) as caught:
        run_script(scene, script, source=SOURCE, outdir=tmp_path)
    assert str(caught.value) == f"{SOURCE}:{message}"
    assert "\n" not in str(caught.value)


def test_unknown_style_preset(scene):
    styles = {"modern": Style("modern", "{prompt}, modern")}
    with pytest.raises(EditError, match=r"^edits\.sqe:2:7: unknown style 'moden'; did you mean 'modern'\?"):
        check_script(scene, "render a\nstyle moden", source=SOURCE, styles=styles)


def test_save_without_output_folder(scene):
    with pytest.raises(EditError, match=r"^<script>:1:6: save needs an output folder"):
        run_script(scene, 'save "x.sq.json"')


# -- every problem of a script at once -----------------------------------------------------------
def test_every_problem_is_reported_in_line_order_one_line_each(scene):
    script = (
        "camera front\n"
        "mvoe plant by 1 0 0\n"  # syntax: unknown command
        "move plnt by 1 0 0\n"  # unknown object
        "rotate plant by 30 abut up\n"  # syntax: wrong keyword
        "add box superquadric scale 1 1 1 exponents 9 1 at 0 0 0\n"  # value out of range
        "camera fornt\n"  # unknown camera
        "render a\nrender a\n"  # name used twice
    )
    with pytest.raises(EditErrors) as caught:
        check_script(scene, script, source=SOURCE)
    assert [str(error) for error in caught.value.errors] == [
        f"{SOURCE}:2:1: unknown command 'mvoe' (did you mean 'move'?)",
        f"{SOURCE}:3:6: unknown object 'plnt' (did you mean 'plant'?)",
        f"{SOURCE}:4:20: expected 'about', got 'abut'",
        f"{SOURCE}:5:44: exponent must be in [0.02, 4], got 9",
        f"{SOURCE}:6:8: unknown camera 'fornt' (did you mean 'front'?)",
        f"{SOURCE}:8:8: render name 'a' already used at line 7; choose another name",
    ]
    error = caught.value  # an EditError located at the first problem, one line
    assert isinstance(error, EditError) and (error.line, error.column) == (2, 1) and not error.more
    assert str(error) == f"{SOURCE}:2:1: unknown command 'mvoe' (did you mean 'move'?) (and 5 more errors)"
    assert error.summary == f"{SOURCE}: 6 errors; fix them and run again"
    with pytest.raises(EditErrors) as parsed:  # parse_script alone: the syntax and value errors
        parse_script(script, SOURCE)
    assert [(e.line, e.column) for e in parsed.value.errors] == [(2, 1), (4, 20), (5, 44)]
    again = pickle.loads(pickle.dumps(error))  # e.g. from a worker process
    assert str(again) == str(error) and [str(e) for e in again.errors] == [str(e) for e in error.errors]


def test_a_failed_add_is_reported_once_not_at_every_line_naming_it(scene):
    script = "add p2 copy plnt\nmove p2 by 1 0 0\nadd p3 cpy plant\ndelete p3\nrotate p2, p3 by 5 about up\nrender a\n"
    with pytest.raises(EditErrors) as caught:
        check_script(scene, script, source=SOURCE)
    assert [(e.line, e.column) for e in caught.value.errors] == [(1, 13), (3, 8)]
    with pytest.raises(EditError, match=r"^edits\.sqe:2:6: unknown object 'p4'"):  # one problem: the EditError itself
        check_script(scene, "render a\nmove p4 by 1 0 0", source=SOURCE)


def test_at_most_max_errors_are_reported(scene):
    script = "".join(f"move plnt{k} by 1 0 0\n" for k in range(MAX_ERRORS + 5))
    with pytest.raises(EditErrors) as caught:
        check_script(scene, script, source=SOURCE)
    assert len(caught.value.errors) == MAX_ERRORS and caught.value.more
    assert caught.value.summary == f"{SOURCE}: stopped after the first {MAX_ERRORS} errors; fix these and run again"
    syntax = "mvoe\n" * (MAX_ERRORS + 5)
    with pytest.raises(EditErrors) as caught:
        parse_script(syntax, SOURCE)
    assert len(caught.value.errors) == MAX_ERRORS and caught.value.more


# -- add FILE.sq.json#OBJECT --------------------------------------------------------------------
@pytest.fixture
def other_scene_folder(tmp_path):
    """A folder with a script's neighbour scenes: a m z-up sofa, and a cm y-up lamp in a subfolder."""
    sofa = SceneObject(
        "sofa",
        "sofa",
        (
            Primitive((1.0, 0.4, 0.2), (0.1, 0.1), translation=(3.0, 2.0, 0.2)),
            Primitive((1.0, 0.1, 0.4), (0.1, 0.1), translation=(3.0, 2.4, 0.4)),
        ),
        color=(0.2, 0.5, 0.3),
        prompt="green velvet sofa",
    )
    save_scene(Scene(objects=(sofa,)), tmp_path / "living.sq.json")
    lamp = SceneObject("lamp", "lamp", (Primitive((10.0, 80.0, 10.0), (1.0, 1.0), translation=(50.0, 80.0, -100.0)),))
    (tmp_path / "more scenes").mkdir()
    save_scene(Scene(objects=(lamp,), units="cm", up="y"), tmp_path / "more scenes" / "hall.sq.json")
    return tmp_path


def test_add_an_object_of_another_scene_as_it_is_there_or_at_a_point(scene, other_scene_folder):
    source = load_scene(other_scene_folder / "living.sq.json").object("sofa")
    script = (
        "add living.sq.json#sofa\n"
        "add living.sq.json#sofa as sofa2 at 0 0 1   # a comment after it\n"
        'add "more scenes/hall.sq.json#lamp" as lamp\n'
        "move sofa2 by 0 0 1\nrender a"
    )
    (add, placed, lamp, *_) = parse_script(script)
    assert add == AddImport("living.sq.json", "sofa", None, None, **_where(add))
    assert (placed.new_id, placed.at, lamp.path) == ("sofa2", (0.0, 0.0, 1.0), "more scenes/hall.sq.json")
    assert placed.text == "add living.sq.json#sofa as sofa2 at 0 0 1"  # its '#' is not a comment; the comment is gone
    (step,) = run_script(scene, script, folder=other_scene_folder)
    assert step.scene.ids[-3:] == ["sofa", "sofa2", "lamp"]
    assert step.scene.object("sofa") == source  # its primitives, colour, label and prompt, where they were
    assert np.allclose(step.scene.bounds(["sofa2"]).mean(0), (0.0, 0.0, 2.0))  # centre at the point, then moved
    lamp = step.scene.object("lamp").primitives[0]  # cm, y up -> m, z up: scene (x, y, z) = hall's (x, -z, y) / 100
    assert np.allclose(lamp.translation, (0.5, 1.0, 0.8)) and np.allclose(
        step.scene.object("lamp").bounds()[1] - lamp.translation, (0.1, 0.1, 0.8)
    )


def _where(command):
    return {key: getattr(command, key) for key in ("line", "column", "text", "argument_column")}


@pytest.mark.parametrize(
    ("line", "message"),
    [
        (
            "add ../living.sq.json#sofa",
            "1:5: '../living.sq.json' must be relative to the script's folder ({folder}), without '..'",
        ),
        (
            "add /tmp/living.sq.json#sofa",
            "1:5: '/tmp/living.sq.json' must be relative to the script's folder ({folder}), without '..'",
        ),
        ("add none.sq.json#sofa", "1:5: {folder}/none.sq.json: no such file"),
        ("add living.sq.json#sfa", "1:5: living.sq.json: unknown object 'sfa' (did you mean 'sofa'?)"),
        ("add living.sq.json#sofa as plant", "1:5: an object with id 'plant' already exists; choose another id"),
        (
            'add "living.json#sofa"',
            "1:5: expected FILE.sq.json#OBJECT, got 'living.json#sofa'; e.g. add \"room.sq.json#sofa\"",
        ),
        ("add bad.sq.json#x", "1:5: {folder}/bad.sq.json:1:1: invalid JSON: Expecting value"),
    ],
)
def test_add_from_a_file_errors(scene, other_scene_folder, line, message):
    (other_scene_folder / "bad.sq.json").write_text("nope")
    with pytest.raises(EditError) as caught:
        check_script(scene, line, source=SOURCE, folder=other_scene_folder)
    assert str(caught.value) == f"{SOURCE}:" + message.format(folder=other_scene_folder)


def test_add_from_a_file_keeps_an_existing_id_out(scene, other_scene_folder):
    clash = scene.add(SceneObject("sofa", "sofa", (Primitive((1, 1, 1), (1, 1)),)))
    with pytest.raises(EditError, match="an object with id 'sofa' already exists; add 'as NEW_ID'"):
        check_script(clash, "add living.sq.json#sofa", folder=other_scene_folder)


def test_add_from_a_file_refuses_a_link_out_of_the_folder(scene, other_scene_folder, tmp_path_factory):
    outside = tmp_path_factory.mktemp("outside")
    save_scene(Scene(objects=(_object("x", "x", (0.0, 0.0, 0.0)),)), outside / "x.sq.json")
    (other_scene_folder / "link.sq.json").symlink_to(outside / "x.sq.json")
    with pytest.raises(
        EditError, match=r"link.sq.json: resolves outside .* \(a symbolic link\?\); refusing to read it$"
    ):
        check_script(scene, "add link.sq.json#x", folder=other_scene_folder)


def test_a_script_file_finds_scenes_beside_it(scene, other_scene_folder):
    path = other_scene_folder / "edits.sqe"
    path.write_text("add living.sq.json#sofa\nrender a\n")
    (step,) = check_script(scene, path)
    assert "sofa" in step.scene.ids


# -- property: the parser only ever raises its own error -----------------------------------------
_WORDS = list(COMMANDS) + [
    "by", "to", "about", "up", "x", "copy", "offset", "label", "superquadric", "scale", "exponents", "at",
    "rotated", "on", "off", "plant", "chair*", "label:chair", ",", "1", "-2.5", "1e999", "0", '"s"', '"',
    "#", "\n", "\\", "\t",
]  # fmt: skip
_TEXT = st.one_of(st.text(max_size=80), st.lists(st.sampled_from(_WORDS), max_size=14).map(" ".join))


@settings(max_examples=300, deadline=None)
@given(_TEXT)
def test_random_text_parses_or_raises_edit_error(text):
    try:
        parse_script(text, SOURCE)
    except EditError as exc:
        assert str(exc).startswith(f"{SOURCE}:{exc.line}:{exc.column}: ") and "\n" not in str(exc)


@settings(max_examples=150, deadline=None)
@given(_TEXT)
def test_random_text_checks_or_raises_edit_error(text):
    scene = Scene(objects=(_object("plant", "plant", (0.0, 0.0, 0.0)), _object("chair1", "chair", (1.0, 0.0, 0.0))))
    try:
        check_script(scene, text, source=SOURCE, styles={}, can_save=False)
    except EditError:
        pass


# -- edits that rest objects on others (sq2img.contact) -----------------------------------------
def _room():
    """A floor slab with its top at 0, a wall at x = 2, a table (top at 0.76), a box on the floor, a ball."""

    def part(scale, exponents, centre):
        return Primitive(scale, exponents, translation=centre)

    legs = [part((0.02, 0.02, 0.36), (0.1, 1.0), (x, y, 0.36)) for x in (-0.5, 0.5) for y in (-0.3, 0.3)]
    return Scene(
        objects=(
            SceneObject("floor", "floor", (part((3, 3, 0.05), (0.1, 0.1), (0, 0, -0.05)),)),
            SceneObject("wall", "wall", (part((0.05, 3, 1.5), (0.1, 0.1), (2.05, 0, 1.5)),)),
            SceneObject("table", "table", (part((0.6, 0.4, 0.02), (0.1, 0.1), (0, 0, 0.74)), *legs)),
            SceneObject("box", "box", (part((0.1, 0.1, 0.1), (0.1, 0.1), (0.2, 0.1, 0.1)),)),
            SceneObject("ball", "ball", (part((0.3, 0.3, 0.3), (1.0, 1.0), (-1.5, -1.5, 0.5)),)),
        )
    )


def test_drop_place_and_until_contact_parse_with_positions():
    drop, place, placed_at, move, plain = parse_script(
        "drop ball, label:box\nplace on on contact\nplace box on table at 0.1 -2\n"
        "move box by 3 0 0 until contact\nmove until by 1 0 0"
    )
    assert [(p.text, p.column) for p in drop.selection.parts] == [("ball", 6), ("label:box", 12)]
    assert (place.selection.text, place.target.text, place.at) == ("on", "contact", None)
    assert place.target.parts[0].column == 13 and placed_at.at == (0.1, -2.0)
    assert move.until_contact and move.by == (3.0, 0.0, 0.0) and not plain.until_contact
    assert plain.selection.text == "until"


def test_drop_place_and_move_until_contact_rest_objects_within_a_millimetre():
    scene = _room()
    dropped = _final(scene, "drop ball")
    assert dropped.object("ball").bounds()[0][2] == pytest.approx(0.0, abs=1e-3)
    placed = _final(scene, "place box on table")
    assert placed.object("box").bounds()[0][2] == pytest.approx(0.76, abs=1e-3)
    assert placed.object("box").primitives[0].translation[:2] == scene.object("box").primitives[0].translation[:2]
    moved = _final(scene, "move box by 3 0 0 until contact")
    assert moved.object("box").bounds()[1][0] == pytest.approx(2.0, abs=1e-3)
    assert _final(scene, "place box on table at 0.3 -0.2").object("box").bounds().mean(axis=0) == pytest.approx(
        [0.3, -0.2, 0.86], abs=1e-3
    )


@pytest.mark.parametrize(
    ("script", "message"),
    [
        (
            "delete floor\ndrop  ball",
            "2:7: nothing below 'ball' to rest on and no floor (an object labelled floor);"
            " move it over another object or add a floor",
        ),
        ("place box, ball on ball", "1:20: 'ball' cannot be placed on itself; name another object to place it on"),
        ("place box on tabel", "1:14: unknown object 'tabel' (did you mean 'table'?)"),
        ("move box by 0 0 0 until contact", "1:1: `by` must be a finite, non-zero vector to move until contact"),
        ("place box on", "1:13: expected an object (id, glob or label:NAME), got end of line"),
    ],
)
def test_resting_edits_errors_name_file_line_and_column(tmp_path, script, message):
    with pytest.raises(EditError) as caught:
        run_script(_room(), script, source=SOURCE, outdir=tmp_path)
    assert str(caught.value).startswith(f"{SOURCE}:{message}")
    assert "\n" not in str(caught.value)


def test_resting_edits_errors_are_reported_together_and_nothing_is_saved(tmp_path):
    script = 'delete floor\ndrop ball\nplace box on box\nsave "out.sq.json"\nrender a\n'
    with pytest.raises(EditErrors) as caught:
        run_script(_room(), script, source=SOURCE, outdir=tmp_path)
    assert [(e.line, e.column) for e in caught.value.errors] == [(2, 6), (3, 14)]
    assert not list(tmp_path.iterdir())


def test_physics_problems_an_edit_makes_are_warnings_at_the_edit_or_errors_when_strict():
    from sq2img.contact import ContactOptions
    from sq2img.errors import Sq2imgWarning

    scene = _room().translate(["ball"], (0, 0, 0.5))  # the input floats: its own problem, not the script's
    script = "render start\nmove box by 1.75 0 0\nmove table by 0 0 0.2\nrender moved\n"
    with pytest.warns(Sq2imgWarning) as caught:
        check_script(scene, script, source=SOURCE, physics=ContactOptions())
    assert [str(w.message) for w in caught] == [
        f"{SOURCE}:2:1: wall and box interpenetrate by 5.0 cm (more than the 1.0 cm tolerance);"
        " move one out of the other (at render 'moved')",
        f"{SOURCE}:3:1: table floats 20.0 cm above 'floor' (more than the 1.0 cm tolerance); drop it,"
        ' or give it "mount": "wall" or "ceiling" if it hangs (at render \'moved\')',
    ]
    with pytest.raises(EditErrors) as strict:
        check_script(scene, script, source=SOURCE, physics=ContactOptions(strict=True))
    assert [(e.line, e.column) for e in strict.value.errors] == [(2, 1), (3, 1)]
    with pytest.warns(Sq2imgWarning) as fixed:  # the fixes make nothing new at the next render
        check_script(scene, script + "move box by -1.75 0 0\ndrop table\nrender fixed\n", physics=ContactOptions())
    assert len(fixed) == 2
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_script(scene, script, source=SOURCE)  # without physics options: nothing checked
