"""Reading decomposer inputs: point clouds, meshes, instance labels and mesh scenes.

Supported inputs:

* point clouds: ``.ply`` (vertices, optional ``nx ny nz`` normals and an instance property),
  ``.xyz`` / ``.txt`` / ``.pts`` (whitespace columns ``x y z [nx ny nz]``), ``.npy`` ((N, 3) or
  (N, 6)) and ``.npz`` (arrays ``points``, optional ``normals`` and ``labels``);
* meshes (anything trimesh reads: ``.obj``, ``.stl``, ``.off``, ``.ply`` with faces, ...), sampled
  area-uniformly with a fixed seed;
* mesh scenes (``.glb``, ``.gltf``, multi-node ``.obj``): every node is one object, sampled
  area-uniformly with normals; its id is the node name, its label the mesh's glTF extras ``label``
  where it has one (as ``sq2img export`` writes), else the node name without its number; glTF's
  +Y up is turned into the scene's up axis, so ``export`` then ``decompose`` keeps coordinates. A
  node made of 2 to :data:`MAX_PARTS` separate surfaces (a table's top and legs, as modelled) keeps
  them as parts (:attr:`ObjectCloud.parts`), which the decomposer fits one by one;
* per-point instance labels (``--labels``): ``.npy``/``.txt`` with one integer per point, or a
  ``.ply`` with a vertex property such as ``label``, ``instance`` or ``object_id``;
* instance names (:mod:`.label_names`): a string ``label`` property, or ``--label-names``.

Files are only read, never modified.
"""

import dataclasses
import re
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn, cast

import numpy as np

from sq2img.camera import gltf_from_scene
from sq2img.decompose.inputs.label_names import NAME_PROPERTIES, decode_strings, instance_names, read_label_names
from sq2img.decompose.inputs.ply import read_vertex_ply
from sq2img.errors import Sq2imgError
from sq2img.io import check_input_file
from sq2img.limits import MAX_COORDINATE, MAX_POINTS_FILE_BYTES, MIN_OBJECT_POINTS, check_object_count

if TYPE_CHECKING:
    import trimesh

# A mesh node of more separate surfaces than this is sampled as one surface (a scanned mesh in
# fragments, a model of many tiny pieces): fitting each one would cost more than it tells.
MAX_PARTS = 32
# Fewest samples of one part of a mesh node (a chair leg is a small share of the chair's area).
MIN_PART_POINTS = 64
POINT_SUFFIXES = {".xyz", ".txt", ".pts", ".npy", ".npz"}
SCENE_SUFFIXES = {".glb", ".gltf"}
LABEL_PROPERTIES = (
    "label",
    "labels",
    "instance",
    "instance_id",
    "object_id",
    "objectid",
    "segment",
    "segment_id",
    "scalar_label",
)


@dataclass
class ObjectCloud:
    """The points of one object to decompose.

    Attributes
    ----------
    id : str
        Object id for the output scene.
    label : str
        Category label ("object" when unknown).
    points : (N, 3) float64 ndarray
        World coordinates, in the input's units.
    normals : (N, 3) float64 ndarray or None
        Unit normals when the input carries them.
    parts : (N,) int ndarray or None
        Part of each point (``0..K-1``) where the input tells them apart (the connected surfaces
        of a mesh node); None when it does not.
    """

    id: str
    label: str
    points: np.ndarray
    normals: np.ndarray | None = None
    parts: np.ndarray | None = None


def _fail(path: str | Path, what: str, fix: str) -> NoReturn:
    raise Sq2imgError(f"{path}: {what}: {fix}")


def _as_numbers(path, array, what="points"):
    """``array`` as float64; one-line error for strings, objects and other non-numeric data."""
    array = np.asarray(array)
    if array.dtype.kind not in "biuf":
        _fail(path, f"the {what} are not numbers (dtype {array.dtype})", f"store the {what} as a float array")
    return array.astype(np.float64, copy=False)


