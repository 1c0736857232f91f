"""``sq2img decompose`` on every input kind, and its one-line errors."""

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from sq2img.cli import main
from sq2img.decompose.network import data
from sq2img.scene import load_scene

torch.set_num_threads(1)


def _object_points(seed=0, count=600):
    rng = np.random.default_rng(seed)
    return data.sample_object(data.random_parts(rng, "table"), count, rng)


def _run(argv, capsys):
    status = main(argv)
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def _check_scene(path, objects):
    scene = load_scene(path)
    assert len(scene.objects) == objects
    assert all(obj.primitives for obj in scene.objects)
    assert "auto" in scene.cameras
    return scene


@pytest.mark.parametrize("suffix", [".xyz", ".npy", ".npz", ".ply"])
def test_point_cloud_inputs(tmp_path, capsys, suffix):
    points, normals = _object_points()
    path = tmp_path / f"cloud{suffix}"
    if suffix == ".xyz":
        np.savetxt(path, np.hstack([points, normals]))
    elif suffix == ".npy":
        np.save(path, points)
    elif suffix == ".npz":
        np.savez(path, points=points, normals=normals)
    else:
        trimesh.PointCloud(points).export(path)
    before = path.read_bytes()
    out = tmp_path / "out.sq.json"
    status, stdout, stderr = _run(["decompose", str(path), "-o", str(out), "--device", "cpu"], capsys)
    assert status == 0 and "wrote" in stdout
    assert "decomposing 1 object" in stderr and "5/5" in stderr  # the stage progress bar, on stderr
    scene = _check_scene(out, 1)
    assert (scene.objects[0].id, scene.objects[0].label) == ("cloud", "object")  # id from the file's stem
    assert path.read_bytes() == before  # inputs are never modified


@pytest.mark.parametrize("suffix", [".obj", ".stl"])
def test_mesh_inputs_are_sampled(tmp_path, capsys, suffix):
    mesh = trimesh.creation.box((1.0, 0.5, 0.2))
    path = tmp_path / f"box{suffix}"
    mesh.export(path)
    out = tmp_path / "box.sq.json"
    status, _, _ = _run(["decompose", str(path), "-o", str(out), "--no-refine", "--max-primitives", "3"], capsys)
    assert status == 0
    scene = _check_scene(out, 1)
    assert len(scene.objects[0].primitives) <= 3


def test_labels_file_splits_instances(tmp_path, capsys):
    a, _ = _object_points(1, 400)
    b, _ = _object_points(2, 300)
    points = np.vstack([a, b + [3.0, 0.0, 0.0]])
    labels = np.r_[np.full(len(a), 4), np.full(len(b), 9)]
    np.save(tmp_path / "scene.npy", points)
    np.save(tmp_path / "labels.npy", labels)
    out = tmp_path / "scene.sq.json"
    status, _, _ = _run(
        ["decompose", str(tmp_path / "scene.npy"), "--labels", str(tmp_path / "labels.npy"), "-o", str(out)], capsys
    )
    assert status == 0
    scene = _check_scene(out, 2)
    assert scene.ids == ("object_4", "object_9") or list(scene.ids) == ["object_4", "object_9"]


def test_ply_label_property(tmp_path, capsys):
    a, _ = _object_points(3, 300)
    points = np.vstack([a, a + [2.0, 0.0, 0.0]])
    labels = np.r_[np.zeros(len(a), int), np.ones(len(a), int)]
    properties = "".join(f"property float {axis}\n" for axis in "xyz") + "property int label\n"
    header = f"ply\nformat ascii 1.0\nelement vertex {len(points)}\n{properties}end_header\n"
    body = "\n".join(f"{x} {y} {z} {k}" for (x, y, z), k in zip(points, labels, strict=True))
    (tmp_path / "labels.ply").write_text(header + body + "\n")
    np.save(tmp_path / "points.npy", points)
    out = tmp_path / "s.sq.json"
    status, _, _ = _run(
        [
            "decompose",
            str(tmp_path / "points.npy"),
            "--labels",
            str(tmp_path / "labels.ply"),
            "-o",
            str(out),
            "--no-refine",
        ],
        capsys,
    )
    assert status == 0
    _check_scene(out, 2)


def test_glb_scene_nodes_are_objects(tmp_path, capsys):
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box((1.0, 1.0, 0.1)), node_name="table_1", geom_name="top")
    scene.add_geometry(
        trimesh.creation.icosphere(radius=0.3),
        node_name="lamp",
        geom_name="ball",
        transform=trimesh.transformations.translation_matrix([2.0, 0, 0]),
    )
    path = tmp_path / "scene.glb"
    scene.export(path)
    out = tmp_path / "glb.sq.json"
    status, _, _ = _run(["decompose", str(path), "-o", str(out), "--no-refine"], capsys)
    assert status == 0
    result = _check_scene(out, 2)
    assert sorted(o.label for o in result.objects) == ["lamp", "table"]


