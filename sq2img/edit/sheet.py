"""Contact sheets: one column per edit step, a caption on top, then the step's images stacked.

Every image is resized to the tile width (keeping its aspect ratio), so a sheet of ``n`` steps is
exactly ``n * tile_width`` pixels wide.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from PIL import Image, ImageFont

MAX_CAPTION_LINES = 12
PADDING = 4


def _as_image(image):
    from PIL import Image

    if isinstance(image, Image.Image):
        return image.convert("RGB")
    array = np.asarray(image)
    if array.dtype != np.uint8:
        raise TypeError(f"contact sheet images must be uint8 arrays or PIL images, got dtype {array.dtype}")
    if array.ndim == 2:
        array = np.repeat(array[:, :, None], 3, axis=2)
    return Image.fromarray(array[:, :, :3])


def _fit(image, width):
    from PIL import Image

    height = max(1, round(image.height * width / image.width))
    return image if image.width == width else image.resize((width, height), Image.Resampling.LANCZOS)


def _wrap(text, font, width):
    """Break ``text`` into lines no wider than ``width`` pixels (long words are cut).

    Linear in the text: a cut measures a window of ``width + 1`` characters at most (no line holds
    more visible characters than it has pixels), found by bisection, so a 2000-character word is a
    few hundred measurements, not millions.
    """
    lines, current, window = [], "", max(1, int(width)) + 1
    for word in text.split(" "):
        candidate = f"{current} {word}" if current else word
        if len(candidate) <= window and font.getlength(candidate) <= width:
            current = candidate
            continue
        if current:
            lines.append(current)
        while len(word) > 1 and (len(word) > window or font.getlength(word) > width):
            cut = _longest_fitting(word[:window], font, width)
            lines.append(word[:cut])
            word = word[cut:]
        current = word
    return lines + ([current] if current else [])


def _longest_fitting(text, font, width):
    """The length (at least 1) of the longest prefix of ``text`` no wider than ``width`` pixels."""
    low, high = 1, len(text)
    while low < high:
        middle = (low + high + 1) // 2
        if font.getlength(text[:middle]) <= width:
            low = middle
        else:
            high = middle - 1
    return low


def _caption_lines(caption, font, width):
    lines = [wrapped for text in caption for wrapped in (_wrap(text, font, width) or [""])]
    if len(lines) > MAX_CAPTION_LINES:
        hidden = len(lines) - MAX_CAPTION_LINES + 1
        lines = lines[: MAX_CAPTION_LINES - 1] + [f"... ({hidden} more lines)"]
    return lines


def contact_sheet(
    columns: Sequence[tuple[Sequence[str], Sequence[np.ndarray | Image.Image]]],
    tile_width: int = 256,
    font: ImageFont.ImageFont | ImageFont.FreeTypeFont | None = None,
    background: tuple[int, int, int] = (255, 255, 255),
) -> Image.Image:
    """Lay steps out side by side.

    Parameters
    ----------
    columns : sequence of (caption, images)
        ``caption`` is a list of text lines (the first, the step's name, is drawn darker);
        ``images`` a list of (H, W, 3) or (H, W) uint8 arrays or PIL images, drawn top to bottom
        (control image first, then generated images).
    tile_width : int
        Width in pixels of each column.
    font : PIL.ImageFont, optional
        Default: Pillow's built-in font at a size suited to ``tile_width``.
    background : tuple of 3 int

    Returns
    -------
    PIL.Image.Image
        RGB, ``len(columns) * tile_width`` wide; the caption band is as tall as the longest
        caption, then each column's images follow.
    """
    from PIL import Image, ImageDraw, ImageFont

    if not columns:
        raise ValueError("a contact sheet needs at least one column")
    if tile_width < 16:
        raise ValueError(f"tile_width must be at least 16 pixels, got {tile_width}")
    font = font or ImageFont.load_default(size=max(10, tile_width // 22))
    ascent, descent = font.getmetrics()  # type: ignore[union-attr]  # Pillow's default is a FreeTypeFont
    line_height = ascent + descent + 2
    captions = [_caption_lines(caption, font, tile_width - 2 * PADDING) for caption, _ in columns]
    band = max(len(lines) for lines in captions) * line_height + 2 * PADDING
    stacks = [[_fit(_as_image(image), tile_width) for image in images] for _, images in columns]
    height = band + max([sum(tile.height for tile in stack) for stack in stacks] + [0])
    sheet = Image.new("RGB", (len(columns) * tile_width, height), background)
    draw = ImageDraw.Draw(sheet)
    for index, (lines, stack) in enumerate(zip(captions, stacks, strict=True)):
        left = index * tile_width
        for row, text in enumerate(lines):
            colour = (0, 0, 0) if row == 0 else (70, 70, 70)
            draw.text((left + PADDING, PADDING + row * line_height), text, fill=colour, font=font)
        top = band
        for tile in stack:
            sheet.paste(tile, (left, top))
            top += tile.height
        if index:
            draw.line([(left, 0), (left, height - 1)], fill=(200, 200, 200))
    return sheet


def outlined(
    image: np.ndarray | Image.Image,
    region: np.ndarray,
    tile_width: int,
    colour: tuple[int, int, int] = (255, 40, 40),
    thickness: int = 2,
) -> Image.Image:
    """``image`` fitted to ``tile_width`` with the outline of ``region`` (H, W) bool drawn on it.

    The outline is drawn after resizing, so it stays ``thickness`` pixels wide at any image size;
    the image border is not outlined.
    """
    from PIL import Image
    from scipy.ndimage import binary_erosion

    tile = _fit(_as_image(image), tile_width).copy()
    mask = Image.fromarray(np.asarray(region, dtype=np.uint8) * 255).resize(tile.size, Image.Resampling.NEAREST)
    inside = np.asarray(mask) > 0
    edge = inside & ~binary_erosion(inside, iterations=thickness, border_value=1)
    pixels = np.array(tile)
    pixels[edge] = colour
    return Image.fromarray(pixels)
