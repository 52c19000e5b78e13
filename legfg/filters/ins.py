"""Strapdown inertial navigation and seed 001's INS-LO error-state EKF.

Frames: world z up, gravity ``(0, 0, -g)``, the IMU at the body origin (as in
:mod:`legfg.problems.quadruped`).  Nominal state: position ``p`` and velocity ``v``
(world), attitude ``R`` (body to world, kept as a rotation matrix, reported as a
quaternion w x y z), accelerometer and gyro biases ``b_a``, ``b_g``.

Mechanization (:func:`strapdown_step`): an IMU sample is the mean over the period that
ends at its frame's time, so it moves the state from the previous frame to its own (and
is held over later frames without one): ``R <- R exp((gyro - b_g) dt)``, ``a = R (acc - b_a) + g``,
``p <- p + v dt + a dt^2 / 2``, ``v <- v + a dt``.

Error state (15): ``[dp, dv, dtheta, db_a, db_g]`` with the attitude error in the world
frame (``R_true = exp([dtheta]x) R``); linearised dynamics ``dp' = dv``, ``dv' = -[R f]x
dtheta - R db_a``, ``dtheta' = -R db_g``, biases random walks; discretised to first order.
After each update the error is injected into the nominal state and reset to zero
(closed-loop correction, seed 001).

Aiding (:class:`InsEkf`):

- stride increment, once per gait period (seed 001's "stride increment as position
  aiding"): the stride odometer's length of the period just ended, along the INS's mean
  heading over the period (the chord of an arc of constant turn rate), against the
  horizontal displacement the INS travelled over it -- the length with ``stride_sigma``,
  the sideways part with ``stride_lateral_sigma`` (zero, or with an odometer that reads
  ``[forward, lateral]``, :class:`legfg.filters.legged_odometer.IncrementOdometer`, its
  sideways reading with its sigma).  The position at the period's start is
  kept as a clone in the filter (stochastic cloning: 3 extra error states for the start
  of the current period), so the reading constrains the displacement it measures, not an
  absolute position.  (A length alone, ``|dp| = s``, cannot tell forward from backward:
  an EKF aided by it ran backwards on some runs.);
- non-holonomic constraints: zero lateral and vertical velocity in the body frame, at
  ``nhc_hz`` (seed 001: aiding at 20 Hz);
- static alignment: over the first ``align_s`` seconds the robot stands still; roll and
  pitch come from the mean accelerometer reading, the gyro bias from the mean gyro
  reading, the heading from the prior.  The position is held at the prior and the
  velocity set to zero.  Until then nothing moves and nothing is aided: a run shorter
  than ``align_s`` (or one with no IMU sample) returns the prior at every frame, and
  ``stats["aligned_at"]`` stays None.  ``InsConfig.from_dataset`` ends the alignment
  0.2 s before the dataset's static phase does.

With no odometer and no constraints, :class:`InsEkf` is the INS alone (seed 001's
"LO switched off"), its covariance propagated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from legfg.errors import InvalidDataError
from legfg.filters.kalman import kalman_update
from legfg.models.rigid import (
    mean_heading,
    rot_to_quat,
    skew,
    so3_exp,
    tilt_from_gravity,
    to_body_frame,
    yaw_of,
)
from legfg.types import Frame, GaussianEstimate
from legfg.validation import check_fields, check_number, check_prior, frame_order

#: the names of the IMU biases in an estimate's ``params`` (accelerometer, then gyro), as
#: the INS, legfg's legged smoothers and the GTSAM wrappers report them
BIAS_NAMES = ("b_ax", "b_ay", "b_az", "b_gx", "b_gy", "b_gz")

POS, VEL, ATT, BA, BG, CLONE = (slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12),
                               slice(12, 15), slice(15, 18))
N_ERR = 15


@dataclass(frozen=True)
class InsConfig:
    """Sensor and aiding noise (SI units).  ``gyro_noise`` / ``acc_noise``: white noise per
    IMU sample at ``imu_hz``; ``*_bias_walk``: bias random walk per sqrt(s);
    ``gyro_bias0`` / ``acc_bias0``: prior bias sigma; ``nhc_sigma``: the non-holonomic
    constraint's lateral velocity sigma (m/s; the body of a bounding robot does not move
    purely forward); ``nhc_vertical_sigma``: the same for the vertical body velocity (a
    bounding body pitches and bobs, so it is looser); ``stride_sigma``: the odometer's
    stride-length sigma (m; its validation error); ``stride_lateral_sigma``: the sideways
    displacement's over a gait period (m; a turning gait crabs a little); ``align_s``: the
    static alignment time (0: none, the prior's attitude and zero biases are kept)."""

    imu_hz: float = 100.0
    gyro_noise: float = 0.005
    acc_noise: float = 0.05
    gyro_bias_walk: float = 1e-4
    acc_bias_walk: float = 1e-3
    gyro_bias0: float = 0.01
    acc_bias0: float = 0.05
    nhc_sigma: float = 0.05
    nhc_vertical_sigma: float = 0.1
    nhc_hz: float = 20.0
    stride_sigma: float = 0.01
    stride_lateral_sigma: float = 0.01
    align_s: float = 1.5
    g: float = 9.81

    def __post_init__(self) -> None:
        pos = ("imu_hz", "gyro_noise", "acc_noise", "gyro_bias0", "acc_bias0", "nhc_sigma",
               "nhc_vertical_sigma", "nhc_hz", "stride_sigma", "stride_lateral_sigma", "g")
        nonneg = ("gyro_bias_walk", "acc_bias_walk", "align_s")
        check_fields(self, [(f, (lambda v: v > 0), "must be > 0") for f in pos]
                     + [(f, (lambda v: v >= 0), "must be >= 0") for f in nonneg])

    @classmethod
    def from_dataset(cls, ds, **overrides) -> InsConfig:
        """The IMU's datasheet values from a :mod:`legfg.problems.quadruped` dataset's
        metadata (no ground truth), with the alignment inside its static phase."""
        c = ds.meta["config"]
        fields = {"imu_hz": c["imu_hz"], "gyro_noise": c["gyro_noise"],
                  "acc_noise": c["acc_noise"], "gyro_bias_walk": c["gyro_bias_walk"],
                  "acc_bias_walk": c["acc_bias_walk"],
                  "gyro_bias0": max(c["gyro_bias"], 1e-4), "acc_bias0": max(c["acc_bias"], 1e-3),
                  "align_s": max(0.0, min(1.5, c["static_s"] - 0.2)), "g": ds.meta["g"]}
        return cls(**{**fields, **overrides})


def imu_sample(frame: Frame) -> tuple[np.ndarray | None, np.ndarray | None]:
    """A frame's ``(gyro, acc)``, checked (3 finite numbers each, both or neither; a
    typed error naming the frame and field otherwise); ``(None, None)`` without one."""
    gyro, acc = frame.data.get("gyro"), frame.data.get("acc")
    for name, val in (("gyro", gyro), ("acc", acc)):
        if val is not None and (np.shape(val) != (3,) or not np.all(np.isfinite(val))):
            raise InvalidDataError("must be 3 finite numbers", index=frame.index, field=name)
    if (gyro is None) != (acc is None):
        raise InvalidDataError("an IMU sample needs gyro and acc", index=frame.index,
                               field="gyro" if gyro is None else "acc")
    if gyro is None:
        return None, None
    return np.asarray(gyro, dtype=float), np.asarray(acc, dtype=float)


#: a contact packet's angular velocity: its IMU sample, or centred on it
#: (:func:`centred_rate`; the ``packet_rate`` of the slip loop and the legged smoother)
PACKET_RATES = ("sample", "centred")
#: the longest gap to the next IMU sample, in nominal IMU periods, over which
#: :func:`centred_rate` centres a packet's angular velocity
CENTRE_GAP = 1.5


def centred_rate(own: np.ndarray | None, t: float, nxt: np.ndarray | None, t_next: float,
                 period: float, last: np.ndarray | None = None
                 ) -> tuple[np.ndarray | None, bool]:
    """An angular velocity at a contact packet's time ``t``: ``(rate, centred)``.

    An IMU sample is the mean rate over the period that *ends* at its time (a MEMS IMU's
    decimation filter), so the packet frame's ``own`` sample lags the body by half a
    period and smooths it through foot impacts, while the packet's joint velocities are
    instantaneous.  The mean of ``own`` and the next sample ``nxt`` (at ``t_next``) is the
    mean rate over the two periods around ``t``, centred on it, at the cost of waiting
    for ``nxt``; centred only if ``nxt`` follows within :data:`CENTRE_GAP` nominal IMU
    periods (``period``, s: after a dropped sample the two are not centred on ``t``).
    Otherwise ``own``; a packet frame without a sample of its own takes ``nxt`` if it is
    that close, else ``last`` (the latest sample before it, or None)."""
    close = nxt is not None and 0.0 < t_next - t <= CENTRE_GAP * period
    if own is None:
        return (nxt if close else last), False
    if not close:
        return own, False
    return 0.5 * (own + nxt), True


def strapdown_step(p, v, R, gyro, acc, dt: float, g: float):
    """One mechanization step with bias-corrected readings held over ``dt``; returns
    ``(p, v, R, f_world)`` (``f_world``: the specific force in the world frame)."""
    f_w = R @ acc
    a = f_w + np.array([0.0, 0.0, -g])
    return p + v * dt + 0.5 * a * dt * dt, v + a * dt, R @ so3_exp(gyro * dt), f_w


def error_transition(R: np.ndarray, f_w: np.ndarray, dt: float) -> np.ndarray:
    """The 15-state error transition ``I + F dt`` over one IMU period."""
    F = np.eye(N_ERR)
    F[POS, VEL] = np.eye(3) * dt
    F[VEL, ATT] = -skew(f_w) * dt
    F[VEL, BA] = -R * dt
    F[ATT, BG] = -R * dt
    return F


def calibrate_nhc(datasets, floor: float = 1e-3) -> dict[str, float]:
    """The non-holonomic constraints' sigmas as seed 001 sets them, "from analysis of the
    referential trajectory": the root mean square of the true body-frame lateral and
    vertical velocity over the moving part (after the static phase) of every reference
    run, pooled.  Returns ``{"nhc_sigma": ..., "nhc_vertical_sigma": ...}``, fields of
    :class:`InsConfig`.  A gait that sways sideways (a trot's body does at ~0.09 m/s on
    the simulated quadruped) gets a looser lateral constraint than a bound (~0.015 m/s).
    ``floor`` (m/s) bounds each sigma from below: reference runs that never move sideways
    would otherwise make the constraint exact.

    ``datasets``: :mod:`legfg.problems.quadruped` runs with ground truth (training runs:
    nothing of a test run is used); a run without truth, with no moving sample or with
    non-finite truth is an ``InvalidDataError`` naming it."""
    floor = check_number(floor, "floor", lambda v: v > 0, "must be > 0")
    sq, n = np.zeros(3), 0
    for i, ds in enumerate(datasets):
        tr = getattr(ds, "truth", None) or {}
        static_s = (getattr(ds, "meta", None) or {}).get("config", {}).get("static_s")
        if any(k not in tr for k in ("t", "vel", "quat")) or static_s is None:
            raise InvalidDataError(f"run {i} has no true time, velocity and attitude, or no "
                                   "config static_s", field="truth")
        t = np.asarray(tr["t"], dtype=float)
        q, v = np.asarray(tr["quat"], dtype=float), np.asarray(tr["vel"], dtype=float)
        if q.shape != (t.size, 4) or v.shape != (t.size, 3):
            raise InvalidDataError(f"run {i}: truth quat (N, 4) and vel (N, 3) for its "
                                   f"{t.size} times, got {q.shape} and {v.shape}",
                                   field="truth")
        moving = t > t[0] + float(static_s) if t.size else np.zeros(0, bool)
        if not moving.any():
            raise InvalidDataError(f"run {i} has no sample after its static phase",
                                   field="truth")
        q, v = q[moving], v[moving]
        norm = np.linalg.norm(q, axis=1, keepdims=True)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v)) and np.all(norm > 0.5)):
            raise InvalidDataError(f"run {i} has non-finite truth or a non-unit quaternion",
                                   field="truth")
        vb = to_body_frame(q, v)
        sq += (vb ** 2).sum(axis=0)
        n += len(vb)
    if n == 0:
        raise InvalidDataError("no reference run", field="datasets")
    rms = np.maximum(np.sqrt(sq / n), floor)
    return {"nhc_sigma": float(rms[1]), "nhc_vertical_sigma": float(rms[2])}


