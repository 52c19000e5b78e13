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

import math

import numpy as np

from legfg.errors import InvalidParameterError
from legfg.validation import check_number

STANCE_NAMES = ("theta", "theta_dot", "rho", "rho_dot")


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


def liftoff_condition(x: np.ndarray, k: float, c: float, rho_lo: float,
                      log_k: bool = False) -> tuple[float, np.ndarray, np.ndarray, float]:
    """The liftoff condition, a zero leg force (:func:`leg_force`), at stance state ``x``:
    ``(force, J_x (4,), J_p (2,), rate)`` with ``J_p`` its derivative in ``(k, c)``, or in
    ``(log k, c)`` with ``log_k``, and ``rate`` its time derivative along the stance's motion
    where it vanishes (``-k rho_dot - c rho_ddot``, ``rho_ddot = rho theta_dot^2 - cos
    theta``): what a time error of the event moves it by."""
    th, thd, rho, rd = (float(v) for v in x)
    force = float(leg_force(x, k, c, rho_lo))
    Jx = np.array([0.0, 0.0, -k, -c])
    Jp = np.array([(rho_lo - rho) * (k if log_k else 1.0), -rd])
    rate = -k * rd - c * (rho * thd * thd - np.cos(th))
    return force, Jx, Jp, rate


#: the sigma of an event condition with an exact stamp (in the condition's units per unit
#: state; the chart changes' 1e-7 of :mod:`legfg.smoothers.slip`): keeps it a Gaussian
EVENT_SIGMA_FLOOR = 1e-7


def check_event_time_sigma(value, field: str = "event_time_sigma") -> None:
    """A stamp accuracy is finite and >= 0 (``None``, the event conditions off, passes)."""
    if value is not None and not (np.isfinite(value) and value >= 0):
        raise InvalidParameterError(f"must be >= 0 or None, got {value!r}", field=field)


#: how event frames are stamped: "exact" (at the event instant) or "sample" (at the first
#: sampling instant at or after it, with the leg readings latched at the event: a
#: detector that only runs at the sampling rate)
EVENT_STAMPS = ("exact", "sample")


def check_leg(k, c, **rest_lengths) -> tuple[float, float]:
    """``(k, c)`` of a SLIP leg as floats, checked: a spring ``k > 0``, an under-damped
    ``0 <= c, c^2 < 4k``, and each rest length given by name (None: not given) in (0, 2);
    else :class:`~legfg.errors.InvalidParameterError` naming the field."""
    k = check_number(k, "k", lambda v: v > 0, "must be > 0")
    c = check_number(c, "c", lambda v: 0 <= v and v * v < 4 * k, "must satisfy 0 <= c, c^2 < 4k")
    for name, v in rest_lengths.items():
        if v is not None:
            check_number(v, name, lambda v: 0 < v < 2, "must be in (0, 2)")
    return k, c


def check_event_stamps(value, field: str = "event_stamps") -> None:
    if value not in EVENT_STAMPS:
        raise InvalidParameterError(f"must be one of {EVENT_STAMPS}, got {value!r}",
                                    field=field)


def event_time(t_stamp, t_prev, T, stamps: str = "exact"):
    """The time an event frame stamped ``t_stamp`` refers to, and its standard deviation.

    ``"exact"``: ``(t_stamp, 0)``.  ``"sample"``: the event happened after the previous
    frame (``t_prev``) and at most one period ``T`` before its stamp, uniformly as far as
    the estimator knows: the middle of ``(max(t_prev, t_stamp - T), t_stamp]`` and a
    uniform's sigma, its width over ``sqrt(12)``.  Batched over arrays."""
    t_stamp = np.asarray(t_stamp, dtype=float)
    if stamps == "exact":
        return t_stamp, np.zeros_like(t_stamp)
    check_event_stamps(stamps)
    lo = np.minimum(np.maximum(np.asarray(t_prev, dtype=float), t_stamp - T), t_stamp)
    return 0.5 * (lo + t_stamp), (t_stamp - lo) / np.sqrt(12.0)


def reading_rates(x: np.ndarray, channels, k, c=0.0, rho_r=1.0, rho_lo=None) -> np.ndarray:
    """``d/dt`` of the stance readings ``channels`` (indices into ``x``: theta, theta_dot,
    rho, rho_dot) along the stance motion at ``x``, with the rest length of ``x``'s half
    (:func:`rest_length`): how fast a reading latched at an event moves away from the state
    at a time off the event.  Batched over ``x``'s leading axes."""
    x = np.asarray(x, dtype=float)
    rest = rest_length(x, rho_r, rho_r if rho_lo is None else rho_lo)
    xdot, _ = stance_dynamics(x, k, c, rest)
    return xdot[..., list(channels)]


