"""The numpy reader of point-only PLY files reads what trimesh reads, and leaves everything else to it."""

import numpy as np
import pytest
import trimesh

from sq2img.decompose.inputs.ply import read_vertex_ply
from sq2img.decompose.inputs.read import _load_trimesh, read_labels, read_points

_BINARY = {"binary_little_endian": "<", "binary_big_endian": ">"}


def _write_ply(path, fmt, columns, extra_header=""):
    """A vertex-only PLY: ``columns`` is a list of (name, ply type, numpy code, values)."""
    lines = ["ply", f"format {fmt} 1.0", "comment written by the test", f"element vertex {len(columns[0][3])}"]
    lines += [f"property {ply_type} {name}" for name, ply_type, _, _ in columns]
    header = ("\n".join(lines) + "\n" + extra_header + "end_header\n").encode()
    if fmt == "ascii":
        rows = zip(*(values for *_, values in columns), strict=True)
        body = "".join(" ".join(str(v) for v in row) + "\n" for row in rows).encode()
    else:
        dtype = np.dtype([(name, _BINARY[fmt] + code) for name, _, code, _ in columns])
        table = np.zeros(len(columns[0][3]), dtype=dtype)
        for name, _, _, values in columns:
            table[name] = values
        body = table.tobytes()
    path.write_bytes(header + body)


def _cloud_columns(count=40, seed=0):
    rng = np.random.default_rng(seed)
    xyz = rng.normal(size=(count, 3)).astype(np.float32)
    normals = rng.normal(size=(count, 3))
    columns = [(axis, "float", "f4", xyz[:, k]) for k, axis in enumerate("xyz")]
    columns += [(f"n{axis}", "double", "f8", normals[:, k]) for k, axis in enumerate("xyz")]
    columns += [("label", "uchar", "u1", rng.integers(0, 3, count))]
    return columns


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
def test_vertex_ply_matches_trimesh(tmp_path, fmt):
    path = tmp_path / "cloud.ply"
    _write_ply(path, fmt, _cloud_columns(), extra_header="element face 0\nproperty list uchar int vertex_indices\n")
    props = read_vertex_ply(path)
    raw = _load_trimesh(path).metadata["_ply_raw"]["vertex"]["data"]
    assert sorted(props) == ["label", "nx", "ny", "nz", "x", "y", "z"]
    for name in props:
        np.testing.assert_allclose(props[name], np.ravel(raw[name]), rtol=1e-6)  # ascii rows print 6+ digits
        assert props[name].dtype.kind == raw[name].dtype.kind
    points, normals, _ = read_points(path)
    np.testing.assert_allclose(points, _load_trimesh(path).vertices, rtol=1e-6)
    assert normals is not None and normals.shape == points.shape
    np.testing.assert_array_equal(read_labels(path, len(points)), props["label"])


def test_example_scan_reads_as_trimesh_reads_it():
    path = "examples/point_clouds/armchair.ply"
    props = read_vertex_ply(path)
    points = np.stack([props[a] for a in "xyz"], -1).astype(np.float64)
    np.testing.assert_array_equal(points, _load_trimesh(path).vertices)


@pytest.mark.parametrize(
    "header_change",
    [
        ("element vertex 40\n", "element vertex 40\nproperty list uchar uchar name\n"),  # a list property
        ("end_header", "element face 2\nproperty list uchar int vertex_indices\nend_header"),  # faces
        ("format ascii", "format binary_middle_endian"),
        ("property float x\n", ""),  # no x
    ],
    ids=["list-property", "faces", "unknown-format", "no-x"],
)
def test_other_plys_are_left_to_trimesh(tmp_path, header_change):
    path = tmp_path / "cloud.ply"
    _write_ply(path, "ascii", _cloud_columns()[:3])
    path.write_bytes(path.read_bytes().replace(*(s.encode() for s in header_change), 1))
    assert read_vertex_ply(path) is None


def test_short_or_junk_files_are_left_to_trimesh(tmp_path):
    path = tmp_path / "cloud.ply"
    _write_ply(path, "binary_little_endian", _cloud_columns()[:3])
    path.write_bytes(path.read_bytes()[:-5])
    assert read_vertex_ply(path) is None
    path.write_bytes(b"ply\nthis is not ply\n")
    assert read_vertex_ply(path) is None
    path.write_bytes(b"\x00\xff" * 100)
    assert read_vertex_ply(path) is None


def test_mesh_ply_is_still_sampled_by_trimesh(tmp_path):
    path = tmp_path / "box.ply"
    trimesh.creation.box((1.0, 0.5, 0.2)).export(path)
    assert read_vertex_ply(path) is None
    points, normals, _ = read_points(path, count=500)
    assert points.shape == (500, 3) and normals is not None
