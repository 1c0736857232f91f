"""Control images: a view rendered into what generating it needs, one image per condition.

:func:`render_controls` is the one place a view becomes control images and the scene part of the
images' metadata; :func:`as_control_image` takes a control image given by the caller instead.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import Sq2imgError
from ..metadata import open_image
from ..record import scene_metadata
from ..render.conditions import condition_image, get_condition
from .regional import RegionalPrompts

if TYPE_CHECKING:
    from PIL import Image

    from ..camera import Camera
    from ..render import Renderer
    from ..scene import Scene


def as_control_image(control: Any) -> Image.Image:
    """An RGB ``PIL.Image`` from a PIL image, a path, or a (H, W) / (H, W, 3) uint8 array."""
    from PIL import Image

    if isinstance(control, (str, Path)):
        try:
            with open_image(control, "control image") as opened:
                return opened.convert("RGB")
        except (OSError, ValueError) as exc:
            raise Sq2imgError(f"{control}: cannot read control image ({exc})") from None
    if isinstance(control, Image.Image):
        return control.convert("RGB")
    array = np.asarray(control)
    if array.dtype != np.uint8 or array.ndim not in (2, 3) or (array.ndim == 3 and array.shape[2] != 3):
        raise Sq2imgError(f"control image must be (H, W) or (H, W, 3) uint8, got {array.shape} {array.dtype}")
    return Image.fromarray(array).convert("RGB")


def render_controls(
    scene: Scene,
    camera: Camera,
    camera_name: str | None,
    scene_file: Any,
    renderer: Renderer,
    conditions: Iterable[str],
    encoding: str = "disparity",
    seg_map: Any = None,
    **options: Any,
) -> tuple[Any, dict[str, Image.Image], dict[str, Any], RegionalPrompts | None]:
    """Render one view into what generating it needs: ``(result, controls, extra, regions)``.

    The one place a view becomes control images (``{condition: PIL.Image}``, :func:`condition_images`),
    the scene/camera/render part of the images' metadata and the per-object prompt regions
    (:class:`RegionalPrompts` or None); :meth:`Generator.generate_scene`, the view runner
    (:mod:`sq2img.views`), edit steps and ``reproduce`` go through it. ``options``: ``record_paths``
    (metadata) and ``preview`` (:meth:`sq2img.render.Renderer.render`).
    """
    result = renderer.render(scene, camera, preview=options.get("preview", True))
    controls = condition_images(result, tuple(conditions), encoding, seg_map)
    record_paths = options.get("record_paths", False)
    extra = scene_metadata(scene, camera, camera_name, scene_file, renderer.backend, encoding, record_paths)
    return result, controls, extra, RegionalPrompts.from_render(scene, result)


def condition_images(
    result: Any, conditions: Iterable[str], encoding: str = "disparity", seg_map: Any = None
) -> dict[str, Image.Image]:
    """``{condition: PIL.Image}`` of a render result for each of ``conditions`` (:mod:`sq2img.render.conditions`).

    ``encoding`` is the depth condition's, ``seg_map`` the seg condition's label table (None: the
    built-in one); each condition gets the options it takes.
    """
    given = {"encoding": encoding, "seg_map": seg_map}
    images = {}
    for name in conditions:
        accepted = get_condition(name).options
        options = {key: value for key, value in given.items() if key in accepted and value is not None}
        images[name] = condition_image(result, name, **options)
    return images
