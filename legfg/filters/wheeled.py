"""Seed 004's dead-reckoning filters for a differential-drive robot, planar.

State (8): ``[x, y, psi, v, omega, a, b_g, b_a]``: position, heading, forward speed, yaw
rate, forward acceleration, gyro bias, forward-accelerometer bias (seed 004's state
reduced to the plane; lateral velocity is zero by construction, so the seed's virtual
zero-lateral-velocity reading is implicit).

- Mode 1 (no slip, :class:`NoSlipMode`): the IMU is the control input (``omega = gyro -
  b_g``, ``a = acc_x - b_a``), the encoders' body speed and yaw rate are the readings.
- Mode 2 (slip, :class:`SlipMode`): a constant-acceleration, constant-turn-rate dynamics
  model with linear and angular jitter, the IMU the readings (``gyro = omega + b_g``,
  ``acc_x = a + b_a``); the encoders are not used.

:class:`WheeledEstimator` runs one mode alone (the mode-1 EKF of seed 004's Table 4, or
mode 2), the IMM of both with seed 004's transition matrix, or FLAIMM (a fuzzy slip
degree instead of the likelihoods in the mode update).  A cycle runs at every encoder
sample; mode 1 integrates the IMU samples of the cycle, each held from its own time
stamp (:class:`HeldImu`), mode 2 reads the latest; IMU-only frames return no estimate.
:class:`WheelOdometry` integrates the encoders alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from legfg.errors import InvalidDataError, InvalidParameterError
from legfg.filters.imm import IMM, gaussian_loglik
from legfg.filters.kalman import kalman_update
from legfg.types import Frame, GaussianEstimate
from legfg.validation import check_fields, check_prior, frame_order

STATE_NAMES = ("x", "y", "psi", "v", "omega", "a", "b_g", "b_a")
X, Y, PSI, V, W, A, BG, BA = range(8)

#: seed 004's mode transition matrix (no slip, slip)
SEED_TRANSITION = ((0.99, 0.01), (0.005, 0.995))


@dataclass(frozen=True)
class WheeledFilterConfig:
    """Robot geometry and the filters' noise (SI units; the IMU sigmas are per sample).

    ``jitter_lin`` / ``jitter_ang``: mode 2's acceleration and yaw-rate random walk
    (per sqrt(s)); ``q_pos``: both modes' position process noise (per sqrt(s), model
    error of the planar kinematics)."""

    wheel_radius: float = 0.05
    track: float = 0.3
    sigma_enc: float = 0.02
    sigma_gyro: float = 0.005
    sigma_acc: float = 0.05
    gyro_bias_walk: float = 2e-4
    acc_bias_walk: float = 1e-3
    jitter_lin: float = 2.0
    jitter_ang: float = 3.0
    q_pos: float = 0.01

    def __post_init__(self) -> None:
        check_fields(self, [(f, (lambda v: v > 0), "must be > 0") for f in (
            "wheel_radius", "track", "sigma_enc", "sigma_gyro", "sigma_acc", "jitter_lin",
            "jitter_ang")] + [(f, (lambda v: v >= 0), "must be >= 0") for f in (
                "gyro_bias_walk", "acc_bias_walk", "q_pos")])

    @classmethod
    def from_dataset(cls, ds, **overrides) -> WheeledFilterConfig:
        """The robot's geometry and sensor sigmas from a :mod:`legfg.problems.wheeled`
        dataset's metadata (what a datasheet would give; no ground truth)."""
        c, s = ds.meta["config"], ds.meta["sigma"]
        for name, field in (("gyro", "gyro_noise"), ("acc", "acc_noise")):
            if not s[name] > 0 and f"sigma_{name}" not in overrides:
                # a noise-free simulated sensor: the filters weight each reading by its
                # sigma, so say which of the scenario's fields it came from
                raise InvalidParameterError(
                    f"the dataset's {name} noise is {s[name]!r}: the filters weight the "
                    f"IMU by its sigma, so simulate with {field} > 0 or pass "
                    f"sigma_{name}=...", field=field)
        return cls(**{"wheel_radius": c.wheel_radius, "track": c.track,
                      "sigma_enc": s["enc"], "sigma_gyro": s["gyro"], "sigma_acc": s["acc"],
                      "gyro_bias_walk": c.gyro_bias_walk, "acc_bias_walk": c.acc_bias_walk,
                      **overrides})

    def encoder_body_rates(self, enc: np.ndarray) -> np.ndarray:
        """``[v, omega]`` from the left and right wheel rates."""
        wl, wr = float(enc[0]), float(enc[1])
        r = self.wheel_radius
        return np.array([0.5 * r * (wl + wr), r * (wr - wl) / self.track])

    def encoder_cov(self) -> np.ndarray:
        r, s = self.wheel_radius, self.sigma_enc
        return np.diag([0.5 * (r * s) ** 2, 2.0 * (r * s / self.track) ** 2])