def event_force_variance(x: np.ndarray, time_sigma, k, c=0.0, rest=1.0) -> np.ndarray:
    """The variance an event placed ``time_sigma`` off its own time (a uniform error, as
    :func:`event_time` gives) adds to ``rho_dot`` at the stance state ``x`` there: over the
    time error one phase has the leg force and the other not, ``F0 + F1 s`` after the event
    (``F0`` :func:`leg_force`, ``F1`` its rate ``-k rho_dot - c rho_ddot``), so the radial
    velocity is off by ``F0 e + F1 e^2 / 2`` for an error ``e``, whose variance is ``F0^2
    sigma^2 + F1^2 (9/5) sigma^4 / 4`` for a uniform ``e`` (``E e^4 = 9/5 sigma^4``).
    (The leg acts along itself only: the leg angle's motion is the same in both phases.)"""
    x = np.asarray(x, dtype=float)
    f0 = leg_force(x, k, c, rest)
    xdot, _ = stance_dynamics(x, k, c, rest)
    f1 = -k * x[..., 3] - c * xdot[..., 3]
    s2 = np.asarray(time_sigma, dtype=float) ** 2
    return f0**2 * s2 + f1**2 * 0.45 * s2**2


def event_condition_sigma(rate: float, time_sigma: float, floor: float) -> float:
    """Sigma of an event condition ``h(x(t_event)) = 0`` whose event time is known to
    ``time_sigma``: a time error ``dt`` moves ``h`` by ``rate * dt`` (``rate = dh/dt`` at
    the event), so the sigma is ``|rate| time_sigma``, at least ``floor`` (an exact time)."""
    check_event_time_sigma(time_sigma, "time_sigma")
    return max(abs(float(rate)) * float(time_sigma), float(floor))


def touchdown_rate(x_stance: np.ndarray, x_flight: np.ndarray) -> float:
    """The rate at which a stamp error moves the touchdown condition ``rho = rho_r``: after
    the event the leg shortens at ``rho_dot``, before it the stance chart's leg length of
    the flight state (``z / cos theta``) moves at ``z_dot / cos theta``; the RMS of the two
    (an error is as likely early as late)."""
    after = float(x_stance[3])
    before = float(x_flight[3]) / np.cos(float(x_stance[0]))
    return float(np.sqrt(0.5 * (after * after + before * before)))


def rest_length(x: np.ndarray, rho_r, rho_lo) -> np.ndarray:
    """The leg's rest length at stance state ``x``: ``rho_r`` while compressing
    (``rho_dot < 0``), ``rho_lo`` while extending."""
    return np.where(np.asarray(x)[..., 3] < 0, rho_r, rho_lo)


# --------------------------------------------------------------------------------------------
# Discrete motion models
# --------------------------------------------------------------------------------------------
# Every stance model takes ``(x, dt, k, c, rho_r, rho_lo=None)``: with ``rho_lo`` the rest
# length is ``rho_r`` while compressing and ``rho_lo`` while extending; the AAM and CAM pick
# one for the whole step from the starting state (:func:`rest_length`), RK4 switches where
# the leg's motion reverses within the step.
def flight_predict(x: np.ndarray, dt) -> tuple[np.ndarray, np.ndarray]:
    """Exact ballistic flight over ``dt``, seed 000 eq. (5): ``X_n = Phi X_{n-1} + u``."""
    x = np.asarray(x, dtype=float)
    if x.ndim == 1 and np.ndim(dt) == 0:  # one state
        d = float(dt)
        y, yd, z, zd = (float(v) for v in x)
        Phi = np.eye(4)
        Phi[0, 1] = Phi[2, 3] = d
        return np.array([y + d * yd, yd, z + d * zd - 0.5 * d * d, zd - d]), Phi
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


def cam_predict(x: np.ndarray, dt, k, c=0.0, rho_r=1.0,
                rho_lo=None) -> tuple[np.ndarray, np.ndarray]:
    """Constant-acceleration stance model (CAM), seed 000 eq. (6).

    ``X_n = Phi X_{n-1} + G a(X_{n-1})`` with ``a = [theta_ddot, rho_ddot]`` from eq. (2) held
    over the period and ``G = [[dt^2/2, 0], [dt, 0], [0, dt^2/2], [0, dt]]``.  The Jacobian is
    the full ``Phi + G da/dX`` (with ``Phi`` alone CAM diverges more as frequency rises, the
    opposite of seed 000's Fig. 3; see SLIP_EQUATIONS.md).
    """
    x = np.asarray(x, dtype=float)
    dt = np.asarray(dt, dtype=float)
    if rho_lo is not None:
        rho_r = rest_length(x, rho_r, rho_lo)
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


