"""The :class:`Renderer`: one per process, reused across cameras and scenes.

It places the camera (:mod:`sq2img.camera` conventions), picks clipping planes from the scene's
bounds, delegates the pixels to a backend (pyrender on OSMesa/EGL, or the GL-free ray caster) and
converts depth to metres.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..camera import Camera, camera_to_world, clipping_planes, intrinsics
from ..errors import Sq2imgError
from ..limits import check_primitive_count
from .colors import object_color
from .gl import GLBackend
from .meshes import MeshCache
from .platform import resolve_backend

if TYPE_CHECKING:
    from ..scene import Primitive, Scene
    from .raycast import RaycastBackend

MAX_OBJECTS = int(np.iinfo(np.uint16).max)  # instance indices are uint16, 0 is the background


@dataclass
class RenderResult:
    """One rendered view.

    Attributes
    ----------
    depth : (H, W) float32
        Metric z-depth in metres (distance along the optical axis), 0 where nothing is hit.
    instances : (H, W) uint16
        1-based object index, 0 for the background.
    instance_ids : list of dict
        ``instance_ids[i - 1]`` is ``{"id": ..., "label": ...}`` of the object with index ``i``
        (``scene.objects[i - 1]``).
    normals : (H, W, 3) float32 or None
        Unit outward surface normals in camera space with OpenCV axes (x right, y down, z forward,
        so a surface facing the camera has ``(0, 0, -1)``); 0 where nothing is hit. Exact: the
        gradient of the superquadric's inside-outside function at the visible point. None when
        rendered with ``normals=False``.
    color : (H, W, 3) uint8 or None
        Shaded preview, each object in its colour; None when rendered with ``preview=False``.
    K : (3, 3) ndarray
        Intrinsics in pixels (OpenCV convention).
    camera_to_world : (4, 4) ndarray
        Pose with its translation in metres, OpenGL camera axes (looks along -Z, +Y up), so
        ``camera_to_world @ [x, -y, -z, 1]`` of an OpenCV-unprojected pixel gives world metres.
    width, height : int
    near, far : float
        Clipping planes used, in metres.
    """

    depth: np.ndarray
    instances: np.ndarray
    instance_ids: list
    normals: np.ndarray | None
    color: np.ndarray | None
    K: np.ndarray
    camera_to_world: np.ndarray
    width: int
    height: int
    near: float
    far: float


def enclosing_box(primitives: Sequence[Primitive]) -> np.ndarray:
    """(2, 3) box around the oriented boxes ``R diag(scale) [-1, 1]^3 + t`` of primitives.

    Looser than :meth:`Scene.bounds` for rotated primitives but needs no meshing, which makes it
    cheap enough to compute per frame.
    """
    rotation = np.stack([p.rotation_matrix for p in primitives])
    half = (np.abs(rotation) @ np.asarray([p.scale for p in primitives])[:, :, None])[..., 0]
    centre = np.asarray([p.translation for p in primitives])
    return np.stack([(centre - half).min(axis=0), (centre + half).max(axis=0)])


class Renderer:
    """Depth, instance and preview renderer with cached primitive meshes.

    Parameters
    ----------
    backend : {"auto", "osmesa", "egl", "raycast"} or None
        ``auto`` (or None) uses ``$SQ2IMG_GL`` when set, else EGL when a GPU EGL device is present,
        else OSMesa. ``raycast`` needs no OpenGL. PyOpenGL binds one platform per process, so all
        GL renderers of a process must use the same one.
    resolution : int
        Mesh resolution of each primitive (GL backends): vertices around its equator.
    level_of_detail : bool
        Mesh primitives that are small on screen more coarsely, down to 8 vertices around, keeping
        outlines within half a pixel (GL backends). Faster; depth inside small curved primitives
        then deviates by the chord error (about 1% of their size). False meshes every primitive at
        ``resolution``.
    device, dtype : torch device and dtype for the ray caster.

    Examples
    --------
    >>> with Renderer() as renderer:                          # doctest: +SKIP
    ...     result = renderer.render(scene, scene.cameras["front"])
    """

    def __init__(
        self,
        backend: str = "auto",
        resolution: int = 32,
        level_of_detail: bool = True,
        device: str = "cpu",
        dtype: Any = None,
    ) -> None:
        self.backend = resolve_backend(backend)
        self.meshes = MeshCache(resolution)
        self._boxes: OrderedDict[tuple[Primitive, ...], np.ndarray] = (
            OrderedDict()
        )  # object primitives -> enclosing box
        self._backend: GLBackend | RaycastBackend
        if self.backend == "raycast":
            from .raycast import RaycastBackend

            self._backend = RaycastBackend(device=device, dtype=dtype)
        else:
            self._backend = GLBackend(self.backend, self.meshes, level_of_detail)

    @property
    def meshings(self) -> int:
        """Number of primitives meshed so far (a re-render after an edit adds only the changed ones)."""
        return self.meshes.meshings

    def _scene_box(self, objects):
        boxes = []
        for obj in objects:
            box = self._boxes.get(obj.primitives)
            if box is None:
                box = self._boxes[obj.primitives] = enclosing_box(obj.primitives)
                if len(self._boxes) > self.meshes.capacity:
                    self._boxes.popitem(last=False)
            boxes.append(box)
        boxes = np.stack(boxes)
        return np.stack([boxes[:, 0].min(axis=0), boxes[:, 1].max(axis=0)])

    def render(self, scene: Scene, camera: Camera, preview: bool = True, normals: bool = True) -> RenderResult:
        """Render ``scene`` from ``camera``.

        Parameters
        ----------
        scene : Scene
        camera : Camera
        preview : bool
            Also render the shaded colour preview (a second pass on GL backends).
        normals : bool
            Also compute :attr:`RenderResult.normals` (on GL a second pass over the visible
            fragments; leave it off when only depth and instances are needed).

        Returns
        -------
        RenderResult
        """
        check_primitive_count(sum(len(obj.primitives) for obj in scene.objects))
        if len(scene.objects) > MAX_OBJECTS:
            raise Sq2imgError(
                f"the scene has {len(scene.objects)} objects; instance masks hold at most {MAX_OBJECTS}, merge some"
            )
        pose = camera_to_world(camera, scene.up)
        K = intrinsics(camera)
        width, height = int(camera.width), int(camera.height)
        objects = list(scene.objects)
        if objects:
            near, far = clipping_planes(self._scene_box(objects), pose)
            colors = [object_color(scene, i) for i in range(len(objects))]
            depth, instances, normal_map, color = self._backend.render(
                objects, colors, pose, K, width, height, near, far, preview, normals
            )
        else:
            near, far = 1e-3, 1.0
            depth = np.zeros((height, width), np.float32)
            instances = np.zeros((height, width), np.uint16)
            normal_map = np.zeros((height, width, 3), np.float32) if normals else None
            color = np.full((height, width, 3), 255, np.uint8) if preview else None
        metres = scene.metres_per_unit
        metric_pose = pose.copy()
        metric_pose[:3, 3] *= metres
        return RenderResult(
            depth=(depth * np.float32(metres)).astype(np.float32, copy=False),
            instances=instances,
            instance_ids=[{"id": o.id, "label": o.label} for o in objects],
            normals=normal_map,
            color=color,
            K=K,
            camera_to_world=metric_pose,
            width=width,
            height=height,
            near=near * metres,
            far=far * metres,
        )

    def close(self) -> None:
        """Release the backend's resources (the GL context)."""
        self._backend.close()

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
