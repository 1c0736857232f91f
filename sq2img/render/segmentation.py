"""Object labels -> ADE20K classes, the palette the segmentation ControlNets were trained with.

``lllyasviel/control_v11p_sd15_seg`` was trained on maps drawn by the ControlNet 1.1 UniFormer
annotator: every pixel in the colour of its ADE20K (SceneParse150) class, with mmsegmentation's
150-colour palette (``data/ade20k.json``). A scene knows each pixel's object and the object's
label, so sq2img draws that map exactly, once labels are mapped to classes.

The mapping is a table shipped in the package (``data/seg_labels.json``: labels and synonyms ->
class names). A seg map file of the same form (JSON) adds to it or overrides entries::

    {"labels": {"pouf": "ottoman", "tv unit": "cabinet"}, "fallback": "box", "background": "wall"}

A label is looked up as written, then normalised (lower case, ``_``/``-`` as spaces, trailing
numbers dropped: ``Chair_2`` -> ``chair``), then as any ADE20K class name, then without a plural
``s``, then by its last word (``dining chair`` -> ``chair``). A label none of these find is drawn
in the ``fallback`` class (``box`` unless the file says otherwise) and named in one warning.
Pixels where nothing is hit get ``background``: a class, or ``null`` for black (no class).
"""

from __future__ import annotations

import difflib
import functools
import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import Sq2imgError
from ..io import StrPath, read_text
from ..scene import loads_bounded

PALETTE_NAME = "ADE20K-150"
BLACK = (0, 0, 0)
_FILE_KEYS = {"labels", "fallback", "background"}


@functools.cache
def ade20k_classes() -> tuple[str, ...]:
    """The 150 ADE20K class names, in index order (tuple of str)."""
    return tuple(entry["name"] for entry in _ade20k()["classes"])


@functools.cache
def ade20k_palette() -> np.ndarray:
    """(150, 3) uint8 RGB colour of each ADE20K class index (read-only)."""
    palette = np.array([entry["color"] for entry in _ade20k()["classes"]], dtype=np.uint8)
    palette.setflags(write=False)
    return palette


@functools.cache
def _ade20k():
    return json.loads(resources.files("sq2img").joinpath("data/ade20k.json").read_text(encoding="utf-8"))


def normalise_label(label: object) -> str:
    """``"Dining_Chair-2"`` -> ``"dining chair"``: lower case, separators as spaces, no trailing number."""
    text = re.sub(r"[_\-\s]+", " ", str(label).lower()).strip()
    return re.sub(r"(\s*\d+)+$", "", text).strip() or text


@dataclass(frozen=True)
class SegMap:
    """How object labels become ADE20K classes.

    Attributes
    ----------
    labels : dict of str to str
        Normalised label -> ADE20K class name.
    fallback : str
        Class of labels the table does not know.
    background : str or None
        Class of pixels where nothing is hit; None draws them black.
    source : str
        Where the table came from (for messages and the legend).
    """

    labels: dict = field(default_factory=dict)
    fallback: str = "box"
    background: str | None = None
    source: str = "sq2img built-in table"

    def lookup(self, label: str) -> tuple[str, bool]:
        """``(class name, known)`` for an object label; unknown labels get the fallback class."""
        classes = set(ade20k_classes())
        for key in _candidates(label):
            if key in self.labels:
                return self.labels[key], True
            if key in classes:
                return key, True
        return self.fallback, False

    def merged(self, other: SegMap) -> SegMap:
        """This table with ``other``'s entries, fallback and background on top."""
        return SegMap({**self.labels, **other.labels}, other.fallback, other.background, other.source)


def _candidates(label):
    raw = str(label).strip().lower()
    norm = normalise_label(label)
    words = norm.split(" ")
    keys = [raw, norm]
    if norm.endswith("s") and len(norm) > 3:
        keys.append(norm[:-1])
    if len(words) > 1:
        keys.append(words[-1])
        if words[-1].endswith("s") and len(words[-1]) > 3:
            keys.append(words[-1][:-1])
    return list(dict.fromkeys(keys))


def class_index(name: str) -> int:
    """Index of an ADE20K class name; :class:`Sq2imgError` with a suggestion when unknown."""
    classes = ade20k_classes()
    key = str(name).strip().lower()
    if key in classes:
        return classes.index(key)
    close = difflib.get_close_matches(key, classes, n=1, cutoff=0.6)
    hint = f" (did you mean {close[0]!r}?)" if close else " (see sq2img/data/ade20k.json for the 150 names)"
    raise Sq2imgError(f"unknown ADE20K class {name!r}{hint}")


