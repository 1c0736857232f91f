import json
import struct
from pathlib import Path

import numpy as np
import pytest
import trimesh

from sq2img.camera import Camera, camera_to_world, intrinsics
from sq2img.cli import main
from sq2img.interop import export_scene, import_superdec, srgb_to_linear
from sq2img.rotation import axis_angle_matrix, quaternion_to_matrix
from sq2img.scene import load_scene, save_scene, scene_from_dict


def write_superdec_npz(path):
    batch, prims = 2, 4
    scale = np.full((batch, prims, 3), 0.1)
    scale[1, 3] = 1e-5  # too small to keep
    rotation = np.tile(np.eye(3), (batch, prims, 1, 1))
    rotation[0, 1] = axis_angle_matrix([0, 1, 0], 30)
    translation = np.arange(batch * prims * 3, dtype=float).reshape(batch, prims, 3) / 10
    translation[1, 2, 0] = np.nan  # non-finite: dropped
    exponents = np.full((batch, prims, 2), 0.5)
    exist = np.ones((batch, prims, 1))
    exist[0, 3] = 0.2  # does not exist
    np.savez(
        path,
        names=np.array(["chair_0", "table_1"]),
        scale=scale,
        rotation=rotation,
        translation=translation,
        exponents=exponents,
        exist=exist,
        pc=np.zeros((batch, 16, 3)),
        assign_matrix=np.zeros((batch, 16, prims)),
    )


def test_import_superdec_keeps_existing_finite_primitives(tmp_path):
    path = tmp_path / "out.npz"
    write_superdec_npz(path)
    scene, report = import_superdec(path)
    assert scene.up == "y"
    assert scene.ids == ["chair_0", "table_1"]
    assert [obj.label for obj in scene.objects] == ["chair", "table"]
    assert [len(obj.primitives) for obj in scene.objects] == [3, 2]
    assert report.kept == 5 and report.not_existing == 1
    assert report.dropped == {"non-finite values": 1, "largest semi-axis < 0.001": 1}
    np.testing.assert_allclose(scene.objects[0].primitives[1].rotation_matrix, axis_angle_matrix([0, 1, 0], 30))


def test_import_superdec_cli(tmp_path, capsys):
    path = tmp_path / "out.npz"
    write_superdec_npz(path)
    out = tmp_path / "scene.sq.json"
    assert main(["import-superdec", str(path), "-o", str(out), "--up", "z"]) == 0
    printed = capsys.readouterr().out
    assert "dropped 1 (non-finite values)" in printed and "dropped 1 (largest semi-axis" in printed
    scene = load_scene(out)
    assert scene.up == "z" and len(scene.objects) == 2 and "auto" in scene.cameras