def test_segment_removes_floor_and_counts_objects(tmp_path, capsys):
    rng = np.random.default_rng(0)
    floor = np.c_[rng.uniform(-2, 2, (3000, 2)), np.zeros(3000)]
    box = trimesh.creation.box((0.5, 0.5, 0.5))
    a = trimesh.sample.sample_surface(box, 800, seed=1)[0] + [-1.0, 0.0, 0.3]
    b = trimesh.sample.sample_surface(box, 800, seed=2)[0] + [1.0, 0.5, 0.3]
    np.save(tmp_path / "room.npy", np.vstack([floor, a, b]))
    out = tmp_path / "room.sq.json"
    status, stdout, _ = _run(
        ["decompose", str(tmp_path / "room.npy"), "--segment", "--no-shell", "-o", str(out), "--no-refine"], capsys
    )
    assert status == 0
    assert "segmented: floor, 0 walls, 2 objects (room shell not kept)" in stdout.splitlines()
    _check_scene(out, 2)  # --no-shell: the floor is found but not kept


def _assert_one_line_error(status, err, *words):
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sq2img: error:")
    for word in words:
        assert word in lines[0]


def test_segment_says_what_it_could_not_segment_in_one_line(tmp_path, capsys):
    rng = np.random.default_rng(0)
    clouds = {
        "few.npy": (rng.normal(size=(10, 3)), "segment_scan: nothing segmentable in 10 points"),
        "floor.npy": (
            np.c_[rng.uniform(-2, 2, (3000, 2)), np.zeros(3000)],
            "segmenting found floor, 0 walls, 0 objects: no object to decompose besides the room's planes",
        ),
    }
    for name, (points, message) in clouds.items():
        np.save(tmp_path / name, points)
        out = tmp_path / "o.sq.json"
        status, _, err = _run(["decompose", str(tmp_path / name), "--segment", "-o", str(out)], capsys)
        _assert_one_line_error(status, err, name, message, "as one object")
        assert not out.exists()


def test_segment_of_one_object_says_no_floor_and_fits_it(tmp_path, capsys):
    box = trimesh.sample.sample_surface(trimesh.creation.box((0.5, 0.4, 0.3)), 2000, seed=0)[0]
    np.save(tmp_path / "box.npy", box)
    out = tmp_path / "box.sq.json"
    status, stdout, _ = _run(
        ["decompose", str(tmp_path / "box.npy"), "--segment", "-o", str(out), "--no-refine"], capsys
    )
    assert status == 0
    (line,) = [line for line in stdout.splitlines() if line.startswith("segmented:")]
    assert line.startswith("segmented: no floor plane (0 walls, 1 object): decomposing what was found")
    assert "a single object needs no --segment" in line and "check --up" in line
    _check_scene(out, 1)


def test_segment_of_a_labelled_scan_says_its_labels_are_ignored(tmp_path, capsys):
    rng = np.random.default_rng(0)
    floor = np.c_[rng.uniform(-2, 2, (3000, 2)), np.zeros(3000)]
    box = trimesh.sample.sample_surface(trimesh.creation.box((0.5, 0.5, 0.5)), 800, seed=1)[0] + [0.0, 0.0, 0.25]
    points, labels = np.vstack([floor, box]), np.repeat([0, 1], [len(floor), len(box)])
    np.savez(tmp_path / "room.npz", points=points, labels=labels)
    out = tmp_path / "room.sq.json"
    status, stdout, _ = _run(
        ["decompose", str(tmp_path / "room.npz"), "--segment", "-o", str(out), "--no-refine"], capsys
    )
    assert status == 0
    assert f"{tmp_path / 'room.npz'}: its 2 labelled instances are ignored" in stdout
    assert "segmented: floor, 0 walls, 1 object" in stdout.splitlines()
    assert sorted(o.label for o in _check_scene(out, 2).objects) == ["floor", "object"]


def test_empty_and_unreadable_files(tmp_path, capsys):
    out = str(tmp_path / "o.sq.json")
    for name, content in [
        ("empty.xyz", b""),
        ("empty.ply", b""),
        ("junk.ply", b"ply\nthis is not ply\n"),
        ("junk.npy", b"\x00garbage"),
        ("junk.xyz", b"a b c\n"),
    ]:
        path = tmp_path / name
        path.write_bytes(content)
        status, _, err = _run(["decompose", str(path), "-o", out], capsys)
        _assert_one_line_error(status, err, name)
    status, _, err = _run(["decompose", str(tmp_path / "missing.ply"), "-o", out], capsys)
    _assert_one_line_error(status, err, "missing.ply")
    assert not (tmp_path / "o.sq.json").exists()


