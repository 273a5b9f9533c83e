"""Rigid transforms, quaternions (w, x, y, z) and the ABB robtarget boundary.

Conventions: SI units; a transform named ``a_in_b`` is a 4x4 homogeneous matrix that maps
coordinates in frame a to frame b, so ``p_b = a_in_b @ p_a`` and ``a_in_c = b_in_c @ a_in_b``.
Quaternions are (w, x, y, z) like ABB's q1..q4 and are kept with w >= 0 where a canonical sign
is needed.
"""

from __future__ import annotations

from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def make_transform(rotation: ArrayLike | None = None, translation: ArrayLike | None = None) -> Array:
    """4x4 transform from a 3x3 rotation and a 3-vector translation (identity where omitted)."""
    transform = np.eye(4)
    if rotation is not None:
        transform[:3, :3] = np.asarray(rotation, float)
    if translation is not None:
        transform[:3, 3] = np.asarray(translation, float)
    return transform


def invert_transform(transform: ArrayLike) -> Array:
    """Inverse of a rigid transform, using R^T rather than a general matrix inverse."""
    transform = np.asarray(transform, float)
    rotation_t = transform[:3, :3].T
    return make_transform(rotation_t, -rotation_t @ transform[:3, 3])


def apply_transform(transform: ArrayLike, points: ArrayLike) -> Array:
    """Map (N, 3) points (or one 3-vector) through a 4x4 transform."""
    transform = np.asarray(transform, float)
    points = np.asarray(points, float)
    return cast(Array, points @ transform[:3, :3].T + transform[:3, 3])


def quat_normalize(quat_wxyz: ArrayLike) -> Array:
    """Unit quaternion with w >= 0 (q and -q are the same rotation)."""
    quat = np.asarray(quat_wxyz, np.float64)
    norm = np.linalg.norm(quat)
    if not np.isfinite(norm) or norm < 1e-12:
        raise ValueError(f"quaternion {list(quat)} has no direction")
    quat = quat / norm
    return -quat if quat[0] < 0 else quat


def quaternion_norm_error(quat_wxyz: ArrayLike, tolerance: float = 1e-3) -> float | None:
    """The quaternion's norm when it is farther than tolerance from 1 (not a unit quaternion), else None;
    the callers word the refusal (file and field, command, RAPID line)."""
    norm = float(np.linalg.norm(np.asarray(quat_wxyz, np.float64)))
    return norm if not abs(norm - 1.0) <= tolerance else None


def quat_to_matrix(quat_wxyz: ArrayLike) -> Array:
    """3x3 rotation matrix of a (not necessarily unit) quaternion (w, x, y, z)."""
    w, x, y, z = quat_normalize(quat_wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(rotation: ArrayLike) -> Array:
    """Unit quaternion (w, x, y, z), w >= 0, of a 3x3 rotation matrix (Shepperd's method)."""
    m = np.asarray(rotation, float)[:3, :3]
    trace = np.trace(m)
    diagonal = np.diag(m)
    # Pick the largest of 4w^2, 4x^2, 4y^2, 4z^2 to divide by, for numerical stability.
    k = int(np.argmax([trace, *diagonal]))
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        quat = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif k == 1:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        quat = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif k == 2:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        quat = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        quat = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    return quat_normalize(quat)


def quat_multiply(a_wxyz: ArrayLike, b_wxyz: ArrayLike) -> Array:
    """Hamilton product a * b (the rotation b followed by a)."""
    aw, ax, ay, az = np.asarray(a_wxyz, float)
    bw, bx, by, bz = np.asarray(b_wxyz, float)
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_conjugate(quat_wxyz: ArrayLike) -> Array:
    """Conjugate (the inverse rotation of a unit quaternion)."""
    w, x, y, z = np.asarray(quat_wxyz, float)
    return np.array([w, -x, -y, -z])


def rotvec_to_matrix(rotvec: ArrayLike) -> Array:
    """Rotation matrix of an axis-angle vector (Rodrigues' formula)."""
    rotvec = np.asarray(rotvec, float)
    angle = np.linalg.norm(rotvec)
    if angle < 1e-12:
        return np.eye(3) + skew(rotvec)
    k = skew(rotvec / angle)
    return cast(Array, np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k))


def matrix_to_rotvec(rotation: ArrayLike) -> Array:
    """Axis-angle vector (angle in [0, pi]) of a rotation matrix."""
    quat = matrix_to_quat(rotation)
    sin_half = np.linalg.norm(quat[1:])
    if sin_half < 1e-12:
        return 2.0 * quat[1:]
    angle = 2.0 * np.arctan2(sin_half, quat[0])
    return cast(Array, quat[1:] / sin_half * angle)


def skew(vector: ArrayLike) -> Array:
    """Cross-product matrix [v]x, so that skew(a) @ b == cross(a, b)."""
    x, y, z = np.asarray(vector, float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotation_angle(rotation: ArrayLike) -> float:
    """Angle in radians of a rotation matrix, in [0, pi]."""
    cos_angle = (np.trace(np.asarray(rotation, float)[:3, :3]) - 1.0) / 2.0
    return float(np.arccos(np.clip(cos_angle, -1.0, 1.0)))


def transform_difference(a: ArrayLike, b: ArrayLike) -> tuple[float, float]:
    """(translation distance in m, rotation angle in rad) between two transforms."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3])), rotation_angle(a[:3, :3].T @ b[:3, :3])


def look_at(eye: ArrayLike, target: ArrayLike, up: ArrayLike = (0.0, 0.0, 1.0)) -> Array:
    """Camera pose (camera_in_world, OpenCV axes: z forward, y down) at eye, looking at target."""
    eye = np.asarray(eye, float)
    forward = np.asarray(target, float) - eye
    forward /= np.linalg.norm(forward)
    up = np.asarray(up, float)
    if abs(np.dot(forward, up / np.linalg.norm(up))) > 0.999:
        up = np.array([1.0, 0.0, 0.0]) if abs(forward[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return make_transform(np.column_stack([right, down, forward]), eye)


def pose_from_robtarget(pos_mm: ArrayLike, quat_wxyz: ArrayLike) -> Array:
    """SI pose (4x4, metres) of an ABB robtarget's trans (mm) and rot (q1..q4)."""
    pos_mm = np.asarray(pos_mm, float)
    if pos_mm.shape != (3,):
        raise ValueError(f"robtarget position must have 3 values (mm), got {pos_mm.tolist()}")
    quat = np.asarray(quat_wxyz, float)
    if quat.shape != (4,):
        raise ValueError(f"robtarget orientation must have 4 values (q1..q4), got {quat.tolist()}")
    return make_transform(quat_to_matrix(quat), pos_mm / 1000.0)


def robtarget_from_pose(pose: ArrayLike) -> tuple[list[float], list[float]]:
    """ABB robtarget trans (mm) and rot (q1..q4, q1 >= 0) of an SI pose."""
    pose = np.asarray(pose, float)
    return (pose[:3, 3] * 1000.0).tolist(), matrix_to_quat(pose[:3, :3]).tolist()


def is_rotation(matrix: ArrayLike, tolerance: float = 1e-6) -> bool:
    """True when matrix is a proper rotation (orthonormal, determinant +1) within tolerance."""
    m = np.asarray(matrix, float)
    return (
        m.shape == (3, 3)
        and bool(np.allclose(m.T @ m, np.eye(3), atol=tolerance))
        and abs(np.linalg.det(m) - 1.0) < tolerance
    )