def initial_estimate(ds, sigma_p: float = 1e-3, sigma_v: float = 1e-3,
                     sigma_att: float = 0.02) -> GaussianEstimate:
    """The common prior of the quadruped estimators: the true pose and velocity at the
    first frame (the reference the seed's runs start from), with small uncertainty."""
    tr = ds.truth
    mean = np.concatenate([tr["pos"][0], tr["vel"][0], tr["quat"][0]])
    cov = np.diag([sigma_p ** 2] * 3 + [sigma_v ** 2] * 3 + [sigma_att ** 2] * 3)
    return GaussianEstimate(float(ds.frames.t[0]) - 1e-9, mean, cov)


def stride_sigma_of(stride_sigma: float | None, odometer, config: InsConfig) -> float:
    """The stride-length reading's sigma (m): ``stride_sigma`` if given, else the
    odometer's own (``odometer.sigma``), else the config's; checked > 0."""
    if stride_sigma is None:
        stride_sigma = getattr(odometer, "sigma", config.stride_sigma)
    return check_number(stride_sigma, "stride_sigma", lambda v: v > 0, "must be > 0")


def lateral_sigma_of(lateral_sigma: float | None, odometer, config: InsConfig) -> float:
    """The sideways reading's sigma (m): ``lateral_sigma`` if given, else the odometer's
    own (``odometer.lateral_sigma``, an odometer that reads the sideways displacement),
    else the config's ``stride_lateral_sigma``; checked > 0."""
    if lateral_sigma is None:
        lateral_sigma = getattr(odometer, "lateral_sigma", config.stride_lateral_sigma)
    return check_number(lateral_sigma, "lateral_sigma", lambda v: v > 0, "must be > 0")


