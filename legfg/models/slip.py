"""Dimensionless SLIP (spring-loaded inverted pendulum) models, seed 000 eqs. (1)-(15).

Every function is a pure function of numpy arrays and returns its value together with its
analytic Jacobians.  All functions broadcast over leading batch dimensions: a state is an array
of shape ``(..., 4)`` and a Jacobian has shape ``(..., 4, 4)``; scalars may be passed for the
parameters or arrays broadcastable to the batch shape.  The EKF (``legfg.filters``) and the
GTSAM factors (``legfg.factors``) call these same functions, so filter and smoother see
identical physics.

Units (seed 000): lengths are divided by the leg rest length rho0, time by sqrt(rho0/g).  The
dimensionless spring constant is ``k = k_phys*rho0/(m*g)`` and the damping
``c = (d/m)*sqrt(rho0/g)``.

Coordinates
-----------
Stance state ``X_s = [theta, theta_dot, rho, rho_dot]``: leg angle from the vertical (positive
when the body is ahead of the foot), its rate, leg length and its rate.  The body is at
``y = y_foot + rho*sin(theta)``, ``z = rho*cos(theta)``.

Flight state ``X_f = [y, y_dot, z, z_dot]``: horizontal position (relative to the last foot
point), horizontal velocity, height and vertical velocity.
"""

from __future__ import annotations

import numpy as np

STANCE_NAMES = ("theta", "theta_dot", "rho", "rho_dot")
FLIGHT_NAMES = ("y", "y_dot", "z", "z_dot")


def _stack_jac(rows: list[list[np.ndarray | float]], shape: tuple[int, ...]) -> np.ndarray:
    """Assemble a Jacobian of shape ``shape + (len(rows), len(rows[0]))`` from row lists."""
    out = np.empty(shape + (len(rows), len(rows[0])))
    for i, row in enumerate(rows):
        for j, v in enumerate(row):
            out[..., i, j] = v
    return out


# --------------------------------------------------------------------------------------------
# Continuous dynamics
# --------------------------------------------------------------------------------------------
def stance_dynamics(x: np.ndarray, k, c=0.0, rho_r=1.0) -> tuple[np.ndarray, np.ndarray]:
    """Stance vector field, seed 000 eq. (2) with damping ``c`` and rest length ``rho_r``.

    ``theta_ddot = -2 rho_dot theta_dot / rho + sin(theta) / rho``
    ``rho_ddot = rho theta_dot^2 - cos(theta) - k (rho - rho_r) - c rho_dot``

    Returns ``(x_dot, d x_dot / d x)``.
    """
    x = np.asarray(x, dtype=float)
    th, thd, r, rd = np.moveaxis(x, -1, 0)
    s, co = np.sin(th), np.cos(th)
    thdd = -2.0 * rd * thd / r + s / r
    rdd = r * thd**2 - co - k * (r - rho_r) - c * rd
    xdot = np.stack([thd, thdd, rd, rdd + 0.0 * th], axis=-1)
    one, zero = np.ones_like(th), np.zeros_like(th)
    J = _stack_jac(
        [
            [zero, one, zero, zero],
            [co / r, -2.0 * rd / r, (2.0 * rd * thd - s) / r**2, -2.0 * thd / r],
            [zero, zero, zero, one],
            [s, 2.0 * r * thd, thd**2 - k + zero, -c + zero],
        ],
        th.shape,
    )
    return xdot, J


def leg_force(x: np.ndarray, k, c=0.0, rho_r=1.0) -> np.ndarray:
    """Axial leg force per unit weight, ``k (rho_r - rho) - c rho_dot``; liftoff when it hits 0."""
    x = np.asarray(x, dtype=float)
    return k * (rho_r - x[..., 2]) - c * x[..., 3]


