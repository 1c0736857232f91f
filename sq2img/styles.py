"""Style presets: prompt templates with ``{prompt}`` and a negative prompt, read from ``prompts/``.

Each preset is one file in the presets folder, ``<name>.toml`` or ``<name>.json``, with the keys
``prompt`` (a template containing ``{prompt}``), ``negative_prompt`` and optionally ``description``.
The folder is ``$SQ2IMG_PROMPTS`` when set, else the repository's top-level ``prompts/`` folder.
"""

import difflib
import json
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path

from .errors import Sq2imgError
from .io import StrPath, read_text

ENV_VARIABLE = "SQ2IMG_PROMPTS"
PLACEHOLDER = "{prompt}"
_SUFFIXES = (".toml", ".json")


@dataclass(frozen=True)
class Style:
    """A named prompt preset.

    Attributes
    ----------
    name : str
        File name without suffix.
    template : str
        Prompt text containing ``{prompt}``, where the user's prompt goes.
    negative_prompt : str
        Text of things to avoid, joined after the user's own negative prompt.
    description : str
        One line shown by ``sq2img styles``.
    source : Path
        The preset file.
    """

    name: str
    template: str
    negative_prompt: str = ""
    description: str = ""
    source: Path | None = None

    def apply(self, prompt: str | None, negative_prompt: str | None = "") -> tuple[str, str]:
        """The ``(prompt, negative_prompt)`` pair after applying this preset to the user's pair."""
        styled = self.template.replace(PLACEHOLDER, prompt or "").strip(" ,")
        negatives = [text for text in (negative_prompt, self.negative_prompt) if text]
        return styled, ", ".join(negatives)


def prompts_folder() -> Path:
    """The presets folder: ``$SQ2IMG_PROMPTS``, else ``<repository>/prompts``."""
    override = os.environ.get(ENV_VARIABLE)
    return Path(override) if override else Path(__file__).resolve().parent.parent / "prompts"


def _read_document(path):
    try:
        if path.suffix == ".json":
            return json.loads(read_text(path, "style file"))
        return tomllib.loads(read_text(path, "style file"))
    except json.JSONDecodeError as exc:
        raise Sq2imgError(f"{path}:{exc.lineno}:{exc.colno}: invalid JSON: {exc.msg}") from None
    except ValueError as exc:  # tomllib.TOMLDecodeError is a ValueError
        raise Sq2imgError(f"{path}: invalid TOML: {exc}") from None


def read_style(path: StrPath) -> Style:
    """Read one preset file into a :class:`Style`; one-line :class:`Sq2imgError` on problems."""
    path = Path(path)
    document = _read_document(path)
    template = document.get("prompt") if isinstance(document, dict) else None
    if not isinstance(template, str) or PLACEHOLDER not in template:
        raise Sq2imgError(
            f'{path}: prompt: must be a string containing {PLACEHOLDER}; add e.g. prompt = "{{prompt}}, ..."'
        )
    negative = document.get("negative_prompt", "")
    if not isinstance(negative, str):
        raise Sq2imgError(f"{path}: negative_prompt: must be a string")
    return Style(path.stem, template, negative, str(document.get("description", "")), path)


def load_styles(folder: StrPath | None = None) -> dict[str, Style]:
    """Every preset in ``folder`` (default :func:`prompts_folder`), as a dict name -> Style, sorted by name."""
    folder = Path(folder) if folder is not None else prompts_folder()
    if not folder.is_dir():
        raise Sq2imgError(f"{folder}: style presets folder not found; set {ENV_VARIABLE} to a folder of .toml presets")
    paths = sorted(p for p in folder.iterdir() if p.suffix in _SUFFIXES and p.is_file())
    return {path.stem: read_style(path) for path in paths}


def get_style(name: str, folder: StrPath | None = None) -> Style:
    """The preset called ``name``; unknown names raise :class:`Sq2imgError` with a did-you-mean."""
    if not isinstance(name, str):
        raise Sq2imgError(f"`style` must be a preset's name, got {type(name).__name__} {repr(name)[:40]}")
    styles = load_styles(folder)
    if name in styles:
        return styles[name]
    close = difflib.get_close_matches(name, list(styles), n=3)
    hint = f"did you mean {' or '.join(repr(c) for c in close)}?" if close else f"choose one of {', '.join(styles)}"
    raise Sq2imgError(f"unknown style {name!r}; {hint} (`sq2img styles` lists them)")
