"""The room shell: structural planes of a scan (:class:`sq2img.decompose.scenes.segment.Plane`) as thin boxes.

Each plane becomes ONE box-like superquadric (exponents 0.05) whose inner face lies on the plane:
it spans its inliers' extent along the plane's principal in-plane axes (a wall's axes are its
horizontal direction and the up axis), is as thick as ``max(min_thickness, 3 x noise)`` (the
noise being the robust spread of the inliers about the plane) and reaches behind the plane, away
from the room. Every box is then extended (or trimmed) along its in-plane axes to one thickness
past the outer face of each roughly perpendicular neighbour whose plane lies within ``max_gap`` of
its end (the overlap hides the slight rounding of the box's ends behind the neighbour), so that
wall-wall and wall-floor joints close without a gap. No Levenberg-Marquardt: the planes are the fit.
"""

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sq2img.decompose.scenes.segment import Plane, core_plane
from sq2img.scene import Primitive, SceneObject

SHELL_LABELS = ("floor", "ceiling", "wall")
# Near-sharp edges: with 0.1 the rounding of a 2.5 m wall's ends (power 2 / 0.1) still cut the corner of a joint.
SHELL_EXPONENT = 0.05


@dataclass
class ShellBox:
    """A thin box on a plane: ``origin + a u + b v - c normal`` for a, b in the extents, c in [0, thickness].

    Attributes
    ----------
    label : str
    normal : (3,) ndarray
        Unit normal pointing into the room; the inner face lies on the plane.
    axes : (2, 3) ndarray
        Unit in-plane axes ``u`` and ``v`` (``u x v = normal``).
    origin : (3,) ndarray
        A point of the plane.
    extents : (2, 2) ndarray
        ``[[u_low, u_high], [v_low, v_high]]`` along ``axes`` from ``origin`` (input units).
    thickness : float
    """

    label: str
    normal: np.ndarray
    axes: np.ndarray
    origin: np.ndarray
    extents: np.ndarray
    thickness: float

    @property
    def offset(self) -> float:
        """``normal . x`` on the inner face."""
        return float(self.normal @ self.origin)

    def primitive(self) -> Primitive:
        """The box as a :class:`sq2img.scene.Primitive` (scale along u, v, normal)."""
        mid = self.extents.mean(1)
        half = 0.5 * (self.extents[:, 1] - self.extents[:, 0])
        centre = self.origin + mid @ self.axes - 0.5 * self.thickness * self.normal
        rotation = np.stack([self.axes[0], self.axes[1], self.normal], 1)
        scale = (half[0], half[1], 0.5 * self.thickness)
        return Primitive.from_arrays(scale, (SHELL_EXPONENT, SHELL_EXPONENT), rotation, centre)


