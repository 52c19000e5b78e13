"""Leg-odometry factors of the quadruped smoother, over gtsam ``Pose3`` (body to world, IMU
at the body origin) and world-frame velocity (``Vector3``) variables.

- :func:`stride_factor`: the stride odometer's length of one gait period against the
  horizontal distance between the poses at its start and end, ``|t_j,xy - t_i,xy| - s``
  (seed 001's stride-length aiding; the direction is left to the IMU and the
  non-holonomic constraints, since the odometer measures a length).
- :func:`stride_increment_factor`: the same period's horizontal displacement in the frame
  of the mean heading, ``Rz(phi)^T (t_j - t_i)_xy - [s, l]`` with ``phi = (psi_i +
  psi_j) / 2`` (for a constant turn rate the chord of the arc points along the mean of
  its end headings): the length along it and, for seed 001's odometer (``l = 0``), no
  sideways displacement over the period -- the non-holonomic constraint averaged over a
  gait period, where it holds for a bounding body, instead of at every instant, where it
  does not; a 2-D odometer
  (:class:`legfg.filters.legged_odometer.IncrementOdometer`) reads the sideways part
  ``l`` too, for a body that crabs.
- :func:`odometer_bias_stride_factor`: either of them with the odometer's bias per gait
  period as a variable.
- :func:`foot_fixed_factor`: leg odometry from contact packets, a stance foot's world
  position seen from two poses is the same.
- :func:`preintegrated_foothold_factor`: a foothold seen at a time between two keyframes,
  from the earlier keyframe's pose and velocity through the IMU preintegrated since it
  (the packets a smoother with sparse keyframes would otherwise drop).
- :func:`nhc_factor`: the non-holonomic constraints, zero lateral and vertical velocity in
  the body frame, ``[(R^T v)_y, (R^T v)_z]``; :func:`preintegrated_nhc_factor`: the same
  at a time between keyframes, through the IMU preintegrated since the earlier one (the
  constraints at their own rate, without a keyframe each).

Jacobians are analytic in gtsam's Pose3 tangent order ``[omega, v]`` (retract
``T exp(xi)``: the translation moves by ``R dv``, the rotation by ``R exp(omega)``).
"""

from __future__ import annotations

import math
import numbers

import gtsam
import numpy as np

from legfg.errors import InvalidParameterError
from legfg.models.rigid import mean_heading, skew, so3_exp, so3_log, so3_right_jacobian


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


def odometer_bias_stride_factor(key_i: int, key_j: int, key_b: int, length: float,
                                sigma_length: float, sigma_lateral: float | None = None
                                ) -> gtsam.CustomFactor:
    """A stride factor (:func:`stride_increment_factor`, or :func:`stride_factor` with
    ``sigma_lateral`` None) whose odometer reading carries a bias ``b`` (``key_b``, a
    1-vector, m per gait period): the reading is the true length plus ``b``, so the
    residual is the plain one plus ``b`` along the stride.  Leg kinematics and the IMU
    observe the displacement too, so a smoother can estimate the bias a learned odometer
    has on ground or at a speed it was not trained on."""
    if sigma_lateral is None:
        noise = gtsam.noiseModel.Isotropic.Sigma(1, float(sigma_length))
        residual = stride_residual
    else:
        noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma_length, sigma_lateral],
                                                          float))
        residual = stride_increment_residual
    Hb = np.zeros((1 if sigma_lateral is None else 2, 1))
    Hb[0, 0] = 1.0

    def error(this, values, H):
        e, J = residual(values.atPose3(key_i), values.atPose3(key_j), length)
        e = e + Hb[:, 0] * float(values.atVector(key_b)[0])
        if H is not None:
            H[0], H[1], H[2] = J[0], J[1], Hb
        return e

    return gtsam.CustomFactor(noise, [key_i, key_j, key_b], error)


