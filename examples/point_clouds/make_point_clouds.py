"""Write the example point clouds of this folder from ``examples/living_room.sq.json``.

Scan-like clouds (each object's outer surface sampled area-uniformly, points buried inside
another primitive of the same object dropped, floor and walls seen from inside the room only,
3 mm Gaussian noise, fixed seed):

* ``living_room_scan.ply``: the whole room, floor and walls included, no labels
  (``sq2img decompose living_room_scan.ply --segment -o room.sq.json``);
* ``living_room_labelled.ply``: the furniture only, with an ``instance`` vertex property and a
  ``label`` string property naming each object's category (``sq2img decompose
  living_room_labelled.ply -o room.sq.json`` gives objects ``sofa``, ``table``, ...);
* ``armchair.ply``: one object (``sq2img decompose armchair.ply -o armchair.sq.json``);
* ``living_room_scan_instances.npy`` and ``living_room_scan_names.json``: the scan's instance id
  per point (uint8, one per vertex of ``living_room_scan.ply``, in order) and a name per id, as
  another tool's segmentation would give them (``sq2img decompose living_room_scan.ply --labels
  living_room_scan_instances.npy --label-names living_room_scan_names.json -o room.sq.json``).

Usage: ``python examples/point_clouds/make_point_clouds.py`` (rewrites the five files).
"""

import io
import json
from pathlib import Path

import numpy as np
import trimesh

from sq2img import superquadric
from sq2img.decompose.scenes.rooms import scan_ply_bytes as ply_bytes  # the scans' PLY layout, one writer
from sq2img.io import atomic_write_bytes, atomic_write_text
from sq2img.scene import load_scene

HERE = Path(__file__).resolve().parent
SCENE = HERE.parent / "living_room.sq.json"
DENSITY = {"floor": 150.0, "wall": 150.0}  # points per square metre of outer surface
FURNITURE_DENSITY = 700.0
ROOM = {"floor", "wall"}  # labels left out of the labelled cloud
NOISE = 0.003  # metres


def object_points(obj, rng, centre):
    """(M, 3) samples of the outer surface of one object (of a floor or wall: the side facing ``centre``)."""
    meshes = [prim.mesh(32) for prim in obj.primitives]
    mesh = trimesh.util.concatenate(meshes)
    count = max(200, int(DENSITY.get(obj.label, FURNITURE_DENSITY) * mesh.area))
    points, faces = trimesh.sample.sample_surface(mesh, 3 * count, seed=int(rng.integers(2**31)))
    source = np.searchsorted(np.cumsum([len(m.faces) for m in meshes]), faces, side="right")
    outer = np.ones(len(points), dtype=bool)
    if obj.label in ROOM:  # a scanner inside the room sees one side of the floor and the walls
        outer &= (mesh.face_normals[faces] * (centre - points)).sum(1) > 0
    for j, prim in enumerate(obj.primitives):
        local = superquadric.to_local(points, prim.rotation_matrix[None], np.asarray(prim.translation)[None])[0]
        # A sample inside another primitive is buried in the union, not on its outer surface.
        outer &= (source == j) | (superquadric.inside_outside(local, prim.scale, prim.exponents) > 1.0)
    points = points[outer]
    points = points[rng.permutation(len(points))[:count]]
    return points + rng.normal(scale=NOISE, size=points.shape)


def scan_names(scene):
    """Instance id (text) -> name of each object of the scan, numbered per label as exporters do
    (``wall.001``, ``wall.002``; a label that occurs once keeps its name)."""
    labels = [obj.label for obj in scene.objects]
    names, seen = {}, {}
    for index, label in enumerate(labels):
        seen[label] = seen.get(label, 0) + 1
        names[str(index)] = f"{label}.{seen[label]:03d}" if labels.count(label) > 1 else label
    return names


def npy_bytes(array):
    """``array`` as the bytes of a ``.npy`` file."""
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()


def main():
    rng = np.random.default_rng(2026)
    scene = load_scene(SCENE)
    centre = scene.bounds().mean(0)
    clouds = {obj.id: object_points(obj, rng, centre) for obj in scene.objects}
    furniture = [obj.id for obj in scene.objects if obj.label not in ROOM and obj.id != "rug"]
    everything = np.concatenate(list(clouds.values()))
    labelled = np.concatenate([clouds[i] for i in furniture])
    instance = np.repeat(np.arange(len(furniture)), [len(clouds[i]) for i in furniture])
    labels = {obj.id: obj.label for obj in scene.objects}
    names = [labels[furniture[k]] for k in instance]
    atomic_write_bytes(HERE / "living_room_scan.ply", ply_bytes(everything))
    atomic_write_bytes(HERE / "living_room_labelled.ply", ply_bytes(labelled, instance, names))
    atomic_write_bytes(HERE / "armchair.ply", ply_bytes(clouds["armchair"]))
    scan_instances = np.repeat(np.arange(len(clouds), dtype=np.uint8), [len(c) for c in clouds.values()])
    atomic_write_bytes(HERE / "living_room_scan_instances.npy", npy_bytes(scan_instances))
    atomic_write_text(HERE / "living_room_scan_names.json", json.dumps(scan_names(scene), indent=1) + "\n")
    print(f"wrote {len(everything)} + {len(labelled)} + {len(clouds['armchair'])} points to {HERE}")


if __name__ == "__main__":
    main()
