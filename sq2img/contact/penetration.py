"""How deep objects go into each other."""

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..scene import Scene
from .options import ContactOptions, Lengths
from .rays import first_distinct, inside_depth, surface_search
from .samples import PrimitiveArrays, primitive_arrays


@dataclass(frozen=True)
class Interpenetration:
    """Two objects, one's surface inside the other by ``depth`` (scene units)."""

    first: str
    second: str
    depth: float


def penetrations(
    prims: PrimitiveArrays, pairs: Sequence[tuple[int, int]], lengths: Lengths, refine_above: float
) -> np.ndarray:
    """Penetration depth of each object pair ``(i, j)`` (0 where their surfaces do not cross).

    Pairs whose sampled depth exceeds ``refine_above`` are refined by a search on the surfaces.
    """
    parts = []
    for k, (i, j) in enumerate(pairs):
        for source, other in ((i, j), (j, i)):
            samples = prims.samples_of(source)
            into = prims.primitives_of(other)
            low, high = prims.low[into], prims.high[into]
            points = prims.points[samples]
            samples = samples[np.all((points >= low.min(axis=0)) & (points <= high.max(axis=0)), axis=1)]
            points = prims.points[samples][:, None]
            s, p = np.nonzero(np.all((points >= low[None]) & (points <= high[None]), axis=-1))
            parts.append((samples[s], into[p], np.full(len(s), k)))
    depth = np.zeros(len(pairs))
    if not parts:
        return depth
    samples, rows, pair = (np.concatenate(column) for column in zip(*parts, strict=True))
    values = inside_depth(
        prims.to_local(prims.points[samples], rows), prims.scale[rows], prims.exponents[rows], lengths.newton
    )
    np.maximum.at(depth, pair, values)
    picked: list[np.ndarray] = []
    for deep in np.flatnonzero(depth > refine_above):
        mine = np.flatnonzero((pair == deep) & (values > 0))
        picked.append(first_distinct(mine[np.argsort(-values[mine], kind="stable")], prims.of[samples], rows))
    if picked:
        chosen = np.concatenate(picked)
        np.maximum.at(depth, pair[chosen], _refine_depths(prims, samples[chosen], rows[chosen], lengths))
    return depth


def _refine_depths(prims, samples, rows, lengths):
    """Deepest points near the given samples: a search over their primitive's surface for the depth in ``rows``."""
    sources = prims.of[samples]

    def objective(q, which):
        target = rows[which]
        inner = prims.to_local(prims.to_world(q, sources[which]), target)
        return inside_depth(inner, prims.scale[target], prims.exponents[target], lengths.newton)

    return surface_search(prims, sources, prims.local[samples], objective, lengths.precision / 2)


def candidate_pairs(low: np.ndarray, high: np.ndarray, margin: float, keep: np.ndarray) -> list[tuple[int, int]]:
    """Object pairs ``(i, j)``, i < j, whose boxes (grown by ``margin``) overlap and where ``keep[i, j]``."""
    overlap = np.all((low[:, None] - margin <= high[None]) & (high[:, None] + margin >= low[None]), axis=-1)
    i, j = np.nonzero(np.triu(overlap & keep, k=1))
    return list(zip(i.tolist(), j.tolist(), strict=True))


def penetration_depth(scene: Scene, first: str, second: str, options: ContactOptions | None = None) -> float:
    """How deep the surfaces of two objects go into each other (scene units; 0 when apart or touching).

    The deepest point of either object's surface inside the other, its depth being its distance to
    the other's surface, to within ``options.precision``.

    Parameters
    ----------
    scene : Scene
    first, second : str
        Object ids.
    options : ContactOptions, optional
    """
    options = options or ContactOptions()
    lengths = Lengths.of(scene, options)
    prims = primitive_arrays([scene.object(first), scene.object(second)], lengths.spacing)
    return float(penetrations(prims, [(0, 1)], lengths, refine_above=0.0)[0])