def _check_points(path, points, normals=None):
    """Finite (N, 3) float64 points (rows with NaN/inf dropped); raise if none are left or any is out of range."""
    points = _as_numbers(path, points)
    if points.ndim != 2 or points.shape[1] < 3:
        _fail(path, f"expected an (N, 3) array of points, got shape {points.shape}", "store x, y, z columns")
    finite = np.isfinite(points[:, :3]).all(1)
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64)[finite]
    points = points[finite, :3]
    if len(points) == 0:
        _fail(path, "no finite points", "give a file with at least one x y z point")
    if np.abs(points).max() > MAX_COORDINATE:
        _fail(
            path,
            f"coordinates reach {np.abs(points).max():.3g}, beyond the {MAX_COORDINATE:g} sq2img scenes hold",
            "rescale the points (e.g. to metres) or remove outliers",
        )
    if normals is not None and not np.isfinite(normals).all():
        normals = None
    return points, normals


def _load_trimesh(path, force=None):
    import trimesh

    try:
        return trimesh.load(str(path), force=force, process=False)
    except Exception as exc:  # trimesh raises many types for bad files
        _fail(
            path,
            f"cannot read ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else 'unreadable'})",
            "check the file is a valid mesh or point cloud",
        )


def _ply_vertex_properties(loaded):
    """Vertex property arrays of a trimesh-loaded PLY (name -> (N,) array), possibly empty."""
    raw = getattr(loaded, "metadata", {}).get("_ply_raw", {})
    data = raw.get("vertex", {}).get("data", {})
    if isinstance(data, np.ndarray) and data.dtype.names:
        return {name: data[name] for name in data.dtype.names}
    return {k: np.asarray(v) for k, v in dict(data).items()} if data is not None else {}


def sample_mesh(mesh: "trimesh.Trimesh", count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray | None]:
    """Area-uniform surface samples and face normals of a trimesh mesh: (count, 3) each (a mesh
    without area: its vertices, and no normals)."""
    import trimesh

    if len(mesh.faces) == 0 or mesh.area <= 0:
        return np.asarray(mesh.vertices, dtype=np.float64), None
    points, faces = trimesh.sample.sample_surface(mesh, int(count), seed=seed)
    return np.asarray(points, dtype=np.float64), np.asarray(mesh.face_normals[faces], dtype=np.float64)


def mesh_parts(mesh: "trimesh.Trimesh") -> np.ndarray:
    """Part (F,) int of every face of a trimesh mesh: its connected surfaces, vertices merged by position."""
    import trimesh

    merged = mesh.copy()
    merged.merge_vertices()
    return trimesh.graph.connected_component_labels(merged.face_adjacency, node_count=len(merged.faces))


