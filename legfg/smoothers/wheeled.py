"""The slip-mode fixed-lag smoother for a differential-drive robot (seed 004's problem).

One state variable per encoder cycle, ``[x, y, psi, v, b_g, b_a]`` (pose, forward speed,
gyro and forward-accelerometer biases).  Between cycles an IMU motion factor (the held
IMU sample as input, as in seed 004's mode-1 EKF: ``psi' = psi + (gyro - b_g) dt``,
``v' = v + (acc_x - b_a) dt``, midpoint position, random-walking biases); at each cycle
a slip-mode switch factor on the encoders' speed and yaw-rate residuals
``[v_enc - v, omega_enc - (gyro - b_g)]`` (:mod:`legfg.factors.slip_mode`): without slip
they are the encoders' noise, with slip the encoders over-report by an unknown amount
(a broad component).  The mode prior of each new factor is the Markov chain's prediction
from the previous cycle's mode posterior (:class:`~legfg.factors.slip_mode.ModeFilter`,
seed 004's transition matrix by default).  Within the lag every factor re-picks its mode
as the estimate moves, so a slip is recognised from what the IMU says over the whole
window, not from one reading.

The estimate at each cycle is returned in the baselines' layout ``[x, y, psi, v, omega,
a, b_g, b_a]`` (``omega = gyro - b_g``, ``a = acc_x - b_a`` from the held IMU sample) with
``modes={"slip": P(slip)}`` (the forward mode posterior at the current estimate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gtsam
import numpy as np

from legfg.errors import InvalidDataError, InvalidParameterError
from legfg.factors.base import custom_factor
from legfg.factors.slip_mode import Component, ModeFilter, max_mixture_factor
from legfg.filters.wheeled import SEED_TRANSITION, HeldImu, WheeledFilterConfig, move_midpoint
from legfg.keys import state_key
from legfg.smoothers.fixed_lag import FixedLagSmoother, GraphUpdate
from legfg.types import Frame, GaussianEstimate
from legfg.validation import check_fields

X, Y, PSI, V, BG, BA = range(6)


@dataclass(frozen=True)
class SlipModeModel:
    """The slip component of the encoder residual: ``slip_v`` (m/s) and ``slip_omega``
    (rad/s) standard deviations of what slipping wheels add to the encoders' speed and
    yaw rate; ``transition``: the mode chain (no slip, slip); ``q_v`` (m/s per sqrt(s)):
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

    def __init__(self, config: WheeledFilterConfig, slip: SlipModeModel | None = None):
        self.cfg = config
        self.slip = SlipModeModel() if slip is None else slip
        r_enc = config.encoder_cov()
        self.no_slip = Component(np.zeros(2), r_enc + np.diag([0.0, config.sigma_gyro ** 2]))
        self.slipping = Component(np.zeros(2), r_enc + np.diag([
            self.slip.slip_v ** 2, config.sigma_gyro ** 2 + self.slip.slip_omega ** 2]))
        self.components = (self.no_slip, self.slipping)

    # -- builder protocol -------------------------------------------------------------
    def reset(self, prior: GaussianEstimate, restart: bool = False) -> GraphUpdate:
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
        if not restart:  # (a restart keeps the held IMU sample and the mode chain)
            self.imu = None
            self.held_imu = HeldImu()
            self.modes = ModeFilter(self.slip.transition, [0.999, 0.001])
        self.last = None  # (key, residual function) of the newest encoder factor
        noise = gtsam.noiseModel.Gaussian.Covariance(cov)
        return GraphUpdate([gtsam.PriorFactorVector(self.key, mean, noise)],
                           {self.key: mean}, {self.key: self.t}, self.key,
                           predict=self._layout(self.imu if restart else None))

    def add(self, frame: Frame, mean_of=None) -> GraphUpdate:
        d = frame.data
        if "gyro" in d and "acc" in d:
            g = float(np.asarray(d["gyro"]).reshape(-1)[0])
            a = float(np.asarray(d["acc"]).reshape(-1)[0])
            if not (math.isfinite(g) and math.isfinite(a)):
                raise InvalidDataError("non-finite IMU sample", index=frame.index,
                                       field="gyro")
            self.held_imu.add(frame.t, (g, a), "enc" in d)
            self.imu = (g, a)
        if "enc" not in d or self.imu is None:  # nothing to add until an encoder cycle
            return GraphUpdate()  # (with an IMU sample to move with; time stays put)
        cfg = self.cfg
        v_enc, w_enc = cfg.encoder_body_rates(np.asarray(d["enc"], float))
        dt = float(frame.t) - self.t
        if not dt > 0:
            raise InvalidDataError(f"time step {dt!r} <= 0", index=frame.index, field="t")
        ki, kj = self.key, state_key(self.k + 1)
        imu = self.imu
        pieces = self.held_imu.pieces(self.t, float(frame.t))  # each sample its own period
        q = np.array([cfg.q_pos ** 2 * dt, cfg.q_pos ** 2 * dt, 1e-12,
                      max(self.slip.q_v ** 2 * dt, 1e-12),
                      max(cfg.gyro_bias_walk ** 2 * dt, 1e-14),
                      max(cfg.acc_bias_walk ** 2 * dt, 1e-14)])
        _, F = motion(self.guess, imu, dt)
        G = -F[:, [BG, BA]]
        G[[BG, BA]] = 0.0
        Q = G @ np.diag([cfg.sigma_gyro ** 2, cfg.sigma_acc ** 2]) @ G.T + np.diag(q)

        def motion_residual(xs, pieces=pieces):
            xn, Fm = motion_pieces(xs[0], pieces)
            return xs[1] - xn, [-Fm, np.eye(6)]

        g = imu[0]
        z = np.array([v_enc, w_enc])

        def enc_residual(xs, z=z, g=g):
            x = xs[0]
            r = z - np.array([x[V], g - x[BG]])
            J = np.zeros((2, 6))
            J[0, V], J[1, BG] = -1.0, 1.0
            return r, [J]

        weights = np.maximum(self.modes.prior(), 1e-9)
        factors = [custom_factor(gtsam.noiseModel.Gaussian.Covariance(Q), [ki, kj],
                                 motion_residual),
                   max_mixture_factor([kj], enc_residual, self.components, weights)]
        self.guess, _ = motion_pieces(self.guess, pieces)
        if mean_of is not None:  # predict from the current estimate, not the old guess
            try:
                self.guess, _ = motion_pieces(np.asarray(mean_of(ki), float), pieces)
            except RuntimeError:
                pass
        self.k += 1
        self.key, self.t = kj, float(frame.t)
        self.last = (kj, enc_residual)
        return GraphUpdate(factors, {kj: self.guess.copy()}, {kj: self.t}, kj,
                           predict=self._layout(imu),
                           record=[(kj, frame.t, frame.index, self._layout(imu), None)])

    def modes_of(self, mean_of) -> dict | None:
        """The mode posterior after the newest encoder reading, at the current estimate."""
        if self.last is None:
            return {"slip": np.array([0.0])}
        key, residual = self.last
        r, _ = residual([np.asarray(mean_of(key), float)])
        p = self.modes.update(r, self.components)
        return {"slip": np.array([p[1]])}

    def _layout(self, imu):
        """The 6-state estimate in the baselines' 8-component layout (``omega`` and ``a``
        with the IMU sample's noise)."""
        sg2, sa2 = self.cfg.sigma_gyro ** 2, self.cfg.sigma_acc ** 2

        def convert(mean, cov):
            T = np.zeros((8, 6))
            T[[0, 1, 2, 3, 6, 7], [0, 1, 2, 3, 4, 5]] = 1.0
            b = np.zeros(8)
            if imu is not None:
                T[4, BG], T[5, BA] = -1.0, -1.0
                b[4], b[5] = imu
            return T @ mean + b, T @ cov @ T.T + np.diag([0, 0, 0, 0, sg2, sa2, 0, 0])
        return convert


def wheeled_smoother(config: WheeledFilterConfig, lag: float = 1.0,
                     slip: SlipModeModel | None = None, **kwargs) -> FixedLagSmoother:
    """The slip-mode fixed-lag smoother with a lag of ``lag`` seconds (see the module
    docstring); ``kwargs`` go to :class:`~legfg.smoothers.fixed_lag.FixedLagSmoother`
    (variables leave the window in blocks of a quarter lag by default)."""
    if not (math.isfinite(lag) and lag > 0):
        raise InvalidParameterError(f"must be > 0, got {lag!r}", field="lag")
    kwargs.setdefault("marginalize_every", lag / 4)
    kwargs.setdefault("relinearize_threshold", 1e-2)
    kwargs.setdefault("relinearize_skip", 10)
    return FixedLagSmoother(WheeledSlipBuilder(config, slip), lag, **kwargs)
