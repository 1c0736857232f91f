import copy
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sq2img.errors import Sq2imgError
from sq2img.scene import (
    Primitive,
    SceneFormatError,
    SceneObject,
    SelectionError,
    load_scene,
    save_scene,
    scene_from_dict,
    scene_to_dict,
)

BOX = {"scale": [0.2, 0.2, 0.2], "exponents": [0.1, 0.1], "rotation": [1, 0, 0, 0], "translation": [0, 0, 0.2]}


def document(**overrides):
    doc = {
        "format": "sq2img.scene",
        "version": 1,
        "objects": [
            {"id": "plant", "label": "plant", "primitives": [dict(BOX, translation=[1, 0, 0.2])]},
            {"id": "chair1", "label": "chair", "primitives": [BOX, dict(BOX, translation=[0, 0, 0.6])]},
            {
                "id": "chair2",
                "label": "chair",
                "color": [0.5, 0.2, 0.1],
                "primitives": [dict(BOX, translation=[0, 2, 0.2])],
            },
        ],
        "cameras": {
            "front": {"position": [0, -4, 1.5], "look_at": [0, 0, 0.5], "fov_deg": 45, "width": 640, "height": 480}
        },
    }
    doc.update(overrides)
    return copy.deepcopy(doc)


def problems_of(doc):
    with pytest.raises(SceneFormatError) as info:
        scene_from_dict(doc, "room.sq.json")
    return info.value.problems


@pytest.mark.parametrize(
    "mutate, expected",
    [
        (
            lambda d: d["objects"][1]["primitives"][0].update(scale=[0.2, -0.2, 0.1]),
            "room.sq.json: objects[1].primitives[0].scale[1]: must be >= 1e-06, got -0.2",
        ),
        (
            lambda d: d["objects"][0]["primitives"][0].update(translation=[0, float("nan"), 0]),
            "room.sq.json: objects[0].primitives[0].translation[1]: must be a finite number, got NaN",
        ),
        (
            lambda d: d["objects"][0]["primitives"][0].update(scale=[float("inf"), 1, 1]),
            "room.sq.json: objects[0].primitives[0].scale[0]: must be a finite number, got Infinity",
        ),
        (
            lambda d: d["objects"][0]["primitives"][0].update(rotation=[0, 0, 0, 0]),
            "room.sq.json: objects[0].primitives[0].rotation: quaternion [w, x, y, z] must not be zero",
        ),
        (
            lambda d: d["objects"][2].update(id="chair1"),
            "room.sq.json: objects[2].id: duplicate id 'chair1' (first used at objects[1])",
        ),
        (
            lambda d: d["objects"][0]["primitives"][0].update(exponents=[0.01, 1]),
            "room.sq.json: objects[0].primitives[0].exponents[0]: must be in [0.02, 4], got 0.01",
        ),
        (
            lambda d: d["objects"][0]["primitives"][0].update(exponents=[1, 4.5]),
            "room.sq.json: objects[0].primitives[0].exponents[1]: must be in [0.02, 4], got 4.5",
        ),
        (lambda d: d.update(format="something.else"), 'room.sq.json: format: must be "sq2img.scene"'),
        (lambda d: d.update(version=2), "room.sq.json: version: 2 is newer than this sq2img reads (1); upgrade sq2img"),
        (
            lambda d: d["objects"][0]["primitives"][0].pop("scale"),
            "room.sq.json: objects[0].primitives[0].scale: missing",
        ),
        (
            lambda d: d["objects"][0].update(primitives=[]),
            "room.sq.json: objects[0].primitives: must be a non-empty list",
        ),
        (lambda d: d["cameras"]["front"].update(width=0), "room.sq.json: cameras.front.width: must be >= 8, got 0"),
        (lambda d: d.update(up="x"), 'room.sq.json: up: must be "z" or "y"'),
        (lambda d: d["objects"][0].update(colour=[1, 0, 0]), "room.sq.json: objects[0].colour: unknown field"),
        (
            lambda d: d["objects"][2].update(color=[200, 0, 0]),
            "room.sq.json: objects[2].color[0]: must be <= 1, got 200",
        ),
        (
            lambda d: d["objects"][1].update(prompt="  "),
            "room.sq.json: objects[1].prompt: must be a non-empty string, got '  '",
        ),
        (
            lambda d: d["objects"][1].update(prompt=["red"]),
            "room.sq.json: objects[1].prompt: must be a non-empty string, got list",
        ),
        (
            lambda d: d["objects"][2].update(mount="roof"),
            'room.sq.json: objects[2].mount: must be one of "floor", "wall", "ceiling", got \'roof\'',
        ),
    ],
)
def test_each_error_class_is_reported_with_its_path(mutate, expected):
    doc = document()
    mutate(doc)
    problems = problems_of(doc)
    assert any(p.startswith(expected) for p in problems), problems