def sample_parts(
    mesh: "trimesh.Trimesh", count: int, seed: int = 0, max_parts: int = MAX_PARTS, min_points: int = MIN_PART_POINTS
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Area-uniform samples of each connected surface of ``mesh``, at least ``min_points`` per part.

    Returns
    -------
    points, normals : (M, 3) float64 ndarray
        (normals None for a mesh without area)
    parts : (M,) int ndarray or None
        Part of each sample; None (and plain :func:`sample_mesh` samples) when the mesh is one
        surface or more than ``max_parts``.
    """
    faces = mesh_parts(mesh) if len(mesh.faces) else np.zeros(0, dtype=int)
    found = int(faces.max()) + 1 if len(faces) else 0
    if not 2 <= found <= max_parts:
        return (*sample_mesh(mesh, count, seed), None)
    area = np.bincount(faces, weights=mesh.area_faces, minlength=found)
    points, normals, parts = [], [], []
    for k in range(found):
        part = cast("trimesh.Trimesh", mesh.submesh([np.flatnonzero(faces == k)], append=True))
        share = max(min_points, int(round(count * area[k] / max(area.sum(), 1e-12))))
        p, n = sample_mesh(part, share, seed + k)
        points.append(p)
        normals.append(n if n is not None else np.zeros_like(p))
        parts.append(np.full(len(p), k))
    return np.concatenate(points), np.concatenate(normals), np.concatenate(parts)


def _text_points(path):
    try:
        table = np.loadtxt(path, ndmin=2, comments=("#", "//"))
    except (ValueError, OSError) as exc:
        _fail(
            path,
            f"cannot parse as whitespace-separated numbers ({str(exc).splitlines()[0]})",
            "write one 'x y z [nx ny nz]' point per line",
        )
    if table.size == 0:
        _fail(path, "the file is empty", "give at least one 'x y z' line")
    return table


def _array_points(path):
    try:
        loaded = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        _fail(
            path, f"cannot read as a numpy file ({str(exc).splitlines()[0]})", "save it with numpy.save / numpy.savez"
        )
    if isinstance(loaded, np.lib.npyio.NpzFile):
        with loaded:
            keys = list(loaded.keys())
            if not keys:
                _fail(path, "the archive holds no arrays", "save the points as 'points'")
            points = loaded["points"] if "points" in keys else loaded[keys[0]]
            normals = loaded["normals"] if "normals" in keys else None
            labels = loaded["labels"] if "labels" in keys else None
        return np.asarray(points), normals, labels
    return np.asarray(loaded), None, None


def read_points(
    path: str | Path, count: int = 4096, seed: int = 0
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Points, normals and any per-point labels of a single-cloud input.

    Parameters
    ----------
    path : str or Path
        Point cloud or mesh (meshes are sampled with ``count`` points).
    count : int
        Samples drawn from a mesh.
    seed : int
        Seed of the mesh sampling.

    Returns
    -------
    points : (N, 3) float64 ndarray
    normals : (N, 3) float64 ndarray or None
    labels : (N,) ndarray or None
        Instance labels stored in the file itself (PLY property or NPZ ``labels``).

    Raises
    ------
    Sq2imgError
        Missing, empty or unreadable file.
    """
    return _read_cloud(path, count, seed)[:3]


def _point_labels(props):
    """Instance values and per-point names (each (N,) or None) from PLY vertex properties."""
    names = next((s for k in NAME_PROPERTIES if k in props for s in [decode_strings(props[k])] if s is not None), None)
    numeric = [k for k in LABEL_PROPERTIES if k in props and decode_strings(props[k]) is None]
    labels = props[numeric[0]].reshape(-1) if numeric else names
    return labels, names


def _regular_input(path: str | Path, what: str, fix: str = "check the path", missing: str = "no such file") -> Path:
    """``path`` if it is a regular file within :data:`sq2img.limits.MAX_POINTS_FILE_BYTES` (not a device or FIFO)."""
    path = Path(path)
    if not path.exists():
        _fail(path, missing, fix)
    return check_input_file(path, what, MAX_POINTS_FILE_BYTES)


def _read_cloud(path, count=4096, seed=0):
    """:func:`read_points` and the per-point names (N,) of a string label property (or None)."""
    path = _regular_input(path, "point cloud or mesh")
    if path.stat().st_size == 0:
        _fail(path, "the file is empty", "give a non-empty point cloud or mesh")
    suffix = path.suffix.lower()
    labels = names = None
    normals = None
    if suffix in {".xyz", ".txt", ".pts"}:
        table = _text_points(path)
        points = table
        normals = table[:, 3:6] if table.shape[1] >= 6 else None
    elif suffix in {".npy", ".npz"}:
        points, normals, labels = _array_points(path)
        names = labels if labels is not None and labels.dtype.kind in "US" else None
        if points.ndim == 2 and points.shape[1] >= 6 and normals is None:
            normals = points[:, 3:6]
    elif suffix == ".ply" and (props := read_vertex_ply(path)) is not None:
        points = np.stack([props["x"], props["y"], props["z"]], -1).astype(np.float64)
        if all(k in props for k in ("nx", "ny", "nz")):
            normals = np.stack([props["nx"], props["ny"], props["nz"]], -1)
        labels, names = _point_labels(props)
    else:
        import trimesh

        loaded = _load_trimesh(path, force="mesh" if suffix not in {".ply"} else None)
        if isinstance(loaded, trimesh.Trimesh) and not len(loaded.faces) and not len(loaded.vertices):
            loaded = _load_trimesh(path)  # vertices without faces: forcing a mesh drops them; read them as points
        if isinstance(loaded, trimesh.Trimesh) and len(loaded.faces):
            points, normals = sample_mesh(loaded, count, seed)
        else:
            points = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))))
            props = _ply_vertex_properties(loaded)
            if all(k in props for k in ("nx", "ny", "nz")):
                normals = np.stack([props["nx"], props["ny"], props["nz"]], -1)
            labels, names = _point_labels(props)
    if np.size(points) == 0:
        _fail(path, "the file holds no points", "give a non-empty point cloud or mesh")
    numbers = _as_numbers(path, points)
    finite = np.isfinite(numbers[:, :3]).all(1) if numbers.ndim == 2 and numbers.shape[1] >= 3 else None
    pts, nrm = _check_points(path, numbers, normals)
    if labels is not None and finite is not None:
        labels = np.asarray(labels).reshape(-1)
        if len(labels) != len(finite):
            _fail(path, f"{len(labels)} labels for {len(finite)} points", "store exactly one label per point")
        labels = labels[finite]
        names = None if names is None else np.asarray(names)[finite]
    return pts, nrm, labels, names


