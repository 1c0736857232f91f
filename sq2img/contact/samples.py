"""A scene's primitives as arrays, with surface samples: what every contact measure starts from."""

import dataclasses
import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .. import superquadric
from ..rotation import quaternion_to_matrix
from ..scene import SceneObject

MAX_CELLS = 32
"""Most lattice cells along one axis of a primitive (so at most 33 samples across it)."""


@dataclass(frozen=True)
class PrimitiveArrays:
    """Every primitive of some objects as arrays (P rows), and their surface samples (S rows).

    Primitives are grouped by object in order, and samples by primitive, so each object's primitives
    and samples are contiguous ranges.
    """

    owner: np.ndarray  # (P,) object index
    scale: np.ndarray  # (P, 3)
    exponents: np.ndarray  # (P, 2)
    rotation: np.ndarray  # (P, 3, 3) local to world
    translation: np.ndarray  # (P, 3)
    low: np.ndarray  # (P, 3) world bounds
    high: np.ndarray
    step: np.ndarray  # (P,) the largest lattice cell: the distance between neighbouring samples
    starts: np.ndarray  # (objects + 1,) primitives of object k are starts[k]:starts[k + 1]
    points: np.ndarray  # (S, 3) world samples
    normals: np.ndarray  # (S, 3) outward unit normals
    local: np.ndarray  # (S, 3) the samples in their primitive's frame
    of: np.ndarray  # (S,) primitive of each sample
    first: np.ndarray  # (P + 1,) samples of primitive p are first[p]:first[p + 1]

    def primitives_of(self, obj: int) -> np.ndarray:
        return np.arange(self.starts[obj], self.starts[obj + 1])

    def samples_of(self, obj: int) -> np.ndarray:
        return np.arange(self.first[self.starts[obj]], self.first[self.starts[obj + 1]])

    def bounds_of(self, objects: Sequence[int]) -> np.ndarray:
        """(2, 3) box of the objects (indices)."""
        rows = np.concatenate([self.primitives_of(obj) for obj in objects])
        return np.stack([self.low[rows].min(axis=0), self.high[rows].max(axis=0)])

    def to_local(self, points: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """World points (N, 3) into the frames of primitives ``rows`` (N,)."""
        return np.einsum("nji,nj->ni", self.rotation[rows], points - self.translation[rows])

    def to_world(self, points: np.ndarray, rows: np.ndarray) -> np.ndarray:
        return np.einsum("nij,nj->ni", self.rotation[rows], points) + self.translation[rows]

    def moved(self, objects: Sequence[int], offset: np.ndarray) -> "PrimitiveArrays":
        """These primitives with the objects ``objects`` translated by ``offset`` (3,)."""
        rows = np.isin(self.owner, objects)
        samples = rows[self.of]
        shift = lambda a, mask: a + np.where(mask[:, None], offset, 0.0)  # noqa: E731
        changes = {"translation": shift(self.translation, rows), "low": shift(self.low, rows)}
        changes.update(high=shift(self.high, rows), points=shift(self.points, samples))
        return dataclasses.replace(self, **changes)


@functools.lru_cache(maxsize=512)
def _lattice(cells):
    """Points of the surface of the cube ``[-1, 1]^3`` on a grid of ``cells = (n1, n2, n3)`` cells per axis."""
    axes = [np.linspace(-1.0, 1.0, n + 1) for n in cells]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    grid = grid[np.any(np.abs(grid) == 1.0, axis=1)]
    grid.setflags(write=False)
    return grid


@functools.lru_cache(maxsize=4096)
def _local_samples(scale, exponents, spacing):
    """Surface samples of one primitive in its frame, their unit normals and the lattice's largest cell.

    Cached: edits and checks of one scene meet the same primitives again and again.
    """
    size = np.array(scale)
    cells = np.clip(2 * np.ceil(size / spacing), 2, MAX_CELLS).astype(int)
    local = superquadric.project_to_surface(_lattice(tuple(cells.tolist())) * size, size, exponents)
    normals = unit_vectors(superquadric.gauge_gradient(local, size, exponents)[1])
    for array in (local, normals):
        array.setflags(write=False)
    return local, normals, float((2 * size / cells).max())


def clear_sample_cache() -> None:
    """Forget the cached surface samples of primitives (what the first check of a new scene pays again)."""
    _local_samples.cache_clear()


def primitive_arrays(objects: Sequence[SceneObject], spacing: float) -> PrimitiveArrays:
    """The :class:`PrimitiveArrays` of ``objects`` with samples about ``spacing`` scene units apart."""
    rows = [p for obj in objects for p in obj.primitives]
    per_object = [len(obj.primitives) for obj in objects]
    owner = np.repeat(np.arange(len(objects)), per_object)
    scale = np.array([p.scale for p in rows], dtype=np.float64).reshape(-1, 3)
    exponents = np.array([p.exponents for p in rows], dtype=np.float64).reshape(-1, 2)
    rotation = quaternion_to_matrix(np.array([p.rotation for p in rows], dtype=np.float64).reshape(-1, 4))
    translation = np.array([p.translation for p in rows], dtype=np.float64).reshape(-1, 3)
    box = superquadric.bounds(scale, exponents, rotation, translation).reshape(-1, 2, 3)
    samples = [_local_samples(p.scale, p.exponents, spacing) for p in rows]
    counts = np.array([len(local) for local, _, _ in samples], dtype=int)
    of = np.repeat(np.arange(len(rows)), counts)
    local = np.concatenate([local for local, _, _ in samples]) if rows else np.zeros((0, 3))
    normals = np.concatenate([normal for _, normal, _ in samples]) if rows else np.zeros((0, 3))
    normals = np.einsum("nij,nj->ni", rotation[of], normals)
    points = np.einsum("nij,nj->ni", rotation[of], local) + translation[of]
    step = np.array([cell for _, _, cell in samples], dtype=np.float64)
    starts = np.concatenate([[0], np.cumsum(per_object)]).astype(int)
    first = np.concatenate([[0], np.cumsum(counts)]).astype(int)
    placed = (owner, scale, exponents, rotation, translation, box[:, 0], box[:, 1], step, starts)
    return PrimitiveArrays(*placed, points, normals, local, of, first)


def unit_vectors(vectors: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(vectors, axis=-1, keepdims=True)
    return np.divide(vectors, norm, out=np.zeros_like(vectors), where=norm > 0)


def object_bounds(prims: PrimitiveArrays, count: int) -> tuple[np.ndarray, np.ndarray]:
    """(count, 3) lows and highs of the objects."""
    low = np.full((count, 3), np.inf)
    high = np.full((count, 3), -np.inf)
    np.minimum.at(low, prims.owner, prims.low)
    np.maximum.at(high, prims.owner, prims.high)
    return low, high