# --------------------------------------------------------------------------------------------
# Discrete motion models
# --------------------------------------------------------------------------------------------
def flight_predict(x: np.ndarray, dt) -> tuple[np.ndarray, np.ndarray]:
    """Exact ballistic flight over ``dt``, seed 000 eq. (5): ``X_n = Phi X_{n-1} + u``."""
    x = np.asarray(x, dtype=float)
    dt = np.asarray(dt, dtype=float)
    y, yd, z, zd = np.moveaxis(x, -1, 0)
    out = np.stack([y + dt * yd, yd + 0.0 * dt, z + dt * zd - 0.5 * dt**2, zd - dt], axis=-1)
    shape = out.shape[:-1]
    Phi = np.zeros(shape + (4, 4))
    Phi[..., 0, 0] = Phi[..., 1, 1] = Phi[..., 2, 2] = Phi[..., 3, 3] = 1.0
    Phi[..., 0, 1] = dt
    Phi[..., 2, 3] = dt
    return out, Phi


def flight_propagate_cov(P: np.ndarray, dt) -> np.ndarray:
    """``Phi P Phi^T`` for the flight transition matrix of eq. (5), using its structure
    (``Phi = I + dt (e0 e1^T + e2 e3^T)``): row then column operations instead of two
    dense products, which matters when many flight samples are propagated at once."""
    P = np.asarray(P, dtype=float)
    d = np.asarray(dt, dtype=float)[..., None]
    A = P.copy()
    A[..., 0, :] += d * P[..., 1, :]
    A[..., 2, :] += d * P[..., 3, :]
    B = A.copy()
    B[..., :, 0] += d * A[..., :, 1]
    B[..., :, 2] += d * A[..., :, 3]
    return B


def cam_predict(x: np.ndarray, dt, k, c=0.0, rho_r=1.0) -> tuple[np.ndarray, np.ndarray]:
    """Constant-acceleration stance model (CAM), seed 000 eq. (6).

    ``X_n = Phi X_{n-1} + G a(X_{n-1})`` with ``a = [theta_ddot, rho_ddot]`` from eq. (2) held
    over the period and ``G = [[dt^2/2, 0], [dt, 0], [0, dt^2/2], [0, dt]]``.  The Jacobian is
    the full ``Phi + G da/dX`` (with ``Phi`` alone CAM diverges more as frequency rises, the
    opposite of seed 000's Fig. 3; see SLIP_EQUATIONS.md).
    """
    x = np.asarray(x, dtype=float)
    dt = np.asarray(dt, dtype=float)
    xdot, A = stance_dynamics(x, k, c, rho_r)
    thdd, rdd = xdot[..., 1], xdot[..., 3]
    th, thd, r, rd = np.moveaxis(x, -1, 0)
    h2 = 0.5 * dt**2
    out = np.stack(
        [th + dt * thd + h2 * thdd, thd + dt * thdd, r + dt * rd + h2 * rdd, rd + dt * rdd],
        axis=-1,
    )
    shape = out.shape[:-1]
    dt_b = np.broadcast_to(dt, shape)[..., None]
    h2_b = np.broadcast_to(h2, shape)[..., None]
    J = np.zeros(shape + (4, 4))
    J[..., 0, 0] = J[..., 1, 1] = J[..., 2, 2] = J[..., 3, 3] = 1.0
    J[..., 0, 1] = dt
    J[..., 2, 3] = dt
    J[..., 0, :] += h2_b * A[..., 1, :]
    J[..., 1, :] += dt_b * A[..., 1, :]
    J[..., 2, :] += h2_b * A[..., 3, :]
    J[..., 3, :] += dt_b * A[..., 3, :]
    return out, J