def read_labels(path: str | Path, expected: int) -> np.ndarray:
    """Per-point instance labels from ``path`` (npy, txt or a PLY vertex property).

    Parameters
    ----------
    path : str or Path
    expected : int
        Number of points the labels must match.

    Returns
    -------
    (expected,) ndarray
    """
    path = _regular_input(path, "labels file", "check the --labels path", "no such labels file")
    if path.stat().st_size == 0:
        _fail(path, "the labels file is empty", "give one instance id per point")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        labels = _array_points(path)[0]
    elif suffix == ".npz":
        points, _, labels = _array_points(path)
        labels = points if labels is None else labels
    elif suffix == ".ply":
        props = read_vertex_ply(path)
        labels, _ = _point_labels(_ply_vertex_properties(_load_trimesh(path)) if props is None else props)
        if labels is None:
            _fail(
                path,
                f"no vertex property named one of {', '.join(LABEL_PROPERTIES[:5])}",
                "add an integer 'label' vertex property",
            )
    else:
        labels = _text_points(path)[:, 0]
    labels = np.asarray(labels).reshape(-1)
    if labels.dtype.kind not in "biuU":
        _fail(path, f"the labels are not integers or names (dtype {labels.dtype})", "give one integer id per point")
    if len(labels) != expected:
        _fail(
            path,
            f"{len(labels)} labels for {expected} points",
            "give exactly one label per input point, in the same order",
        )
    return labels


def _label_name(node_name):
    """Category from a node name: ``chair_2`` / ``Chair.001`` / ``chair-3`` -> ``chair``."""
    base = re.sub(r"[._\-\s]*\d+$", "", node_name.strip()).strip("._- ") or "object"
    return base.lower()


def _unique_id(name, taken):
    base = re.sub(r"[^A-Za-z0-9_\-]+", "_", name).strip("_") or "object"
    candidate, k = base, 2
    while candidate in taken:
        candidate, k = f"{base}_{k}", k + 1
    taken.add(candidate)
    return candidate


def _node_label(mesh):
    """A label stored with a node's mesh (glTF extras ``label``, as :func:`sq2img.interop.export_scene` writes)."""
    meta = getattr(mesh, "metadata", {}) or {}
    extras = meta.get("extras") if isinstance(meta.get("extras"), dict) else {}
    label = meta.get("label", extras.get("label"))
    return label.strip() if isinstance(label, str) and label.strip() else None