def heading_and_jacobian(T: gtsam.Pose3):
    """Heading ``psi`` (rad) of the body x axis in the horizontal plane, and its (3,)
    derivative with respect to the body-frame rotation perturbation."""
    R = T.rotation().matrix()
    r = R[:, 0]
    n2 = r[0] * r[0] + r[1] * r[1]
    # dr = R [omega]x e_x = -R [e_x]x omega
    dr = -R @ skew(np.array([1.0, 0.0, 0.0]))
    return float(np.arctan2(r[1], r[0])), (r[0] * dr[1] - r[1] * dr[0]) / n2


def stride_increment_residual(Ti: gtsam.Pose3, Tj: gtsam.Pose3, length: float,
                              lateral: float = 0.0):
    """``(error (2,), [H_i (2, 6), H_j (2, 6)])``: along and across the mean heading,
    against the reading ``[length, lateral]`` (seed 001's odometer: ``lateral = 0``)."""
    psi_i, dpsi_i = heading_and_jacobian(Ti)
    psi_j, dpsi_j = heading_and_jacobian(Tj)
    phi = mean_heading(psi_i, psi_j)
    c, s = np.cos(phi), np.sin(phi)
    d = np.asarray(Tj.translation())[:2] - np.asarray(Ti.translation())[:2]
    RzT = np.array([[c, s], [-s, c]])
    dRzT = np.array([[-s, c], [-c, -s]]) @ d  # d/dphi of Rz(phi)^T d
    e = RzT @ d - np.array([length, lateral])
    Hi, Hj = np.zeros((2, 6)), np.zeros((2, 6))
    Hi[:, :3] = np.outer(dRzT, 0.5 * dpsi_i)
    Hj[:, :3] = np.outer(dRzT, 0.5 * dpsi_j)
    Hi[:, 3:] = -RzT @ Ti.rotation().matrix()[:2]
    Hj[:, 3:] = RzT @ Tj.rotation().matrix()[:2]
    return e, [Hi, Hj]


def stride_increment_factor(key_i: int, key_j: int, length: float, sigma_length: float,
                            sigma_lateral: float, lateral: float = 0.0) -> gtsam.CustomFactor:
    """``lateral``: the sideways displacement read (an
    :class:`legfg.filters.legged_odometer.IncrementOdometer`'s; 0: seed 001's, the body
    moves along its mean heading)."""
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma_length, sigma_lateral], float))
    lateral = float(lateral)

    def error(this, values, H):
        e, J = stride_increment_residual(values.atPose3(key_i), values.atPose3(key_j), length,
                                         lateral)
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


def preintegration_bias_jacobians(
        pim: gtsam.PreintegratedCombinedMeasurements) -> tuple[np.ndarray, np.ndarray]:
    """``(J_R (3, 3), J_v (3, 6))``: how gtsam's first-order bias correction moves a
    preintegration's increments, ``deltaRij exp(J_R db_g)`` and ``deltaVij + J_v [db_a,
    db_g]``, for a bias ``biasHat + db``: gtsam's own Jacobian of ``predict`` with respect
    to the bias, from the identity state (whose prediction is ``deltaRij`` and ``g dt +
    deltaVij``; the velocity's tangent is in the predicted body frame)."""
    H1, H2 = np.zeros((9, 9), order="F"), np.zeros((9, 6), order="F")
    nav = pim.predict(gtsam.NavState(), pim.biasHat(), H1, H2)
    return H2[:3, 3:].copy(), nav.attitude().matrix() @ H2[6:9]