def _stance_param_jacobian(x: np.ndarray, k, rho_r) -> np.ndarray:
    """``d x_dot / d (k, c, rho_r)`` of :func:`stance_dynamics`, shape ``(..., 4, 3)``."""
    x = np.asarray(x, dtype=float)
    B = np.zeros(x.shape + (3,))
    B[..., 3, 0] = -(x[..., 2] - rho_r)
    B[..., 3, 1] = -x[..., 3]
    B[..., 3, 2] = k
    return B


RK4_MAX_STEP = 0.15  # largest sqrt(k) * h of one RK4 sub-step (phase advance, radians)


def rk4_substeps(dt, k) -> int:
    """The number of RK4 sub-steps :func:`rk4_predict` takes over ``dt`` at spring ``k``."""
    return max(1, int(np.ceil(np.max(np.sqrt(np.asarray(k, dtype=float))
                                      * np.abs(np.asarray(dt, dtype=float))) / RK4_MAX_STEP)))


def rk4_predict(x: np.ndarray, dt, k, c=0.0, rho_r=1.0, rho_lo=None, params: bool = False,
                substeps: int | None = None):
    """The exact stance dynamics (:func:`stance_dynamics`) integrated by classical
    Runge-Kutta over ``dt``, in equal sub-steps of at most ``RK4_MAX_STEP / sqrt(k)``
    (relative error ~1e-7 per sub-step): a stance model without the AAM's approximations
    (constant angular momentum, ``cos(theta) ~ 1``, linearised ``p^2 / rho^3``), for
    identifying the leg's parameters without the model's bias.  With ``rho_lo`` the rest
    length switches from ``rho_r`` to ``rho_lo`` where ``rho_dot`` turns non-negative: a
    step that starts compressing and ends extending is split at that time (found by
    Newton's method on the compressing flow's ``rho_dot``), each piece in ``substeps``
    sub-steps, and its Jacobians follow the split time (the implicit function theorem: in
    the limit, the switch's saltation matrix).  (Until 2026-12-18 the switch was made stage by stage
    inside the crossing step: errors up to 2.5e-2 in rho_dot at 200 Hz, k ~ 100, a 6 %
    longer leg, larger than the sensors' noise and different at every stride.)  The
    parameter Jacobian's third column is then the derivative with respect to ``rho_r``.

    Returns ``(X(dt), dX(dt)/dX0)``, and with ``params=True`` also ``dX(dt)/d(k, c,
    rho_r)``: the exact derivatives of the discrete map (chain rule through the stages).
    ``substeps`` fixes the number of sub-steps (default :func:`rk4_substeps`, which depends
    on ``k``: a caller estimating ``k`` fixes it, so that the map is smooth in ``k``).
    """
    x = np.asarray(x, dtype=float)
    dt_arr = np.asarray(dt, dtype=float)
    n = rk4_substeps(dt, k) if substeps is None else int(substeps)
    if n < 1:
        raise ValueError(f"substeps must be >= 1, got {substeps!r}")
    if x.ndim == 1 and all(np.ndim(v) == 0 for v in (dt, k, c, rho_r, rho_lo)):
        return _rk4_scalar(x, float(dt), n, float(k), float(c), float(rho_r),
                           None if rho_lo is None else float(rho_lo), params)
    h = (dt_arr / n)[..., None, None]
    shape = np.broadcast_shapes(x.shape[:-1], np.shape(dt), np.shape(k), np.shape(c),
                                np.shape(rho_r))
    x = np.broadcast_to(x, shape + (4,)).copy()
    eye = np.broadcast_to(np.eye(4), shape + (4, 4))

    def rr(y):
        return rho_r if rho_lo is None else rest_length(y, rho_r, rho_lo)

    def f(y):
        return stance_dynamics(y, k, c, rr(y))

    def B(y):
        out = _stance_param_jacobian(y, k, rr(y))
        if rho_lo is not None:
            out[..., 3, 2] *= y[..., 3] < 0
        return out

    out = _rk4_chain(x, n, h, h[..., 0], f, B, eye, params)
    if rho_lo is None:
        return out
    # every step that starts compressing goes through the scalar path, which splits it at
    # the bottom if it crosses it (the stage-wise result above cannot tell: with rho_lo <
    # rho_r it can end compressing where the compressing flow does not)
    dts, ks, cs, rrs, rls = (np.broadcast_to(np.asarray(v, dtype=float), shape)
                             for v in (dt, k, c, rho_r, rho_lo))
    # (finite rows only: a diverged state propagates NaN here, as the rest of this path)
    finite = np.isfinite(x).all(-1) & np.isfinite(dts) & np.isfinite(ks) & np.isfinite(cs)
    for idx in zip(*np.nonzero((x[..., 3] < 0) & (rrs != rls) & finite)):
        try:
            one = _rk4_scalar(x[idx], float(dts[idx]), n, float(ks[idx]), float(cs[idx]),
                              float(rrs[idx]), float(rls[idx]), params)
        except (ValueError, ArithmeticError):  # diverged inside (math: inf): NaN, as numpy
            one = [np.full_like(a[idx], np.nan) for a in out]
        for a, b in zip(out, one):
            a[idx] = b
    return out