def test_every_problem_is_reported_at_once():
    doc = document()
    doc["objects"][0]["primitives"][0]["scale"] = [-1, -1, 1]
    doc["objects"][2]["id"] = "plant"
    assert len(problems_of(doc)) == 3


def test_quaternions_are_normalised():
    doc = document()
    doc["objects"][0]["primitives"][0]["rotation"] = [2, 0, 0, 0]
    assert scene_from_dict(doc).objects[0].primitives[0].rotation == (1.0, 0.0, 0.0, 0.0)


def test_round_trip_is_exact(tmp_path):
    doc = document(prompt="a room", seed=7, units="cm", up="y")
    doc["objects"][0]["primitives"][0]["rotation"] = [0.3, 0.1, -0.7, 0.2]
    doc["objects"][0]["primitives"][0]["translation"] = [0.1, 1 / 3, 2e-17]
    doc["objects"][1]["prompt"] = 'a "green" velvet armchair, ünïcode'
    scene = scene_from_dict(doc)
    assert scene.objects[1].prompt == 'a "green" velvet armchair, ünïcode' and scene.objects[0].prompt is None
    path = tmp_path / "room.sq.json"
    save_scene(scene, path)
    again = load_scene(path)
    assert again == scene
    save_scene(again, tmp_path / "again.sq.json")
    assert (tmp_path / "again.sq.json").read_text() == path.read_text()
    assert scene_to_dict(again)["units"] == "cm" and again.metres_per_unit == 0.01
    assert "prompt" not in scene_to_dict(again)["objects"][0]  # absent stays absent


def test_load_reports_syntax_errors_with_line(tmp_path):
    path = tmp_path / "bad.sq.json"
    path.write_text('{\n  "format": "sq2img.scene",\n  "version": 1,\n  "objects": [,]\n}\n')
    with pytest.raises(Sq2imgError, match=r"bad.sq.json:4:\d+: invalid JSON"):
        load_scene(path)
    with pytest.raises(Sq2imgError, match="no such file"):
        load_scene(tmp_path / "missing.sq.json")


def test_save_is_atomic_and_leaves_no_temp_files(tmp_path):
    scene = scene_from_dict(document())
    path = tmp_path / "out.sq.json"
    path.write_text("old")
    save_scene(scene, path)
    assert [p.name for p in tmp_path.iterdir()] == ["out.sq.json"]
    assert json.loads(path.read_text())["format"] == "sq2img.scene"


def test_selections():
    scene = scene_from_dict(document())
    assert scene.select("plant") == ["plant"]
    assert scene.select("chair*") == ["chair1", "chair2"]
    assert scene.select("label:chair") == ["chair1", "chair2"]
    assert scene.select("chair2, plant") == ["plant", "chair2"]
    with pytest.raises(SelectionError, match=r"did you mean 'plant'"):
        scene.select("plnt")
    with pytest.raises(SelectionError, match="no object id matches 'sofa\\*'"):
        scene.select("sofa*")
    with pytest.raises(SelectionError, match="did you mean 'label:chair'"):
        scene.select("label:chiar")