def preintegrated_nhc_residual(T: gtsam.Pose3, v: np.ndarray, dt: float, dR: np.ndarray,
                               dv: np.ndarray, gravity: np.ndarray,
                               db: np.ndarray | None = None, J_R: np.ndarray | None = None,
                               J_v: np.ndarray | None = None):
    """``(error (2,), [H_pose (2, 6), H_v (2, 3), H_bias (2, 6)])``: :func:`nhc_residual`
    at time ``t_k + dt`` between keyframes, the attitude and world velocity then
    predicted from keyframe ``k``'s pose ``T`` and velocity ``v`` by gtsam's IMU
    preintegration since ``t_k`` (``dR``, ``dv``: ``deltaRij``, ``deltaVij``) -- ``R dR``
    and ``v + g dt + R dv``, as ``PreintegrationBase::predict``:

        ((R dR)^T (v + g dt + R dv))[1:] = (dR^T (R^T (v + g dt) + dv))[1:]

    the lateral and vertical body velocity.  ``db``: the keyframe's bias less the one
    the increments were integrated with (``[b_a, b_g]``), applied to first order through
    ``J_R``, ``J_v`` (:func:`preintegration_bias_jacobians`; None: no correction, and
    ``H_bias`` zero).  With ``dt = 0`` (``dR = I``, ``dv = 0``) it is
    :func:`nhc_residual`."""
    R = T.rotation().matrix()
    dR, dv = np.asarray(dR, float), np.asarray(dv, float)
    Hb = np.zeros((2, 6))
    if db is not None:
        phi = J_R @ np.asarray(db, float)[3:]
        dR = dR @ so3_exp(phi)
        dv = dv + J_v @ np.asarray(db, float)
    a = R.T @ (np.asarray(v, float) + np.asarray(gravity, float) * dt)
    u = a + dv
    vb = dR.T @ u
    Hp = np.zeros((2, 6))
    Hp[:, :3] = (dR.T @ skew(a))[1:]  # R -> R exp(w): R^T x -> R^T x + [R^T x]x w
    if db is not None:  # dR -> dR exp(J_r(phi) J_R d_g): dR^T u -> + [dR^T u]x (...)
        Hb[:, 3:] = (skew(vb) @ so3_right_jacobian(phi) @ J_R)[1:]
        Hb += (dR.T @ J_v)[1:]
    return vb[1:], [Hp, (dR.T @ R.T)[1:], Hb]


def preintegrated_nhc_noise(sigma_lateral: float, sigma_vertical: float, T: gtsam.Pose3,
                            v: np.ndarray, dt: float, dR: np.ndarray, dv: np.ndarray,
                            gravity: np.ndarray, preint_cov: np.ndarray) -> np.ndarray:
    """The 2x2 covariance of :func:`preintegrated_nhc_residual`: the constraint's sigmas
    plus the preintegrated rotation and velocity noise mapped through it at the
    keyframe's current estimate (``T``, ``v``).  ``preint_cov``: gtsam's
    ``preintMeasCov()`` (``[theta, p, v, ...]``: ``deltaRij = exp(theta)``, so a change
    ``d`` of ``theta`` is the right perturbation ``J_r(theta) d``; ``v`` the error of
    ``deltaVij``, in the keyframe's body frame)."""
    C = np.asarray(preint_cov, float)
    idx = [0, 1, 2, 6, 7, 8]
    C = C[np.ix_(idx, idx)]
    R, dR = T.rotation().matrix(), np.asarray(dR, float)
    u = R.T @ (np.asarray(v, float) + np.asarray(gravity, float) * dt) + np.asarray(dv, float)
    # dR -> dR exp(J_r d): dR^T u -> dR^T u + [dR^T u]x J_r d; dv -> dv + d: + dR^T d
    J = np.hstack([skew(dR.T @ u) @ so3_right_jacobian(so3_log(dR)), dR.T])[1:]
    return np.diag([float(sigma_lateral) ** 2, float(sigma_vertical) ** 2]) + J @ C @ J.T


