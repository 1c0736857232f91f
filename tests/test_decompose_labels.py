"""Instance names survive decomposition: string label properties, --label-names files, GLB labels."""

import json

import numpy as np
import pytest
import torch
import trimesh

from sq2img.cli import main
from sq2img.decompose.inputs.read import read_objects
from sq2img.interop import export_scene
from sq2img.scene import Primitive, Scene, SceneObject, load_scene

torch.set_num_threads(1)


def _two_boxes():
    box = trimesh.creation.box((0.5, 0.4, 0.3))
    a = trimesh.sample.sample_surface(box, 300, seed=1)[0]
    return np.vstack([a, a + [2.0, 0.0, 0.0]]), np.repeat([0, 1], 300)


def _ascii_ply(path, points, instance, names):
    header = f"ply\nformat ascii 1.0\nelement vertex {len(points)}\n"
    header += "property float x\nproperty float y\nproperty float z\nproperty int instance\n"
    header += "property list uchar uchar label\nend_header\n"
    rows = []
    for (x, y, z), k, name in zip(points, instance, names, strict=True):
        rows.append(f"{x} {y} {z} {k} {len(name)} " + " ".join(str(b) for b in name.encode()))
    path.write_text(header + "\n".join(rows) + "\n")


def test_ply_string_label_property_names_objects(tmp_path, capsys):
    points, instance = _two_boxes()
    _ascii_ply(tmp_path / "s.ply", points, instance, ["Chair.001" if k == 0 else "lamp" for k in instance])
    out = tmp_path / "s.sq.json"
    assert main(["decompose", str(tmp_path / "s.ply"), "-o", str(out), "--no-refine"]) == 0
    scene = load_scene(out)
    assert [(o.id, o.label) for o in scene.objects] == [("Chair_001", "chair"), ("lamp", "lamp")]


@pytest.mark.parametrize("kind", ["json", "txt"])
def test_label_names_file_maps_ids_to_names(tmp_path, kind):
    points, instance = _two_boxes()
    np.save(tmp_path / "p.npy", points)
    np.save(tmp_path / "l.npy", instance + 3)
    names = tmp_path / f"names.{kind}"
    if kind == "json":
        names.write_text(json.dumps({"3": "sofa"}))
    else:
        names.write_text("# id name\n3 sofa\n")
    objects, _ = read_objects(tmp_path / "p.npy", labels_path=tmp_path / "l.npy", label_names=names)
    assert [(o.id, o.label) for o in objects] == [("sofa", "sofa"), ("object_4", "object")]  # unnamed stay object_N


def test_bad_label_names_file_is_one_line_error(tmp_path, capsys):
    points, instance = _two_boxes()
    np.save(tmp_path / "p.npy", points)
    np.save(tmp_path / "l.npy", instance)
    (tmp_path / "names.txt").write_text("0 sofa\nlamp\n")
    before = (tmp_path / "names.txt").read_bytes()
    argv = [
        "decompose",
        str(tmp_path / "p.npy"),
        "--labels",
        str(tmp_path / "l.npy"),
        "-o",
        str(tmp_path / "o.sq.json"),
    ]
    assert main(argv + ["--label-names", str(tmp_path / "names.txt")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "names.txt:2" in err[0] and "'id name'" in err[0]
    assert (tmp_path / "names.txt").read_bytes() == before and not (tmp_path / "o.sq.json").exists()


def test_glb_export_round_trip_keeps_ids_and_labels(tmp_path):
    box = Primitive.from_arrays((0.5, 0.5, 0.05), (0.1, 0.1))
    ball = Primitive.from_arrays((0.3, 0.3, 0.3), (1.0, 1.0), translation=(2.0, 0.0, 0.5))
    scene = Scene(objects=(SceneObject("wall_back", "wall", (box,)), SceneObject("lamp_2", "lamp", (ball,))))
    export_scene(scene, tmp_path / "s.glb")
    objects, split = read_objects(tmp_path / "s.glb")
    assert split and sorted((o.id, o.label) for o in objects) == [("lamp_2", "lamp"), ("wall_back", "wall")]
    for obj in objects:  # sampled area-uniformly, with unit normals
        assert obj.normals is not None and np.allclose(np.linalg.norm(obj.normals, axis=1), 1.0, atol=1e-6)
        assert len(obj.points) >= 256
