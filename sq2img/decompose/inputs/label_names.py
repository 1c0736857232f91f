"""Names of labelled instances, so that prompts, segmentation and the edit language can name them.

A labelled cloud may name its instances in three ways:

* a per-point string property ``label`` (or ``name``, ``category``, ``class``) beside the integer
  instance property of a PLY (``property list uchar uchar label``: the name's bytes; in a binary
  PLY every name padded with spaces to one length), or a string ``labels`` array in an NPZ;
* a names file (``--label-names``): JSON ``{"0": "sofa", "3": "lamp"}`` or text lines ``0 sofa``;
* nothing: instances stay ``object_<id>``.

An instance whose points carry several names takes the most common one.
"""

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from sq2img import limits
from sq2img.errors import Sq2imgError
from sq2img.io import read_input

NAME_PROPERTIES = ("label", "name", "category", "class", "semantic")


def decode_strings(values: np.ndarray) -> np.ndarray | None:
    """Per-point strings (N,) from a PLY list-of-bytes property or a string array, else None.

    Parameters
    ----------
    values : ndarray
        ``(N,)`` str/bytes, ``(N,)`` object of uint8 arrays, ``(N, L)`` uint8, or a structured
        ``(count, bytes)`` array as trimesh reads a fixed-length binary list.

    Returns
    -------
    (N,) object ndarray of str, or None when ``values`` hold numbers.
    """
    values = np.asarray(values)
    if values.dtype.names and len(values.dtype.names) == 2:  # binary list: (count, (L,) bytes)
        count, data = (values[name] for name in values.dtype.names)
        if len(np.unique(count)) > 1:
            raise Sq2imgError("label names of different lengths in a binary PLY: pad them with spaces to one length")
        values = data.reshape(len(data), -1)
    if values.dtype.kind in "US":
        strings = [v.decode() if isinstance(v, bytes) else str(v) for v in values.reshape(-1)]
    elif values.dtype == object and len(values) and isinstance(values[0], np.ndarray):
        strings = [bytes(np.asarray(v, dtype=np.uint8)).decode("utf-8", "replace") for v in values]
    elif values.ndim == 2 and values.dtype == np.uint8:
        strings = [bytes(v).decode("utf-8", "replace") for v in values]
    else:
        return None
    return np.array([s.strip().strip("\x00").strip() for s in strings], dtype=object)


def read_label_names(path: str | Path) -> dict[str, str]:
    """Mapping instance id (str) -> name from a JSON object or ``id name`` text lines.

    Raises
    ------
    Sq2imgError
        Missing or malformed file (one line naming the file, the line or the key).
    """
    path = Path(path)
    if not path.exists():
        raise Sq2imgError(f"{path}: no such label names file: check the --label-names path")
    text = read_input(path, "label names file", limits.MAX_TEXT_FILE_BYTES).decode("utf-8", errors="replace")
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise Sq2imgError(f'{path}:{exc.lineno}: not valid JSON ({exc.msg}): write {{"0": "sofa"}}') from None
        if not isinstance(data, dict) or not all(isinstance(v, str) and v.strip() for v in data.values()):
            raise Sq2imgError(f'{path}: expected a JSON object of instance id -> name, like {{"0": "sofa"}}')
        return {str(k).strip(): v.strip() for k, v in data.items()}
    names = {}
    for number, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split(None, 1)
        if len(parts) != 2:
            raise Sq2imgError(f"{path}:{number}: expected 'id name', got {line!r}: write one '0 sofa' per line")
        names[parts[0]] = parts[1].strip()
    return names


def _key(value):
    """Text key of a label value: ``3``, ``3.0`` and ``"3"`` all map to ``"3"``."""
    if isinstance(value, (float, np.floating)) and float(value).is_integer():
        value = int(value)
    return str(value)


def instance_names(
    labels: np.ndarray, point_names: np.ndarray | None = None, mapping: Mapping[str, str] | None = None
) -> dict[Any, str]:
    """Name of every instance value that has one.

    Parameters
    ----------
    labels : (N,) ndarray
        Instance value of each point.
    point_names : (N,) ndarray of str, optional
        Name of each point (a string property); the most common per instance wins.
    mapping : dict, optional
        Instance id (text) -> name, from :func:`read_label_names`; it overrides point names.

    Returns
    -------
    dict
        Instance value -> name (string instance values name themselves).
    """
    values = np.unique(labels)
    names = {value: str(value) for value in values if np.asarray(labels).dtype.kind in "USO" and str(value)}
    if point_names is not None:
        for value in values:
            found, counts = np.unique(point_names[labels == value], return_counts=True)
            if len(found) and found[counts.argmax()]:
                names[value] = str(found[counts.argmax()])
    if mapping:
        names.update({value: mapping[_key(value)] for value in values if _key(value) in mapping})
    return names
