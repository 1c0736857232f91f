"""Rotations as unit quaternions (w, x, y, z; Hamilton convention) and 3x3 matrices."""

import numpy as np
from numpy.typing import ArrayLike


def quaternion_to_matrix(q: ArrayLike) -> np.ndarray:
    """Rotation matrices of quaternions.

    Parameters
    ----------
    q : (..., 4) array_like
        Quaternions ``w, x, y, z``; normalised here, so any non-zero scale is accepted.

    Returns
    -------
    (..., 3, 3) ndarray
        Rotation matrices mapping local to world coordinates.
    """
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def matrix_to_quaternion(matrix: ArrayLike) -> np.ndarray:
    """Quaternions (w >= 0) of rotation matrices, shape (..., 3, 3) -> (..., 4).

    Uses Shepperd's method: the largest of the four candidate pivots keeps it stable for every
    rotation, including half turns.
    """
    m = np.asarray(matrix, dtype=np.float64)
    trace = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    pivots = np.stack([trace, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], axis=-1)
    choice = np.argmax(pivots, axis=-1)
    q = np.empty(m.shape[:-2] + (4,))
    candidates = [
        (
            1 + trace,
            m[..., 2, 1] - m[..., 1, 2],
            m[..., 0, 2] - m[..., 2, 0],
            m[..., 1, 0] - m[..., 0, 1],
        ),
        (
            m[..., 2, 1] - m[..., 1, 2],
            1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
            m[..., 0, 1] + m[..., 1, 0],
            m[..., 0, 2] + m[..., 2, 0],
        ),
        (
            m[..., 0, 2] - m[..., 2, 0],
            m[..., 0, 1] + m[..., 1, 0],
            1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2],
            m[..., 1, 2] + m[..., 2, 1],
        ),
        (
            m[..., 1, 0] - m[..., 0, 1],
            m[..., 0, 2] + m[..., 2, 0],
            m[..., 1, 2] + m[..., 2, 1],
            1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2],
        ),
    ]
    for index, candidate in enumerate(candidates):
        mask = choice == index
        q[mask] = np.stack(candidate, axis=-1)[mask]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quaternion_multiply(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of (..., 4) quaternions (apply ``b`` first, then ``a``)."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def axis_angle_quaternion(axis: ArrayLike, degrees: float) -> np.ndarray:
    """Quaternion of a rotation by ``degrees`` about ``axis`` (3,), right-handed."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    half = np.radians(degrees) / 2
    return np.concatenate([[np.cos(half)], np.sin(half) * axis])


def axis_angle_matrix(axis: ArrayLike, degrees: float) -> np.ndarray:
    """(3, 3) rotation matrix of a rotation by ``degrees`` about ``axis``."""
    return quaternion_to_matrix(axis_angle_quaternion(axis, degrees))