def imu_reading(frame: Frame) -> tuple[float, float] | None:
    """A wheeled frame's IMU sample ``(yaw rate, forward acceleration)``, or None if it has
    none, checked: ``gyro`` one finite number (the planar robot's yaw rate: a 3-axis
    gyro's vector is refused rather than read as its roll rate), ``acc`` the body-frame
    forward acceleration, or forward and lateral (1 or 2 finite numbers); else
    :class:`~legfg.errors.InvalidDataError` naming the frame and field."""
    d = frame.data
    if "gyro" not in d or "acc" not in d:
        return None
    g, a = np.asarray(d["gyro"], dtype=float), np.asarray(d["acc"], dtype=float)
    if g.size != 1 or not np.isfinite(g).all():
        raise InvalidDataError(f"must be one finite number (the planar robot's yaw rate), "
                               f"got shape {g.shape}", index=frame.index, field="gyro")
    if a.ndim > 1 or a.size not in (1, 2) or not np.isfinite(a).all():
        raise InvalidDataError(f"must be the forward (and lateral) acceleration, 1 or 2 "
                               f"finite numbers, got shape {a.shape}", index=frame.index,
                               field="acc")
    return float(g.reshape(-1)[0]), float(a.reshape(-1)[0])


def wheel_rates(frame: Frame) -> np.ndarray:
    """A wheeled frame's encoder reading ``[left, right]`` wheel rates (rad/s), checked:
    two finite numbers, else :class:`~legfg.errors.InvalidDataError` naming the frame and
    ``enc``."""
    a = np.asarray(frame.data["enc"], dtype=float)
    if a.shape != (2,) or not np.isfinite(a).all():
        raise InvalidDataError(f"must be 2 finite wheel rates [left, right], got shape "
                               f"{a.shape}", index=frame.index, field="enc")
    return a


class HeldImu:
    """The IMU samples between two encoder cycles, each held from its own time stamp to
    the next sample's (zero-order hold with the samples' own switching times).

    An integrating IMU's sample is its quantity's mean over the period before it, so each
    sample must act for exactly one IMU period.  Holding the latest sample over a whole
    encoder cycle instead counts each sample for one or two cycles (0.6 or 1.2 of its
    period at 60 Hz against 100 Hz encoders): an impulse -- a wheel meeting a doorsill --
    is then integrated 40 % short or 20 % long.  A sample in the same frame as an encoder
    reading holds from that cycle on (it ends its period at the cycle's time)."""

    def __init__(self):
        self.latest = None  # (gyro, acc_x) of the newest sample
        self.held = None  # the sample holding at the start of the next cycle
        self.pending: list = []  # (time, sample) of samples within the cycle

    def add(self, t: float, sample: tuple, with_encoder: bool) -> None:
        if self.latest is None:  # the first sample holds from the start
            self.held = sample
        elif not with_encoder:
            self.pending.append((float(t), sample))
        self.latest = sample

    def pieces(self, t0: float, t1: float) -> list:
        """``[(sample, dt), ...]`` over the cycle ``[t0, t1]``; starts the next cycle."""
        out, held = [], self.held
        for ts, sample in self.pending:
            ts = max(ts, t0)  # (a sample before the cycle, after a restart: from its start)
            out.append((held, ts - t0))
            t0, held = ts, sample
        out.append((held, t1 - t0))
        self.pending, self.held = [], self.latest
        return [(u, h) for u, h in out if h > 0]