def preintegrated_nhc_factor(key_pose: int, key_vel: int, key_bias: int,
                             pim: gtsam.PreintegratedCombinedMeasurements,
                             gravity: np.ndarray,
                             noise: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """:func:`nhc_factor` between keyframes, on the keyframe's pose, velocity and IMU bias
    (gtsam ``ConstantBias``), through ``pim`` (a ``PreintegratedCombinedMeasurements``
    since the keyframe; its increments and bias Jacobians are copied): see
    :func:`preintegrated_nhc_residual` (its noise: :func:`preintegrated_nhc_noise`)."""
    dt, dR = float(pim.deltaTij()), pim.deltaRij().matrix()
    dv, g = np.asarray(pim.deltaVij(), float).copy(), np.asarray(gravity, float).copy()
    b0 = np.asarray(pim.biasHatVector(), float).copy()
    J_R, J_v = preintegration_bias_jacobians(pim)

    def error(this, values, H):
        b = values.atConstantBias(key_bias)
        db = np.concatenate([b.accelerometer(), b.gyroscope()]) - b0
        e, J = preintegrated_nhc_residual(values.atPose3(key_pose), values.atVector(key_vel),
                                          dt, dR, dv, g, db, J_R, J_v)
        if H is not None:
            H[0], H[1], H[2] = J
        return e

    return gtsam.CustomFactor(noise, [key_pose, key_vel, key_bias], error)


def foot_fixed_residual(Ti: gtsam.Pose3, Tj: gtsam.Pose3, fi: np.ndarray, fj: np.ndarray):
    """``(error (3,), [H_i (3, 6), H_j (3, 6)])``: the world position of a stance foot seen
    from two poses, ``(t_j + R_j f_j) - (t_i + R_i f_i)`` (``f``: the foot in the pose's
    frame, from forward kinematics)."""
    Ri, Rj = Ti.rotation().matrix(), Tj.rotation().matrix()
    e = (np.asarray(Tj.translation()) + Rj @ fj) - (np.asarray(Ti.translation()) + Ri @ fi)
    Hi, Hj = np.zeros((3, 6)), np.zeros((3, 6))
    Hi[:, :3] = Ri @ skew(fi)  # d(R exp(w) f) = -R [f]x w
    Hi[:, 3:] = -Ri
    Hj[:, :3] = -Rj @ skew(fj)
    Hj[:, 3:] = Rj
    return e, [Hi, Hj]


def foot_fixed_factor(key_i: int, key_j: int, foot_i: np.ndarray, foot_j: np.ndarray,
                      noise: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """Leg odometry without a foothold variable: a foot in stance at both poses did not
    move in the world (:func:`foot_fixed_residual`).  ``noise``: 3-D (e.g. the forward
    kinematics' error at both ends, or a robust model)."""
    fi, fj = np.asarray(foot_i, float).copy(), np.asarray(foot_j, float).copy()

    def error(this, values, H):
        e, J = foot_fixed_residual(values.atPose3(key_i), values.atPose3(key_j), fi, fj)
        if H is not None:
            H[0], H[1] = J
        return e

    return gtsam.CustomFactor(noise, [key_i, key_j], error)


def foot_height_residual(T: gtsam.Pose3, foot: np.ndarray, height: float):
    """``(error (1,), [H (1, 6)])``: a stance foot's world height against the terrain's,
    ``(t + R f)_z - h``."""
    R = T.rotation().matrix()
    e = np.array([float(np.asarray(T.translation())[2] + (R @ foot)[2] - height)])
    H = np.zeros((1, 6))
    H[0, :3] = -(R @ skew(foot))[2]
    H[0, 3:] = R[2]
    return e, [H]


def foot_height_factor(key: int, foot: np.ndarray, height: float,
                       sigma: float) -> gtsam.CustomFactor:
    """A terrain-height prior on a stance foot (GTSAM's legged estimators' height prior)."""
    f = np.asarray(foot, float).copy()
    noise = gtsam.noiseModel.Isotropic.Sigma(1, float(sigma))

    def error(this, values, H):
        e, J = foot_height_residual(values.atPose3(key), f, height)
        if H is not None:
            H[0] = J[0]
        return e

    return gtsam.CustomFactor(noise, [key], error)


def foothold_residual(T: gtsam.Pose3, F: np.ndarray, foot: np.ndarray):
    """``(error (3,), [H_pose (3, 6), H_F (3, 3)])``: a stance foot seen from a pose
    against its foothold variable, ``t + R f - F``."""
    R = T.rotation().matrix()
    e = np.asarray(T.translation()) + R @ foot - F
    H = np.zeros((3, 6))
    H[:, :3] = -R @ skew(foot)
    H[:, 3:] = R
    return e, [H, -np.eye(3)]


def foothold_factor(key_pose: int, key_foothold: int, foot: np.ndarray,
                    noise: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """Contact with a foothold variable (a world point, fixed while the foot is in
    stance): GTSAM's legged estimators' contact model, here as a factor."""
    f = np.asarray(foot, float).copy()

    def error(this, values, H):
        e, J = foothold_residual(values.atPose3(key_pose), values.atVector(key_foothold), f)
        if H is not None:
            H[0], H[1] = J
        return e

    return gtsam.CustomFactor(noise, [key_pose, key_foothold], error)


def preintegrated_foothold_residual(T: gtsam.Pose3, v: np.ndarray, F: np.ndarray,
                                    foot: np.ndarray, dt: float, dR: np.ndarray,
                                    dp: np.ndarray, gravity: np.ndarray):
    """``(error (3,), [H_pose (3, 6), H_v (3, 3), H_F (3, 3)])``: a stance foot seen at
    time ``t_k + dt`` against its foothold variable, the pose then predicted from keyframe
    ``k``'s pose ``T`` and world velocity ``v`` by gtsam's IMU preintegration since ``t_k``
    (``dR``, ``dp``: ``deltaRij``, ``deltaPij``, bias-corrected to the bias it was
    integrated with):

        t + v dt + g dt^2 / 2 + R (dp + dR f) - F

    -- the pose of ``PreintegrationBase::predict``, applied to the foot.  With ``dt = 0``
    (``dR = I``, ``dp = 0``) it is :func:`foothold_residual`."""
    R = T.rotation().matrix()
    q = np.asarray(dp, float) + np.asarray(dR, float) @ foot
    e = (np.asarray(T.translation()) + np.asarray(v, float) * dt
         + 0.5 * dt * dt * np.asarray(gravity, float) + R @ q - F)
    H = np.zeros((3, 6))
    H[:, :3] = -R @ skew(q)
    H[:, 3:] = R
    return e, [H, np.eye(3) * dt, -np.eye(3)]


def preintegrated_foothold_noise(sigma: float, R: np.ndarray, dR: np.ndarray,
                                 foot: np.ndarray, preint_cov: np.ndarray) -> np.ndarray:
    """The 3x3 covariance of :func:`preintegrated_foothold_residual`: the kinematics'
    ``sigma`` per axis plus the preintegrated rotation and position noise mapped through
    ``R (dp + dR f)``, at the keyframe's current attitude ``R``.  ``preint_cov``: gtsam's
    ``preintMeasCov()`` (9x9 or 15x15, ``[theta, p, v, ...]``: its leading 6x6 block is
    used; ``theta`` taken as a right perturbation of ``deltaRij``, ``p`` of ``deltaPij``
    -- with ``deltaRij = exp(theta)`` that is first order in the rotation between
    keyframes, a fraction of a radian; :func:`preintegrated_nhc_noise` maps it exactly)."""
    C = np.asarray(preint_cov, float)[:6, :6]
    J = np.hstack([-R @ dR @ skew(np.asarray(foot, float)), R])
    return np.eye(3) * sigma ** 2 + J @ C @ J.T


def preintegrated_foothold_factor(key_pose: int, key_vel: int, key_foothold: int,
                                  foot: np.ndarray, dt: float, dR: np.ndarray, dp: np.ndarray,
                                  gravity: np.ndarray,
                                  noise: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """:func:`foothold_factor` for a contact packet between keyframes: see
    :func:`preintegrated_foothold_residual`.  The preintegrated increments are frozen at
    the bias the keyframe's preintegration used (the bias estimate when it began): over
    the fraction of a second between keyframes a bias change moves them by far less than
    the kinematics' error."""
    f = np.asarray(foot, float).copy()
    dR, dp, g = (np.asarray(a, float).copy() for a in (dR, dp, gravity))
    dt = float(dt)

    def error(this, values, H):
        e, J = preintegrated_foothold_residual(values.atPose3(key_pose),
                                               values.atVector(key_vel),
                                               values.atVector(key_foothold), f, dt, dR, dp, g)
        if H is not None:
            H[0], H[1], H[2] = J
        return e

    return gtsam.CustomFactor(noise, [key_pose, key_vel, key_foothold], error)


def foot_velocity_residual(T: gtsam.Pose3, v: np.ndarray, foot: np.ndarray,
                           foot_vel: np.ndarray, omega: np.ndarray,
                           foot_rate: np.ndarray | None = None, radius: float = 0.0):
    """``(error (3,), [H_pose (3, 6), H_v (3, 3)])``: the world velocity of a stance foot,
    ``v + R (omega x f + df/dt)``, zero for a foot that stays put (leg odometry's velocity
    measurement).  ``foot`` and ``foot_vel`` (``df/dt``, relative to the body, from
    differential kinematics of measured joint velocities) and ``omega`` (the body's
    angular velocity, bias-corrected gyro) in the body (IMU) frame; ``v`` world.

    A round foot of ``radius`` > 0 (``foot`` its centre) rolls: what stays put is the
    material point touching the ground, ``radius`` below the centre on flat, level ground,
    whose velocity adds ``radius e_z x R (omega + foot_rate)`` (``foot_rate``: the foot's
    angular velocity relative to the body, body frame, from the joint velocities; zero if
    None).  A rolling sphere's centre moves at ``radius`` times its rate (~0.02 m/s for a
    8 mm foot turning at 2 rad/s), as fast as the kinematics' own error."""
    R = T.rotation().matrix()
    u = np.cross(omega, foot) + foot_vel
    H = np.zeros((3, 6))
    H[:, :3] = -R @ skew(u)
    e = np.asarray(v, float) + R @ u
    if radius:
        a = np.asarray(omega, float) + (0.0 if foot_rate is None else np.asarray(foot_rate))
        ez = skew(np.array([0.0, 0.0, float(radius)]))
        e = e + ez @ (R @ a)
        H[:, :3] -= ez @ R @ skew(a)
    return e, [H, np.eye(3)]


def foot_velocity_factor(key_pose: int, key_vel: int, foot: np.ndarray, foot_vel: np.ndarray,
                         omega: np.ndarray, noise: gtsam.noiseModel.Base,
                         foot_rate: np.ndarray | None = None,
                         radius: float = 0.0) -> gtsam.CustomFactor:
    """A stance foot does not move: :func:`foot_velocity_residual` is zero (``noise``:
    the kinematic velocity's error, m/s; ``foot_rate`` and ``radius``: a rolling round
    foot's contact point, see there).  ``omega`` is frozen at the reading (its bias
    correction at the estimate of the time; a gyro bias error of 0.01 rad/s moves a
    0.1 m leg's foot by 1 mm/s)."""
    f, fv, w = (np.asarray(a, float).copy() for a in (foot, foot_vel, omega))
    fr = None if foot_rate is None else np.asarray(foot_rate, float).copy()
    r = float(radius)

    def error(this, values, H):
        e, J = foot_velocity_residual(values.atPose3(key_pose), values.atVector(key_vel), f,
                                      fv, w, fr, r)
        if H is not None:
            H[0], H[1] = J
        return e

    return gtsam.CustomFactor(noise, [key_pose, key_vel], error)


def slip_components(sigma_stick: float, sigma_slip: float):
    """The two modes of a stance foot's foothold residual: stuck (``sigma_stick`` per axis,
    the kinematics' error) and slipping (``sigma_slip``: the foot moved over the floor)."""
    from legfg.factors.slip_mode import Component

    return (Component(np.zeros(3), np.eye(3) * sigma_stick ** 2),
            Component(np.zeros(3), np.eye(3) * sigma_slip ** 2))


def slip_mode_foothold_factor(key_pose: int, key_foothold: int, foot: np.ndarray,
                              sigma_stick: float, sigma_slip: float,
                              p_slip: float) -> gtsam.CustomFactor:
    """:func:`foothold_factor` with a discrete slip mode: a max-mixture
    (:mod:`legfg.factors.slip_mode`) of the stuck and slipping components with prior
    weights ``(1 - p_slip, p_slip)`` -- e.g. a slip detector's probability."""
    from legfg.factors.slip_mode import max_mixture_factor

    f = np.asarray(foot, float).copy()
    p = float(np.clip(p_slip, 1e-6, 1 - 1e-6))

    def residual(xs):
        return foothold_residual(xs[0], xs[1], f)

    return max_mixture_factor([key_pose, key_foothold], residual,
                              slip_components(sigma_stick, sigma_slip), [1 - p, p],
                              kinds=["pose3", "vector"])


def slip_velocity_components(sigma_stick: float, sigma_slip: float, sigma_vel: float,
                             sigma_slip_vel: float, tangential: bool = False):
    """The two modes of a stance foot's joint foothold and velocity residual ``[foothold
    (3), foot velocity (3)]`` (:func:`slip_mode_foothold_velocity_factor`): stuck
    (``sigma_stick`` m, ``sigma_vel`` m/s per axis) and slipping (``sigma_slip`` m,
    ``sigma_slip_vel`` m/s).  ``tangential``: a slide is along the (flat, level) ground,
    so the velocity's vertical (world z) axis has ``sigma_vel`` in both modes -- it still
    holds the foot to the ground but says nothing of the mode, as a slip label reads the
    tangential speed only."""
    from legfg.factors.slip_mode import Component

    return tuple(Component(np.zeros(6), np.diag([a ** 2] * 3 + [b ** 2] * 2
                                                + [(sigma_vel if tangential else b) ** 2]))
                 for a, b in ((sigma_stick, sigma_vel), (sigma_slip, sigma_slip_vel)))


def matched_velocity_sigma(slip_speed: float, sigma_slip_vel: float, sigma_stick: float,
                           sigma_slip: float, tangential: bool = False) -> float:
    """The stuck mode's velocity sigma (m/s per axis) that puts the modes' crossover at a
    slip label's speed: the value at which, at even prior odds, a reading of
    :func:`slip_mode_foothold_velocity_factor` with a zero foothold residual and a 3-D
    velocity residual of magnitude ``slip_speed`` (in any direction; with ``tangential``,
    a horizontal one, the vertical axis no longer telling the modes apart) is as likely
    stuck as slipping -- the modes of :func:`slip_velocity_components` (``sigma_stick``,
    ``sigma_slip`` m; ``sigma_slip_vel`` m/s the slipping velocity's), their
    normalisation included.  A slower residual favours stuck, a faster one slipping.
    (The label reads the true contact point's tangential speed, the factor a residual of
    the estimate; and a prior other than even odds moves the crossover: for the default
    sigmas, priors of 0.01-0.9 put it at 0.047-0.056 m/s.)  The root in ``(0,
    sigma_slip_vel)`` of ``|v|^2 / 2 (1 / s^2 - 1 / sigma_slip_vel^2) = k ln(sigma_slip_vel
    / s) + 3 ln(sigma_slip / sigma_stick)``, ``k`` the velocity axes that carry the mode
    (3, or 2 with ``tangential``)."""
    from scipy.optimize import brentq

    for name, v in (("slip_speed", slip_speed), ("sigma_slip_vel", sigma_slip_vel),
                    ("sigma_stick", sigma_stick), ("sigma_slip", sigma_slip)):
        if isinstance(v, bool) or not (isinstance(v, numbers.Real) and math.isfinite(v)
                                       and v > 0):
            raise InvalidParameterError(f"must be a finite number > 0, got {v!r}",
                                        field=name)
    if sigma_slip < sigma_stick:
        raise InvalidParameterError("the slipping foothold's sigma must be at least the "
                                    "stuck one's", field="sigma_slip")
    if not slip_speed < sigma_slip_vel:
        raise InvalidParameterError("the slipping velocity's sigma must exceed the slip "
                                    "speed", field="sigma_slip_vel")
    c = 3.0 * math.log(sigma_slip / sigma_stick)
    k = 2.0 if tangential else 3.0

    def odds(s: float) -> float:  # nll(stuck) - nll(slipping)
        return (0.5 * slip_speed ** 2 * (1.0 / s ** 2 - 1.0 / sigma_slip_vel ** 2)
                - k * math.log(sigma_slip_vel / s) - c)

    # odds falls from +inf to its minimum at s = slip_speed / sqrt(k), where it is
    # negative (slip_speed < sigma_slip_vel), and stays below -c <= 0 after: one root
    return float(brentq(odds, slip_speed * 1e-6, slip_speed / math.sqrt(k), xtol=1e-12))


def foothold_velocity_residual(T: gtsam.Pose3, F: np.ndarray, v: np.ndarray,
                               foot: np.ndarray, foot_vel: np.ndarray, omega: np.ndarray,
                               foot_rate: np.ndarray | None = None, radius: float = 0.0):
    """``(error (6,), [H_pose (6, 6), H_F (6, 3), H_v (6, 3)])``: :func:`foothold_residual`
    stacked on :func:`foot_velocity_residual` (one reading of a stance foot: where it is,
    and how fast it moves)."""
    e1, (Hp1, HF) = foothold_residual(T, F, foot)
    e2, (Hp2, Hv) = foot_velocity_residual(T, v, foot, foot_vel, omega, foot_rate, radius)
    z = np.zeros((3, 3))
    return np.r_[e1, e2], [np.vstack([Hp1, Hp2]), np.vstack([HF, z]), np.vstack([z, Hv])]


def slip_mode_foothold_velocity_factor(key_pose: int, key_foothold: int, key_vel: int,
                                       foot: np.ndarray, foot_vel: np.ndarray,
                                       omega: np.ndarray, sigma_stick: float,
                                       sigma_slip: float, sigma_vel: float,
                                       sigma_slip_vel: float, p_slip: float,
                                       foot_rate: np.ndarray | None = None,
                                       radius: float = 0.0,
                                       tangential: bool = False) -> gtsam.CustomFactor:
    """:func:`slip_mode_foothold_factor` with the foot's velocity as well: one discrete
    slip mode for both (:func:`slip_velocity_components`, ``tangential`` as there): a
    slide shows in the velocity at once, in the foothold only once it has moved the foot
    by more than the kinematics' error.  ``foot_rate`` and ``radius``: a rolling round
    foot (:func:`foot_velocity_residual`)."""
    from legfg.factors.slip_mode import max_mixture_factor

    f, fv, w = (np.asarray(a, float).copy() for a in (foot, foot_vel, omega))
    fr = None if foot_rate is None else np.asarray(foot_rate, float).copy()
    p = float(np.clip(p_slip, 1e-6, 1 - 1e-6))
    r = float(radius)

    def residual(xs):
        return foothold_velocity_residual(xs[0], xs[1], xs[2], f, fv, w, fr, r)

    return max_mixture_factor([key_pose, key_foothold, key_vel], residual,
                              slip_velocity_components(sigma_stick, sigma_slip, sigma_vel,
                                                       sigma_slip_vel, tangential), [1 - p, p],
                              kinds=["pose3", "vector", "vector"])


def slip_mode_preintegrated_foothold_factor(key_pose: int, key_vel: int, key_foothold: int,
                                            foot: np.ndarray, dt: float, dR: np.ndarray,
                                            dp: np.ndarray, gravity: np.ndarray,
                                            preint_cov: np.ndarray, sigma_stick: float,
                                            sigma_slip: float,
                                            p_slip: float) -> gtsam.CustomFactor:
    """:func:`preintegrated_foothold_factor` with a discrete slip mode, as
    :func:`slip_mode_foothold_factor`: both components' covariances are their sigma's plus
    the preintegration's ``preint_cov`` (3x3, e.g.
    ``preintegrated_foothold_noise(0, ...)``)."""
    from legfg.factors.slip_mode import Component, max_mixture_factor

    f = np.asarray(foot, float).copy()
    dR, dp, g = (np.asarray(a, float).copy() for a in (dR, dp, gravity))
    C = np.asarray(preint_cov, float)
    dt = float(dt)
    p = float(np.clip(p_slip, 1e-6, 1 - 1e-6))
    comps = [Component(np.zeros(3), np.eye(3) * s ** 2 + C) for s in (sigma_stick, sigma_slip)]

    def residual(xs):
        return preintegrated_foothold_residual(xs[0], xs[1], xs[2], f, dt, dR, dp, g)

    return max_mixture_factor([key_pose, key_vel, key_foothold], residual, comps, [1 - p, p],
                              kinds=["pose3", "vector", "vector"])
