"""Condition images: exact normals from both backends, NormalBae and ADE20K colours, the registry."""

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from sq2img.camera import Camera
from sq2img.cli import main
from sq2img.errors import Sq2imgError, Sq2imgWarning
from sq2img.render import control_image
from sq2img.render import platform as gl_platform
from sq2img.render.conditions import CONDITIONS, condition_image, condition_legend, get_condition, normal_image
from sq2img.render.segmentation import load_seg_map
from sq2img.scene import Primitive, Scene, SceneObject

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
GL = gl_platform.bound_platform() or ("egl" if gl_platform.gpu_egl_device_count() else "osmesa")
BOX = (0.1, 0.1)
SPHERE = (1.0, 1.0)
FACING_CAMERA, FACING_LEFT, FACING_UP = (127, 127, 255), (255, 127, 127), (127, 255, 127)


pytestmark = pytest.mark.usefixtures("single_torch_thread")  # the ray caster runs many small kernels


def box(object_id, label, scale, translation, exponents=BOX):
    return SceneObject(object_id, label, (Primitive(tuple(scale), exponents, translation=tuple(translation)),))


def corridor():
    """A back wall facing the camera, a right wall facing left and a floor facing up; the camera looks along +y."""
    objects = (
        box("back", "wall", (3.0, 0.1, 3.0), (0.0, 6.0, 0.0)),
        box("right", "wall", (0.1, 6.0, 3.0), (1.5, 0.0, 0.0)),
        box("floor", "floor", (3.0, 6.0, 0.1), (0.0, 0.0, -1.2)),
    )
    return Scene(objects=objects), Camera((0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 90.0, 65, 65)


def angles_degrees(a, b):
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))


def test_normals_are_unit_on_hits_and_zero_on_the_background(renderer):
    scene = Scene(objects=(box("ball", "ball", (1, 1, 1), (0, 0, 0), SPHERE),))
    result = renderer.render(scene, Camera((0.0, -3.0, 0.0), (0.0, 0.0, 0.0), 40.0, 65, 65))
    hit = result.depth > 0
    assert result.normals.shape == (65, 65, 3) and result.normals.dtype == np.float32
    assert np.allclose(np.linalg.norm(result.normals[hit], axis=-1), 1.0, atol=1e-5)
    assert not result.normals[~hit].any()
    # OpenCV camera axes: the sphere's centre faces the camera (-z), its right side points +x, its top -y
    assert np.allclose(result.normals[32, 32], (0.0, 0.0, -1.0), atol=1e-3)
    row = result.normals[32][hit[32]]
    assert row[0, 0] < -0.5 and row[-1, 0] > 0.5
    column = result.normals[:, 32][hit[:, 32]]
    assert column[0, 1] < -0.5 and column[-1, 1] > 0.5


@pytest.mark.parametrize("exponents", [(0.02, 0.02), (0.02, 4.0), (4.0, 0.02), (3.5, 1.0)])
def test_normals_stay_finite_for_extreme_exponents(renderer, exponents):
    primitive = Primitive.from_arrays([0.5, 0.3, 0.4], exponents, [0.8, 0.3, -0.4, 0.3], [0.0, 0.0, 0.0])
    scene = Scene(objects=(SceneObject("t", "t", (primitive,)),))
    result = renderer.render(scene, Camera((1.2, -2.5, 1.0), (0.0, 0.0, 0.0), 40.0, 64, 48))
    hit = result.depth > 0
    assert hit.sum() > 100 and np.isfinite(result.normals).all()
    assert np.allclose(np.linalg.norm(result.normals[hit], axis=-1), 1.0, atol=1e-5)


def test_normals_can_be_skipped(renderer):
    scene, camera = corridor()
    full, lean = renderer.render(scene, camera), renderer.render(scene, camera, normals=False)
    assert lean.normals is None and np.array_equal(lean.depth, full.depth)
    assert np.array_equal(lean.instances, full.instances)
    with pytest.raises(Sq2imgError, match="condition 'normal' needs the render's normals; render with normals=True"):
        condition_image(lean, "normal")
    assert np.array_equal(np.asarray(condition_image(lean, "seg")), np.asarray(condition_image(full, "seg")))


@pytest.mark.parametrize("exponents", [SPHERE, BOX, (0.5, 1.5)], ids=["sphere", "box", "mixed"])
def test_gl_normals_agree_with_the_ray_caster(exponents, gl, ray):
    primitive = Primitive((0.8, 0.6, 0.5), exponents, (0.9238795, 0.0, 0.3826834, 0.0), (0.1, 0.0, 0.05))
    scene = Scene(objects=(SceneObject("thing", "thing", (primitive,)),))
    camera = Camera((1.5, -3.0, 1.2), (0.0, 0.0, 0.0), 40.0, 160, 120)
    a, b = gl.render(scene, camera), ray.render(scene, camera)
    both = (a.instances > 0) & (b.instances > 0)
    inner = both.copy()  # away from the silhouette, where the two outlines differ by under a pixel
    inner[1:-1, 1:-1] &= both[:-2, 1:-1] & both[2:, 1:-1] & both[1:-1, :-2] & both[1:-1, 2:]
    error = angles_degrees(a.normals[inner], b.normals[inner])
    assert inner.sum() > 2000
    assert np.percentile(error, 99) < 0.1  # degrees: float32 rounding; the mesh alone gave 2-5