class CoveringImu:
    """IMU samples by time stamp, each covering the period since the sample before it (an
    integrating IMU's sample is its quantity's mean over that period): a cycle's pieces
    are exact once the first sample at or after the cycle's end has arrived.  A smoother
    can wait for it (at most one IMU period); a filter holding the latest sample
    (:class:`HeldImu`) applies each sample one period late."""

    def __init__(self):
        self.samples: list = []  # (time, sample), in time order, not yet used up

    def add(self, t: float, sample: tuple) -> None:
        self.samples.append((float(t), sample))

    def covers(self, t: float) -> bool:
        """Whether every sample over a cycle ending at ``t`` has arrived."""
        return bool(self.samples) and self.samples[-1][0] >= t - 1e-9

    def pieces(self, t0: float, t1: float) -> list:
        """``[(sample, dt), ...]`` over the cycle ``(t0, t1]``: each part covered by the
        first sample at or after its end (the newest sample, if none has come yet, as
        at the end of a stream)."""
        if not self.samples:
            raise ValueError("no IMU sample yet")
        # (samples before the cycle are used up; those within it stay until a later
        # cycle's start passes them, so that a cycle can be made again after a restart)
        self.samples = [(ts, u) for ts, u in self.samples if ts > t0 + 1e-9] or \
            self.samples[-1:]
        out, a = [], t0
        for ts, sample in self.samples:
            if ts <= a + 1e-9:
                continue
            b = min(ts, t1)
            out.append((sample, b - a))
            a = b
            if a >= t1 - 1e-9:
                break
        if a < t1 - 1e-9:  # nothing covers the rest yet: the newest sample holds
            out.append((self.samples[-1][1], t1 - a))
        return out


def move_midpoint(x: np.ndarray, v_m: float, psi_m: float, dt: float, F: np.ndarray,
          dv: np.ndarray, dpsi: np.ndarray) -> None:
    """Position over ``dt`` at the midpoint speed and heading; ``dv``/``dpsi`` are the
    midpoint speed's and heading's derivatives w.r.t. the state (rows of F)."""
    c, s = math.cos(psi_m), math.sin(psi_m)
    x[X] += v_m * dt * c
    x[Y] += v_m * dt * s
    F[X] += dt * (c * dv - v_m * s * dpsi)
    F[Y] += dt * (s * dv + v_m * c * dpsi)


class NoSlipMode:
    """Mode 1: IMU as control input, encoder speed and yaw rate as readings."""

    def __init__(self, cfg: WheeledFilterConfig):
        self.cfg = cfg

    def predict(self, x, P, dt, ctx):
        """Over the cycle's IMU pieces (``ctx["imu_pieces"]``, see :class:`HeldImu`; the
        held sample ``ctx["imu"]`` over ``dt`` without them)."""
        for imu, h in ctx.get("imu_pieces") or [(ctx["imu"], dt)]:
            x, P = self._predict(x, P, h, imu)
        return x, P

    def _predict(self, x, P, dt, imu):
        cfg = self.cfg
        g, ax = imu
        xn = x.copy()
        F = np.zeros((8, 8))
        F[X, X] = F[Y, Y] = F[PSI, PSI] = F[V, V] = F[BG, BG] = F[BA, BA] = 1.0
        a = ax - x[BA]
        w = g - x[BG]
        dv = np.zeros(8)
        dv[V], dv[BA] = 1.0, -0.5 * dt
        dpsi = np.zeros(8)
        dpsi[PSI], dpsi[BG] = 1.0, -0.5 * dt
        move_midpoint(xn, x[V] + 0.5 * a * dt, x[PSI] + 0.5 * w * dt, dt, F, dv, dpsi)
        xn[V] = x[V] + a * dt
        F[V, BA] = -dt
        xn[PSI] = x[PSI] + w * dt
        F[PSI, BG] = -dt
        xn[W], F[W, BG] = w, -1.0
        xn[A], F[A, BA] = a, -1.0
        # the IMU's noise enters as the bias does (d x'/d u = -d x'/d b), plus the walks
        G = -F[:, [BG, BA]]
        G[[BG, BA]] = 0.0  # (the biases' own rows: they do not see the IMU's noise)
        Q = G @ np.diag([cfg.sigma_gyro ** 2, cfg.sigma_acc ** 2]) @ G.T
        Q[X, X] += cfg.q_pos ** 2 * dt
        Q[Y, Y] += cfg.q_pos ** 2 * dt
        Q[BG, BG] += cfg.gyro_bias_walk ** 2 * dt
        Q[BA, BA] += cfg.acc_bias_walk ** 2 * dt
        return xn, F @ P @ F.T + Q

    def update(self, x, P, ctx):
        z = ctx.get("enc")
        if z is None:
            return x, P, None
        H = np.zeros((2, 8))
        H[0, V] = H[1, W] = 1.0
        return _update(x, P, z - x[[V, W]], H, self.cfg.encoder_cov())


