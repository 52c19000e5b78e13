"""Leg-odometry factors of the quadruped smoother, over gtsam ``Pose3`` (body to world, IMU
at the body origin) and world-frame velocity (``Vector3``) variables.

- :func:`stride_factor`: the stride odometer's length of one gait period against the
  horizontal distance between the poses at its start and end, ``|t_j,xy - t_i,xy| - s``
  (seed 001's stride-length aiding; the direction is left to the IMU and the
  non-holonomic constraints, since the odometer measures a length).
- :func:`stride_increment_factor`: the same period's horizontal displacement in the frame
  of the mean heading, ``Rz(phi)^T (t_j - t_i)_xy - [s, 0]`` with ``phi = (psi_i +
  psi_j) / 2`` (for a constant turn rate the chord of the arc points along the mean of
  its end headings): the length along it and no sideways displacement over the period --
  the non-holonomic constraint averaged over a gait period, where it holds for a bounding
  body, instead of at every instant, where it does not.
- :func:`nhc_factor`: the non-holonomic constraints, zero lateral and vertical velocity in
  the body frame, ``[(R^T v)_y, (R^T v)_z]``.

Jacobians are analytic in gtsam's Pose3 tangent order ``[omega, v]`` (retract
``T exp(xi)``: the translation moves by ``R dv``, the rotation by ``R exp(omega)``).
"""

from __future__ import annotations

import gtsam
import numpy as np

from legfg.models.rigid import skew


def stride_residual(Ti: gtsam.Pose3, Tj: gtsam.Pose3, length: float):
    """``(error (1,), [H_i (1, 6), H_j (1, 6)])``."""
    d = np.asarray(Tj.translation())[:2] - np.asarray(Ti.translation())[:2]
    dist = float(np.hypot(d[0], d[1]))
    u = d / dist if dist > 1e-9 else np.zeros(2)
    Hi, Hj = np.zeros((1, 6)), np.zeros((1, 6))
    Hi[0, 3:] = -u @ Ti.rotation().matrix()[:2]
    Hj[0, 3:] = u @ Tj.rotation().matrix()[:2]
    return np.array([dist - length]), [Hi, Hj]


def stride_factor(key_i: int, key_j: int, length: float, sigma: float) -> gtsam.CustomFactor:
    noise = gtsam.noiseModel.Isotropic.Sigma(1, float(sigma))

    def error(this, values, H):
        e, J = stride_residual(values.atPose3(key_i), values.atPose3(key_j), length)
        if H is not None:
            H[0], H[1] = J
        return e

    return gtsam.CustomFactor(noise, [key_i, key_j], error)


def heading_and_jacobian(T: gtsam.Pose3):
    """Heading ``psi`` (rad) of the body x axis in the horizontal plane, and its (3,)
    derivative with respect to the body-frame rotation perturbation."""
    R = T.rotation().matrix()
    r = R[:, 0]
    n2 = r[0] * r[0] + r[1] * r[1]
    # dr = R [omega]x e_x = -R [e_x]x omega
    dr = -R @ skew(np.array([1.0, 0.0, 0.0]))
    return float(np.arctan2(r[1], r[0])), (r[0] * dr[1] - r[1] * dr[0]) / n2


def stride_increment_residual(Ti: gtsam.Pose3, Tj: gtsam.Pose3, length: float):
    """``(error (2,), [H_i (2, 6), H_j (2, 6)])``: along and across the mean heading."""
    psi_i, dpsi_i = heading_and_jacobian(Ti)
    psi_j, dpsi_j = heading_and_jacobian(Tj)
    turn = (psi_j - psi_i + np.pi) % (2 * np.pi) - np.pi
    phi = psi_i + 0.5 * turn
    c, s = np.cos(phi), np.sin(phi)
    d = np.asarray(Tj.translation())[:2] - np.asarray(Ti.translation())[:2]
    RzT = np.array([[c, s], [-s, c]])
    dRzT = np.array([[-s, c], [-c, -s]]) @ d  # d/dphi of Rz(phi)^T d
    e = RzT @ d - np.array([length, 0.0])
    Hi, Hj = np.zeros((2, 6)), np.zeros((2, 6))
    Hi[:, :3] = np.outer(dRzT, 0.5 * dpsi_i)
    Hj[:, :3] = np.outer(dRzT, 0.5 * dpsi_j)
    Hi[:, 3:] = -RzT @ Ti.rotation().matrix()[:2]
    Hj[:, 3:] = RzT @ Tj.rotation().matrix()[:2]
    return e, [Hi, Hj]


def stride_increment_factor(key_i: int, key_j: int, length: float, sigma_length: float,
                            sigma_lateral: float) -> gtsam.CustomFactor:
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma_length, sigma_lateral], float))

    def error(this, values, H):
        e, J = stride_increment_residual(values.atPose3(key_i), values.atPose3(key_j), length)
        if H is not None:
            H[0], H[1] = J
        return e

    return gtsam.CustomFactor(noise, [key_i, key_j], error)


def nhc_residual(T: gtsam.Pose3, v: np.ndarray):
    """``(error (2,), [H_pose (2, 6), H_v (2, 3)])``."""
    RT = T.rotation().matrix().T
    vb = RT @ v
    Hp = np.zeros((2, 6))
    Hp[:, :3] = skew(vb)[1:]
    return vb[1:], [Hp, RT[1:]]


def nhc_factor(key_pose: int, key_vel: int, sigma_lateral: float,
               sigma_vertical: float) -> gtsam.CustomFactor:
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma_lateral, sigma_vertical], float))

    def error(this, values, H):
        e, J = nhc_residual(values.atPose3(key_pose), values.atVector(key_vel))
        if H is not None:
            H[0], H[1] = J
        return e

    return gtsam.CustomFactor(noise, [key_pose, key_vel], error)