def aam_predict(x: np.ndarray, dt, k, c=0.0, rho_r=1.0) -> tuple[np.ndarray, np.ndarray]:
    """Approximate analytic stance model (AAM), seed 000 eqs. (7)-(15), damped extension.

    The radial equation is linearised about the current state ``X0`` (first-order expansion of
    ``p^2/rho^3`` about ``rho0``, ``cos(theta) ~ 1``, angular momentum ``p = rho0^2 theta_dot0``
    held constant): ``rho'' + c rho' + w0^2 rho = F`` with ``w0^2 = k + 3 p^2/rho0^4`` and
    ``F = k rho_r - 1 + 4 p^2/rho0^3`` (eqs. (9)-(10)).  With ``sigma = c/2`` and
    ``wd = sqrt(w0^2 - sigma^2)``::

        rho(t)       = F/w0^2 + e^{-sigma t} (A cos wd t + B sin wd t)
        A = rho0 - F/w0^2,  B = (rho_dot0 + sigma A)/wd
        theta_dot(t) = 3p/rho0^2 - 2p rho(t)/rho0^3
        theta(t)     = theta0 + (3p/rho0^2 - 2pF/(w0^2 rho0^3)) t - (2p/rho0^3) I(t)

    with ``I(t)`` the integral of the oscillating part of ``rho``.  For ``c = 0`` this is the
    paper's eqs. (7)-(8) exactly: ``A cos + B sin`` equals ``M cos(w0 t + phi)`` with
    ``M = sqrt(A^2+B^2)``, ``phi = atan2(-B, A)`` (eq. (12), the atan2 form), written without the
    polar angle so the Jacobian is smooth.  Requires an underdamped leg, ``c^2 < 4 w0^2``.

    Returns ``(X(dt), dX(dt)/dX0)`` with the Jacobian derived analytically by the chain rule.
    """
    x = np.asarray(x, dtype=float)
    t = np.asarray(dt, dtype=float)
    th0, thd0, r0, rd0 = np.moveaxis(x, -1, 0)
    zero = np.zeros_like(th0 + t + np.asarray(k, dtype=float) + np.asarray(c, dtype=float))
    sig = 0.5 * np.asarray(c, dtype=float) + zero
    th0, thd0, r0, rd0 = th0 + zero, thd0 + zero, r0 + zero, rd0 + zero
    # d/d(theta_dot0, rho0, rho_dot0) of each intermediate, as 3-vectors in the last axis.
    e_thd = np.stack([1.0 + zero, zero, zero], -1)
    e_r = np.stack([zero, 1.0 + zero, zero], -1)
    e_rd = np.stack([zero, zero, 1.0 + zero], -1)

    p = r0**2 * thd0
    dp = (r0**2)[..., None] * e_thd + (2 * r0 * thd0)[..., None] * e_r
    W = k + 3 * p**2 / r0**4
    dW = (6 * p / r0**4)[..., None] * dp + (-12 * p**2 / r0**5)[..., None] * e_r
    F = k * rho_r - 1 + 4 * p**2 / r0**3
    dF = (8 * p / r0**3)[..., None] * dp + (-12 * p**2 / r0**4)[..., None] * e_r
    q = F / W
    dq = (dF - q[..., None] * dW) / W[..., None]
    A = r0 - q
    dA = e_r - dq
    wd = np.sqrt(W - sig**2)
    dwd = dW / (2 * wd)[..., None]
    B = (rd0 + sig * A) / wd
    sigx = sig[..., None]
    dB = (e_rd + sigx * dA) / wd[..., None] - (B / wd)[..., None] * dwd
    E = np.exp(-sig * t)
    C, S = np.cos(wd * t), np.sin(wd * t)
    tt = (t + zero)[..., None]
    dC = -(S[..., None] * tt) * dwd
    dS = (C[..., None] * tt) * dwd
    Ex = E[..., None]

    rho = q + E * (A * C + B * S)
    drho = dq + Ex * (
        dA * C[..., None] + A[..., None] * dC + dB * S[..., None] + B[..., None] * dS
    )
    P1 = wd * B - sig * A
    P2 = wd * A + sig * B
    dP1 = dwd * B[..., None] + wd[..., None] * dB - sigx * dA
    dP2 = dwd * A[..., None] + wd[..., None] * dA + sigx * dB
    rhod = E * (P1 * C - P2 * S)
    drhod = Ex * (dP1 * C[..., None] + P1[..., None] * dC - dP2 * S[..., None] - P2[..., None] * dS)

    a = 3 * p / r0**2
    da = (3 / r0**2)[..., None] * dp + (-6 * p / r0**3)[..., None] * e_r
    b = 2 * p / r0**3
    db = (2 / r0**3)[..., None] * dp + (-6 * p / r0**4)[..., None] * e_r
    thd = a - b * rho
    dthd = da - db * rho[..., None] - b[..., None] * drho

    G1 = -sig * C + wd * S
    G2 = sig * S + wd * C
    N = E * (A * G1 - B * G2) + sig * A + wd * B
    dG1 = -sigx * dC + dwd * S[..., None] + wd[..., None] * dS
    dG2 = sigx * dS + dwd * C[..., None] + wd[..., None] * dC
    dN = (
        Ex * (dA * G1[..., None] + A[..., None] * dG1 - dB * G2[..., None] - B[..., None] * dG2)
        + sigx * dA
        + dwd * B[..., None]
        + wd[..., None] * dB
    )
    integ = N / W
    dinteg = (dN - integ[..., None] * dW) / W[..., None]
    th = th0 + (a - b * q) * t - b * integ
    dth = tt * (da - db * q[..., None] - b[..., None] * dq) - db * integ[..., None] - (
        b[..., None] * dinteg
    )

    out = np.stack([th, thd, rho, rhod], axis=-1)
    J = np.zeros(out.shape + (4,))
    J[..., 0, 0] = 1.0
    J[..., 0, 1:] = dth
    J[..., 1, 1:] = dthd
    J[..., 2, 1:] = drho
    J[..., 3, 1:] = drhod
    return out, J


