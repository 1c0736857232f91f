"""Checking a scene: every pair of objects that interpenetrate and every object that floats."""

from dataclasses import dataclass, field

import numpy as np

from ..scene import Scene
from .below import floating_objects
from .options import SHELL_LABELS, ContactOptions, Lengths, normalised_label
from .penetration import Interpenetration, candidate_pairs, penetrations
from .samples import object_bounds, primitive_arrays


def _length(metres):
    return f"{metres * 100:.1f} cm" if abs(metres) < 1 else f"{metres:.2f} m"


@dataclass(frozen=True)
class PhysicsReport:
    """What :func:`check_physics` found: interpenetrating pairs and floating objects.

    Attributes
    ----------
    interpenetrations : tuple of Interpenetration
        In scene order of the pairs.
    floating : tuple of Floating
    metres_per_unit : float
        The scene's unit, to print lengths in metres.
    options : ContactOptions
    """

    interpenetrations: tuple = ()
    floating: tuple = ()
    metres_per_unit: float = 1.0
    options: ContactOptions = field(default_factory=ContactOptions)

    @property
    def problems(self) -> list[tuple[tuple, str]]:
        """``(key, line)`` of every problem; the key (``("floats", id)``, ``("interpenetrate", a, b)``) names it."""
        unit = self.metres_per_unit
        contact = _length(self.options.contact_tolerance)
        out: list[tuple[tuple, str]] = []
        for pair in self.interpenetrations:
            line = (
                f"{pair.first} and {pair.second} interpenetrate by {_length(pair.depth * unit)}"
                f" (more than the {contact} tolerance); move one out of the other"
            )
            out.append((("interpenetrate", pair.first, pair.second), line))
        tolerance = _length(self.options.float_tolerance)
        for item in self.floating:
            below = repr(item.below) if item.below is not None else "the floor"
            line = (
                f"{item.object} floats {_length(item.gap * unit)} above {below} (more than the {tolerance}"
                f' tolerance); drop it, or give it "mount": "wall" or "ceiling" if it hangs'
            )
            out.append((("floats", item.object), line))
        return out

    def lines(self) -> list[str]:
        """One line per problem."""
        return [line for _, line in self.problems]

    @property
    def objects(self) -> set[str]:
        """Ids of the objects that interpenetrate another or float."""
        ids = {item.object for item in self.floating}
        return ids | {i for pair in self.interpenetrations for i in (pair.first, pair.second)}

    def summary(self) -> str:
        """``N objects interpenetrate, M float`` as one line."""
        crossing = {i for pair in self.interpenetrations for i in (pair.first, pair.second)}
        contact, floating = _length(self.options.contact_tolerance), _length(self.options.float_tolerance)
        return (
            f"{len(crossing)} objects interpenetrate (by more than {contact}),"
            f" {len(self.floating)} float (more than {floating} above what is below them)"
        )


def check_physics(scene: Scene, options: ContactOptions | None = None) -> PhysicsReport:
    """Every pair of objects that interpenetrate and every object that floats, beyond the tolerances.

    Pairs are pruned by their bounding boxes first, so a room costs what touches. Pairs of room-shell
    objects (labels floor, wall, ceiling: walls meet the floor and each other) are not checked;
    the shell and mounted objects (:meth:`ContactOptions.floats_checked`) are not checked for floating.

    Parameters
    ----------
    scene : Scene
    options : ContactOptions, optional

    Returns
    -------
    PhysicsReport
    """
    options = options or ContactOptions()
    lengths = Lengths.of(scene, options)
    count = len(scene.objects)
    prims = primitive_arrays(scene.objects, lengths.spacing)
    low, high = object_bounds(prims, count)
    shell = np.array([normalised_label(obj.label) in SHELL_LABELS for obj in scene.objects], dtype=bool)
    pairs = candidate_pairs(low, high, lengths.touching, ~(shell[:, None] & shell[None]))
    depth = penetrations(prims, pairs, lengths, refine_above=lengths.contact / 2)
    ids = scene.ids
    crossing = tuple(
        Interpenetration(ids[i], ids[j], float(d))
        for (i, j), d in zip(pairs, depth, strict=True)
        if d > lengths.contact
    )
    floating = tuple(floating_objects(scene, prims, options, lengths))
    return PhysicsReport(crossing, floating, scene.metres_per_unit, options)
