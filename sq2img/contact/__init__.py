"""Contact between scene objects: how deep they interpenetrate, how far they float, where they come to rest.

An object is the union of its superquadrics. Every measure here starts from surface samples of the
primitives (a lattice over each primitive's local bounding box, about :attr:`ContactOptions.spacing`
apart and at most 33 per axis, pushed radially onto the surface, so box corners, edges and poles are
always samples) and the exact inside-outside function of the others, through its gauge
``G = F^(e1/2)`` (:func:`sq2img.superquadric.gauge_gradient`), solved by Newton's method to a
fraction of :attr:`ContactOptions.precision`:

- **Penetration depth** of two objects: the deepest point of either's surface inside the other. The
  depth of a point inside a primitive is its distance to that primitive's surface: the shortest exit
  along the local axes, the radial direction and the normal, then along the normal of the exit point
  (foot-point iterations). The deepest samples are refined by a local search on the surface.
- **Contact distance** along a direction: how far objects can move before they touch others, from rays
  of their samples facing the direction and of the others' samples facing back; the closest is
  refined the same way. A primitive a ray starts inside of (or touching) is ignored, so objects
  slide along what they touch (a chair on the floor moved sideways) without stopping at once.
- **Gap below** an object: its contact distance down the scene's up axis, to another object or,
  where nothing is below it, to the floor: the plane at the top of an object labelled ``floor``.

Every length passed in or returned is in scene units, except :class:`ContactOptions`, which states
tolerances in metres. Exponents above 2 make primitives non-convex; their rays and depths are
approximations. Overlaps narrower than the sample spacing in every direction can be missed.

The package: :mod:`.options` (tolerances and label lists), :mod:`.samples` (the primitives as
arrays), :mod:`.rays` (rays, depths and sweeps through superquadrics), :mod:`.penetration`,
:mod:`.below` (gaps below, floating), :mod:`.report` (:func:`check_physics`) and :mod:`.placement`
(the resting edits).
"""

from .below import Floating, gap_below
from .options import CEILING_LABELS, SHELL_LABELS, WALL_LABELS, ContactOptions, normalised_label
from .penetration import Interpenetration, penetration_depth
from .placement import NothingBelowError, drop, move_until_contact, place_on, settle
from .rays import FACING
from .report import PhysicsReport, check_physics
from .samples import MAX_CELLS, clear_sample_cache

__all__ = [
    "CEILING_LABELS",
    "FACING",
    "MAX_CELLS",
    "SHELL_LABELS",
    "WALL_LABELS",
    "ContactOptions",
    "Floating",
    "Interpenetration",
    "NothingBelowError",
    "PhysicsReport",
    "check_physics",
    "clear_sample_cache",
    "drop",
    "gap_below",
    "move_until_contact",
    "normalised_label",
    "penetration_depth",
    "place_on",
    "settle",
]