def test_normal_colours_are_the_annotators(renderer):
    scene, camera = corridor()
    image = np.asarray(condition_image(renderer.render(scene, camera), "normal"))
    assert tuple(image[32, 32]) == FACING_CAMERA  # the back wall, straight ahead
    assert tuple(image[32, 60]) == FACING_LEFT  # the right wall faces image left
    assert tuple(image[60, 32]) == FACING_UP  # the floor faces up


def test_normal_image_convention_and_background():
    normals = np.zeros((1, 5, 3), np.float32)
    normals[0, :4] = [(0, 0, -1), (-1, 0, 0), (0, -1, 0), (0.99999994, 0, 0)]
    image = normal_image(normals)
    assert [tuple(p) for p in image[0]] == [FACING_CAMERA, FACING_LEFT, FACING_UP, (0, 127, 127), (0, 0, 0)]


def test_seg_colours_are_ade20k(renderer):
    objects = (
        box("sofa_1", "couch", (0.4, 0.4, 0.4), (-0.9, 0.0, 0.0)),
        box("chair_2", "Dining_Chair", (0.4, 0.4, 0.4), (0.0, 0.0, 0.0)),
        box("thing", "zorblax", (0.4, 0.4, 0.4), (0.9, 0.0, 0.0)),
    )
    result = renderer.render(Scene(objects=objects), Camera((0.0, -5.0, 0.0), (0.0, 0.0, 0.0), 30.0, 120, 40))
    with pytest.warns(Sq2imgWarning, match="'zorblax'.*drawn as 'box'"):
        image = np.asarray(condition_image(result, "seg"))
    assert tuple(image[20, 60]) == (204, 70, 3)  # chair
    assert tuple(image[20, 60 - 15]) == (11, 102, 255)  # sofa (couch is a synonym)
    assert tuple(image[20, 60 + 15]) == (0, 255, 20)  # unknown -> box, the stated fallback
    assert tuple(image[0, 0]) == (0, 0, 0)  # nothing hit
    with warnings.catch_warnings(record=True):
        legend = condition_legend(result, "seg")
    assert legend["unknown_labels"] == ["zorblax"] and legend["fallback"] == "box"
    by_class = {entry["class"]: entry for entry in legend["classes"]}
    assert by_class["sofa"]["color"] == [11, 102, 255] and by_class["sofa"]["objects"][0]["id"] == "sofa_1"
    assert set(by_class) == {"sofa", "chair", "box"}


def test_seg_map_file_overrides_the_table(tmp_path, ray):
    path = tmp_path / "map.json"
    path.write_text(json.dumps({"labels": {"zorblax": "Lamp"}, "background": "wall", "fallback": "plant"}))
    result = ray.render(Scene(objects=(box("z", "zorblax", (0.4,) * 3, (0, 0, 0)),)), Camera((0, -5, 0), (0, 0, 0)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        image = np.asarray(condition_image(result, "seg", seg_map=path))
    assert tuple(image[256, 256]) == (224, 255, 8)  # lamp
    assert tuple(image[0, 0]) == (120, 120, 120)  # background drawn as wall
    assert load_seg_map(path).lookup("couch") == ("sofa", True)  # the built-in entries stay
    assert load_seg_map(path).lookup("unheard of") == ("plant", False)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('{"labels": {"a": "sofa"', "map.json:1:24: invalid JSON"),
        ('{"labels": {"a": "sofaa"}}', "map.json: labels.a: unknown ADE20K class 'sofaa' (did you mean 'sofa'?)"),
        ('{"label": {}}', "map.json: label: unknown field"),
        ('{"fallback": 3}', "map.json: fallback: must be an ADE20K class name"),
        ("[]", "map.json: (top level): must be a JSON object"),
    ],
)
def test_bad_seg_map_files_are_one_line(tmp_path, text, message):
    path = tmp_path / "map.json"
    path.write_text(text)
    with pytest.raises(Sq2imgError) as info:
        load_seg_map(path)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_registry_and_options(ray):
    assert set(CONDITIONS) >= {"depth", "normal", "seg", "edges"}
    with pytest.raises(Sq2imgError, match=r"unknown condition 'normals' \(did you mean 'normal'\?\)"):
        get_condition("normals")
    result = ray.render(Scene(objects=(box("b", "box", (0.5,) * 3, (0, 0, 0)),)), Camera((0, -4, 1), (0, 0, 0)))
    for name in CONDITIONS:
        image = condition_image(result, name)
        assert image.mode == "RGB" and image.size == (512, 512)
    depth = condition_image(result, "depth", encoding="linear")
    assert np.array_equal(np.asarray(depth), control_image(result.depth, "linear"))
    assert get_condition("depth").options == ("encoding",) and get_condition("seg").options == ("seg_map",)
    with pytest.raises(Sq2imgError, match="condition 'normal' takes no option 'encoding'"):
        condition_image(result, "normal", encoding="linear")