def _rk4_scalar(x, dt, n, k, c, rho_r, rho_lo, params):
    """One state over ``dt`` in ``n`` sub-steps, split at the bottom of the stance when the
    step crosses it (see :func:`rk4_predict`).  The split time ``tau`` solves
    ``rho_dot(Psi_c(x, tau)) = 0`` for the compressing piece's discrete map ``Psi_c``; the
    result ``Psi_e(Psi_c(x, tau), dt - tau)`` is differentiated exactly, ``tau`` by the
    implicit function theorem (the discrete maps' own duration derivatives, so that the
    Jacobians equal the map's central differences)."""
    if rho_lo is None or rho_lo == rho_r or not x[3] < 0:
        return _rk4_one(x, dt / n, n, k, c, rho_r, rho_lo, params)
    whole = _rk4_one(x, dt / n, n, k, c, rho_r, None, params)  # compressing throughout
    if whole[0][3] < 0 or not dt > 0:
        return whole
    # Newton on the compressing map's rho_dot(tau) = 0 from the secant's guess, kept inside
    # the bracket [lo, hi] (rho_dot < 0 at lo, >= 0 at hi) and bisecting when it leaves it
    lo, hi = 0.0, dt
    tau = dt * (-x[3]) / (whole[0][3] - x[3])
    for _ in range(100):
        y, _, Dh = _rk4_one(x, tau / n, n, k, c, rho_r, None, False, duration=True)
        if y[3] < 0:
            lo = tau
        else:
            hi = tau
        slope = Dh[3] / n
        new = tau - y[3] / slope if slope > 0 else np.nan
        if not lo < new < hi:
            new = 0.5 * (lo + hi)
        if abs(new - tau) <= 1e-13 * dt or hi - lo <= 1e-13 * dt:
            tau = new
            break
        tau = new
    first = _rk4_one(x, tau / n, n, k, c, rho_r, None, params, duration=True)
    y, J1, D1 = first[0], first[1], first[-1] / n  # D1: d y / d tau
    second = _rk4_one(y, (dt - tau) / n, n, k, c, rho_lo, None, params, duration=True)
    X, J2, D2 = second[0], second[1], second[-1] / n  # D2: d X / d (dt - tau)
    g = D1[3]  # d rho_dot / d tau at the split
    dtau_dx = -J1[3] / g
    J = J2 @ (J1 + np.outer(D1, dtau_dx)) - np.outer(D2, dtau_dx)
    if not params:
        return X, J
    Jp1, Jp2 = first[2], second[2].copy()
    Jp2[:, 2] = 0.0  # rho_r does not act on the extending piece (its rest length is rho_lo)
    dtau_dp = -Jp1[3] / g
    Jp = J2 @ (Jp1 + np.outer(D1, dtau_dp)) + Jp2 - np.outer(D2, dtau_dp)
    return X, J, Jp


