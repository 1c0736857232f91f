"""Object colours: the scene's own, else a fixed palette, as the previews and mesh exports show them."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from ..scene import Scene

# A colour per object when the scene gives none: a fixed palette keeps exports repeatable.
PALETTE = (
    (0.90, 0.60, 0.40),
    (0.45, 0.65, 0.85),
    (0.55, 0.78, 0.50),
    (0.85, 0.45, 0.55),
    (0.80, 0.75, 0.45),
    (0.60, 0.50, 0.80),
    (0.45, 0.75, 0.75),
    (0.75, 0.60, 0.60),
)


def object_color(scene: Scene, index: int) -> tuple[float, float, float]:
    """RGB in [0, 1] of the ``index``-th object: its own colour, else one from :data:`PALETTE`."""
    color = scene.objects[index].color
    return color if color is not None else PALETTE[index % len(PALETTE)]


def srgb_to_linear(color: ArrayLike) -> list[float]:
    """Linear RGB (3,) of an sRGB colour (3,) in [0, 1] (the IEC 61966-2-1 curve)."""
    color = np.asarray(color, dtype=np.float64)
    return np.where(color <= 0.04045, color / 12.92, ((color + 0.055) / 1.055) ** 2.4).tolist()