def _in_plane_axes(points, normal, label, up, along=None):
    """Unit axes (2, 3) in the plane: a wall's horizontal direction and up, else ``along`` (3,)
    (a wall's direction: a floor is square with its walls) or the principal axes."""
    if label == "wall":
        u = np.cross(up, normal)
    elif along is not None:
        u = along - (along @ normal) * normal
    else:
        centred = points - points.mean(0)
        flat = centred - np.outer(centred @ normal, normal)
        _, _, vt = np.linalg.svd(flat[:: max(1, len(flat) // 5000)], full_matrices=False)
        u = vt[0] - (vt[0] @ normal) * normal
    u = u / np.linalg.norm(u)
    return np.stack([u, np.cross(normal, u)])


def plane_box(
    points: np.ndarray,
    plane: Plane,
    up: Sequence[float] | np.ndarray = (0.0, 0.0, 1.0),
    min_thickness: float = 0.02,
    low: float = 0.5,
    high: float = 99.5,
    along: Sequence[float] | np.ndarray | None = None,
) -> ShellBox:
    """The thin box of one plane, before the joints are closed.

    Parameters
    ----------
    points : (N, 3) ndarray
        The whole cloud (``plane.inliers`` index into it).
    plane : sq2img.decompose.scenes.segment.Plane
    up : (3,) sequence
    min_thickness : float
        Thinnest box (input units; 2 cm for metric scans).
    low, high : float
        Percentiles of the inliers spanned in the plane (robust to stray inliers).
    along : (3,) sequence, optional
        First in-plane axis of a floor or ceiling (a wall's horizontal direction); by default its
        inliers' principal axis, which turns a near-square floor by a few degrees, its corners out
        past the walls.

    Returns
    -------
    ShellBox
    """
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    normal, offset = core_plane(points[plane.inliers], np.asarray(plane.normal, dtype=np.float64), plane.offset)
    members = points[plane.inliers]
    origin = members.mean(0)
    origin = origin - (normal @ origin - offset) * normal
    axes = _in_plane_axes(
        members, normal, plane.label, up, None if along is None else np.asarray(along, dtype=np.float64)
    )
    along = (members - origin) @ axes.T
    extents = np.stack([np.percentile(along, low, axis=0), np.percentile(along, high, axis=0)], 1)
    distance = members @ normal - offset
    noise = 1.4826 * float(np.median(np.abs(distance - np.median(distance))))
    return ShellBox(plane.label, normal, axes, origin, extents, max(min_thickness, 3.0 * noise))


def close_joints(boxes: list[ShellBox], max_gap: float = 0.5, max_cosine: float = 0.3) -> list[ShellBox]:
    """Extend or trim every box to the outer faces of the neighbours it meets.

    For each box and each of its in-plane axes that crosses a neighbour's plane (axis . normal
    above 0.7, the planes within ``max_cosine`` of perpendicular), the end of the box on that side
    is moved to where its centre line meets the neighbour's outer face moved back by the
    neighbour's thickness (an overlap of one thickness), when that is within
    ``max_gap`` of where it ends now. Ends are computed from the boxes as given, so the result does
    not depend on their order.

    Parameters
    ----------
    boxes : list of ShellBox
    max_gap : float
        Largest move of an end (input units).
    max_cosine : float

    Returns
    -------
    list of ShellBox
        New boxes, same order.
    """
    closed = []
    for i, box in enumerate(boxes):
        extents = box.extents.copy()
        centre = box.origin + box.extents.mean(1) @ box.axes
        for j, other in enumerate(boxes):
            if i == j or abs(box.normal @ other.normal) > max_cosine:
                continue
            outer = other.offset - 2.0 * other.thickness
            for k, axis in enumerate(box.axes):
                rate = float(axis @ other.normal)
                if abs(rate) < 0.7:
                    continue
                # The centre line centre + s axis meets that face at s; coordinates from origin.
                s = (outer - other.normal @ centre) / rate + box.extents[k].mean()
                side = 1 if s > box.extents[k].mean() else 0
                if abs(s - box.extents[k, side]) <= max_gap:
                    extents[k, side] = s
        closed.append(ShellBox(box.label, box.normal, box.axes, box.origin, extents, box.thickness))
    return closed


def shell_objects(
    points: np.ndarray,
    planes: list[Plane],
    up: Sequence[float] | np.ndarray = (0.0, 0.0, 1.0),
    min_thickness: float = 0.02,
    max_gap: float = 0.5,
) -> list[SceneObject]:
    """One scene object per structural plane: ids ``floor``, ``ceiling``, ``wall_0``, ...

    A floor or ceiling is squared with the first wall (its axes along and across the wall).

    Parameters
    ----------
    points : (N, 3) ndarray
        The scan the planes were found in.
    planes : list of sq2img.decompose.scenes.segment.Plane
    up : (3,) sequence
    min_thickness, max_gap : float
        See :func:`plane_box` and :func:`close_joints` (input units).

    Returns
    -------
    list of sq2img.scene.SceneObject
        Labelled ``floor``, ``ceiling`` or ``wall``, one primitive each (a second floor or
        ceiling, which :func:`sq2img.decompose.scenes.segment.remove_structure` does not return, would
        get a numbered id such as ``floor_1``).
    """
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    walls = [p for p in planes if p.label == "wall"]
    along = np.cross(up, walls[0].normal) if walls else None
    boxes = close_joints([plane_box(points, p, up, min_thickness, along=along) for p in planes], max_gap=max_gap)
    counts: dict[str, int] = {}
    objects = []
    for box in boxes:
        k = counts.get(box.label, 0)
        counts[box.label] = k + 1
        name = f"wall_{k}" if box.label == "wall" else box.label if k == 0 else f"{box.label}_{k}"
        objects.append(SceneObject(name, box.label, (box.primitive(),)))
    return objects