class SlipMode:
    """Mode 2: constant acceleration and turn rate with jitter; IMU as readings."""

    def __init__(self, cfg: WheeledFilterConfig):
        self.cfg = cfg

    def predict(self, x, P, dt, ctx):
        cfg = self.cfg
        xn = x.copy()
        F = np.eye(8)
        dv = np.zeros(8)
        dv[V], dv[A] = 1.0, 0.5 * dt
        dpsi = np.zeros(8)
        dpsi[PSI], dpsi[W] = 1.0, 0.5 * dt
        move_midpoint(xn, x[V] + 0.5 * x[A] * dt, x[PSI] + 0.5 * x[W] * dt, dt, F, dv, dpsi)
        xn[V] = x[V] + x[A] * dt
        F[V, A] = dt
        xn[PSI] = x[PSI] + x[W] * dt
        F[PSI, W] = dt
        Q = np.zeros((8, 8))
        Q[A, A] = cfg.jitter_lin ** 2 * dt
        Q[W, W] = cfg.jitter_ang ** 2 * dt
        Q[X, X] = Q[Y, Y] = cfg.q_pos ** 2 * dt
        Q[BG, BG] = cfg.gyro_bias_walk ** 2 * dt
        Q[BA, BA] = cfg.acc_bias_walk ** 2 * dt
        return xn, F @ P @ F.T + Q

    def update(self, x, P, ctx):
        g, ax = ctx["imu"]
        H = np.zeros((2, 8))
        H[0, W] = H[0, BG] = 1.0
        H[1, A] = H[1, BA] = 1.0
        R = np.diag([self.cfg.sigma_gyro ** 2, self.cfg.sigma_acc ** 2])
        return _update(x, P, np.array([g, ax]) - H @ x, H, R)


def _update(x, P, innov, H, R):
    S = H @ P @ H.T + R
    xn, Pn, _ = kalman_update(x[None], P[None], innov[None], H[None], R[None])
    return xn[0], Pn[0], gaussian_loglik(innov, S)


def initial_estimate(ds, cfg_problem=None, sigma_pose=1e-3) -> GaussianEstimate:
    """The prior every wheeled estimator starts from: the start pose (the motion-capture
    origin, as in seed 004) known to ``sigma_pose``, the robot at rest, the IMU biases
    zero with the datasheet's bias magnitude as their sigma."""
    c = ds.meta["config"] if cfg_problem is None else cfg_problem
    x = np.zeros(8)
    x[[X, Y, PSI]] = ds.meta["pose0"]
    sig = np.array([sigma_pose, sigma_pose, sigma_pose, 0.01, 0.01, 0.05,
                    max(c.gyro_bias, 1e-4), max(c.acc_bias, 1e-3)])
    return GaussianEstimate(float(ds.frames.t[0]) - 1.0 / c.enc_hz, x, np.diag(sig ** 2))


