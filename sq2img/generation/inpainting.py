"""ControlNet inpainting: the pipeline that redraws a region of a previous image.

:func:`inpaint_pipeline` builds it from a loaded ControlNet pipeline's own components (no weights
loaded or copied); an :class:`Inpainting` passed to :meth:`Generator.generate
<sq2img.generation.Generator.generate>` selects that pipeline's call instead of text-to-image.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import Sq2imgError
from .models import derived_pipeline

if TYPE_CHECKING:
    from PIL import Image


@dataclass(frozen=True)
class Inpainting:
    """Redraw ``region`` of ``images`` (image ``i`` for the ``i``-th generated image).

    Attributes
    ----------
    images : tuple of PIL.Image
        The previous images, all of the output size.
    region : (H, W) bool ndarray
        Pixels to redraw; grown to whole latent cells for the pipeline (:func:`latent_cells`).
    strength : float
        How far the region's pixels are noised before denoising, in (0, 1]: 1 draws it from the
        seed's noise like a new image, less keeps that much of its content (img2img inside the
        region; ``int(steps * strength)`` steps run).
    """

    images: tuple
    region: np.ndarray
    strength: float = 1.0

    def mask(self, cell_px: int) -> Image.Image:
        """The pipeline's mask: a PIL "L" image, white on the latent cells the region touches."""
        from PIL import Image

        return Image.fromarray(latent_cells(self.region, cell_px).astype(np.uint8) * 255)

    def check(self, count: int) -> None:
        """Raise :class:`Sq2imgError` unless there are ``count`` images, all of the region's size."""
        size = (self.region.shape[1], self.region.shape[0])
        if not 0 < self.strength <= 1:
            raise Sq2imgError(f"inpainting `strength` must be in (0, 1], got {self.strength}")
        if len(self.images) != count:
            raise Sq2imgError(f"inpainting has {len(self.images)} previous images for num_images={count}")
        if any(image.size != size for image in self.images):
            sizes = sorted({image.size for image in self.images})
            raise Sq2imgError(f"previous images are {sizes}, the region {size}; inpainting needs the same size")


def latent_cells(region: np.ndarray, cell_px: int = 8) -> np.ndarray:
    """``region`` (H, W) bool grown to whole ``cell_px`` squares, so its latent-resolution mask loses nothing.

    ``cell_px`` is the VAE's downsampling factor (8 for SD and SDXL): the pipeline samples the mask
    at one pixel per latent, so a region thinner than a cell could otherwise vanish from it.
    """
    region = np.asarray(region, dtype=bool)
    height, width = region.shape
    rows, cols = -(-height // cell_px), -(-width // cell_px)
    padded = np.zeros((rows * cell_px, cols * cell_px), dtype=bool)
    padded[:height, :width] = region
    cells = padded.reshape(rows, cell_px, cols, cell_px).any(axis=(1, 3))
    return np.repeat(np.repeat(cells, cell_px, axis=0), cell_px, axis=1)[:height, :width]


def inpaint_pipeline(pipeline: Any) -> Any:
    """The ControlNet inpainting pipeline sharing every component of a loaded ControlNet ``pipeline``.

    ``StableDiffusionXLControlNetPipeline`` gives ``StableDiffusionXLControlNetInpaintPipeline``,
    ``StableDiffusionControlNetPipeline`` gives ``StableDiffusionControlNetInpaintPipeline``; no
    weights are loaded or copied, and device and dtype stay those of ``pipeline``.
    """
    from diffusers import StableDiffusionControlNetInpaintPipeline, StableDiffusionXLControlNetInpaintPipeline

    return derived_pipeline(
        pipeline, StableDiffusionControlNetInpaintPipeline, StableDiffusionXLControlNetInpaintPipeline, "inpainting"
    )
