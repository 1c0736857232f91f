"""Encodings of a rendered view and the files written for it.

The ControlNet conditioning image is near = bright with the background black, like the MiDaS/DPT
depth maps the public depth ControlNets were trained on. Those maps are relative inverse depth
(disparity) normalised per image, so ``disparity`` is the default: it spends grey levels on the
foreground, where the objects are. ``linear`` (1 - normalised depth) spreads them evenly over the
depth range, which keeps far walls and floors distinguishable in deep rooms.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import Sq2imgError
from ..io import StrPath, atomic_path, atomic_write_text, save_png
from .conditions import DEPTH_ENCODINGS, condition_array, condition_legend, depth_image, get_condition, valid_depth
from .renderer import RenderResult
from .segmentation import SegMap

if TYPE_CHECKING:
    from .renderer import RenderResult

ENCODINGS = DEPTH_ENCODINGS
MAX_MILLIMETRES = np.iinfo(np.uint16).max


def control_file_name(stem: str, condition: str) -> str:
    """A view's control image file for ``condition``: ``<stem>_<suffix>.png`` (``_control.png`` for depth)."""
    return f"{stem}_{get_condition(condition).file_suffix}.png"


def region_map_name(stem: str) -> str:
    """The file name of a view's per-object prompt regions (a label image): ``<stem>_regions.png``."""
    return f"{stem}_regions.png"


def control_image(depth: ArrayLike, encoding: str = "disparity") -> np.ndarray:
    """The depth condition's image of a depth map; see :func:`sq2img.render.conditions.depth_image`."""
    return depth_image(depth, encoding)


def depth_millimetres(depth: ArrayLike) -> np.ndarray:
    """Depth in metres (H, W) -> uint16 millimetres, 0 for the background, saturating at 65.535 m."""
    depth = np.asarray(depth, dtype=np.float64)
    mm = np.where(valid_depth(depth), np.round(depth * 1000.0), 0.0)
    return np.clip(mm, 0, MAX_MILLIMETRES).astype(np.uint16)


def _save_npy(path, array):
    with atomic_path(path) as tmp:
        np.save(tmp, array)


def camera_record(result: RenderResult) -> dict[str, Any]:
    """The ``camera.json`` document: intrinsics, extrinsics (metres), size and clipping planes."""
    opencv = result.camera_to_world @ np.diag([1.0, -1.0, -1.0, 1.0])
    return {
        "K": result.K.tolist(),
        "camera_to_world": result.camera_to_world.tolist(),
        "camera_to_world_opencv": opencv.tolist(),
        "width": result.width,
        "height": result.height,
        "near": result.near,
        "far": result.far,
        "units": "m",
        "conventions": "K: OpenCV pixels (origin top-left, pixel centres at +0.5); camera_to_world: OpenGL axes "
        "(camera looks along -Z, +Y up); camera_to_world_opencv: +Z forward, +Y down; depth is z-depth in metres",
    }


def instance_record(result: RenderResult) -> dict[str, Any]:
    """The ``instances.json`` document: index -> id and label, with each index's pixel count."""
    counts = np.bincount(result.instances.ravel(), minlength=len(result.instance_ids) + 1)
    return {
        "background": 0,
        "instances": [
            {"index": i, "id": entry["id"], "label": entry["label"], "pixels": int(counts[i])}
            for i, entry in enumerate(result.instance_ids, start=1)
        ],
    }