@frame_order
class WheeledEstimator:
    """Seed 004's estimators behind legfg's interface.

    ``kind``: ``"ekf1"`` (mode 1 alone: the EKF of Table 4), ``"ekf2"`` (mode 2 alone),
    ``"imm"`` (both, seed 004's transition matrix unless ``transition`` is given) or
    ``"flaimm"`` (the IMM with ``slip_degree(ctx) -> mu in [0, 1]`` replacing the
    likelihoods: weights ``(1 - mu, mu)``), starting from mode probabilities ``mu0``
    (no slip, almost surely).  Estimates carry ``modes={"slip": P(slip)}``
    (1 for ekf2, 0 for ekf1)."""

    KINDS = ("ekf1", "ekf2", "imm", "flaimm")

    def __init__(self, config: WheeledFilterConfig, kind: str = "imm", transition=None,
                 slip_degree=None, mu0=(0.999, 0.001)):
        if kind not in self.KINDS:
            raise InvalidParameterError(f"unknown kind {kind!r}; use one of "
                                        f"{list(self.KINDS)}", field="kind")
        if kind == "flaimm" and slip_degree is None:
            raise InvalidParameterError("FLAIMM needs a slip_degree function (a trained "
                                        "fuzzy system)", field="slip_degree")
        self.config, self.kind, self.slip_degree = config, kind, slip_degree
        self.modes = [NoSlipMode(config), SlipMode(config)]
        self.transition = np.asarray(SEED_TRANSITION if transition is None else transition)
        self.mu0 = mu0
        self.stats: dict = {}

    def reset(self, prior: GaussianEstimate) -> None:
        x, P = check_prior(prior, 8, definite=False)
        self.t = float(prior.t)
        self.imu = None
        self.held_imu = HeldImu()
        if hasattr(self.slip_degree, "reset"):
            self.slip_degree.reset()
        if self.kind in ("imm", "flaimm"):
            self.imm = IMM(self.modes, self.transition, self.mu0)
            self.imm.reset(x, P)
        else:
            self.x, self.P = x.copy(), P.copy()
        self.stats = {"frames": 0, "cycles": 0, "waiting_for_imu": 0}

    def context(self, frame: Frame) -> dict | None:
        """What a cycle at ``frame`` sees: the held IMU sample ``imu = (gyro, acc_x)``,
        the encoders' body rates ``enc = [v, omega]`` and wheel rates, the time and the
        step ``dt``; None for a frame without encoders (its IMU sample is held) or before
        the first IMU sample."""
        d = frame.data
        imu = imu_reading(frame)  # (checked before any change)
        enc = wheel_rates(frame) if "enc" in d else None
        if imu is not None:
            self.imu = imu
            self.held_imu.add(frame.t, self.imu, "enc" in d)
        if enc is None:
            return None
        if self.imu is None:  # no IMU sample yet: nothing to predict with
            self.stats["waiting_for_imu"] += 1
            self.t = float(frame.t)
            return None
        return {"imu": self.imu, "enc": self.config.encoder_body_rates(enc), "t": frame.t,
                "dt": float(frame.t) - self.t, "wheel_rates": enc,
                "imu_pieces": self.held_imu.pieces(self.t, float(frame.t))}

    def step(self, frame: Frame) -> GaussianEstimate | None:
        self.stats["frames"] += 1
        ctx = self.context(frame)
        if ctx is None:
            return None
        dt = ctx["dt"]
        if self.kind in ("imm", "flaimm"):
            w = None
            if self.kind == "flaimm":
                mu = float(np.clip(self.slip_degree(ctx), 0.0, 1.0))
                w = [1.0 - mu, mu]
            self.imm.cycle(dt, ctx, mode_weights=w)
            mean, cov = self.imm.combined()
            p_slip = float(self.imm.mu[1])
        else:
            m = self.modes[0 if self.kind == "ekf1" else 1]
            x, P = m.predict(self.x, self.P, dt, ctx)
            self.x, self.P, _ = m.update(x, P, ctx)
            mean, cov, p_slip = self.x, self.P, float(self.kind == "ekf2")
        self.t = float(frame.t)
        self.stats["cycles"] += 1
        return GaussianEstimate(frame.t, mean.copy(), cov.copy(),
                                modes={"slip": np.array([p_slip])})


@frame_order
class WheelOdometry:
    """Dead reckoning from the wheel encoders alone (seed 004's "odometry"): the encoders'
    speed and yaw rate integrated at the midpoint heading; the estimate's covariance grows
    with the encoder noise (no other information)."""

    def __init__(self, config: WheeledFilterConfig):
        self.config = config

    def reset(self, prior: GaussianEstimate) -> None:
        self.x, self.P = check_prior(prior, 8, definite=False)
        self.t = float(prior.t)
        self.stats = {"frames": 0}

    def step(self, frame: Frame) -> GaussianEstimate | None:
        self.stats["frames"] += 1
        if "enc" not in frame.data:
            return None
        v, w = self.config.encoder_body_rates(wheel_rates(frame))
        dt = float(frame.t) - self.t
        psi_m = self.x[PSI] + 0.5 * w * dt
        F = np.eye(8)
        F[X, PSI], F[Y, PSI] = -v * dt * math.sin(psi_m), v * dt * math.cos(psi_m)
        G = np.zeros((8, 2))
        G[X, 0], G[Y, 0] = dt * math.cos(psi_m), dt * math.sin(psi_m)
        G[PSI, 1] = dt
        G[V, 0] = G[W, 1] = 1.0
        self.x[X] += v * dt * math.cos(psi_m)
        self.x[Y] += v * dt * math.sin(psi_m)
        self.x[PSI] += w * dt
        self.x[V], self.x[W] = v, w
        F[V, V] = F[W, W] = 0.0  # speed and yaw rate: this reading's, not carried over
        self.P = F @ self.P @ F.T + G @ self.config.encoder_cov() @ G.T
        self.t = float(frame.t)
        return GaussianEstimate(frame.t, self.x.copy(), self.P.copy(),
                                modes={"slip": np.array([0.0])})


