"""The exported GLB opened by Blender itself (``bpy``, the ``blender`` extra), and Blender's export decomposed back.

Blender runs in its own process (its module and pyrender's OpenGL do not share one), driven by a
short script that prints what Blender sees as JSON. Skipped where ``bpy`` is not installed
(``pip install -e '.[blender]'``: Python 3.11 only, about 0.5 GB to download).
"""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sq2img.cli import main
from sq2img.interop import export_scene, object_color, srgb_to_linear
from sq2img.scene import load_scene

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "examples" / "corner.sq.json"
pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("bpy") is None, reason="Blender's module is the blender extra: pip install -e '.[blender]'"
)

BLENDER_SCRIPT = """
import json, math, os, sys
import bpy

glb, again, report = sys.argv[1], sys.argv[2], sys.argv[3]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=glb)
seen = {"meshes": {}, "cameras": {}}
for o in bpy.data.objects:
    if o.type == "MESH":
        corners = [o.matrix_world @ v.co for v in o.data.vertices]
        bounds = [[min(c[i] for c in corners) for i in range(3)], [max(c[i] for c in corners) for i in range(3)]]
        materials = [m.name for m in o.data.materials]
        colour = list(o.data.materials[0].node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value)
        seen["meshes"][o.name] = {"bounds": bounds, "materials": materials, "colour": colour}
    elif o.type == "CAMERA":
        half = o.data.sensor_height / 2 if o.data.sensor_fit == "VERTICAL" else o.data.sensor_width / 2
        fov = math.degrees(2 * math.atan(half / o.data.lens))
        seen["cameras"][o.name] = {"position": list(o.matrix_world.translation), "fov_deg": fov}
bpy.ops.export_scene.gltf(filepath=again, export_format="GLB", export_extras=True)
with open(report, "w") as file:
    json.dump(seen, file)
os._exit(0)  # Blender's module can crash while Python shuts down; everything is written by now
"""


@pytest.fixture(scope="module")
def blender(tmp_path_factory):
    """What Blender sees in the corner's GLB, and the GLB Blender writes back."""
    folder = tmp_path_factory.mktemp("blender")
    glb, again, report = folder / "corner.glb", folder / "corner_blender.glb", folder / "seen.json"
    export_scene(load_scene(SCENE), glb)
    command = [sys.executable, "-c", BLENDER_SCRIPT, str(glb), str(again), str(report)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, (done.stdout + done.stderr)[-2000:]
    return json.loads(report.read_text()), again


def test_one_blender_object_per_scene_object_named_with_its_material(blender):
    seen, _ = blender
    scene = load_scene(SCENE)
    assert sorted(seen["meshes"]) == sorted(o.id for o in scene.objects)
    for index, obj in enumerate(scene.objects):
        assert seen["meshes"][obj.id]["materials"] == [obj.id]
        expected = srgb_to_linear(object_color(scene, index))  # glTF colour factors are linear, as Blender's
        np.testing.assert_allclose(seen["meshes"][obj.id]["colour"][:3], expected, atol=1 / 255)  # 8-bit factors


def test_blender_sees_the_scene_z_up_in_its_own_units(blender):
    seen, _ = blender
    scene = load_scene(SCENE)
    for obj in scene.objects:  # glTF's +Y up turned back to Blender's +Z up: the scene's own coordinates
        np.testing.assert_allclose(seen["meshes"][obj.id]["bounds"], scene.bounds([obj.id]), atol=0.02)


def test_blender_has_the_cameras_with_their_field_of_view(blender):
    seen, _ = blender
    scene = load_scene(SCENE)
    assert sorted(seen["cameras"]) == sorted(scene.cameras)
    for name, camera in scene.cameras.items():
        np.testing.assert_allclose(seen["cameras"][name]["position"], camera.position, atol=1e-3)
        assert seen["cameras"][name]["fov_deg"] == pytest.approx(camera.fov_deg, abs=0.01)


def test_blenders_export_decomposes_to_the_same_objects(blender, tmp_path):
    _, again = blender
    out = tmp_path / "again.sq.json"
    assert main(["decompose", str(again), "-o", str(out), "--no-refine", "-q", "--threads", "1"]) == 0
    result, scene = load_scene(out), load_scene(SCENE)
    assert sorted(o.id for o in result.objects) == sorted(o.id for o in scene.objects)
    assert sorted(o.label for o in result.objects) == sorted(o.label for o in scene.objects)
    for obj in scene.objects:  # where each object is: within a few centimetres of the original
        np.testing.assert_allclose(result.bounds([obj.id]).mean(0), scene.bounds([obj.id]).mean(0), atol=0.1)
