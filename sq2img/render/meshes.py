"""A cache of primitive meshes keyed by the (frozen, hashable) :class:`sq2img.scene.Primitive`.

An edited scene shares every untouched primitive with the original, so re-rendering after an edit
meshes only the primitives that changed.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from ..limits import MAX_PRIMITIVES, MAX_RESOLUTION, MIN_RESOLUTION, PROGRESS_PRIMITIVES, check_integer

if TYPE_CHECKING:
    from ..scene import Primitive

MeshArrays = tuple[np.ndarray, np.ndarray, np.ndarray]
"""``(vertices (V, 3) float32, normals (V, 3) float32, faces (F, 3) uint32)`` of one mesh."""


class MeshCache:
    """World-space triangle arrays of primitives, least recently used evicted beyond ``capacity`` entries.

    Parameters
    ----------
    resolution : int
        Vertices around each primitive's equator (see :func:`sq2img.superquadric.mesh`).
    capacity : int
        Number of primitive meshes kept (default: every primitive of the largest scene at two
        levels of detail, the depth pass's and the preview's, so re-renders mesh nothing).

    Attributes
    ----------
    meshings : int
        How many primitives have been meshed so far (cache misses).
    """

    def __init__(self, resolution: int = 32, capacity: int = 2 * MAX_PRIMITIVES) -> None:
        self.resolution = check_integer(resolution, "resolution", MIN_RESOLUTION, MAX_RESOLUTION)
        self.capacity = int(capacity)
        self.meshings = 0
        self._entries: OrderedDict[tuple[Primitive, int], MeshArrays] = OrderedDict()

    def get(self, primitive: Primitive, resolution: int | None = None) -> MeshArrays:
        """``(vertices (V, 3) float32, normals (V, 3) float32, faces (F, 3) uint32)`` of a primitive.

        ``resolution`` defaults to the cache's; levels of detail below it are cached separately.
        """
        key = (primitive, int(resolution or self.resolution))
        entry = self._entries.get(key)
        if entry is not None:
            self._entries.move_to_end(key)
            return entry
        mesh = primitive.mesh(key[1])
        entry = (
            np.ascontiguousarray(mesh.vertices, dtype=np.float32),
            np.ascontiguousarray(mesh.vertex_normals, dtype=np.float32),
            np.ascontiguousarray(mesh.faces, dtype=np.uint32),
        )
        self.meshings += 1
        self._entries[key] = entry
        if len(self._entries) > self.capacity:
            self._entries.popitem(last=False)
        return entry

    def get_many(self, primitives: Sequence[Primitive], levels: Sequence[int | None] | None = None) -> list[MeshArrays]:
        """:meth:`get` for each primitive (at ``levels``, default the cache's resolution), in order.

        A tqdm bar shows the meshing when more than :data:`sq2img.limits.PROGRESS_PRIMITIVES`
        primitives are not cached yet (a scene of thousands takes minutes).
        """
        levels = [int(level or self.resolution) for level in (levels or [None] * len(primitives))]
        missing = sum(1 for key in zip(primitives, levels, strict=True) if key not in self._entries)
        pairs = zip(primitives, levels, strict=True)
        if missing > PROGRESS_PRIMITIVES:
            from tqdm.auto import tqdm

            pairs = tqdm(pairs, total=len(levels), desc="meshing", unit="primitive", leave=False)
        return [self.get(p, level) for p, level in pairs]

    def object_arrays(self, primitives: Sequence[Primitive]) -> MeshArrays:
        """The meshes of several primitives concatenated into one ``(vertices, normals, faces)``."""
        return concatenate_arrays(self.get_many(primitives))


def concatenate_arrays(parts: Sequence[MeshArrays]) -> MeshArrays:
    """Several ``(vertices, normals, faces)`` meshes as one, face indices offset."""
    offsets = np.cumsum([0] + [len(v) for v, _, _ in parts[:-1]]).astype(np.uint32)
    vertices = np.concatenate([v for v, _, _ in parts])
    normals = np.concatenate([n for _, n, _ in parts])
    faces = np.concatenate([f + o for (_, _, f), o in zip(parts, offsets, strict=True)])
    return vertices, normals, faces
