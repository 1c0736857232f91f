"""Pinhole cameras: look-at placement, intrinsics and generated views that frame a scene.

Conventions (those of OpenGL and pyrender): in camera coordinates the camera looks along -Z,
+Y is image up and +X image right. Intrinsics ``K`` follow OpenCV: pixel (0, 0) is the top-left
corner, ``u`` grows rightwards and ``v`` downwards.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .errors import Sq2imgError

UP_VECTORS = {"z": (0.0, 0.0, 1.0), "y": (0.0, 1.0, 0.0)}


@dataclass(frozen=True)
class Camera:
    """A pinhole camera.

    Attributes
    ----------
    position : tuple of 3 float
        Eye position in scene units.
    look_at : tuple of 3 float
        Point the optical axis passes through.
    fov_deg : float
        Vertical field of view in degrees.
    width, height : int
        Image size in pixels.
    up : tuple of 3 float or None
        Up direction; ``None`` means the scene's up axis.
    """

    position: tuple
    look_at: tuple
    fov_deg: float = 50.0
    width: int = 512
    height: int = 512
    up: tuple | None = None

    def with_size(self, width: int, height: int) -> Camera:
        """The same camera with another image size (the vertical fov is kept)."""
        return Camera(self.position, self.look_at, self.fov_deg, int(width), int(height), self.up)


def up_vector(up_axis: str) -> np.ndarray:
    """Unit up vector (3,) of a scene up axis name, ``"z"`` or ``"y"``."""
    return np.array(UP_VECTORS[up_axis])


def camera_to_world(camera: Camera, up_axis: str = "z") -> np.ndarray:
    """Camera-to-world transform, shape (4, 4).

    Parameters
    ----------
    camera : Camera
    up_axis : {"z", "y"}
        The scene's up axis, used when ``camera.up`` is None.

    Returns
    -------
    (4, 4) ndarray
        Columns are the camera's right, up and backward axes and its position, in world coordinates.
    """
    position = np.asarray(camera.position, dtype=np.float64)
    forward = np.asarray(camera.look_at, dtype=np.float64) - position
    forward /= np.linalg.norm(forward)
    up = np.asarray(camera.up if camera.up is not None else up_vector(up_axis), dtype=np.float64)
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-9:
        # looking straight along the up axis: any horizontal right vector gives a valid image
        right = np.cross(forward, np.roll(up, 1))
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, true_up, -forward, position
    return pose


def intrinsics(camera: Camera) -> np.ndarray:
    """Pixel intrinsics ``K`` (3, 3) with square pixels and the principal point at the centre."""
    focal = (camera.height / 2) / np.tan(np.radians(camera.fov_deg) / 2)
    return np.array([[focal, 0, camera.width / 2], [0, focal, camera.height / 2], [0, 0, 1.0]])


def _horizontal_axes(up_axis):
    """Two horizontal unit axes forming a right-handed frame with the up axis."""
    if up_axis == "z":
        return np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    return np.array([1.0, 0, 0]), np.array([0, 0, -1.0])


def _framing_distance(radius, camera_fov_deg, width, height, margin):
    """Distance at which a sphere of ``radius`` fills the narrower field of view."""
    vertical = np.radians(camera_fov_deg) / 2
    horizontal = np.arctan(np.tan(vertical) * width / height)
    return margin * radius / np.sin(min(vertical, horizontal))


def view_from_angles(
    bounds: ArrayLike,
    up_axis: str,
    azimuth_deg: float,
    elevation_deg: float,
    width: int = 512,
    height: int = 512,
    fov_deg: float = 50.0,
    margin: float = 1.05,
) -> Camera:
    """Camera looking at the centre of ``bounds`` (2, 3) from the given azimuth and elevation.

    Azimuth is measured in the horizontal plane from the first horizontal axis (x) towards the
    second (y for z-up scenes, -z for y-up ones); the distance makes the bounding sphere fit.
    """
    bounds = np.asarray(bounds, dtype=np.float64)
    centre = bounds.mean(axis=0)
    radius = max(np.linalg.norm(bounds[1] - bounds[0]) / 2, 1e-6)
    h1, h2 = _horizontal_axes(up_axis)
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    direction = np.cos(el) * (np.cos(az) * h1 + np.sin(az) * h2) + np.sin(el) * up_vector(up_axis)
    position = centre + _framing_distance(radius, fov_deg, width, height, margin) * direction
    return Camera(tuple(position.tolist()), tuple(centre.tolist()), float(fov_deg), int(width), int(height))


def auto_camera(
    bounds: ArrayLike, up_axis: str = "z", width: int = 512, height: int = 512, fov_deg: float = 50.0
) -> Camera:
    """A 3/4 view from the front-right, 30 degrees above the horizon, framing the whole box."""
    return view_from_angles(bounds, up_axis, -60.0, 30.0, width, height, fov_deg)


def orbit_cameras(
    bounds: ArrayLike,
    up_axis: str = "z",
    count: int = 8,
    width: int = 512,
    height: int = 512,
    fov_deg: float = 50.0,
    elevation_deg: float = 25.0,
) -> list[Camera]:
    """``count`` views evenly spaced around the box at one elevation, starting at the front."""
    azimuths = -90.0 + 360.0 * np.arange(int(count)) / int(count)
    return [view_from_angles(bounds, up_axis, a, elevation_deg, width, height, fov_deg) for a in azimuths]


def clipping_planes(
    bounds: np.ndarray, pose: np.ndarray, margin: float = 1.05, ratio: float = 1e-3
) -> tuple[float, float]:
    """``(near, far)`` that enclose ``bounds`` (2, 3) seen from camera-to-world ``pose`` (4, 4).

    ``far`` is the deepest box corner (with a margin); ``near`` is ``ratio * far``, which keeps the
    24-bit depth buffer's resolution near 1e-4 of the depth at typical room distances.
    """
    corners = np.array([[x, y, z] for x in bounds[:, 0] for y in bounds[:, 1] for z in bounds[:, 2]], dtype=np.float64)
    world_to_camera = np.linalg.inv(pose)
    depths = -(corners @ world_to_camera[:3, :3].T + world_to_camera[:3, 3])[:, 2]
    far = max(float(depths.max()) * margin, 1e-3)
    return far * ratio, far


def gltf_from_scene(up: str = "z", metres_per_unit: float = 1.0) -> np.ndarray:
    """(4, 4) transform from a scene's frame to glTF's (+Y up, metres).

    glTF fixes its frame (+Y up, +Z forward, metres), so a z-up scene is turned -90 degrees about x:
    scene ``(x, y, z)`` becomes glTF ``(x, z, -y)``, which Blender's importer turns back into
    ``(x, y, z)``. A y-up scene keeps its axes. Its inverse reads a glTF file into a scene frame.
    """
    if up not in UP_VECTORS:
        raise Sq2imgError(f"unknown up axis {up!r}; use 'z' or 'y'")
    transform = np.eye(4)
    if up == "z":
        transform[:3, :3] = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]
    transform[:3, :3] *= metres_per_unit
    return transform


def room_interior(room_bounds: ArrayLike, walls: ArrayLike, up_axis: str = "z") -> np.ndarray:
    """(2, 3) box inside a room: ``room_bounds`` cut at the inner face of each wall.

    ``walls`` are the (2, 3) bounds of the room's walls; a wall's thin horizontal axis tells which
    side it bounds, and the room is on the side of the room's centre.
    """
    interior = np.array(room_bounds, dtype=np.float64)
    centre = interior.mean(axis=0)
    horizontal = [np.flatnonzero(np.abs(axis))[0] for axis in _horizontal_axes(up_axis)]
    for wall in np.asarray(walls, dtype=np.float64).reshape(-1, 2, 3):
        extents = wall[1] - wall[0]
        thin = min(horizontal, key=lambda axis: extents[axis])
        if wall.mean(axis=0)[thin] < centre[thin]:
            interior[0, thin] = max(interior[0, thin], wall[1, thin])
        else:
            interior[1, thin] = min(interior[1, thin], wall[0, thin])
    return interior


def inside_orbit_cameras(
    interior: ArrayLike,
    target: ArrayLike,
    up_axis: str = "z",
    count: int = 8,
    width: int = 512,
    height: int = 512,
    fov_deg: float = 60.0,
    reach: float = 0.8,
    eye_level: float = 0.55,
) -> list[Camera]:
    """``count`` views from inside a room, evenly spaced around it, each looking at ``target``'s centre.

    Parameters
    ----------
    interior : (2, 3) array
        The room's inside (:func:`room_interior`), in scene units.
    target : (2, 3) array
        What to look at (the furniture's bounds).
    reach : float
        Eyes on the ellipse at this share of the interior's half extents around its centre.
    eye_level : float
        Eye height as a share of the interior's height above its floor.

    Returns
    -------
    list of Camera
        Starting at the front (-second horizontal axis), as :func:`orbit_cameras`.
    """
    interior, target = np.asarray(interior, dtype=np.float64), np.asarray(target, dtype=np.float64)
    centre, half = interior.mean(axis=0), (interior[1] - interior[0]) / 2
    up = up_vector(up_axis)
    h1, h2 = _horizontal_axes(up_axis)
    floor = float(interior[0] @ np.abs(up))
    level = floor + eye_level * float((interior[1] - interior[0]) @ np.abs(up))
    look = target.mean(axis=0)
    cameras = []
    for azimuth in np.radians(-90.0 + 360.0 * np.arange(int(count)) / int(count)):
        flat = reach * (np.cos(azimuth) * (h1 @ half) * h1 + np.sin(azimuth) * abs(h2 @ half) * h2)
        eye = centre + flat
        eye = eye - (eye @ np.abs(up)) * np.abs(up) + level * np.abs(up)
        cameras.append(Camera(tuple(eye.tolist()), tuple(look.tolist()), float(fov_deg), int(width), int(height)))
    return cameras