def test_import_superdec_errors(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    np.savez(bad, scale=np.zeros((1, 2, 3)))
    assert main(["import-superdec", str(bad), "-o", str(tmp_path / "x.sq.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "missing arrays rotation" in err
    assert main(["import-superdec", str(tmp_path / "none.npz"), "-o", str(tmp_path / "x.sq.json")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert not (tmp_path / "x.sq.json").exists()


def small_scene():
    box = {"scale": [0.2, 0.2, 0.2], "exponents": [0.1, 0.1], "translation": [0, 0, 0.2]}
    return scene_from_dict(
        {
            "format": "sq2img.scene",
            "version": 1,
            "objects": [
                {
                    "id": "table",
                    "label": "table",
                    "color": [0.6, 0.4, 0.2],
                    "primitives": [box, dict(box, translation=[0, 0, 0.6])],
                },
                {"id": "ball", "label": "ball", "primitives": [dict(box, exponents=[1, 1], translation=[1, 0, 0.2])]},
            ],
        }
    )


@pytest.mark.parametrize("suffix", [".glb", ".obj"])
def test_export_has_one_named_node_per_object(tmp_path, suffix):
    path = export_scene(small_scene(), tmp_path / f"scene{suffix}")
    loaded = trimesh.load(path, force="scene")
    total_faces = sum(len(p.mesh().faces) for o in small_scene().objects for p in o.primitives)
    assert sum(len(g.faces) for g in loaded.geometry.values()) == total_faces
    if suffix == ".obj":  # Blender makes one object per 'o' statement
        assert [line for line in path.read_text().splitlines() if line.startswith("o ")] == ["o table", "o ball"]
        colors = loaded.geometry["table"].visual.vertex_colors  # OBJ: the scene's colours per vertex
        assert tuple(colors[0][:3]) == (153, 102, 51)
        assert np.allclose(loaded.bounds, small_scene().bounds(), atol=1e-6)  # OBJ: the scene's own frame
    else:
        assert len(loaded.geometry) == 2
        assert {"table", "ball"} <= set(loaded.graph.nodes_geometry)


def test_export_ply_and_errors(tmp_path, capsys):
    path = export_scene(small_scene(), tmp_path / "scene.ply")
    mesh = trimesh.load(path)
    assert mesh.is_watertight is False or len(mesh.faces) > 0
    assert len(mesh.faces) == sum(len(p.mesh().faces) for o in small_scene().objects for p in o.primitives)
    scene_file = tmp_path / "s.sq.json"
    from sq2img.scene import save_scene

    save_scene(small_scene(), scene_file)
    assert main(["export", str(scene_file), str(tmp_path / "scene.fbx")]) == 2
    assert "unknown export format .fbx" in capsys.readouterr().err


# -- glTF: +Y up in metres, cameras and materials -------------------------------------------------
Z_TO_Y = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # scene (x, y, z) -> glTF (x, z, -y)


def gltf_json(path):
    """The JSON document of a .glb (its first chunk) or .gltf file."""
    data = Path(path).read_bytes()
    if data[:4] != b"glTF":
        return json.loads(data)
    (length,) = struct.unpack("<I", data[12:16])
    return json.loads(data[20 : 20 + length])


def scene_with_cameras(up="z", units="m"):
    scene = small_scene().replace(up=up, units=units)
    front = Camera((0.5, -3.0, 1.5), (0.5, 0.0, 0.3), 40.0, 640, 480)
    above = Camera((0.0, 0.0, 5.0), (0.0, 0.0, 0.0), 60.0, 256, 256, up=(0.0, 1.0, 0.0))
    return scene.replace(cameras={"front": front, "above": above})


@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
def test_gltf_export_is_y_up_with_the_scene_cameras_and_colours(tmp_path, capsys, suffix):
    scene = scene_with_cameras()
    scene_file, out = tmp_path / "s.sq.json", tmp_path / "out" / f"scene{suffix}"
    save_scene(scene, scene_file)
    assert main(["export", str(scene_file), str(out)]) == 0
    assert sorted(p.name for p in out.parent.iterdir()) == [out.name]  # a .gltf embeds its buffers: one file
    loaded = trimesh.load(out, force="scene")
    bounds = scene.bounds()  # z up: glTF's y range is the scene's z range, its z the scene's -y
    assert np.allclose(loaded.bounds, np.sort((bounds @ Z_TO_Y.T), axis=0), atol=1e-6)
    table = loaded.geometry["table"].visual.material
    assert np.allclose(np.asarray(table.baseColorFactor[:3]) / 255, srgb_to_linear((0.6, 0.4, 0.2)), atol=1 / 255)
    assert (table.metallicFactor, table.roughnessFactor) == (0.0, 0.9)
    document = gltf_json(out)
    assert [m["name"] for m in document["materials"]] == ["table", "ball"]
    assert [c["name"] for c in document["cameras"]] == ["front", "above"]
    nodes = [n for n in document["nodes"] if "camera" in n]
    roots = set(document["scenes"][0]["nodes"])
    for node, (name, camera) in zip(nodes, scene.cameras.items(), strict=True):
        glcam = document["cameras"][node["camera"]]
        assert glcam["name"] == name and glcam["type"] == "perspective"
        assert np.isclose(glcam["perspective"]["yfov"], np.radians(camera.fov_deg))
        assert np.isclose(glcam["perspective"]["aspectRatio"], camera.width / camera.height)
        assert 0 < glcam["perspective"]["znear"] < glcam["perspective"]["zfar"]
        assert document["nodes"].index(node) in roots
        x, y, z, w = node["rotation"]
        rotation = quaternion_to_matrix((w, x, y, z))
        assert np.allclose(node["translation"], Z_TO_Y @ camera.position)
        looking = Z_TO_Y @ (np.subtract(camera.look_at, camera.position))
        assert np.allclose(rotation @ [0, 0, -1], looking / np.linalg.norm(looking))  # glTF cameras look down -Z
        assert np.allclose(rotation, Z_TO_Y @ camera_to_world(camera, "z")[:3, :3])  # image up kept too


def _gltf_pixels(points, node, camera):
    """Pixel coordinates (N, 2) of glTF-frame ``points`` seen by a glTF perspective camera on ``node``."""
    x, y, z, w = node["rotation"]
    rotation = quaternion_to_matrix((w, x, y, z))
    local = (points - node["translation"]) @ rotation  # world -> camera: R^T (p - t)
    assert np.all(local[:, 2] < 0)  # in front: glTF cameras look down -Z
    tan = np.tan(camera["perspective"]["yfov"] / 2)
    ndc_x = local[:, 0] / -local[:, 2] / (tan * camera["perspective"]["aspectRatio"])
    ndc_y = local[:, 1] / -local[:, 2] / tan
    width, height = camera["extras"]["width"], camera["extras"]["height"]
    return np.stack([(ndc_x + 1) / 2 * width, (1 - ndc_y) / 2 * height], axis=1)


def _sq2img_pixels(points, camera, up):
    """Pixel coordinates (N, 2) of scene-frame ``points`` as sq2img renders them (OpenCV intrinsics)."""
    pose = camera_to_world(camera, up)
    local = (points - pose[:3, 3]) @ pose[:3, :3]
    opencv = local * [1, -1, -1]
    projected = opencv @ intrinsics(camera).T
    return projected[:, :2] / projected[:, 2:]


def test_a_viewer_on_a_gltf_camera_sees_what_sq2img_renders(tmp_path):
    scene = scene_with_cameras()
    path = export_scene(scene, tmp_path / "s.glb")
    document = gltf_json(path)
    points = np.concatenate([g.vertices for g in trimesh.load(path, force="scene").geometry.values()])
    nodes = [n for n in document["nodes"] if "camera" in n]
    for node, (name, camera) in zip(nodes, scene.cameras.items(), strict=True):
        seen = _gltf_pixels(points, node, document["cameras"][node["camera"]])
        rendered = _sq2img_pixels(points @ Z_TO_Y, camera, "z")  # glTF (x, z, -y) back to the scene's (x, y, z)
        assert np.allclose(seen, rendered, atol=1e-3), name  # every vertex on the same pixel (640x480 and 256x256)


def test_gltf_export_of_a_y_up_scene_keeps_its_axes_and_scales_to_metres(tmp_path):
    scene = scene_with_cameras(up="y", units="cm")
    path = export_scene(scene, tmp_path / "s.glb")
    loaded = trimesh.load(path, force="scene")
    assert np.allclose(loaded.bounds, scene.bounds() / 100, atol=1e-6)
    (node, _) = [n for n in gltf_json(path)["nodes"] if "camera" in n]
    assert np.allclose(node["translation"], np.asarray(scene.cameras["front"].position) / 100)


def test_a_scene_without_cameras_exports_none(tmp_path):
    document = gltf_json(export_scene(small_scene(), tmp_path / "s.glb"))
    assert "cameras" not in document and all("camera" not in n for n in document["nodes"])


@pytest.mark.parametrize("up", ["z", "y"])
def test_export_then_decompose_keeps_the_scene_frame(tmp_path, capsys, up):
    scene = scene_with_cameras(up=up)
    scene_file, glb, out = tmp_path / "s.sq.json", tmp_path / "s.glb", tmp_path / "back.sq.json"
    save_scene(scene, scene_file)
    assert main(["export", str(scene_file), str(glb)]) == 0
    assert main(["decompose", str(glb), "-o", str(out), "--up", up, "--no-refine", "--threads", "1"]) == 0
    back = load_scene(out)
    assert back.up == up and sorted(back.ids) == ["ball", "table"]
    for name in ("table", "ball"):  # each object where it was (the network's fit is rough: compare centres)
        centre, fitted = scene.bounds([name]).mean(0), back.bounds([name]).mean(0)
        assert np.linalg.norm(centre - fitted) < 0.1, (name, centre, fitted)