def test_mismatched_label_count(tmp_path, capsys):
    np.save(tmp_path / "p.npy", np.random.default_rng(0).normal(size=(100, 3)))
    np.save(tmp_path / "l.npy", np.zeros(99, int))
    status, _, err = _run(
        ["decompose", str(tmp_path / "p.npy"), "--labels", str(tmp_path / "l.npy"), "-o", str(tmp_path / "o.sq.json")],
        capsys,
    )
    _assert_one_line_error(status, err, "99 labels for 100 points")


def test_conflicting_options(tmp_path, capsys):
    np.save(tmp_path / "p.npy", np.zeros((10, 3)))
    np.save(tmp_path / "l.npy", np.zeros(10, int))
    argv = ["decompose", str(tmp_path / "p.npy"), "-o", str(tmp_path / "o.sq.json")]
    status, _, err = _run(argv + ["--segment", "--labels", str(tmp_path / "l.npy")], capsys)
    _assert_one_line_error(status, err, "--segment")
    status, _, err = _run(argv + ["--max-primitives", "0"], capsys)
    _assert_one_line_error(status, err, "--max-primitives")
    status, _, err = _run(argv + ["--threads", "0"], capsys)
    _assert_one_line_error(status, err, "--threads")


def test_example_point_clouds_read_as_documented():
    from sq2img.decompose.inputs.read import read_objects

    folder = Path(__file__).resolve().parents[1] / "examples" / "point_clouds"
    labelled, split = read_objects(folder / "living_room_labelled.ply")
    assert split and len(labelled) == 8
    (armchair,), split = read_objects(folder / "armchair.ply")
    assert not split and len(armchair.points) > 4000
    scan, _ = read_objects(folder / "living_room_scan.ply")
    assert len(scan) == 1 and len(scan[0].points) > 70000


def test_network_views_flag_reaches_the_settings(tmp_path, capsys):
    from argparse import Namespace

    from sq2img.decompose.command import settings_from_args

    flags = dict(max_primitives=None, no_refine=True, network_views=None)
    assert settings_from_args(Namespace(**flags), 1).network_views == 6  # the default
    assert settings_from_args(Namespace(**{**flags, "network_views": 24}), 1).network_views == 24
    points, _ = _object_points()
    np.save(tmp_path / "p.npy", points)
    out = tmp_path / "o.sq.json"
    argv = ["decompose", str(tmp_path / "p.npy"), "-o", str(out), "--no-refine", "--device", "cpu"]
    assert _run(argv + ["--network-views", "1"], capsys)[0] == 0
    _check_scene(out, 1)
    with pytest.raises(SystemExit) as exit_info:  # argparse's own one-line error for a bad choice
        main(argv + ["--network-views", "5"])
    assert exit_info.value.code == 2 and "invalid choice: 5" in capsys.readouterr().err


def test_decompose_counts_floating_objects_and_settle_drops_them(tmp_path, capsys):
    rng = np.random.default_rng(0)
    floor = np.c_[rng.uniform(-2, 2, (3000, 2)), np.zeros(3000)]
    box = trimesh.creation.box((0.5, 0.5, 0.5))
    # 15 cm above the floor: the network's fit without refinement (--no-refine) of a whole cube
    # reaches 8 cm below its points, so a box 5 cm up would not float once fitted...
    a = trimesh.sample.sample_surface(box, 800, seed=1)[0] + [-1.0, 0.0, 0.4]
    # ...and one on the floor keeps its bottom (the floor keeps only its own layer) and does not.
    b = trimesh.sample.sample_surface(box, 800, seed=2)[0] + [1.0, 0.5, 0.25]
    np.save(tmp_path / "room.npy", np.vstack([floor, a, b]))
    np.save(tmp_path / "labels.npy", np.repeat([0, 1, 2], [3000, 800, 800]))
    (tmp_path / "names.json").write_text('{"0": "floor", "1": "box", "2": "box"}')
    labels = ["--labels", str(tmp_path / "labels.npy"), "--label-names", str(tmp_path / "names.json")]
    out = tmp_path / "room.sq.json"
    for how in (labels, ["--segment"]):  # the labelled scan, and the same points segmented
        argv = ["decompose", str(tmp_path / "room.npy"), *how, "-o", str(out), "--no-refine"]
        status, stdout, _ = _run(argv, capsys)
        assert status == 0
        physics = [line for line in stdout.splitlines() if line.startswith("physics:")]
        assert len(physics) == 1 and ", 1 float (more than 1.0 cm above what is below them)" in physics[0]
        status, stdout, _ = _run([*argv, "--settle"], capsys)
        assert status == 0 and "--settle: dropped 1 floating objects onto what is below them" in stdout
        assert ", 0 float " in stdout
    from sq2img.contact import gap_below

    settled = load_scene(out)
    lifted = next(obj.id for obj in settled.objects if obj.bounds().mean(axis=0)[0] < 0 and obj.label != "floor")
    assert gap_below(settled, lifted)[0] == pytest.approx(0.0, abs=1e-3)
