"""The slip-mode fixed-lag smoother for a differential-drive robot (seed 004's problem).

One state variable per encoder cycle, ``[x, y, psi, v, b_g, b_a]`` (pose, forward speed,
gyro and forward-accelerometer biases).  Between cycles an IMU motion factor (the IMU as
input, as in seed 004's mode-1 EKF: ``psi' = psi + (gyro - b_g) dt``, ``v' = v + (acc_x -
b_a) dt``, midpoint position, random-walking biases) over the cycle's IMU samples, each
over exactly the period it is the mean of (:class:`~legfg.filters.wheeled.CoveringImu`:
a reading waits for the first IMU sample at or after its time, at most one IMU period;
the filters, which hold each sample from its time stamp, apply it one period late); at
each cycle a slip-mode switch factor (:mod:`legfg.factors.slip_mode`) on the encoders'
speed and yaw-rate residuals over the cycle (:func:`encoder_residual`): without slip they
are the encoders' noise, with slip the encoders over-report by an unknown amount (broad
components, one-sided in the speed: the speed alone, or the speed and the yaw rate; see
:class:`SlipModeModel`).  The mode prior of each new factor is the Markov chain's
prediction from the previous cycle's mode posterior
(:class:`~legfg.factors.slip_mode.ModeFilter`, seed 004's transition matrix by
default).  Within the lag every factor re-picks its mode as the estimate moves, so a
slip is recognised from what the IMU says over the whole
window, not from one reading.

The estimate at each encoder frame is returned in the baselines' layout ``[x, y, psi, v,
omega, a, b_g, b_a]`` (``omega = gyro - b_g``, ``a = acc_x - b_a`` from the newest IMU
sample; while the frame's reading waits for its IMU sample, the newest state moved to the
frame's time) with ``modes={"slip": P(slip)}`` (the forward mode posterior of the frame's
reading at that estimate, both slip modes together).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gtsam
import numpy as np

from legfg.errors import InvalidDataError, InvalidParameterError
from legfg.factors.base import custom_factor
from legfg.factors.slip_mode import (
    Component,
    ModeFilter,
    OneSidedComponent,
    max_mixture_factor,
)
from legfg.filters.wheeled import (
    SEED_TRANSITION,
    CoveringImu,
    WheeledFilterConfig,
    imu_reading,
    move_midpoint,
    wheel_rates,
)
from legfg.keys import state_key
from legfg.smoothers.fixed_lag import FixedLagSmoother, GraphUpdate
from legfg.types import Frame, GaussianEstimate
from legfg.validation import check_fields, check_number, check_prior

X, Y, PSI, V, BG, BA = range(6)


@dataclass(frozen=True)
class SlipModeModel:
    """The slip components of the encoder residual: ``slip_v`` (m/s) and ``slip_omega``
    (rad/s) standard deviations of what slipping wheels add to the encoders' speed and
    yaw rate.  Two slip modes: under both wheels alike (a rug, a doorsill) the encoders
    over-report the speed only, under one wheel (a mat) the speed and the yaw rate; one
    component with both spreads would charge a rug for a yaw-rate spread it does not
    have (2.3 nats per cycle with the defaults), and over a long rug that made a slow
    drift of the speed to the encoders cheaper.  ``transition``: seed 004's two-mode chain
    (no slip, slip), split between the slip modes so that it lumps back to it
    (:func:`split_transition`).  Both slip components are one-sided in the speed
    (:class:`~legfg.factors.slip_mode.OneSidedComponent`, the no-slip spread below): a
    slipping wheel's encoder over-reports, so a speed above the encoders' cannot be
    slip; two-sided, a speed that had drifted above the encoders during a slip was
    explained as slip after it too, and never pulled back (at 0.5 m/s the no-slip
    mode's precision fell to 0.45).  ``q_v`` (m/s per sqrt(s)):
    the speed's process noise beyond the accelerometer's (what the hold of each IMU sample
    over its period leaves: motor transients, bumps).

    ``slip_v`` is of the order of the wheel speed (a slip ratio ``s`` adds ``s`` times it):
    a zero-mean component much narrower than the over-report pulls the speed towards the
    encoders through every slipping cycle, until the no-slip mode fits again and a long
    slip (a rug) is missed.  ``q_v`` is of the order of the accelerometer's own noise
    density (0.05 m/s^2 per 60 Hz sample: 0.0065 m/s per sqrt(s)): a larger one lets the
    speed follow the encoders' over-report as a slow drift instead of a slip.  Both
    defaults were chosen on layout-A runs of the default course (``docs/results/
    wheeled-slip.md`` has the sensitivity)."""

    slip_v: float = 0.5
    slip_omega: float = 0.3
    transition: tuple = SEED_TRANSITION
    q_v: float = 0.005

    def __post_init__(self) -> None:
        check_fields(self, [("slip_v", lambda v: v > 0, "must be > 0"),
                            ("slip_omega", lambda v: v > 0, "must be > 0"),
                            ("q_v", lambda v: v >= 0, "must be >= 0")])
        split_transition(self.transition)  # (its checks)


def encoder_residual(z: np.ndarray, g: float, xi: np.ndarray, xj: np.ndarray):
    """The encoders' ``z = [v, omega]`` over a cycle against the states at its ends
    ``xi``, ``xj`` and the gyro's mean ``g`` over it: ``(r, [dr/dxi, dr/dxj])``.

    The encoders count ticks over the cycle, so their rates are the cycle's means: of the
    speed, the ends' average (exact at constant acceleration; against the end's speed a
    motor transient of a few m/s^2 leaves a dt/2, three encoder sigmas at 100 Hz and six
    at 50 Hz, which only a slip could explain), and of the yaw rate, the gyro's mean less
    the bias's.  The speed's residual is taken along the encoders' direction of motion
    (``sign(v_enc) (v_enc - mean v)``), so that an over-report is positive, driving
    forwards or backing off (the slip components are one-sided in it)."""
    d = 1.0 if z[0] >= 0 else -1.0
    r = np.array([d * (z[0] - 0.5 * (xi[V] + xj[V])), z[1] - (g - 0.5 * (xi[BG] + xj[BG]))])
    J = np.zeros((2, 6))
    J[0, V], J[1, BG] = -0.5 * d, 0.5
    return r, [J, J.copy()]


def split_transition(transition) -> np.ndarray:
    """The two-mode chain ``[[p_nn, p_ns], [p_sn, p_ss]]`` (no slip, slip) split into
    three modes (no slip, speed slip, turning slip) that lump back to it exactly: entering
    slip goes to either slip mode with half of ``p_ns``; a slip mode leaves to no slip, and
    to the other slip mode, with ``p_sn`` each.  Needs ``p_ss >= p_sn``."""
    M = np.asarray(transition, dtype=float)
    if M.shape != (2, 2) or not np.isfinite(M).all() or (M < 0).any() or \
            not np.allclose(M.sum(axis=1), 1.0) or M[1, 1] < M[1, 0]:
        raise InvalidParameterError("must be a 2 x 2 row-stochastic matrix with p_ss >= "
                                    f"p_sn, got {transition!r}", field="transition")
    p_ns, p_sn = M[0, 1], M[1, 0]
    return np.array([[M[0, 0], p_ns / 2, p_ns / 2],
                     [p_sn, M[1, 1] - p_sn, p_sn],
                     [p_sn, p_sn, M[1, 1] - p_sn]])


# the 6-state -> the baselines' 8-component layout, without and with an IMU sample
# (``omega = gyro - b_g``, ``a = acc_x - b_a``)
_LAYOUT = np.zeros((8, 6))
_LAYOUT[[0, 1, 2, 3, 6, 7], [0, 1, 2, 3, 4, 5]] = 1.0
_LAYOUT_IMU = _LAYOUT.copy()
_LAYOUT_IMU[4, BG] = _LAYOUT_IMU[5, BA] = -1.0


def motion(x: np.ndarray, imu, dt: float):
    """The IMU motion model: ``(x', dx'/dx)`` over ``dt`` with input ``imu = (gyro, acc_x)``."""
    g, ax = imu
    w, a = g - x[BG], ax - x[BA]
    xn = x.copy()
    F = np.eye(6)
    dv = np.zeros(6)
    dv[V], dv[BA] = 1.0, -0.5 * dt
    dpsi = np.zeros(6)
    dpsi[PSI], dpsi[BG] = 1.0, -0.5 * dt
    # the midpoint position step of the mode-1 EKF (the same kinematics)
    move_midpoint(xn, x[V] + 0.5 * a * dt, x[PSI] + 0.5 * w * dt, dt, F, dv, dpsi)
    xn[PSI] += w * dt
    xn[V] += a * dt
    F[PSI, BG] = -dt
    F[V, BA] = -dt
    return xn, F


def motion_pieces(x: np.ndarray, pieces) -> tuple[np.ndarray, np.ndarray]:
    """:func:`motion` over consecutive pieces ``[(imu, dt), ...]`` (each IMU sample held
    from its own time stamp to the next one's): ``(x', dx'/dx)``."""
    F = np.eye(6)
    for imu, dt in pieces:
        x, Fi = motion(x, imu, dt)
        F = Fi @ F
    return x, F


class WheeledSlipBuilder:
    """The graph builder of :func:`wheeled_smoother` (see the module docstring)."""

    defers_records = True  # an encoder frame's record comes with a later IMU sample's update

    def __init__(self, config: WheeledFilterConfig, slip: SlipModeModel | None = None):
        self.cfg = config
        self.slip = SlipModeModel() if slip is None else slip
        r_enc = config.encoder_cov()
        self.no_slip = Component(np.zeros(2), r_enc + np.diag([0.0, config.sigma_gyro ** 2]))
        # slip under both wheels alike (a rug, a doorsill): the encoders over-report the
        # speed, not the yaw rate; under one wheel (a mat): both
        # (one-sided in the speed: slipping wheels' encoders over-report the motion, so
        # the residual taken along the encoders' direction, encoder_residual, is >= 0)
        sv_below = float(np.sqrt(self.no_slip.cov[0, 0]))
        self.slip_speed = OneSidedComponent(np.zeros(2), r_enc + np.diag([
            self.slip.slip_v ** 2, config.sigma_gyro ** 2]), 0, sv_below)
        self.slip_turn = OneSidedComponent(np.zeros(2), r_enc + np.diag([
            self.slip.slip_v ** 2, config.sigma_gyro ** 2 + self.slip.slip_omega ** 2]),
            0, sv_below)
        self.components = (self.no_slip, self.slip_speed, self.slip_turn)
        self.transition = split_transition(self.slip.transition)
        self._layout_noise = np.diag([0, 0, 0, 0, config.sigma_gyro ** 2,
                                      config.sigma_acc ** 2, 0, 0])

    @property
    def imu(self) -> tuple | None:
        """The newest IMU sample (None before the first)."""
        return self.periods.samples[-1][1] if self.periods.samples else None

    # -- builder protocol -------------------------------------------------------------
    def reset(self, prior: GaussianEstimate, restart: bool = False) -> GraphUpdate:
        if not restart:  # (a restart's is the last good estimate)
            check_prior(prior, 8 if np.shape(prior.mean) == (8,) else 6)
        mean = np.asarray(prior.mean, dtype=float)
        cov = np.asarray(prior.cov, dtype=float)
        if mean.shape == (8,):  # the baselines' layout: drop omega and a
            keep = [0, 1, 2, 3, 6, 7]
            mean, cov = mean[keep], cov[np.ix_(keep, keep)]
        if mean.shape != (6,) or cov.shape != (6, 6):
            raise InvalidDataError(f"a wheeled prior has 6 or 8 components, got "
                                   f"{mean.shape}", field="prior")
        self.k = 0
        self.key = state_key(0)
        self.t = float(prior.t)
        self.guess = mean.copy()
        if not restart:  # (a restart keeps the IMU samples and the mode chain)
            self.periods = CoveringImu()
            self.modes = ModeFilter(self.transition, [0.999, 0.0005, 0.0005])
        # encoder readings waiting for their IMU samples; after a restart (from the last
        # good estimate, at ``prior.t``), those of the failed update and those still
        # waiting that come after it wait again, and the earlier ones (at most one IMU
        # period's) are recorded at the restart point
        pending = sorted(getattr(self, "inflight", []) + getattr(self, "waiting", []),
                         key=lambda r: r[0]) if restart else []
        self.waiting = [r for r in pending if r[0] > self.t]
        self.inflight: list = []
        dropped = [r for r in pending if r[0] <= self.t]
        self.last = None  # (time, reading) of the newest encoder reading
        self.gyro_of = None
        self.prev_key = None
        noise = gtsam.noiseModel.Gaussian.Covariance(cov)
        layout = self._layout(self.imu if restart else None)
        return GraphUpdate([gtsam.PriorFactorVector(self.key, mean, noise)],
                           {self.key: mean}, {self.key: self.t}, self.key, predict=layout,
                           record=[(self.key, r[0], r[1], layout, None) for r in dropped])

    def add(self, frame: Frame, mean_of=None) -> GraphUpdate:
        """An IMU sample is kept; an encoder reading waits until the IMU samples over its
        cycle have all arrived (the first one at or after its time: at most one IMU
        period), then becomes a state variable with its motion and slip-mode factors.  A
        frame with an encoder reading returns the newest state's estimate moved to the
        frame's time with the newest sample (a prediction while its reading waits)."""
        d = frame.data
        t = float(frame.t)
        self.inflight = []  # (the last update was applied: its readings are in)
        queued = {r[1] for r in self.waiting}
        retry = frame.index in queued  # (the same frame again, after a restart)
        # every check before any change
        imu = imu_reading(frame)
        if imu is not None:
            t_last = self.periods.samples[-1][0] if self.periods.samples else -math.inf
            if not math.isfinite(t) or t < t_last:
                raise InvalidDataError(f"IMU time {t!r} not finite or before the last "
                                       f"sample's ({t_last!r})", index=frame.index,
                                       field="t")
        z = None
        if "enc" in d and not retry:
            t_prev = self.waiting[-1][0] if self.waiting else self.t
            if not t - t_prev > 0:
                raise InvalidDataError(f"time step {t - t_prev!r} <= 0",
                                       index=frame.index, field="t")
            z = self.cfg.encoder_body_rates(wheel_rates(frame))
        if imu is not None and not (self.periods.samples and self.periods.samples[-1][0] == t):
            self.periods.add(t, imu)  # (a retried frame's sample is in already)
        if z is not None:
            # the mode prior now, before this reading's own update (modes_of)
            self.waiting.append((t, frame.index, z, np.maximum(self.modes.prior(), 1e-9)))
            self.last = (t, z)
        upd = GraphUpdate()
        if self.imu is not None:
            while self.waiting and self.periods.covers(self.waiting[0][0]):
                reading = self.waiting.pop(0)
                self.inflight.append(reading)
                self._cycle(reading, upd, mean_of)
        if "enc" in d:
            upd.key = self.key
            upd.predict = self._ahead(t - self.t)
        return upd

    def flush(self, mean_of=None) -> GraphUpdate:
        """The readings still waiting at the end of a stream (the newest IMU sample
        holding over what no sample covers)."""
        upd = GraphUpdate()
        while self.waiting and self.imu is not None:
            self._cycle(self.waiting.pop(0), upd, mean_of)
        return upd

    def _cycle(self, reading, upd: GraphUpdate, mean_of) -> None:
        """One encoder cycle: a new state, its IMU motion factor from the previous state,
        its slip-mode factor on the encoder residual; appended to ``upd``."""
        t, index, z, weights = reading
        dt = t - self.t
        ki, kj = self.key, state_key(self.k + 1)
        pieces = self.periods.pieces(self.t, t)
        imu = pieces[-1][0]
        Q = self._process_noise(motion(self.guess, imu, dt)[1], dt)

        def motion_residual(xs, pieces=pieces):
            xn, Fm = motion_pieces(xs[0], pieces)
            return xs[1] - xn, [-Fm, np.eye(6)]

        # the gyro over the cycle, as the encoders' yaw rate is: the pieces' mean
        g = sum(u[0] * h for u, h in pieces) / dt

        def enc_residual(xs, z=z, g=g):
            return encoder_residual(z, g, xs[0], xs[1])

        upd.factors += [custom_factor(gtsam.noiseModel.Gaussian.Covariance(Q), [ki, kj],
                                      motion_residual),
                        max_mixture_factor([ki, kj], enc_residual, self.components, weights)]
        guess = self.guess
        if mean_of is not None:  # predict from the current estimate, not the old guess
            try:
                guess = np.asarray(mean_of(ki), float)
            except (RuntimeError, IndexError):  # (added in this same update)
                pass
        self.guess, _ = motion_pieces(guess, pieces)
        self.k += 1
        self.prev_key, self.key, self.t = ki, kj, t
        upd.values[kj] = self.guess.copy()
        upd.timestamps[kj] = t
        upd.record.append((kj, t, index, self._layout(imu), None))
        self.gyro_of = (t, g)  # the newest cycle's gyro mean (for modes_of)

    def _ahead(self, dt: float):
        """The newest state's estimate ``dt`` later (the newest IMU sample held), in the
        baselines' layout."""
        imu, layout = self.imu, self._layout(self.imu)
        if dt <= 0 or imu is None:
            return layout

        def predict(mean, cov):
            m, F = motion(mean, imu, dt)
            return layout(m, F @ cov @ F.T + self._process_noise(F, dt))
        return predict

    def _process_noise(self, F: np.ndarray, dt: float) -> np.ndarray:
        """The motion's noise over ``dt`` with Jacobian ``F``: the IMU's (entering as the
        biases do) and the walks (with floors that keep it positive definite)."""
        cfg = self.cfg
        G = -F[:, [BG, BA]]
        G[[BG, BA]] = 0.0
        q = np.array([cfg.q_pos ** 2 * dt, cfg.q_pos ** 2 * dt, 1e-12,
                      max(self.slip.q_v ** 2 * dt, 1e-12),
                      max(cfg.gyro_bias_walk ** 2 * dt, 1e-14),
                      max(cfg.acc_bias_walk ** 2 * dt, 1e-14)])
        return G @ np.diag([cfg.sigma_gyro ** 2, cfg.sigma_acc ** 2]) @ G.T + np.diag(q)

    def modes_of(self, mean_of) -> dict | None:
        """The mode posterior after the newest encoder reading, at the current estimate
        (moved to the reading's time if it waits for its IMU samples)."""
        if self.last is None or self.imu is None:
            return {"slip": np.array([0.0])}
        t, z = self.last
        x = np.asarray(mean_of(self.key), float)
        g = self.imu[0]
        if t > self.t:  # still waiting: the newest state, moved on
            x0, (x, _) = x, motion(x, self.imu, t - self.t)
        else:
            x0 = x
            if self.prev_key is not None:
                try:
                    x0 = np.asarray(mean_of(self.prev_key), float)
                except IndexError:  # (already marginalised: a very short lag)
                    pass
            if self.gyro_of is not None and self.gyro_of[0] == t:  # as its factor has it
                g = self.gyro_of[1]
        r, _ = encoder_residual(z, g, x0, x)
        p = self.modes.update(r, self.components)
        return {"slip": np.array([1.0 - p[0]])}

    def _layout(self, imu):
        """The 6-state estimate in the baselines' 8-component layout (``omega`` and ``a``
        with the IMU sample's noise)."""
        T = _LAYOUT_IMU if imu is not None else _LAYOUT
        b = np.zeros(8)
        if imu is not None:
            b[4], b[5] = imu
        D = self._layout_noise

        def convert(mean, cov):
            return T @ mean + b, T @ cov @ T.T + D
        return convert


def wheeled_smoother(config: WheeledFilterConfig, lag: float = 1.0,
                     slip: SlipModeModel | None = None, **kwargs) -> FixedLagSmoother:
    """The slip-mode fixed-lag smoother with a lag of ``lag`` seconds (see the module
    docstring); ``kwargs`` go to :class:`~legfg.smoothers.fixed_lag.FixedLagSmoother`
    (variables leave the window in blocks of a quarter lag by default)."""
    lag = check_number(lag, "lag", lambda v: v > 0, "must be > 0")
    kwargs.setdefault("marginalize_every", lag / 4)
    kwargs.setdefault("relinearize_threshold", 1e-2)
    kwargs.setdefault("relinearize_skip", 10)
    return FixedLagSmoother(WheeledSlipBuilder(config, slip), lag, **kwargs)
