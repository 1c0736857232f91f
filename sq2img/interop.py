"""Exchange with other tools: the official SuperDec ``.npz`` output, and mesh exports for Blender."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import limits
from .camera import camera_to_world, clipping_planes, gltf_from_scene
from .errors import Sq2imgError
from .io import StrPath, atomic_path, check_input_file
from .render.colors import object_color, srgb_to_linear
from .rotation import matrix_to_quaternion
from .scene import Primitive, Scene, SceneObject

if TYPE_CHECKING:
    import trimesh

SUPERDEC_KEYS = ("scale", "rotation", "translation", "exponents", "exist")
EXPORT_FORMATS = (".glb", ".gltf", ".obj", ".ply")


@dataclass
class ImportReport:
    """What :func:`import_superdec` kept and dropped."""

    kept: int = 0
    not_existing: int = 0
    dropped: dict = field(default_factory=dict)  # reason -> count

    def summary(self) -> str:
        parts = [f"kept {self.kept} primitives", f"{self.not_existing} with exist <= 0.5 skipped"]
        parts += [f"dropped {n} ({reason})" for reason, n in self.dropped.items() if n]
        return ", ".join(parts)


def _object_id(name, used):
    base = re.sub(r"[^A-Za-z0-9_.-]+", "_", str(name)).strip("_") or "object"
    candidate, n = base, 2
    while candidate in used:
        candidate, n = f"{base}_{n}", n + 1
    used.add(candidate)
    return candidate


def _read_npz(path):
    path = Path(path)
    if path.exists():
        check_input_file(path, "SuperDec .npz file", limits.MAX_POINTS_FILE_BYTES)
    try:
        data = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise Sq2imgError(f"{path}: no such file") from None
    except (OSError, ValueError, EOFError) as exc:
        raise Sq2imgError(f"{path}: not a readable .npz file ({exc})") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise Sq2imgError(f"{path}: a single array, not a .npz archive; a SuperDec output is a .npz of arrays")
    missing = [k for k in SUPERDEC_KEYS if k not in data.files]
    if missing:
        raise Sq2imgError(
            f"{path}: missing arrays {', '.join(missing)}; a SuperDec output has {', '.join(SUPERDEC_KEYS)}"
        )
    return data


def _checked_shapes(path, data):
    arrays = {k: np.asarray(data[k]) for k in SUPERDEC_KEYS}
    for key, array in arrays.items():
        if array.dtype.kind not in "biuf":
            raise Sq2imgError(f"{path}: array {key!r} holds {array.dtype} values, not numbers")
    arrays = {k: a.astype(np.float64) for k, a in arrays.items()}
    batch, prims = arrays["scale"].shape[:2] if arrays["scale"].ndim == 3 else (None, None)
    expected = {"scale": (3,), "rotation": (3, 3), "translation": (3,), "exponents": (2,), "exist": (1,)}
    for key, tail in expected.items():
        if batch is None or arrays[key].shape != (batch, prims) + tail:
            want = "(B, P, " + ", ".join(map(str, tail)) + ")"
            raise Sq2imgError(f"{path}: array {key!r} has shape {arrays[key].shape}, expected {want}")
    return arrays, batch


def import_superdec(path: StrPath, up: str = "y", min_size: float = 1e-3) -> tuple[Scene, ImportReport]:
    """Read the official SuperDec output format into a :class:`Scene`.

    Parameters
    ----------
    path : str or Path
        ``.npz`` with ``scale`` (B,P,3), ``rotation`` (B,P,3,3), ``translation`` (B,P,3),
        ``exponents`` (B,P,2), ``exist`` (B,P,1) and optionally ``names`` (B,).
    up : {"y", "z"}
        The up axis of the data (SuperDec's own outputs are y-up); recorded in the scene, the
        coordinates are kept as they are.
    min_size : float
        Primitives whose largest semi-axis is below this (scene units) are dropped.

    Returns
    -------
    scene : Scene
    report : ImportReport
    """
    data = _read_npz(path)
    arrays, batch = _checked_shapes(path, data)
    names = [str(n) for n in data["names"]] if "names" in data.files else [f"object_{i}" for i in range(batch)]
    if len(names) != batch:
        raise Sq2imgError(f"{path}: 'names' has {len(names)} entries but there are {batch} objects")
    report = ImportReport(dropped={"non-finite values": 0, f"largest semi-axis < {min_size:g}": 0})
    objects: list[SceneObject] = []
    used: set[str] = set()
    for b in range(batch):
        prims = []
        for p in range(arrays["scale"].shape[1]):
            if not arrays["exist"][b, p, 0] > 0.5:
                report.not_existing += 1
                continue
            values = [arrays[k][b, p] for k in ("scale", "exponents", "rotation", "translation")]
            if not all(np.all(np.isfinite(v)) for v in values):
                report.dropped["non-finite values"] += 1
                continue
            if np.max(np.abs(values[0])) < min_size:
                report.dropped[f"largest semi-axis < {min_size:g}"] += 1
                continue
            scale, exponents, rotation, translation = values
            exponents = np.clip(exponents, 0.02, 4.0)
            prims.append(Primitive.from_arrays(np.abs(scale), exponents, _orthonormal(rotation), translation))
        report.kept += len(prims)
        if prims:
            label = re.sub(r"[_\d]+$", "", names[b]) or names[b]
            objects.append(SceneObject(_object_id(names[b], used), label, tuple(prims)))
    return Scene(objects=tuple(objects), up=up), report


def _orthonormal(rotation):
    """Nearest proper rotation (predicted matrices drift from orthonormality in float32)."""
    u, _, vt = np.linalg.svd(rotation)
    fixed = u @ vt
    if np.linalg.det(fixed) < 0:
        u[:, -1] *= -1
        fixed = u @ vt
    return fixed


def scene_meshes(scene: Scene, resolution: int = 32) -> list[tuple[SceneObject, trimesh.Trimesh]]:
    """One coloured trimesh per object, in scene order, as ``(object, mesh)`` pairs."""
    pairs = []
    for index, obj in enumerate(scene.objects):
        mesh = obj.mesh(resolution)
        rgba = np.append(np.round(np.asarray(object_color(scene, index)) * 255), 255).astype(np.uint8)
        mesh.visual.vertex_colors = np.tile(rgba, (len(mesh.vertices), 1))
        mesh.metadata["label"] = obj.label  # glTF mesh extras: `sq2img decompose` reads it back
        pairs.append((obj, mesh))
    return pairs


def _gltf_scene(scene, pairs):
    """The trimesh Scene of a glTF export: meshes in glTF's frame, each object's colour as its material."""
    import trimesh

    to_gltf = gltf_from_scene(scene.up, scene.metres_per_unit)
    export = trimesh.Scene()
    for index, (obj, mesh) in enumerate(pairs):
        color = srgb_to_linear(object_color(scene, index))  # glTF colour factors are linear
        material = trimesh.visual.material.PBRMaterial(
            name=obj.id,
            baseColorFactor=[*color, 1.0],
            metallicFactor=0.0,
            roughnessFactor=0.9,  # as the previews
        )
        mesh = mesh.copy()
        mesh.apply_transform(to_gltf)
        mesh.visual = trimesh.visual.TextureVisuals(material=material)
        export.add_geometry(mesh, node_name=obj.id, geom_name=obj.id)
    return export


def gltf_cameras(scene: Scene) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The scene's cameras as glTF ``cameras`` and the ``nodes`` that place them (glTF's frame).

    A glTF camera looks down its node's -Z with +Y up, as :func:`sq2img.camera.camera_to_world`
    places cameras, so a node's transform is that pose moved into glTF's frame. ``yfov`` is the
    vertical field of view, ``aspectRatio`` the image's width / height; ``znear`` and ``zfar``
    enclose the scene as the renderer's clipping planes do; ``extras`` keeps the image size.

    Returns
    -------
    cameras, nodes : list of dict
        In the scene's camera order; node ``k`` has ``"camera": k``; both are named as the camera,
        or ``camera_<name>`` where an object has that id (trimesh names a camera's node after it).
    """
    to_gltf = gltf_from_scene(scene.up, scene.metres_per_unit)
    bounds = scene.bounds() if scene.objects else np.zeros((2, 3))
    cameras, nodes = [], []
    # trimesh reads nodes by name (a camera's node by the camera's): a camera named as an object
    # (a "desk" view of a desk) would take that object's place and pose.
    taken = {obj.id for obj in scene.objects}
    for index, (name, camera) in enumerate(scene.cameras.items()):
        node_name = name
        while node_name in taken:
            node_name = f"camera_{node_name}"
        taken.add(node_name)
        pose = camera_to_world(camera, scene.up)
        near, far = clipping_planes(bounds, pose)
        perspective = {
            "yfov": float(np.radians(camera.fov_deg)),
            "aspectRatio": camera.width / camera.height,
            "znear": near * scene.metres_per_unit,
            "zfar": far * scene.metres_per_unit,
        }
        extras = {"width": camera.width, "height": camera.height}
        cameras.append({"name": node_name, "type": "perspective", "perspective": perspective, "extras": extras})
        placed = to_gltf @ pose
        rotation = placed[:3, :3] / scene.metres_per_unit  # the unit scale applies to positions only
        w, x, y, z = (float(v) for v in matrix_to_quaternion(rotation))
        nodes.append(
            {"name": node_name, "camera": index, "rotation": [x, y, z, w], "translation": placed[:3, 3].tolist()}
        )
    return cameras, nodes


def _add_cameras(tree, cameras, nodes):
    """Append camera ``nodes`` as scene roots of a glTF ``tree`` (trimesh's tree post-processor)."""
    if not cameras:
        return
    first = len(tree.get("nodes", []))
    tree["cameras"] = cameras
    tree.setdefault("nodes", []).extend(nodes)
    tree["scenes"][0]["nodes"] = list(tree["scenes"][0].get("nodes", [])) + list(range(first, first + len(nodes)))


def export_scene(scene: Scene, path: StrPath, resolution: int = 32) -> Path:
    """Write the meshed scene to ``.glb``/``.gltf``/``.obj`` (one named node per object) or ``.ply``.

    glTF files are in glTF's frame, +Y up in metres (:func:`gltf_from_scene`), with each object's
    colour as its material and the scene's cameras as glTF cameras; a ``.gltf`` embeds its buffers,
    so it is one file. OBJ and PLY, whose formats fix no frame, keep the scene's coordinates and
    carry per-vertex colours; PLY holds one mesh, so a PLY export is all objects concatenated.
    """
    import trimesh

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in EXPORT_FORMATS:
        raise Sq2imgError(f"{path}: unknown export format {suffix or '(none)'}; use one of {', '.join(EXPORT_FORMATS)}")
    if not scene.objects:
        raise Sq2imgError(f"{path}: the scene has no objects to export")
    resolution = limits.check_integer(resolution, "resolution", limits.MIN_RESOLUTION, limits.MAX_RESOLUTION)
    pairs = scene_meshes(scene, resolution)
    options: dict[str, Any] = {}
    if suffix == ".ply":
        export = trimesh.util.concatenate([mesh for _, mesh in pairs])
    elif suffix == ".obj":
        export = trimesh.Scene()
        for obj, mesh in pairs:
            export.add_geometry(mesh, node_name=obj.id, geom_name=obj.id)
    else:
        export = _gltf_scene(scene, pairs)
        cameras, nodes = gltf_cameras(scene)
        options["tree_postprocessor"] = lambda tree: _add_cameras(tree, cameras, nodes)
        options["include_normals"] = True  # smooth shading in viewers, as in the previews
        if suffix == ".gltf":
            options["embed_buffers"] = True
    with atomic_path(path) as tmp:
        export.export(tmp, file_type=suffix[1:], **options)
    return path