# --------------------------------------------------------------------------------------------
# Coordinate changes between flight and stance
# --------------------------------------------------------------------------------------------
def stance_to_flight(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Stance ``[theta, theta_dot, rho, rho_dot]`` to flight ``[y, y_dot, z, z_dot]``.

    ``y = rho sin(theta)`` (relative to the foot), ``z = rho cos(theta)``,
    ``y_dot = rho_dot sin(theta) + rho theta_dot cos(theta)``,
    ``z_dot = rho_dot cos(theta) - rho theta_dot sin(theta)``.  Used at liftoff.
    """
    x = np.asarray(x, dtype=float)
    th, thd, r, rd = np.moveaxis(x, -1, 0)
    s, co = np.sin(th), np.cos(th)
    out = np.stack([r * s, rd * s + r * thd * co, r * co, rd * co - r * thd * s], axis=-1)
    zero = np.zeros_like(th)
    J = _stack_jac(
        [
            [r * co, zero, s, zero],
            [rd * co - r * thd * s, r * co, thd * co, s],
            [-r * s, zero, co, zero],
            [-rd * s - r * thd * co, -r * s, -thd * s, co],
        ],
        th.shape,
    )
    return out, J


def flight_to_stance(x: np.ndarray, theta) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flight state to stance state at touchdown with the leg at angle ``theta``.

    ``rho = z / cos(theta)``, ``rho_dot = y_dot sin(theta) + z_dot cos(theta)``,
    ``theta_dot = (y_dot cos(theta) - z_dot sin(theta)) / rho``.  The horizontal position ``y``
    does not enter (it fixes the new foot point).  Returns ``(X_s, dX_s/dX_f, dX_s/dtheta)``.
    """
    x = np.asarray(x, dtype=float)
    th = np.asarray(theta, dtype=float) + np.zeros(x.shape[:-1])
    _, yd, z, zd = np.moveaxis(x, -1, 0)
    s, co = np.sin(th), np.cos(th)
    r = z / co
    vt = yd * co - zd * s  # tangential speed rho*theta_dot
    thd = vt / r
    rd = yd * s + zd * co
    out = np.stack([th, thd, r, rd], axis=-1)
    zero = np.zeros_like(th)
    # d rho: dz = 1/co, dth = z s/co^2 ; d thd = vt/r: d/dyd = co/r, d/dzd = -s/r,
    # d/dz = -vt/(r^2 co), d/dth = (-yd s - zd co)/r - vt z s/(r^2 co^2)
    Jx = _stack_jac(
        [
            [zero, zero, zero, zero],
            [zero, co / r, -vt / (r**2 * co), -s / r],
            [zero, zero, 1.0 / co, zero],
            [zero, s, zero, co],
        ],
        th.shape,
    )
    dr_dth = z * s / co**2
    Jth = np.stack([1.0 + zero, (-rd) / r - vt * dr_dth / r**2, dr_dth, vt], axis=-1)
    return out, Jx, Jth


# --------------------------------------------------------------------------------------------
# Sensor models
# --------------------------------------------------------------------------------------------
#: stance-state components each sensor suite measures (seed 000): OSM the full state, RSM the
#: leg angle and its rate; ESM adds the leg length at touchdown, ESMt also the time of flight.
OSM = (0, 1, 2, 3)
RSM = (0, 1)
ESM_TOUCHDOWN = (0, 1, 2)


def state_measurement(x: np.ndarray, components) -> tuple[np.ndarray, np.ndarray]:
    """Linear sensor model ``z = H x`` selecting stance-state ``components`` (OSM, RSM, the
    ESM touchdown leg length).  Returns ``(z, H)`` with ``H`` of shape ``(..., m, 4)``."""
    x = np.asarray(x, dtype=float)
    idx = np.asarray(components, dtype=int)
    H = np.zeros(x.shape[:-1] + (idx.size, 4))
    H[..., np.arange(idx.size), idx] = 1.0
    return x[..., idx], H


def time_of_flight(x_td: np.ndarray, z_lo) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time of flight predicted from the stance state at touchdown (ESMt sensor).

    ``t_f = -zd_td + sqrt(zd_td^2 + 2 (z_td - z_lo))`` with ``z_td = rho cos(theta)``,
    ``zd_td = rho_dot cos(theta) - rho theta_dot sin(theta)`` and ``z_lo`` the liftoff height.
    Exact for ballistic flight.  Returns ``(t_f, dt_f/dX_td, dt_f/dz_lo)``.
    """
    x_td = np.asarray(x_td, dtype=float)
    th, thd, r, rd = np.moveaxis(x_td, -1, 0)
    s, co = np.sin(th), np.cos(th)
    z = r * co
    zd = rd * co - r * thd * s
    Sq = np.sqrt(zd**2 + 2.0 * (z - z_lo))
    tf = -zd + Sq
    dz = np.stack([-r * s, 0.0 * th, co, 0.0 * th], -1)
    dzd = np.stack([-rd * s - r * thd * co, -r * s, -thd * s, co], -1)
    J = (-1.0 + zd / Sq)[..., None] * dzd + (1.0 / Sq)[..., None] * dz
    return tf, J, -1.0 / Sq


def cartesian_velocity_height(x: np.ndarray, stance) -> tuple[np.ndarray, np.ndarray]:
    """The evaluated quantities of seed 000's metrics, ``c = [y_dot, z, z_dot]``.

    ``stance`` (bool, broadcastable) tells whether ``x`` is a stance or a flight state.
    Returns ``(c, dc/dx)`` with shapes ``(..., 3)`` and ``(..., 3, 4)``.
    """
    x = np.asarray(x, dtype=float)
    stance = np.asarray(stance, dtype=bool)
    if not stance.any():  # flight states are already Cartesian
        return x[..., 1:].copy(), np.broadcast_to(np.eye(4)[1:], x.shape[:-1] + (3, 4)).copy()
    f, Jf = stance_to_flight(x)
    sel = stance[..., None]
    c = np.where(sel, f, x)[..., 1:]
    eye = np.broadcast_to(np.eye(4), Jf.shape)
    J = np.where(sel[..., None], Jf, eye)[..., 1:, :]
    return c, J
