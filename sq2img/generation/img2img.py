"""ControlNet image-to-image: redraw a whole given image (a photo, a previous result) under the scene's control.

:func:`img2img_pipeline` builds diffusers' ControlNet img2img pipeline from a loaded ControlNet
pipeline's own components (no weights loaded or copied); an :class:`InitImage` passed to
:meth:`Generator.generate <sq2img.generation.Generator.generate>` selects that pipeline's call,
which starts from the init image noised to ``strength`` (A1111's denoising strength) instead of
from pure noise.

>>> init = InitImage.from_file("photo.jpg")
>>> (image,) = generator.generate(control, "a cosy room", init_image=init, strength=0.6)
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import Sq2imgError, Sq2imgWarning
from ..metadata import image_sha256, open_image
from .controls import as_control_image
from .models import derived_pipeline
from .options import DEFAULT_STRENGTH

if TYPE_CHECKING:
    from PIL import Image

__all__ = ["DEFAULT_STRENGTH", "InitImage", "img2img_pipeline"]


@dataclass(frozen=True)
class InitImage:
    """The image an img2img call starts from, and how metadata records it.

    Attributes
    ----------
    image : PIL.Image
        RGB, at its own size (resized to the output size when used, see :meth:`at_size`).
    file : str or None
        The file's name (None for an image given as pixels).
    sha256 : str or None
        SHA-256 of the file's bytes (None for pixels).
    path : str or None
        The file's absolute path, recorded only with ``record_paths``.
    """

    image: Image.Image
    file: str | None = None
    sha256: str | None = None
    path: str | None = None

    @classmethod
    def from_file(cls, path: str | Path, record_paths: bool = False) -> InitImage:
        """Read a PNG/JPEG once (bytes hashed, pixels decoded); a one-line error if it is unreadable."""
        import hashlib

        path = Path(path)
        with open_image(path, "init image") as opened:
            try:
                image = opened.convert("RGB")
            except (OSError, ValueError) as exc:  # a truncated file fails when its pixels are decoded
                raise Sq2imgError(f"{path}: cannot read the init image ({exc})") from None
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        absolute = str(path.resolve()) if record_paths else None
        return cls(image, path.name, digest, absolute)

    @classmethod
    def of(cls, source: Any, record_paths: bool = False) -> InitImage:
        """An :class:`InitImage` from one, a path, a PIL image or an (H, W, 3) uint8 array."""
        if isinstance(source, cls):
            return source
        if isinstance(source, (str, Path)):
            return cls.from_file(source, record_paths)
        return cls(as_control_image(source))  # same rules as a control image's pixels

    def at_size(self, width: int, height: int) -> Image.Image:
        """The image at ``width`` x ``height``: as is, else resized (Lanczos), with a :class:`Sq2imgWarning`."""
        from PIL import Image

        if self.image.size == (width, height):
            return self.image
        w, h = self.image.size
        shape = "" if w * height == h * width else "; its aspect ratio changes"
        warnings.warn(
            f"init image {self.file or '(pixels)'} is {w}x{h}; resized to the output size {width}x{height}{shape}",
            Sq2imgWarning,
            stacklevel=3,
        )
        return self.image.resize((width, height), Image.LANCZOS)  # type: ignore[attr-defined]  # Resampling.LANCZOS's alias

    def record(self) -> dict[str, Any]:
        """What metadata records: file name and SHA-256 (like a scene file), pixel hash and size."""
        entry: dict[str, Any] = {"file": self.file, "sha256": self.sha256, "image_sha256": image_sha256(self.image)}
        entry["size"] = list(self.image.size)
        return {**entry, "path": self.path} if self.path else entry


def img2img_pipeline(pipeline: Any) -> Any:
    """The ControlNet img2img pipeline sharing every component of a loaded ControlNet ``pipeline``.

    ``StableDiffusionXLControlNetPipeline`` gives ``StableDiffusionXLControlNetImg2ImgPipeline``,
    ``StableDiffusionControlNetPipeline`` gives ``StableDiffusionControlNetImg2ImgPipeline``; device
    and dtype stay those of ``pipeline``.
    """
    from diffusers import StableDiffusionControlNetImg2ImgPipeline, StableDiffusionXLControlNetImg2ImgPipeline

    return derived_pipeline(
        pipeline, StableDiffusionControlNetImg2ImgPipeline, StableDiffusionXLControlNetImg2ImgPipeline, "img2img"
    )
