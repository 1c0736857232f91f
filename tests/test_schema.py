import json
from importlib import resources
from pathlib import Path

import jsonschema
import pytest

from sq2img.scene import SceneFormatError, load_scene, scene_from_dict, scene_to_dict

EXAMPLES = sorted(Path(__file__).parent.parent.joinpath("examples").glob("*.sq.json"))


def schema():
    return json.loads(resources.files("sq2img").joinpath("schema/scene.schema.json").read_text())


def test_schema_is_valid_json_schema():
    jsonschema.Draft202012Validator.check_schema(schema())


def test_examples_exist():
    assert len(EXAMPLES) >= 2


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_examples_load_and_match_the_schema(path):
    scene = load_scene(path)
    assert len(scene.cameras) >= 2
    jsonschema.validate(json.loads(path.read_text()), schema())
    jsonschema.validate(scene_to_dict(scene), schema())


def test_schema_rejects_what_the_loader_rejects():
    doc = {
        "format": "sq2img.scene",
        "version": 1,
        "objects": [{"id": "a", "primitives": [{"scale": [1, -1, 1], "exponents": [1, 1], "translation": [0, 0, 0]}]}],
    }
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(doc, schema())


def test_schema_and_loader_agree_on_object_prompts():
    primitive = {"scale": [1, 1, 1], "exponents": [1, 1], "translation": [0, 0, 0]}
    sofa = {"id": "a", "prompt": "green velvet sofa", "primitives": [primitive]}
    doc = {"format": "sq2img.scene", "version": 1, "objects": [sofa]}
    jsonschema.validate(doc, schema())
    assert scene_to_dict(scene_from_dict(doc))["objects"][0]["prompt"] == "green velvet sofa"
    for bad in ("", "   ", 3):
        doc["objects"][0]["prompt"] = bad
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(doc, schema())


def test_schema_and_loader_agree_on_mounts():
    primitive = {"scale": [1, 1, 1], "exponents": [1, 1], "translation": [0, 0, 0]}
    tv = {"id": "tv", "mount": "wall", "primitives": [primitive]}
    doc = {"format": "sq2img.scene", "version": 1, "objects": [tv]}
    for mount in ("floor", "wall", "ceiling"):
        doc["objects"][0]["mount"] = mount
        jsonschema.validate(doc, schema())
        assert scene_from_dict(doc).objects[0].mount == mount
    doc["objects"][0]["mount"] = "roof"
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(doc, schema())
    with pytest.raises(SceneFormatError, match=r"objects\[0\]\.mount: must be one of"):
        scene_from_dict(doc)