def _mesh_scene_objects(path, scene, total_points, seed):
    """One ObjectCloud per geometry node of a trimesh Scene, points shared by area."""
    check_object_count(len(scene.graph.nodes_geometry), source=path)
    nodes = []
    for node in scene.graph.nodes_geometry:
        transform, geom_name = scene.graph[node]
        mesh = scene.geometry[geom_name]
        if not hasattr(mesh, "faces") or len(mesh.faces) == 0:
            continue
        nodes.append((node, mesh.copy().apply_transform(transform)))
    if not nodes:
        _fail(path, "the scene holds no triangle meshes", "export the objects as meshes")
    areas = np.array([m.area for _, m in nodes])
    share = areas / max(areas.sum(), 1e-12)
    taken = set()
    objects = []
    for k, (node, mesh) in enumerate(nodes):
        count = max(256, int(total_points * share[k]))
        points, normals, parts = sample_parts(mesh, min(count, 4096), seed + k)
        if parts is not None:  # as _check_points drops the non-finite rows
            parts = parts[np.isfinite(points).all(1)]
        points, normals = _check_points(path, points, normals)
        label = _node_label(mesh) or _label_name(str(node))
        objects.append(ObjectCloud(_unique_id(str(node), taken), label, points, normals, parts))
    return objects


def split_by_labels(
    points: np.ndarray,
    normals: np.ndarray | None,
    labels: np.ndarray,
    min_points: int = 1,
    names: Mapping[Any, str] | None = None,
) -> list[ObjectCloud]:
    """One ObjectCloud per distinct label value.

    A value named in ``names`` (value -> name, see :mod:`sq2img.decompose.inputs.label_names`) gets that
    name as id (``sofa``, ``sofa_2`` for a second) and as label (``Chair.001`` -> ``chair``); the
    others are ``object_<value>`` with label ``object``.
    """
    objects = []
    taken: set[str] = set()
    names = names or {}
    labels = np.asarray(labels)
    if labels.size == 0:  # np.split would give one empty piece for no value
        return []
    order = np.argsort(labels, kind="stable")  # one sort, not a mask per value: linear in ids, points in file order
    values, starts = np.unique(labels[order], return_index=True)
    for value, members in zip(values, np.split(order, starts[1:]), strict=True):
        if len(members) < min_points:
            continue
        name = names.get(value)
        ident, label = (name, _label_name(name)) if name else (f"object_{value}", "object")
        objects.append(
            ObjectCloud(_unique_id(ident, taken), label, points[members], None if normals is None else normals[members])
        )
    return objects


def check_instances(labels: np.ndarray, source: str | Path) -> None:
    """Refuse labels of more objects than sq2img decomposes (:func:`sq2img.limits.check_object_count`), first."""
    _, counts = np.unique(np.asarray(labels), return_counts=True)
    check_object_count(int((counts >= MIN_OBJECT_POINTS).sum()), len(counts), source)


def degeneracy(points: np.ndarray) -> tuple[str, str] | None:
    """Why ``points`` (N, 3) cannot be fitted with superquadrics: ``(kind, reason)`` with kind ``"few"``
    or ``"degenerate"`` (identical or collinear points), or None when they can."""
    if len(points) < MIN_OBJECT_POINTS:
        return (
            "few",
            f"has only {len(points)} point{'s' * (len(points) != 1)} (at least {MIN_OBJECT_POINTS} are needed)",
        )
    centred = points - points.mean(axis=0)
    size = np.abs(centred).max()
    if size == 0:
        return "degenerate", "has only identical points"
    spread = np.linalg.svd(centred / size, compute_uv=False)
    if spread[1] < 1e-6 * spread[0]:
        return "degenerate", "has collinear points (a line, not a surface)"
    return None