def _rk4_chain(x, n, h, hv, f, B, eye, params, duration=False):
    """``n`` RK4 sub-steps of ``x_dot = f(x)`` with the Jacobians by the chain rule through
    the stages: ``f(y) -> (x_dot, d x_dot / d y)``, ``B(y)``: ``d x_dot / d params``.  ``h``
    multiplies matrices, ``hv`` vectors (the same sub-step, shaped for each).  With
    ``duration``, the derivative of the result with respect to the sub-step ``h`` is
    appended (the discrete map's own, so that a map split at a time found from it stays
    exactly differentiable)."""
    J = eye.copy()
    Jp = np.zeros(eye.shape[:-1] + (3,))
    D = np.zeros(np.shape(x))
    for _ in range(n):
        k1, A1 = f(x)
        x2 = x + 0.5 * hv * k1
        k2, A2 = f(x2)
        x3 = x + 0.5 * hv * k2
        k3, A3 = f(x3)
        x4 = x + hv * k3
        k4, A4 = f(x4)
        S2 = A2 @ (eye + 0.5 * h * A1)
        S3 = A3 @ (eye + 0.5 * h * S2)
        S4 = A4 @ (eye + h * S3)
        step = eye + (h / 6.0) * (A1 + 2 * S2 + 2 * S3 + S4)
        if params:
            P1 = B(x)
            P2 = B(x2) + A2 @ (0.5 * h * P1)
            P3 = B(x3) + A3 @ (0.5 * h * P2)
            P4 = B(x4) + A4 @ (h * P3)
            Jp = step @ Jp + (h / 6.0) * (P1 + 2 * P2 + 2 * P3 + P4)
        if duration:  # d(this sub-step)/dh at its start, then carried by the step
            d2 = _mv(A2, 0.5 * k1)
            d3 = _mv(A3, 0.5 * k2 + 0.5 * hv * d2)
            d4 = _mv(A4, k3 + hv * d3)
            D = _mv(step, D) + (k1 + 2 * k2 + 2 * k3 + k4) / 6.0 \
                + (hv / 6.0) * (2 * d2 + 2 * d3 + d4)
        J = step @ J
        x = x + (hv / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    out = (x, J, Jp) if params else (x, J)
    return (*out, D) if duration else out


def _mv(A, v):
    return np.einsum("...ij,...j->...i", A, v)


def _rk4_one(x, h, n, k, c, rho_r, rho_lo, params, duration=False):
    """:func:`rk4_predict` for one state (plain floats for the vector field, 4x4 numpy
    products for the Jacobians; about 15x faster than the batched path on one state)."""
    sin, cos = math.sin, math.cos

    def f(y):
        th, thd, r, rd = y
        rr = rho_r if rho_lo is None or rd < 0 else rho_lo
        s, co = sin(th), cos(th)
        xd = np.array([thd, (-2.0 * rd * thd + s) / r, rd,
                       r * thd * thd - co - k * (r - rr) - c * rd])
        A = np.array([[0.0, 1.0, 0.0, 0.0],
                      [co / r, -2.0 * rd / r, (2.0 * rd * thd - s) / r**2, -2.0 * thd / r],
                      [0.0, 0.0, 0.0, 1.0],
                      [s, 2.0 * r * thd, thd * thd - k, -c]])
        return xd, A

    def B(y):
        compressing = rho_lo is None or y[3] < 0
        out = np.zeros((4, 3))
        out[3] = ((rho_r if compressing else rho_lo) - y[2], -y[3], k if compressing else 0.0)
        return out

    return _rk4_chain(np.array(x, dtype=float), n, h, h, f, B, np.eye(4), params, duration)


def aam_predict(x: np.ndarray, dt, k, c=0.0, rho_r=1.0, rho_lo=None, params: bool = False):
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

    Returns ``(X(dt), dX(dt)/dX0)`` with the Jacobian derived analytically by the chain rule;
    with ``params=True`` also ``dX(dt)/d(k, c, rho_r)`` (shape ``(..., 4, 3)``), by the same
    chain rule (for identifying the leg's parameters, seed 002).
    """
    x = np.asarray(x, dtype=float)
    if rho_lo is not None:
        rho_r = (rho_r if x[3] < 0 else rho_lo) if x.ndim == 1 and np.ndim(rho_r) == 0 \
            and np.ndim(rho_lo) == 0 else rest_length(x, rho_r, rho_lo)
    scalar = x.ndim == 1 and all(np.ndim(v) == 0 for v in (dt, k, c, rho_r))
    if scalar:  # one state: plain floats and the math module (same equations, ~20x faster)
        xp = math
        th0, thd0, r0, rd0 = (float(v) for v in x)
        t, k, c, rho_r = float(dt), float(k), float(c), float(rho_r)
    else:
        xp = np
        zero = np.zeros(np.broadcast_shapes(x.shape[:-1], np.shape(dt), np.shape(k),
                                            np.shape(c), np.shape(rho_r)))
        th0, thd0, r0, rd0 = (v + zero for v in np.moveaxis(x, -1, 0))
        t, k, c, rho_r = (np.asarray(v, dtype=float) + zero for v in (dt, k, c, rho_r))
    sig = 0.5 * c
    p = r0**2 * thd0
    W = k + 3 * p**2 / r0**4
    F = k * rho_r - 1 + 4 * p**2 / r0**3
    q = F / W
    A = r0 - q
    if scalar and not W - sig**2 > 0:  # (the batched path gives NaN)
        raise FloatingPointError(f"AAM: an over-damped leg (c^2 >= 4 w0^2: c={2 * sig:.4g}, "
                                 f"w0^2={W:.4g}) is outside the model's domain")
    wd = xp.sqrt(W - sig**2)
    B = (rd0 + sig * A) / wd
    E = xp.exp(-sig * t)
    C, S = xp.cos(wd * t), xp.sin(wd * t)
    rho = q + E * (A * C + B * S)
    P1, P2 = wd * B - sig * A, wd * A + sig * B
    rhod = E * (P1 * C - P2 * S)
    a, b = 3 * p / r0**2, 2 * p / r0**3
    thd = a - b * rho
    G1, G2 = -sig * C + wd * S, sig * S + wd * C
    N = E * (A * G1 - B * G2) + sig * A + wd * B
    integ = N / W
    th = th0 + (a - b * q) * t - b * integ

    def column(p_i, r_i, rd_i, k_i, sig_i, rr_i):
        """Derivative of (theta, theta_dot, rho, rho_dot) along one input direction, given
        that direction's derivatives of p, rho0, rho_dot0, k, sigma and rho_r (Python 0.0
        where they vanish: those terms are skipped)."""
        W_i = k_i + 6 * p * p_i / r0**4
        F_i = k_i * rho_r + 8 * p * p_i / r0**3
        if r_i:
            W_i = W_i - 12 * p**2 / r0**5
            F_i = F_i - 12 * p**2 / r0**4
        if rr_i:
            F_i = F_i + k * rr_i
        q_i = (F_i - q * W_i) / W
        A_i = r_i - q_i
        wd_i = W_i / (2 * wd) if not sig_i else (W_i - 2 * sig * sig_i) / (2 * wd)
        B_i = (rd_i + sig * A_i + sig_i * A) / wd - B * wd_i / wd
        C_i, S_i = -S * t * wd_i, C * t * wd_i
        rho_i = q_i + E * (A_i * C + A * C_i + B_i * S + B * S_i)
        P1_i = wd_i * B + wd * B_i - sig * A_i - sig_i * A
        P2_i = wd_i * A + wd * A_i + sig * B_i + sig_i * B
        rhod_i = E * (P1_i * C + P1 * C_i - P2_i * S - P2 * S_i)
        G1_i = -sig * C_i + wd_i * S + wd * S_i - sig_i * C
        G2_i = sig * S_i + wd_i * C + wd * C_i + sig_i * S
        N_i = (E * (A_i * G1 + A * G1_i - B_i * G2 - B * G2_i) + sig * A_i + wd_i * B
               + wd * B_i + sig_i * A)
        if sig_i:  # E = exp(-sigma t)
            E_i = -sig_i * t * E
            rho_i = rho_i + E_i * (A * C + B * S)
            rhod_i = rhod_i + E_i * (P1 * C - P2 * S)
            N_i = N_i + E_i * (A * G1 - B * G2)
        a_i = 3 * p_i / r0**2 - r_i * 6 * p / r0**3
        b_i = 2 * p_i / r0**3 - r_i * 6 * p / r0**4
        thd_i = a_i - b_i * rho - b * rho_i
        I_i = (N_i - integ * W_i) / W
        th_i = t * (a_i - b_i * q - b * q_i) - b_i * integ - b * I_i
        return th_i, thd_i, rho_i, rhod_i

    # partial derivatives with respect to (theta_dot0, rho0, rho_dot0), then (k, c, rho_r)
    cols = [column(r0**2, 0.0, 0.0, 0.0, 0.0, 0.0),
            column(2 * r0 * thd0, 1.0, 0.0, 0.0, 0.0, 0.0),
            column(0.0, 0.0, 1.0, 0.0, 0.0, 0.0)]
    pcols = ([column(0.0, 0.0, 0.0, 1.0, 0.0, 0.0), column(0.0, 0.0, 0.0, 0.0, 0.5, 0.0),
              column(0.0, 0.0, 0.0, 0.0, 0.0, 1.0)] if params else [])
    if scalar:
        out = np.array([th, thd, rho, rhod])
        J = np.array([[1.0, cols[0][0], cols[1][0], cols[2][0]],
                      [0.0, cols[0][1], cols[1][1], cols[2][1]],
                      [0.0, cols[0][2], cols[1][2], cols[2][2]],
                      [0.0, cols[0][3], cols[1][3], cols[2][3]]])
        if params:
            return out, J, np.array(pcols, dtype=float).T
        return out, J
    out = np.stack([th, thd, rho, rhod], axis=-1)
    J = np.zeros(out.shape + (4,))
    J[..., 0, 0] = 1.0
    for j, col in enumerate(cols, start=1):
        for row in range(4):
            J[..., row, j] = col[row]
    if params:
        Jp = np.zeros(out.shape + (3,))
        for j, col in enumerate(pcols):
            for row in range(4):
                Jp[..., row, j] = col[row]
        return out, J, Jp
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


def time_of_flight(x_td: np.ndarray, z_lo,
                   extend: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time of flight predicted from the stance state at touchdown (ESMt sensor).

    ``t_f = -zd_td + sqrt(zd_td^2 + 2 (z_td - z_lo))`` with ``z_td = rho cos(theta)``,
    ``zd_td = rho_dot cos(theta) - rho theta_dot sin(theta)`` and ``z_lo`` the liftoff height.
    Exact for ballistic flight.  Returns ``(t_f, dt_f/dX_td, dt_f/dz_lo)``.

    Where ``zd_td^2 + 2 (z_td - z_lo) <= 0`` no ballistic flight from ``z_lo`` reaches the
    touchdown state (its apex is below the liftoff height: a state or a liftoff height far
    off, with noisy sensors): ``t_f`` and the derivatives are NaN there, without a warning,
    for the caller to leave that reading out.  With ``extend`` (a factor, whose error must
    be finite wherever the optimiser looks) the square root is continued as an odd
    function, ``sign(D) sqrt(|D|)`` of the discriminant ``D``: continuous, increasing in
    ``D`` on both sides (so the error keeps pulling the states towards a flight that
    reaches them), with the same derivative formulas in ``sqrt(|D|)``; at ``D = 0``
    exactly, the apex, ``t_f = -zd_td`` and the derivatives are infinite, as they are
    there for the exact model.
    """
    x_td = np.asarray(x_td, dtype=float)
    th, thd, r, rd = np.moveaxis(x_td, -1, 0)
    s, co = np.sin(th), np.cos(th)
    z = r * co
    zd = rd * co - r * thd * s
    D = zd**2 + 2.0 * (z - z_lo)
    if extend:  # sign(D) sqrt(|D|), whose derivative is 1 / (2 sqrt(|D|)) on both sides
        S = np.sqrt(np.abs(D))
        tf = -zd + np.sign(D) * S
    else:
        S = np.sqrt(np.where(D > 0, D, np.nan))
        tf = -zd + S
    dz = np.stack([-r * s, 0.0 * th, co, 0.0 * th], -1)
    dzd = np.stack([-rd * s - r * thd * co, -r * s, -thd * s, co], -1)
    with np.errstate(divide="ignore", invalid="ignore"):  # D = 0: the apex (infinite)
        J = (-1.0 + zd / S)[..., None] * dzd + (1.0 / S)[..., None] * dz
        Jz = -1.0 / S
    return tf, J, Jz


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


# --------------------------------------------------------------------------------------------
# The models' domain
# --------------------------------------------------------------------------------------------
def outside_domain(x: np.ndarray, stance, rho_r=1.0) -> np.ndarray:
    """True where a state is outside the domain the models describe: in stance, a leg
    below the horizontal (``|theta| >= pi/2``) or a leg length outside ``(0, 2 rho_r)``;
    in flight, the body at or below the ground (``z <= 0``); anywhere, a non-finite
    component.  An estimate there is a diverged one: the estimators treat it like a
    non-finite estimate (re-initialisation from the last good one)."""
    x = np.asarray(x, dtype=float)
    stance = np.asarray(stance, dtype=bool)
    with np.errstate(invalid="ignore"):
        bad_st = (np.abs(x[..., 0]) >= 0.5 * math.pi) | (x[..., 2] <= 0) | (
            x[..., 2] >= 2.0 * np.asarray(rho_r, dtype=float))
        bad_fl = x[..., 2] <= 0
    return np.where(stance, bad_st, bad_fl) | ~np.isfinite(x).all(axis=-1)


# --------------------------------------------------------------------------------------------
# Apex return map (seed 002's step-to-step predictor)
# --------------------------------------------------------------------------------------------
def _touchdown_from_apex(apex, theta_td: float, rho_td: float = 1.0) -> np.ndarray:
    """Stance state at touchdown from an apex ``(z, y_dot)`` with the leg at
    ``theta_td`` (ballistic fall to ``z = rho_td cos(theta_td)``)."""
    z, yd = float(apex[0]), float(apex[1])
    z_td = rho_td * math.cos(theta_td)
    if not z > z_td:
        raise ValueError(f"apex {z:.4f} below the touchdown height {z_td:.4f}")
    zd = -math.sqrt(2.0 * (z - z_td))
    x_f = np.array([0.0, yd, z_td, zd])
    return flight_to_stance(x_f, theta_td)[0]


def _apex_of_liftoff(x_lo: np.ndarray) -> np.ndarray:
    _, yd, z, zd = stance_to_flight(x_lo)[0]
    if zd <= 0:
        raise ValueError("liftoff with downward velocity")
    return np.array([z + 0.5 * zd * zd, yd])


def apex_return_map(apex, u, k: float, c: float = 0.0, method: str = "exact",
                    rho_td: float = 1.0) -> np.ndarray:
    """Seed 002's apex return map ``g_p(X_n, u_n)``: the next apex ``(z, y_dot)`` from the
    apex ``X_n`` under control ``u = (theta_td, rho_lo)`` and leg ``p = (k, c)``.

    ``method="exact"``: the stance vector field (:func:`stance_dynamics`) integrated by
    ``solve_ivp`` (DOP853) to maximum compression (where the rest length switches from
    ``rho_td`` to ``rho_lo``) and to liftoff (zero leg force, :func:`leg_force`).
    ``method="aam"``: the same two pieces with the damped AAM (seed 002's approximate
    analytic solution): maximum compression and liftoff are found on the closed-form
    ``rho(t)``.  Raises ``ValueError`` where the stride is impossible (touchdown above the
    apex, no liftoff, a fall)."""
    from scipy.integrate import solve_ivp
    from scipy.optimize import brentq

    th_td, rho_lo = float(u[0]), float(u[1])
    x_td = _touchdown_from_apex(apex, th_td, rho_td)
    if method == "exact":
        def rhs(rr):
            return lambda t, x: stance_dynamics(x, k, c, rr)[0]

        def bottom(t, x):
            return x[3]
        bottom.terminal, bottom.direction = True, 1.0

        def lift(t, x):
            return k * (rho_lo - x[2]) - c * x[3]
        lift.terminal, lift.direction = True, -1.0

        def fall(t, x):
            return min(x[2] - 0.05, 1.5 - abs(x[0]))
        fall.terminal = True
        opts = dict(method="DOP853", rtol=1e-10, atol=1e-12)
        s1 = solve_ivp(rhs(rho_td), (0.0, 20.0), x_td, events=(bottom, fall), **opts)
        if s1.status != 1 or not s1.t_events[0].size:
            raise ValueError("stance: no maximum compression")
        s2 = solve_ivp(rhs(rho_lo), (0.0, 20.0), s1.y_events[0][0], events=(lift, fall),
                       **opts)
        if s2.status != 1 or not s2.t_events[0].size:
            raise ValueError("stance: no liftoff")
        return _apex_of_liftoff(s2.y_events[0][0])
    if method != "aam":
        raise ValueError(f"unknown method {method!r}")

    def first_root(fn, t_max):
        ts = np.linspace(1e-9, t_max, 64)
        vs = [fn(t) for t in ts]
        for a, b, va, vb in zip(ts[:-1], ts[1:], vs[:-1], vs[1:]):
            if va == 0 or va * vb < 0:
                return brentq(fn, a, b, xtol=1e-13)
        raise ValueError("stance: no event found on the AAM solution")

    w = math.sqrt(k)
    t_b = first_root(lambda t: aam_predict(x_td, t, k, c, rho_td)[0][3], 2.5 * math.pi / w)
    x_b = aam_predict(x_td, t_b, k, c, rho_td)[0]
    x_b[3] = 0.0
    t_l = first_root(lambda t: float(leg_force(aam_predict(x_b, t, k, c, rho_lo)[0], k, c,
                                               rho_lo)), 2.5 * math.pi / w)
    x_lo = aam_predict(x_b, t_l, k, c, rho_lo)[0]
    # angular momentum carried from the bottom (SLIP_EQUATIONS.md): theta_dot = p / rho^2
    x_lo[1] = x_b[2] ** 2 * x_b[1] / x_lo[2] ** 2
    return _apex_of_liftoff(x_lo)


# ------------------------------------------------------------------------------------------
# Model-error rate (the smoother's model-error variables)
# ------------------------------------------------------------------------------------------
def bias_rate(v: np.ndarray, x: np.ndarray, rho_r: float, affine: bool = False,
              tau: float | None = None):
    """The model error per period ``T`` of a model-error variable ``v`` at stance state
    ``x``, with its Jacobians in ``x`` and ``v``: ``b`` (a 4-vector); or, ``affine``,
    ``b + (rho - rho_r) s_rho + rho_dot s_rhodot`` (``v = [b, s_rho, s_rhodot]``); or, with
    ``tau`` (the time since the stance's touchdown, dimensionless), the trend
    ``b + tau s`` (``v = [b, s]``)."""
    v = np.asarray(v, dtype=float)
    Jx = np.zeros((4, 4))
    eye = np.eye(4)
    if tau is not None:
        if affine:
            raise InvalidParameterError("a model-error rate is affine in the state or a "
                                        "trend in time, not both", field="tau")
        return v[:4] + tau * v[4:8], Jx, np.hstack([eye, tau * eye])
    if not affine:
        return v[:4], Jx, eye
    b, s_rho, s_rd = v[:4], v[4:8], v[8:12]
    d_rho, rd = x[2] - rho_r, x[3]
    Jx[:, 2], Jx[:, 3] = s_rho, s_rd
    return b + d_rho * s_rho + rd * s_rd, Jx, np.hstack([eye, d_rho * eye, rd * eye])


def bias_step_scale(dt, T, power=None):
    """How a model-error rate (per period ``T``) enters a step of ``dt``: ``dt / T``, or
    per component ``(dt / T)^power`` for a forward step (a model whose one-step error grows
    as a power of the step; see :func:`legfg.filters.slip_ekf.calibrate_model_error`)."""
    s = float(dt) / float(T)
    if power is None:
        return s
    if s < 0:  # C dt^p changes sign backwards only for odd p: not defined for a measured p
        raise ValueError(f"a powered model-error step needs dt >= 0, got {dt!r}")
    return s ** np.asarray(power, dtype=float)