def test_move_rotate_scale_act_about_the_selection_centre():
    scene = scene_from_dict(document())
    before = scene.object("chair1")
    centre = before.bounds().mean(axis=0)
    moved = scene.move("chair1", by=(1, 0, 0)).object("chair1")
    np.testing.assert_allclose(moved.bounds(), before.bounds() + [1, 0, 0])
    placed = scene.move("chair1", to=(5, 5, 5)).object("chair1")
    np.testing.assert_allclose(placed.bounds().mean(axis=0), [5, 5, 5])
    turned = scene.rotate("chair1", 90, "x").object("chair1")
    np.testing.assert_allclose(turned.bounds().mean(axis=0), centre, atol=1e-9)
    np.testing.assert_allclose(turned.primitives[1].translation, centre + [0, -0.2, 0], atol=1e-9)
    grown = scene.scale("chair1", 2).object("chair1")
    np.testing.assert_allclose(grown.bounds().mean(axis=0), centre)
    np.testing.assert_allclose(grown.primitives[0].scale, [0.4, 0.4, 0.4])
    stretched = scene.scale("chair1", (1, 1, 3)).object("chair1")
    np.testing.assert_allclose(stretched.primitives[0].scale, [0.2, 0.2, 0.6])
    assert scene.object("chair1") == before  # scenes are immutable


def test_copy_add_delete():
    scene = scene_from_dict(document())
    copied = scene.copy("plant", "plant2", offset=(0, 1, 0))
    original, duplicate = copied.object("plant"), copied.object("plant2")
    assert duplicate.label == original.label
    assert duplicate.primitives[0].scale == original.primitives[0].scale
    np.testing.assert_allclose(duplicate.bounds(), original.bounds() + [0, 1, 0])
    with pytest.raises(Sq2imgError, match="already exists"):
        copied.copy("plant", "plant2")
    box = SceneObject("box1", "box", (Primitive((0.1, 0.1, 0.1), (0.1, 0.1)),))
    assert copied.add(box).ids[-1] == "box1"
    assert copied.delete("label:chair").ids == ["plant", "plant2"]


def test_mount_round_trips_and_survives_edits():
    doc = document()
    doc["objects"][0]["mount"] = "wall"
    scene = scene_from_dict(doc)
    assert scene.object("plant").mount == "wall" and scene.object("chair1").mount is None
    assert scene_to_dict(scene)["objects"][0]["mount"] == "wall" and "mount" not in scene_to_dict(scene)["objects"][1]
    assert scene.move("plant", by=(0, 0, 1)).copy("plant", "plant2").object("plant2").mount == "wall"


def test_translate_moves_exact_ids():
    scene = scene_from_dict(document())
    moved = scene.translate(["chair1"], (0.0, 0.0, 0.5))
    np.testing.assert_allclose(moved.object("chair1").bounds(), scene.object("chair1").bounds() + [0, 0, 0.5])
    assert moved.object("plant") is scene.object("plant")
    with pytest.raises(SelectionError, match="did you mean 'chair1'"):
        scene.translate(["chiar1"], (0, 0, 1))


def test_documents_are_not_modified_by_loading():
    doc = document()
    frozen = copy.deepcopy(doc)
    scene_from_dict(doc)
    assert doc == frozen


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=20,
)


@settings(max_examples=200, deadline=None)
@given(
    st.fixed_dictionaries(
        {"format": st.just("sq2img.scene"), "version": st.just(1)},
        optional={"objects": json_values, "cameras": json_values, "up": json_values, "seed": json_values},
    )
)
def test_arbitrary_documents_give_a_scene_or_a_format_error(doc):
    try:
        scene_from_dict(doc)
    except SceneFormatError as exc:
        assert exc.problems and all(p.startswith("<dict>: ") for p in exc.problems)