def test_edges_outline_objects_and_creases(ray):
    scene, camera = corridor()
    edges = np.asarray(condition_image(ray.render(scene, camera), "edges"))[..., 0]
    assert set(np.unique(edges)) == {0, 255}
    assert edges[32, 32] == 0 and edges[5, 5] == 0  # inside a face
    assert edges[:, 45:].any(axis=1)[20:45].all()  # the right wall meets the back wall: one vertical line


def test_condition_images_save_as_rgb_png(tmp_path, ray):
    result = ray.render(Scene(objects=(box("b", "box", (0.5,) * 3, (0, 0, 0)),)), Camera((0, -4, 1), (0, 0, 0)))
    condition_image(result, "normal").save(tmp_path / "n.png")
    assert Image.open(tmp_path / "n.png").mode == "RGB"


def test_depth_command_writes_the_chosen_conditions(tmp_path, capsys):
    scene = EXAMPLES / "living_room.sq.json"
    common = ["--size", "48x32", "--gl", GL]
    assert main(["depth", str(scene), "-o", str(tmp_path / "a"), "--conditions", "normal,edges", *common]) == 0
    names = {p.name.removeprefix("living_room_front_") for p in (tmp_path / "a").iterdir()}
    assert {"normal.png", "edges.png"} <= names and not names & {"control.png", "seg.png", "seg.json"}
    assert main(["depth", str(scene), "-o", str(tmp_path / "b"), *common]) == 0
    legend = json.loads((tmp_path / "b" / "living_room_front_seg.json").read_text())
    assert legend["palette"] == "ADE20K-150" and legend["unknown_labels"] == []
    seg = np.asarray(Image.open(tmp_path / "b" / "living_room_front_seg.png"))
    drawn = {tuple(c) for c in seg.reshape(-1, 3)}
    assert drawn <= {tuple(entry["color"]) for entry in legend["classes"]} | {(0, 0, 0)}


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--conditions", "depth,normals"], "unknown condition 'normals' (did you mean 'normal'?)"),
        (["--conditions", ","], "--conditions needs at least one condition"),
        (["--seg-map", "MAP"], "map.json:1:12: invalid JSON in seg map file"),
    ],
)
def test_depth_command_bad_condition_input_is_one_line_and_writes_nothing(tmp_path, capsys, extra, message):
    (tmp_path / "map.json").write_text('{"labels": ')
    extra = [str(tmp_path / "map.json") if e == "MAP" else e for e in extra]
    out = tmp_path / "out"
    assert main(["depth", str(EXAMPLES / "corner.sq.json"), "-o", str(out), "--gl", GL, *extra]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and not out.exists()


def test_unknown_labels_are_one_warning_line_for_all_views(tmp_path, capsys):
    doc = json.loads((EXAMPLES / "living_room.sq.json").read_text())
    doc["objects"][0]["label"], doc["objects"][1]["label"] = "zorblax", "quux"
    path = tmp_path / "odd.sq.json"
    path.write_text(json.dumps(doc))
    argv = ["depth", str(path), "-o", str(tmp_path / "out"), "--all-cameras", "--size", "32x24", "--gl", GL]
    assert main([*argv, "--conditions", "seg"]) == 0
    err = capsys.readouterr().err
    warning = "sq2img: warning: no ADE20K class for labels 'zorblax', 'quux'; drawn as 'box'"
    assert err.count(warning) == 1 and err.count("warning") == 1
    assert f"{warning} (map them in a seg map file: docs/rendering.md)\n" in err


def test_write_outputs_makes_every_condition_before_writing(tmp_path, ray):
    from sq2img.render import write_outputs

    scene, camera = corridor()
    result = ray.render(scene, camera)
    with pytest.raises(Sq2imgError, match="unknown condition 'sge'"):
        write_outputs(result, tmp_path / "bad", "view", conditions=("depth", "sge"))
    assert not (tmp_path / "bad").exists()
    paths = write_outputs(result, tmp_path / "out", "view", conditions=("normal", "seg", "edges"))
    assert {"normal", "seg", "seg_json", "edges"} <= set(paths) and "control" not in paths
    assert np.array_equal(np.asarray(Image.open(paths["normal"])), np.asarray(condition_image(result, "normal")))
    assert json.loads(paths["seg_json"].read_text())["classes"][0]["class"] == "wall"


@pytest.mark.parametrize(
    ("label", "expected"),
    [
        ("sofa", ("sofa", True)),
        ("Couch_2", ("sofa", True)),  # synonym, case and trailing number
        ("floor-lamp", ("lamp", True)),
        ("lamps", ("lamp", True)),  # plural
        ("velvet armchair", ("armchair", True)),  # last word
        ("pool table", ("pool table", True)),  # an ADE20K class name not in the table
        ("baseboard", ("wall", True)),
        ("zorblax", ("box", False)),  # the stated fallback
    ],
)
def test_label_lookup(label, expected):
    from sq2img.render.segmentation import builtin_seg_map

    assert builtin_seg_map().lookup(label) == expected
