"""Rotation helpers (SO(3) exponential, quaternions w x y z, skew matrices) for the
strapdown INS and the quadruped estimators.  Small numpy functions: one rotation at a
time, no dependency on gtsam's bindings in the filters' inner loops."""

from __future__ import annotations

import math

import numpy as np


def skew(w: np.ndarray) -> np.ndarray:
    """``[w]x``: ``skew(w) @ v == np.cross(w, v)``."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: the rotation matrix of the rotation vector ``w`` (rad)."""
    th = math.sqrt(float(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]))
    K = skew(w)
    if th < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + (math.sin(th) / th) * K + ((1 - math.cos(th)) / th ** 2) * K @ K


def so3_right_jacobian(w: np.ndarray) -> np.ndarray:
    """SO(3)'s right Jacobian: ``exp(w + d) = exp(w) exp(J_r(w) d)`` to first order in ``d``."""
    th = math.sqrt(float(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]))
    K = skew(w)
    if th < 1e-6:
        return np.eye(3) - 0.5 * K + K @ K / 6.0
    return (np.eye(3) - ((1 - math.cos(th)) / th ** 2) * K
            + ((th - math.sin(th)) / th ** 3) * K @ K)


def so3_log(R: np.ndarray) -> np.ndarray:
    """The rotation vector of ``R`` (inverse of :func:`so3_exp`, angle in [0, pi))."""
    c = max(-1.0, min(1.0, 0.5 * (np.trace(R) - 1.0)))
    th = math.acos(c)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-6:
        return 0.5 * v
    if math.pi - th < 1e-6:  # near pi: from the symmetric part
        M = 0.5 * (R + np.eye(3))
        i = int(np.argmax(np.diag(M)))
        a = M[:, i] / math.sqrt(max(M[i, i], 1e-300))
        return th * a * (1.0 if a @ v >= 0 else -1.0)
    return th / (2 * math.sin(th)) * v


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion ``(w, x, y, z)``."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def rot_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)``, ``w >= 0``, of a rotation matrix."""
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s,
                      (R[1, 0] - R[0, 1]) / s])
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + R[i, i] - R[j, j] - R[k, k], 1e-300))
        q = np.zeros(4)
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def yaw_of(R: np.ndarray) -> float:
    """Heading (rad) of the body x axis in the horizontal plane."""
    return math.atan2(R[1, 0], R[0, 0])


def yaw_of_quats(q: np.ndarray) -> np.ndarray:
    """:func:`yaw_of` of each (N, 4) quaternion ``[w, x, y, z]`` (body to world, unit):
    ``atan2(R[1, 0], R[0, 0])`` of :func:`quat_to_rot`, vectorised."""
    w, x, y, z = np.asarray(q, dtype=float).T
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def to_body_frame(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R(q)^T v`` of each (N, 4) quaternion ``[w, x, y, z]`` (body to world) and (N, 3)
    world vector: the vectors in the body frame (:func:`quat_to_rot`'s transpose,
    vectorised; ``q`` normalised here)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    v = np.asarray(v, dtype=float)
    w, u = q[:, :1], -q[:, 1:]  # v rotated by the conjugate quaternion
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def mean_heading(psi_i, psi_j):
    """The mean of two headings (rad) the shorter way round: for a constant turn rate,
    the direction of the chord of the arc between them."""
    return psi_i + 0.5 * ((psi_j - psi_i + np.pi) % (2 * np.pi) - np.pi)


def tilt_from_gravity(f: np.ndarray, yaw: float) -> np.ndarray:
    """The body-to-world rotation with heading ``yaw`` whose roll and pitch make the
    specific force ``f`` (body frame, at rest) point up: static alignment."""
    fx, fy, fz = (float(v) for v in f)
    roll = math.atan2(fy, fz)
    pitch = math.atan2(-fx, math.hypot(fy, fz))
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    Ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return Rz @ Ry @ Rx