class SlipFeatures:
    """Seed 004's three FIS inputs per cycle, each low-passed (first order, time constant
    ``tau`` s): the encoders' forward acceleration minus the accelerometer's, the right
    minus the left wheel's ground speed as the encoders report it, and the gyro's yaw rate
    minus the encoders'."""

    def __init__(self, config: WheeledFilterConfig, tau: float = 0.1):
        if not (np.isfinite(tau) and tau >= 0):
            raise InvalidParameterError(f"must be >= 0, got {tau!r}", field="tau")
        self.config, self.tau = config, float(tau)
        self.reset()

    def reset(self) -> None:
        self.v_prev = None
        self.state = None

    def __call__(self, ctx: dict) -> np.ndarray:
        v, w_enc = ctx["enc"]
        g, ax = ctx["imu"]
        dt = max(float(ctx["dt"]), 1e-9)
        a_enc = 0.0 if self.v_prev is None else (v - self.v_prev) / dt
        self.v_prev = v
        wl, wr = ctx["wheel_rates"]
        raw = np.array([a_enc - ax, self.config.wheel_radius * (wr - wl), g - w_enc])
        if self.state is None:
            self.state = raw
        else:
            k = 1.0 if self.tau == 0 else 1.0 - math.exp(-dt / self.tau)
            self.state = self.state + k * (raw - self.state)
        return self.state.copy()


class FuzzySlipDetector:
    """FLAIMM's slip degree: a trained Sugeno FIS (:mod:`legfg.filters.fuzzy`) on
    :class:`SlipFeatures`, clipped to [0, 1]."""

    def __init__(self, fis, features: SlipFeatures):
        self.fis, self.features = fis, features

    def reset(self) -> None:
        self.features.reset()

    def __call__(self, ctx: dict) -> float:
        return float(np.clip(self.fis(self.features(ctx)[None])[0], 0.0, 1.0))


def feature_table(ds, config: WheeledFilterConfig, tau: float = 0.1):
    """``(X, t)``: the FIS inputs at every encoder cycle of ``ds`` (a training set with the
    truth's slip labels at the same times)."""
    est = WheeledEstimator(config, "ekf1")
    est.reset(initial_estimate(ds))
    feats = SlipFeatures(config, tau)
    rows, ts = [], []
    for frame in ds.frames:
        ctx = est.context(frame)
        if ctx is None:
            continue
        est.t = float(frame.t)
        rows.append(feats(ctx))
        ts.append(float(frame.t))
    return np.array(rows), np.array(ts)


def train_slip_fis(train, check, config_of=WheeledFilterConfig.from_dataset, tau: float = 0.1,
                   epochs: int = 30, max_samples: int = 6000, seed: int = 0):
    """Seed 004's FIS trained by ANFIS on the ``train`` datasets with ``check`` as the
    checking data; the target is the truth's slip label (1 slip, 0 not) at each encoder
    cycle.  At most ``max_samples`` cycles of each (drawn with ``seed``) enter the fit.
    Returns ``(fis, info)``."""
    from legfg.filters.fuzzy import train_anfis

    def table(dss):
        Xs, ys = [], []
        for ds in dss:
            X, t = feature_table(ds, config_of(ds), tau)
            k = np.searchsorted(ds.truth["t"], t - 1e-9)
            Xs.append(X)
            ys.append(ds.truth["slip"][k].astype(float))
        return np.vstack(Xs), np.concatenate(ys)

    rng = np.random.default_rng(seed)
    (X, y), (Xc, yc) = table(train), table(check)
    i = rng.permutation(len(y))[:max_samples]
    j = rng.permutation(len(yc))[:max_samples]
    return train_anfis(X[i], y[i], Xc[j], yc[j], n_mf=3, epochs=epochs)