def write_outputs(
    result: RenderResult,
    outdir: StrPath,
    stem: str,
    encoding: str = "disparity",
    conditions: Sequence[str] = ("depth",),
    seg_map: SegMap | StrPath | dict[str, Any] | None = None,
) -> dict[str, Path]:
    """Write every file of one rendered view, each atomically.

    Every condition image is made before the first file is written, so an unknown condition or a
    bad seg map leaves the folder as it was.

    Parameters
    ----------
    result : RenderResult
    outdir : str or Path
        Created if missing.
    stem : str
        File name prefix, e.g. ``"living_room_front"``.
    encoding : {"disparity", "linear"}
        Encoding of the depth condition (``<stem>_control.png``).
    conditions : iterable of str
        Condition images to write (see :data:`sq2img.render.conditions.CONDITIONS`): ``depth`` as
        ``<stem>_control.png``, the others as ``<stem>_<name>.png``, with a legend
        ``<stem>_<name>.json`` for those that have one (``seg``).
    seg_map : SegMap, path or None
        Label table of the ``seg`` condition (see :func:`sq2img.render.segmentation.resolve_seg_map`).

    Returns
    -------
    dict of str to Path
        ``depth`` (float32 .npy), ``depth16`` (uint16 mm PNG), the conditions' images by file
        suffix (``control``, ``normal``, ``seg``, ``edges``) and legends (``seg_json``),
        ``instances`` (uint16 PNG), ``instances_json``, ``preview`` (when the result has one) and
        ``camera``.
    """
    from pathlib import Path

    outdir = Path(outdir)
    images = _condition_files(result, outdir, stem, conditions, encoding, seg_map)
    paths = {
        "depth": outdir / f"{stem}_depth.npy",
        "depth16": outdir / f"{stem}_depth16.png",
        **{key: path for key, (path, _) in images.items()},
        "instances": outdir / f"{stem}_instances.png",
        "instances_json": outdir / f"{stem}_instances.json",
        "camera": outdir / f"{stem}_camera.json",
    }
    _save_npy(paths["depth"], np.asarray(result.depth, dtype=np.float32))
    save_png(paths["depth16"], depth_millimetres(result.depth))
    for path, content in images.values():
        if isinstance(content, dict):
            atomic_write_text(path, json.dumps(content, indent=2) + "\n")
        else:
            save_png(path, content)
    save_png(paths["instances"], np.asarray(result.instances, dtype=np.uint16))
    atomic_write_text(paths["instances_json"], json.dumps(instance_record(result), indent=2) + "\n")
    if result.color is not None:
        paths["preview"] = outdir / f"{stem}_preview.png"
        save_png(paths["preview"], result.color)
    atomic_write_text(paths["camera"], json.dumps(camera_record(result), indent=2) + "\n")
    return paths


VIEW_FILES = ("depth.npy", "instances.png", "instances.json", "camera.json")
"""The files of a view that :func:`read_outputs` reads back (``<stem>_<name>``)."""


def read_outputs(outdir: StrPath, stem: str) -> RenderResult | None:
    """A view's render read back from the files :func:`write_outputs` wrote: depth, instances and camera.

    Parameters
    ----------
    outdir : str or Path
    stem : str
        The view's file prefix.

    Returns
    -------
    RenderResult or None
        ``depth`` (H, W) float32 metres, ``instances`` (H, W) uint16, ``instance_ids``, ``K``,
        ``camera_to_world``, size and clipping planes (``normals`` and ``color`` None); None when
        a file of :data:`VIEW_FILES` is missing.

    Raises
    ------
    Sq2imgError
        For a file that is there but cannot be read, naming it.
    """
    from pathlib import Path

    from PIL import Image

    paths = [Path(outdir) / f"{stem}_{name}" for name in VIEW_FILES]
    if not all(path.is_file() for path in paths):
        return None
    depth_path, instances_path, ids_path, camera_path = paths
    try:
        depth = np.load(depth_path, allow_pickle=False)
        with Image.open(instances_path) as image:
            instances = np.asarray(image).astype(np.uint16)
        ids = [{"id": e["id"], "label": e["label"]} for e in json.loads(ids_path.read_text())["instances"]]
        camera = json.loads(camera_path.read_text())
        K, pose = np.asarray(camera["K"], np.float64), np.asarray(camera["camera_to_world"], np.float64)
        size, planes = (int(camera["width"]), int(camera["height"])), (float(camera["near"]), float(camera["far"]))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise Sq2imgError(
            f"{outdir}/{stem}_*: cannot read the view's render files ({exc}); render the view again"
        ) from None
    if K.shape != (3, 3) or pose.shape != (4, 4):
        raise Sq2imgError(f"{camera_path}: K must be 3x3 and camera_to_world 4x4; render the view again")
    return RenderResult(depth.astype(np.float32), instances, ids, None, None, K, pose, *size, *planes)


def _condition_files(result, outdir, stem, names, encoding, seg_map):
    """``{key: (path, image array or legend dict)}`` of the chosen conditions, all made up front."""

    chosen = [get_condition(name) for name in dict.fromkeys(names)]  # unknown names fail here
    files = {}
    for condition in chosen:
        options = {"encoding": encoding, "seg_map": seg_map}
        options = {key: value for key, value in options.items() if key in condition.options}
        key = condition.file_suffix
        files[key] = (outdir / f"{stem}_{key}.png", condition_array(result, condition.name, **options))
        if condition.legend is not None:
            files[f"{key}_json"] = (outdir / f"{stem}_{key}.json", condition_legend(result, condition.name, **options))
    return files