def usable_objects(
    objects: Iterable[ObjectCloud], source: str | Path, say: Callable[[str], object] = print
) -> list[ObjectCloud]:
    """The objects that can be decomposed; the others are skipped with one summary line.

    A lone object that cannot be used (fewer than :data:`sq2img.limits.MIN_OBJECT_POINTS` points,
    identical or collinear points) is an error instead.
    """
    objects = list(objects)
    reasons = [degeneracy(o.points) for o in objects]
    if len(objects) == 1 and reasons[0]:
        _fail(source, f"the object {reasons[0][1]}", "give a denser scan of a surface")
    kept = [o for o, reason in zip(objects, reasons, strict=True) if reason is None]
    small = sum(1 for r in reasons if r and r[0] == "few")
    degenerate = sum(1 for r in reasons if r and r[0] == "degenerate")
    if small or degenerate:
        parts = [f"{small} with fewer than {MIN_OBJECT_POINTS} points"] if small else []
        parts += [f"{degenerate} with identical or collinear points"] if degenerate else []
        say(f"{source}: skipped {' and '.join(parts)} of {len(objects)} objects")
    if not kept:
        _fail(source, "no object can be decomposed", f"give at least {MIN_OBJECT_POINTS} surface points per object")
    return kept


def read_objects(
    path: str | Path,
    labels_path: str | Path | None = None,
    as_object: bool = False,
    total_points: int = 65536,
    seed: int = 0,
    label_names: str | Path | None = None,
    up: str = "z",
) -> tuple[list[ObjectCloud], bool]:
    """The objects of an input file, following the rules in the module docstring.

    Parameters
    ----------
    path : str or Path
        Input cloud, mesh or mesh scene.
    labels_path : str or Path, optional
        Per-point instance labels.
    as_object : bool
        Treat a multi-node mesh file as a single object.
    total_points : int
        Points shared among the nodes of a mesh scene.
    seed : int
    label_names : str or Path, optional
        Instance id -> name file (:func:`sq2img.decompose.inputs.label_names.read_label_names`); names in
        the file itself (a string ``label`` property) are used too.
    up : {"z", "y"}
        Up axis of the scene to build. glTF files (+Y up, metres) are turned into that frame (the
        inverse of :func:`sq2img.camera.gltf_from_scene`); other formats fix no frame and are read
        as they are.

    Returns
    -------
    objects : list of ObjectCloud
    is_scene : bool
        Whether the input was split into several objects by labels or nodes.
    """
    objects, is_scene = _read_objects(Path(path), labels_path, as_object, total_points, seed, label_names)
    if Path(path).suffix.lower() in SCENE_SUFFIXES:
        objects = [_from_gltf(obj, up) for obj in objects]
    return objects, is_scene


def _from_gltf(obj, up):
    """``obj`` read from a glTF file (+Y up, metres) in the frame of a scene with up axis ``up``."""
    rotation = gltf_from_scene(up)[:3, :3].T  # a rotation: its inverse is its transpose
    normals = None if obj.normals is None else obj.normals @ rotation.T
    return dataclasses.replace(obj, points=obj.points @ rotation.T, normals=normals)  # the rest as read


def _read_objects(path, labels_path, as_object, total_points, seed, label_names):
    suffix = path.suffix.lower()
    path = _regular_input(path, "point cloud or mesh")
    if path.stat().st_size == 0:
        _fail(path, "the file is empty", "give a non-empty point cloud or mesh")
    if not as_object and labels_path is None and suffix in SCENE_SUFFIXES | {".obj"}:
        import trimesh

        loaded = _load_trimesh(path)
        if isinstance(loaded, trimesh.Scene) and len(loaded.graph.nodes_geometry) > 1:
            return _mesh_scene_objects(path, loaded, total_points, seed), True
    points, normals, own_labels, point_names = _read_cloud(path, seed=seed)
    mapping = read_label_names(label_names) if label_names is not None else None
    if labels_path is not None:
        labels = read_labels(labels_path, len(points))
        check_instances(labels, labels_path)
        return split_by_labels(points, normals, labels, names=instance_names(labels, None, mapping)), True
    if own_labels is not None and not as_object and len(np.unique(own_labels)) > 1:
        labels = np.asarray(own_labels)
        check_instances(labels, path)
        return split_by_labels(points, normals, labels, names=instance_names(labels, point_names, mapping)), True
    return [ObjectCloud(_unique_id(path.stem, set()), "object", points, normals)], False