def stride_reading(reading, index: int | None = None) -> tuple[float, float] | None:
    """An odometer's reading at a gait-period end as ``(length, lateral)``: a length (seed
    001's odometer; lateral 0) or a ``[forward, lateral]`` pair (an
    :class:`~legfg.filters.legged_odometer.IncrementOdometer`'s); None (or a non-finite
    value, a period the odometer could not read) is None.  Any other shape is an
    :class:`~legfg.errors.InvalidDataError` naming frame ``index``."""
    if reading is None:
        return None
    r = np.asarray(reading, dtype=float).reshape(-1)
    if r.size not in (1, 2):
        raise InvalidDataError(f"an odometer reading is a length or [forward, lateral], "
                               f"got {r.size} values", index=index, field="odometer")
    if not np.isfinite(r).all():
        return None
    return float(r[0]), (float(r[1]) if r.size == 2 else 0.0)


@frame_order
class InsEkf:
    """Seed 001's INS-LO EKF (see the module docstring).

    odometer : an object with ``step(frame) -> float | None`` (a stride length at the
        end of each gait period, e.g. :class:`legfg.filters.legged_odometer.StrideOdometer`,
        or a ``[forward, lateral]`` pair,
        :class:`~legfg.filters.legged_odometer.IncrementOdometer`) and ``reset()``; None:
        no stride aiding.
    nhc : apply the non-holonomic constraints.
    stride_sigma, lateral_sigma : the stride reading's sigmas along and across the mean
        heading (default: the odometer's ``sigma`` and ``lateral_sigma`` where it has
        them, else the config's).
    Estimates: ``mean = [p, v, q_wxyz]``, ``cov`` 9x9 over ``(dp, dv, dtheta)``; the
    biases in ``params`` (names ``b_ax .. b_gz``)."""

    def __init__(self, config: InsConfig | None = None, odometer=None, nhc: bool = True,
                 stride_sigma: float | None = None, lateral_sigma: float | None = None):
        self.config = config or InsConfig()
        self.odometer = odometer
        self.nhc = bool(nhc)
        self.stride_sigma = stride_sigma_of(stride_sigma, odometer, self.config)
        self.lateral_sigma = lateral_sigma_of(lateral_sigma, odometer, self.config)
        self.stats: dict = {}

    # -- interface -------------------------------------------------------------------------
    def reset(self, prior: GaussianEstimate) -> None:
        m, P0 = check_prior(prior, 10, 9, quaternion=slice(6, 10), what="[p, v, q_wxyz]",
                            definite=False)
        from legfg.models.rigid import quat_to_rot

        c = self.config
        self.t = float(prior.t)
        self.p, self.v, self.R = m[:3].copy(), m[3:6].copy(), quat_to_rot(m[6:])
        self.b_a, self.b_g = np.zeros(3), np.zeros(3)
        self.P = np.zeros((N_ERR, N_ERR))
        self.P[:9, :9] = P0
        self.P[BA, BA] = np.eye(3) * c.acc_bias0 ** 2
        self.P[BG, BG] = np.eye(3) * c.gyro_bias0 ** 2
        self._held: tuple[np.ndarray, np.ndarray] | None = None
        self._align: list[tuple[np.ndarray, np.ndarray]] = []
        self._aligned = c.align_s <= 0
        self._t0 = None
        self._clone: np.ndarray | None = None  # position at the start of the gait period
        self._next_nhc = -np.inf
        if self.odometer is not None:
            self.odometer.reset()
        self.stats = {"strides": 0, "nhc": 0, "aligned_at": None, "no_imu": 0}

    def step(self, frame: Frame) -> GaussianEstimate | None:
        gyro, acc = imu_sample(frame)
        stride = stride_reading(self.odometer.step(frame) if self.odometer is not None
                                else None, frame.index)
        if self._t0 is None:
            self._t0 = frame.t
        if gyro is None:  # a missing IMU sample: the last one is held over the gap
            self.stats["no_imu"] += 1
        if gyro is not None:
            self._held = (np.asarray(gyro, float), np.asarray(acc, float))
        if self._held is not None and frame.t > self.t:
            self._propagate(frame.t - self.t)
        self.t = frame.t
        if gyro is not None:
            if not self._aligned:
                self._align.append(self._held)
                if frame.t - self._t0 >= self.config.align_s:
                    self._finish_alignment()
        if self._aligned:
            if frame.kind == "stride":
                self._stride(stride)
            if self.nhc and frame.t >= self._next_nhc:
                self._nhc_update()
                self._next_nhc = frame.t + 1.0 / self.config.nhc_hz - 1e-9
        return self.estimate()

    def estimate(self) -> GaussianEstimate:
        from legfg.types import ParameterEstimate

        mean = np.concatenate([self.p, self.v, rot_to_quat(self.R)])
        params = ParameterEstimate(BIAS_NAMES, np.concatenate([self.b_a, self.b_g]),
                                   self.P[9:15, 9:15].copy())
        return GaussianEstimate(self.t, mean, self.P[:9, :9].copy(), params=params)

    # -- internals --------------------------------------------------------------------------
    def _propagate(self, dt: float) -> None:
        gyro, acc = self._held
        if not self._aligned:  # standing still: nothing moves, only time passes
            return
        R0 = self.R
        self.p, self.v, self.R, f_w = strapdown_step(self.p, self.v, self.R, gyro - self.b_g,
                                                     acc - self.b_a, dt, self.config.g)
        F = error_transition(R0, f_w, dt)
        n = self.P.shape[0]
        if n > N_ERR:  # the clone does not move
            Fa = np.eye(n)
            Fa[:N_ERR, :N_ERR] = F
            F = Fa
        c = self.config  # a held sample's white noise integrates over dt; biases walk
        Q = np.zeros(n)
        Q[VEL] = (c.acc_noise * dt) ** 2
        Q[ATT] = (c.gyro_noise * dt) ** 2
        Q[BA] = c.acc_bias_walk ** 2 * dt
        Q[BG] = c.gyro_bias_walk ** 2 * dt
        self.P = F @ self.P @ F.T + np.diag(Q)

    def _finish_alignment(self) -> None:
        g_mean = np.mean([a for _, a in self._align], axis=0)
        w_mean = np.mean([w for w, _ in self._align], axis=0)
        self.R = tilt_from_gravity(g_mean, yaw_of(self.R))
        self.b_g = w_mean
        m = len(self._align)
        c = self.config
        tilt = c.acc_noise / c.g / math.sqrt(m) + c.acc_bias0 / c.g  # bias maps into tilt
        self.P[ATT, ATT] = np.diag([tilt ** 2, tilt ** 2, self.P[8, 8]])
        self.P[BG, BG] = np.eye(3) * (c.gyro_noise ** 2 / m + (1e-4) ** 2)
        self.P[:9, 9:] = 0.0
        self.P[9:, :9] = 0.0
        self.v = np.zeros(3)
        self._aligned = True
        self.stats["aligned_at"] = self.t

    def _update(self, innov: np.ndarray, H: np.ndarray, Rn: np.ndarray) -> None:
        x, Pn, _ = kalman_update(np.zeros((1, self.P.shape[0])), self.P[None], innov[None],
                                H[None], Rn[None])
        dx, self.P = x[0], Pn[0]
        self.p += dx[POS]
        self.v += dx[VEL]
        self.R = so3_exp(dx[ATT]) @ self.R
        self.b_a += dx[BA]
        self.b_g += dx[BG]
        if self._clone is not None:
            self._clone = self._clone + dx[CLONE]

    def _nhc_update(self) -> None:
        n = self.P.shape[0]
        H = np.zeros((2, n))
        RT = self.R.T
        H[:, VEL] = RT[1:]
        H[:, ATT] = (RT @ skew(self.v))[1:]
        vb = RT @ self.v
        c = self.config
        self._update(-vb[1:], H, np.diag([c.nhc_sigma ** 2, c.nhc_vertical_sigma ** 2]))
        self.stats["nhc"] += 1

    def _stride(self, reading: tuple[float, float] | None) -> None:
        if self._clone is not None and reading is not None:
            length, lateral = reading
            yaw = yaw_of(self.R)
            phi = mean_heading(self._clone_yaw, yaw)
            u = np.array([np.cos(phi), np.sin(phi)])
            H = np.zeros((2, self.P.shape[0]))
            H[:, 0:2] = np.eye(2)
            H[:, 15:17] = -np.eye(2)
            Rz = np.array([[u[0], -u[1]], [u[1], u[0]]])
            Rn = Rz @ np.diag([self.stride_sigma ** 2, self.lateral_sigma ** 2]) @ Rz.T
            self._update(Rz @ [length, lateral] - (self.p[:2] - self._clone[:2]), H, Rn)
            self.stats["strides"] += 1
        self._reclone()

    def _reclone(self) -> None:
        """Start a new gait period: the clone is the current position (its error fully
        correlated with the current position error)."""
        P15 = self.P[:N_ERR, :N_ERR]
        J = np.zeros((18, N_ERR))
        J[:N_ERR] = np.eye(N_ERR)
        J[CLONE, POS] = np.eye(3)
        self.P = J @ P15 @ J.T
        self._clone = self.p.copy()
        self._clone_yaw = yaw_of(self.R)