def _parse_document(data, source):
    """A :class:`SegMap` from a parsed seg map document; errors name the file and JSON path."""

    def fail(path, message):
        raise Sq2imgError(f"{source}: {path}: {message}")

    if not isinstance(data, dict):
        fail("(top level)", 'must be a JSON object such as {"labels": {"couch": "sofa"}}')
    for key in sorted(set(data) - _FILE_KEYS):
        fail(key, f"unknown field (allowed: {', '.join(sorted(_FILE_KEYS))})")
    labels = data.get("labels", {})
    if not isinstance(labels, dict):
        fail("labels", "must be an object mapping object labels to ADE20K class names")
    table = {}
    for label, name in labels.items():
        if not isinstance(name, str):
            fail(f"labels.{label}", f"must be an ADE20K class name (a string), got {type(name).__name__}")
        try:
            table[normalise_label(label)] = ade20k_classes()[class_index(name)]
        except Sq2imgError as exc:
            fail(f"labels.{label}", str(exc))
    resolved = {}
    for key, default in (("fallback", "box"), ("background", None)):
        value = data.get(key, default)
        if value is None and key == "background":
            resolved[key] = None
            continue
        if not isinstance(value, str):
            fail(key, f"must be an ADE20K class name{' or null' if key == 'background' else ''}")
        try:
            resolved[key] = ade20k_classes()[class_index(value)]
        except Sq2imgError as exc:
            fail(key, str(exc))
    return SegMap(table, resolved["fallback"], resolved["background"], source)


@functools.cache
def builtin_seg_map() -> SegMap:
    """The table shipped in the package (``sq2img/data/seg_labels.json``)."""
    text = resources.files("sq2img").joinpath("data/seg_labels.json").read_text(encoding="utf-8")
    return _parse_document(json.loads(text), "sq2img built-in table")


def load_seg_map(path: StrPath) -> SegMap:
    """Read a seg map file (JSON) and lay it over the built-in table.

    Raises
    ------
    Sq2imgError
        One line for a missing or unreadable file, invalid JSON (with line and column), an unknown
        field or an unknown ADE20K class (with its JSON path and a suggestion).
    """
    path = Path(path)
    text = read_text(path, "seg map file")
    try:
        data = loads_bounded(text, "seg map")
    except Sq2imgError as exc:
        raise Sq2imgError(f"{path}: {exc}") from None
    except json.JSONDecodeError as exc:
        raise Sq2imgError(f"{path}:{exc.lineno}:{exc.colno}: invalid JSON in seg map file: {exc.msg}") from None
    return builtin_seg_map().merged(_parse_document(data, str(path)))


def resolve_seg_map(seg_map: SegMap | StrPath | dict[str, Any] | None = None) -> SegMap:
    """A :class:`SegMap` from None (built-in), a SegMap, a path, or a dict in the file's form."""
    if seg_map is None:
        return builtin_seg_map()
    if isinstance(seg_map, SegMap):
        return seg_map
    if isinstance(seg_map, dict):
        return builtin_seg_map().merged(_parse_document(seg_map, "seg_map"))
    return load_seg_map(seg_map)


def object_classes(instance_ids: Sequence[Mapping[str, Any]], seg_map: SegMap) -> tuple[np.ndarray, list[str]]:
    """ADE20K class index per object (1-based order of ``instance_ids``) and the labels not in the table.

    Returns
    -------
    indices : (N,) int64
    unknown : list of str
        Distinct labels that fell back, in first-seen order.
    """
    indices, unknown = [], []
    for entry in instance_ids:
        name, known = seg_map.lookup(entry["label"])
        indices.append(class_index(name))
        if not known and entry["label"] not in unknown:
            unknown.append(entry["label"])
    return np.asarray(indices, dtype=np.int64), unknown


def seg_colors(
    instances: ArrayLike, instance_ids: Sequence[Mapping[str, Any]], seg_map: SegMap
) -> tuple[np.ndarray, list[str]]:
    """(H, W, 3) uint8 ADE20K colours of a (H, W) instance map, and the labels that fell back."""
    indices, unknown = object_classes(instance_ids, seg_map)
    background = BLACK if seg_map.background is None else tuple(ade20k_palette()[class_index(seg_map.background)])
    table = np.concatenate([np.asarray([background], dtype=np.uint8), ade20k_palette()[indices].reshape(-1, 3)])
    return table[np.asarray(instances, dtype=np.int64)], unknown


def legend(instances: ArrayLike, instance_ids: Sequence[Mapping[str, Any]], seg_map: SegMap) -> dict[str, Any]:
    """The ``_seg.json`` document: every class drawn, its colour and objects, and the fallbacks."""
    indices, unknown = object_classes(instance_ids, seg_map)
    counts = np.bincount(np.asarray(instances, dtype=np.int64).ravel(), minlength=len(instance_ids) + 1)
    classes: dict[int, Any] = {}
    for i, (entry, index) in enumerate(zip(instance_ids, indices, strict=True), start=1):
        item = classes.setdefault(
            int(index),
            {
                "class": ade20k_classes()[index],
                "index": int(index),
                "color": ade20k_palette()[index].tolist(),
                "objects": [],
                "pixels": 0,
            },
        )
        item["objects"].append({"id": entry["id"], "label": entry["label"], "pixels": int(counts[i])})
        item["pixels"] += int(counts[i])
    background = seg_map.background
    return {
        "palette": PALETTE_NAME,
        "table": seg_map.source,
        "fallback": seg_map.fallback,
        "unknown_labels": unknown,
        "background": {
            "class": background,
            "color": list(BLACK) if background is None else ade20k_palette()[class_index(background)].tolist(),
            "pixels": int(counts[0]),
        },
        "classes": sorted(classes.values(), key=lambda item: item["index"]),
    }
