"""A fast reader for point-only PLY files (numpy alone), so reading a scan does not import trimesh.

Importing trimesh (and the scipy.spatial it imports) took about 0.6 s of every ``sq2img decompose``
on a PLY point cloud, more than the network and its weights. Only the plain case is read here: one
``vertex`` element of scalar properties in ascii or binary PLY, every other element empty. Anything
else (faces, list properties such as string labels, an odd header, a short file) returns None and
the caller reads the file with trimesh as before, so its errors and its handling stay the same.
"""

from pathlib import Path

import numpy as np

# PLY scalar type names (both spellings) -> numpy type codes.
_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
_MAX_HEADER = 65536


def read_vertex_ply(path: str | Path) -> dict[str, np.ndarray] | None:
    """Vertex properties of a point-only PLY file, or None when it is not one.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    dict of str -> (N,) ndarray or None
        Each vertex property (``x``, ``y``, ``z``, ``nx``..., ``label``) in its stored type; None
        for files this reader leaves to trimesh (faces, list properties, malformed or short).
    """
    with open(path, "rb") as handle:
        head = handle.read(_MAX_HEADER)
        header = _parse_header(head)
        if header is None:
            return None
        fmt, count, names, types, body_start = header
        handle.seek(body_start)
        body = handle.read()
    if fmt == "ascii":
        return _ascii_body(body, count, names, types)
    dtype = np.dtype([(name, _FORMATS[fmt] + code) for name, code in zip(names, types, strict=True)])
    if len(body) < count * dtype.itemsize:
        return None
    table = np.frombuffer(body, dtype=dtype, count=count)
    return {name: table[name].astype(table[name].dtype.newbyteorder("="), copy=True) for name in names}


def _parse_header(head):
    """(format, vertex count, names, type codes, offset of the body) of a point-only PLY header, or None."""
    end = head.find(b"end_header")
    if not head.startswith(b"ply") or end < 0:
        return None
    newline = head.find(b"\n", end)
    if newline < 0:
        return None
    try:
        lines = head[:end].decode("ascii").splitlines()[1:]
    except UnicodeDecodeError:
        return None
    fmt, element, count, names, types = None, None, None, [], []
    for line in lines:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) == 3 and words[1] in _FORMATS:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            element = words[1]
            if element == "vertex":
                if count is not None:
                    return None
                count = int(words[2])
            elif int(words[2]) > 0:
                return None  # faces or other data: trimesh reads those
        elif words[0] == "property" and element is not None:
            if element != "vertex":
                continue  # a property of an empty element
            if len(words) != 3 or words[1] not in _TYPES:
                return None  # a list property (string labels)
            names.append(words[2])
            types.append(_TYPES[words[1]])
        else:
            return None
    if fmt is None or count is None or len(set(names)) != len(names) or not {"x", "y", "z"} <= set(names):
        return None
    return fmt, count, names, types, newline + 1


def _ascii_body(body, count, names, types):
    """Vertex properties of an ascii PLY body (whitespace-separated rows), or None when it is short."""
    try:
        values = np.array(body.split()[: count * len(names)], dtype=np.float64)
    except ValueError:
        return None
    if len(values) != count * len(names):
        return None
    table = values.reshape(count, len(names))
    return {name: table[:, k].astype(code) for k, (name, code) in enumerate(zip(names, types, strict=True))}
