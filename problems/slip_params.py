"""A damped SLIP hopper in closed loop: the plant for online identification of the leg's
spring and damping constants (seed 002).

Unlike :mod:`legfg.problems.slip_hopper`, whose deadbeat controller knows the true leg, here
the controller acts on what an estimator believes: the data of stride ``n + 1`` depend on
the estimates after stride ``n``.  So the plant is simulated one stride at a time
(:meth:`ClosedLoopHopper.stride`), and :func:`legfg.runner.run_closed_loop` alternates
estimator, controller and plant.

Physics, sensors and units are those of :mod:`~legfg.problems.slip_hopper` (exact stance by
``solve_ivp`` with event detection, ballistic flight in closed form, seed 000's sensors at
``snr_db``), with:

- the true leg ``k, c`` drawn by :func:`scenarios` from ``k`` in [25, 200] and damping ratio
  ``zeta = c / (2 sqrt k)`` in [0, 0.2], and optionally changing during the run: a linear
  drift per stride and a step change at a given stride;
- the estimator's *nominal* values miscalibrated by ``miscal_k`` and ``miscal_c`` (relative;
  seed 002 starts from 20 % errors), :attr:`SlipParamsConfig.nominal`;
- apex goals that may vary as a sinusoid over strides (seed 002's dynamic tracking test);
- the control ``u = (theta_td, rho_lo)`` of each stride known to the estimators: the
  touchdown frame carries ``u_theta_td`` and ``u_rho_lo``, the leg's rest length from
  maximum compression to liftoff (from touchdown to maximum compression it is 1).

Sensor noise is fixed per scenario from a reference stride of the true leg at the nominal
apex goal under exact deadbeat control (sigma = RMS / 10^(snr_db / 20) per channel).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, field

import numpy as np

from legfg.errors import ClippedEstimateWarning, InvalidParameterError, SimulationError
from legfg.models.slip import STANCE_NAMES
from legfg.problems.slip_hopper import (
    G,
    _liftoff_flight,
    _touchdown_state,
    deadbeat_control,
    integrate_stance,
)
from legfg.types import Frame, GaussianEstimate
from legfg.validation import check_fields

CHANNELS = STANCE_NAMES


@dataclass(frozen=True)
class SlipParamsConfig:
    """One closed-loop identification scenario (dimensionless units of seed 000).

    k, zeta : the true leg at the start: spring constant and damping ratio
        ``c / (2 sqrt k)`` (``0 <= zeta < 1``).
    miscal_k, miscal_c : relative miscalibration of the nominal values the estimators start
        from: ``k_nominal = k (1 + miscal_k)``, ``c_nominal = c (1 + miscal_c)``.
    drift_k, drift_c : slow drift of the true values, relative change per stride
        (``k_n = k (1 + drift_k n)``).
    step_stride, step_k, step_c : a step change of the true values by the relative amounts
        from stride ``step_stride`` on (None: no step).
    apex_z, apex_ydot : apex goal (and the initial apex).
    goal_amp_z, goal_amp_ydot, goal_period : sinusoidal apex goals, ``z*_n = apex_z +
        goal_amp_z sin(2 pi n / goal_period)`` for the apex after stride ``n`` (0: constant).
    n_strides : strides per run.  freq_hz, rho0_m : sampling frequency and leg length in
        metres (for the sample period only).  snr_db : sensor SNR in dB.
    prior_err : relative standard deviation of the prior's error at the initial apex.
    event_time_sigma : standard deviation of the error of the touchdown and liftoff
        frames' time stamps (dimensionless time; 0: exact, as the event detection of seed
        000's set-up).  A stamp stays strictly between its neighbouring frames' (the error
        is clipped there), so the stream stays ordered.
    sample_phase : first sample at ``sample_phase * T`` (None: drawn uniformly).
    """

    k: float = 100.0
    zeta: float = 0.1
    miscal_k: float = 0.2
    miscal_c: float = -0.2
    drift_k: float = 0.0
    drift_c: float = 0.0
    step_stride: int | None = None
    step_k: float = 0.0
    step_c: float = 0.0
    apex_z: float = 1.3
    apex_ydot: float = 1.5
    goal_amp_z: float = 0.0
    goal_amp_ydot: float = 0.0
    goal_period: float = 10.0
    n_strides: int = 20
    freq_hz: float = 200.0
    rho0_m: float = 1.0
    snr_db: float = 40.0
    prior_err: float = 0.02
    sample_phase: float | None = None
    event_time_sigma: float = 0.0
    rtol: float = 1e-10
    atol: float = 1e-12

    def __post_init__(self) -> None:
        positive = ("k", "apex_ydot", "goal_period", "freq_hz", "rho0_m")
        check_fields(self, [
            *((name, lambda v: v > 0, "must be > 0") for name in positive),
            ("zeta", lambda v: 0 <= v < 1, "must be in [0, 1)"),
            *((name, lambda v: v > -1, "must be > -1")
              for name in ("miscal_k", "miscal_c", "step_k", "step_c")),
            *((name, lambda v: True, "") for name in ("drift_k", "drift_c", "goal_amp_z",
                                                      "goal_amp_ydot", "snr_db")),
            ("apex_z", lambda v: v > 1, "must be > 1 (above the rest length)"),
            ("prior_err", lambda v: v >= 0, "must be >= 0"),
            ("event_time_sigma", lambda v: v >= 0, "must be >= 0"),
            ("n_strides", lambda v: v >= 1, "must be >= 1"),
        ], integers=("n_strides",))
        if self.step_stride is not None and not (
                isinstance(self.step_stride, (int, np.integer)) and self.step_stride >= 0):
            raise InvalidParameterError("must be an integer >= 0 or None", field="step_stride")
        if self.sample_phase is not None and not 0 <= self.sample_phase < 1:
            raise InvalidParameterError("must be in [0, 1) or None", field="sample_phase")
        if self.apex_z - abs(self.goal_amp_z) <= 1:
            raise InvalidParameterError(
                f"the lowest apex goal, apex_z - |goal_amp_z| = {self.apex_z:g} - "
                f"{abs(self.goal_amp_z):g}, must stay above 1 (the rest length)",
                field="goal_amp_z")
        if self.apex_ydot - abs(self.goal_amp_ydot) <= 0:
            raise InvalidParameterError(
                f"the slowest apex goal, apex_ydot - |goal_amp_ydot| = {self.apex_ydot:g} - "
                f"{abs(self.goal_amp_ydot):g}, must stay > 0", field="goal_amp_ydot")
        for n in range(self.n_strides):  # a drift or step must keep the true leg a leg
            try:
                self.true_params(n)
            except SimulationError as e:
                k_n = self._raw_params(n)[0]  # the spring's changes alone break it?
                fields = self._changes(k_n <= 0 or not self.c < 2 * math.sqrt(k_n), n)
                raise InvalidParameterError(f"{e} (of {self.n_strides} strides): change "
                                            f"{' / '.join(fields)} or n_strides",
                                            field=fields[0]) from None
        kn, cn = self.nominal
        if not cn**2 < 4 * kn:  # the estimators' and controller's leg must be underdamped
            raise InvalidParameterError(
                f"the nominal leg k = k (1 + miscal_k) = {kn:.4g}, c = c (1 + miscal_c) = "
                f"{cn:.4g} is not underdamped (c^2 >= 4k): its damping ratio is "
                f"{cn / (2 * math.sqrt(kn)):.3g} for the true leg's zeta = {self.zeta:g}; "
                "lower zeta or change miscal_k / miscal_c", field="zeta")

    @property
    def c(self) -> float:
        """The true damping at the start."""
        return 2.0 * self.zeta * math.sqrt(self.k)

    @property
    def T(self) -> float:
        """Sample period in dimensionless time."""
        return math.sqrt(G / self.rho0_m) / self.freq_hz

    @property
    def nominal(self) -> tuple[float, float]:
        """The miscalibrated ``(k, c)`` the estimators and the controller start from."""
        return self.k * (1 + self.miscal_k), self.c * (1 + self.miscal_c)

    def _changes(self, spring: bool, n: int) -> list[str]:
        """The fields whose changes up to stride ``n`` take the true leg out of its domain:
        the spring's (``spring``: its changes alone do) or else the damping's."""
        names = ("drift_k", "step_k") if spring else ("drift_c", "step_c")
        stepped = self.step_stride is not None and n >= self.step_stride
        return [f for f in names if getattr(self, f) and (f.startswith("drift") or stepped)] \
            or ["n_strides"]

    def _raw_params(self, n: int) -> tuple[float, float]:
        k = self.k * (1 + self.drift_k * n)
        c = self.c * (1 + self.drift_c * n)
        if self.step_stride is not None and n >= self.step_stride:
            k, c = k * (1 + self.step_k), c * (1 + self.step_c)
        return k, c

    def true_params(self, n: int) -> tuple[float, float]:
        """The true ``(k, c)`` during stride ``n`` (0-based)."""
        k, c = self._raw_params(n)
        if not (k > 0 and 0 <= c < 2 * math.sqrt(k)):
            raise SimulationError(f"the true leg leaves its domain at stride {n}: k={k}, c={c}")
        return k, c

    def goal(self, n: int) -> np.ndarray:
        """The apex goal ``(z, y_dot)`` for the apex after stride ``n``."""
        s = math.sin(2 * math.pi * n / self.goal_period)
        return np.array([self.apex_z + self.goal_amp_z * s,
                         self.apex_ydot + self.goal_amp_ydot * s])


def scenarios(n: int, rng: np.random.Generator, **overrides) -> list[SlipParamsConfig]:
    """``n`` scenarios: ``k ~ U[25, 200]``, ``zeta ~ U[0, 0.2]``, apex ``z ~ U[1.1, 1.5]``,
    ``y_dot ~ U[1, 2]``, the miscalibration signs drawn (magnitude 20 %, seed 002), the
    sample frequency ``~ U[100, 250]`` Hz.  ``overrides``: a value fixes a field, a pair
    ``(lo, hi)`` draws it uniformly."""
    out = []
    for _ in range(n):
        d = {"k": rng.uniform(25, 200), "zeta": rng.uniform(0, 0.2),
             "apex_z": rng.uniform(1.1, 1.5), "apex_ydot": rng.uniform(1.0, 2.0),
             "miscal_k": 0.2 * rng.choice([-1.0, 1.0]), "miscal_c": 0.2 * rng.choice([-1, 1.0]),
             "freq_hz": rng.uniform(100, 250)}
        for key, v in overrides.items():
            if isinstance(v, (tuple, list)) and len(v) == 2:
                v = rng.uniform(*v)
            d[key] = v
        out.append(SlipParamsConfig(**d))
    return out


@dataclass
class StrideTruth:
    """What happened in one stride (for the metrics)."""

    k: float
    c: float
    u: np.ndarray  # (theta_td, rho_lo)
    t_touchdown: float
    t_liftoff: float
    apex: np.ndarray  # the apex reached after the stride (z, y_dot)
    goal: np.ndarray  # the apex goal for it


@dataclass
class _Anchor:  # the flight's start: the initial apex or a liftoff
    t: float
    y: float
    yd: float
    z: float
    zd: float


@dataclass
class ClosedLoopHopper:
    """The plant, one stride at a time: ``stride(u)`` simulates the flight from the last
    liftoff (or the initial apex) to a touchdown at leg angle ``u[0]`` and the stance with
    rest length ``u[1]`` after maximum compression, and returns the stride's frames."""

    cfg: SlipParamsConfig
    rng: np.random.Generator
    strides: list[StrideTruth] = field(default_factory=list)
    truth: dict = field(default_factory=lambda: {"t": [], "stance": [], "x": []})

    def __post_init__(self) -> None:
        cfg = self.cfg
        self._anchor = _Anchor(0.0, 0.0, cfg.apex_ydot, cfg.apex_z, 0.0)
        self._t_lo: float | None = None  # no liftoff before the first touchdown
        self._index = 0
        self._t_last = 0.0  # the last frame's stamp (the prior's time, before any)
        # the stamps' errors from their own stream (spawned: the readings' stream is the
        # same as without them, so runs with and without stamp errors are paired)
        self._stamp_rng = (np.random.default_rng(self.rng.bit_generator.seed_seq.spawn(1)[0])
                           if cfg.event_time_sigma > 0 else None)
        phase = self.rng.uniform() if cfg.sample_phase is None else cfg.sample_phase
        self._next_sample = max(phase, 1e-6) * cfg.T
        self.sigma = self._reference_sigma()
        self._sig = np.array([self.sigma[ch] for ch in CHANNELS])

    # -- noise from a reference stride --------------------------------------------------
    def _reference_sigma(self) -> dict:
        cfg = self.cfg
        apex = np.array([cfg.apex_z, cfg.apex_ydot])
        k, c = cfg.true_params(0)
        u = deadbeat_control(apex, apex, k, c, rtol=cfg.rtol, atol=cfg.atol)
        x_td, t_fall = _touchdown_state(apex[0], apex[1], u[0], 1.0)
        tb, _, tlo, x_lo, sols = integrate_stance(x_td, k, c, 1.0, u[1], cfg.rtol, cfg.atol,
                                                  dense=True)
        tt = np.linspace(0.0, tlo, 400)
        xs = np.array([self._stance_at(sols, tb, t) for t in tt])
        scale = 10.0 ** (-cfg.snr_db / 20.0)
        sig = {ch: scale * float(np.sqrt(np.mean(xs[:, j] ** 2)))
               for j, ch in enumerate(CHANNELS)}
        zd = _liftoff_flight(x_lo)[3]
        sig["t_flight"] = scale * (zd + t_fall)  # RMS of one flight time
        return sig

    @staticmethod
    def _stance_at(sols, t_bottom, tau):
        return sols[0](tau) if tau <= t_bottom else sols[1](tau)

    # -- the estimator's starting point -------------------------------------------------
    def prior(self) -> GaussianEstimate:
        """A flight prior at the initial apex (time 0, y = 0): the true flight state plus a
        draw of ``prior_err`` (relative) on the velocity and height, with that covariance."""
        cfg = self.cfg
        truth = np.array([0.0, cfg.apex_ydot, cfg.apex_z, 0.0])
        sig = np.array([1e-3, cfg.prior_err * cfg.apex_ydot, cfg.prior_err * cfg.apex_z,
                        cfg.prior_err * 1.0])
        mean = truth + self.rng.standard_normal(4) * sig
        return GaussianEstimate(0.0, mean, np.diag(sig**2), phase="flight")

    # -- one stride -----------------------------------------------------------------------
    def _frame(self, t: float, kind: str, data: dict) -> Frame:
        f = Frame(float(t), kind, data, self._index)
        self._index += 1
        return f

    def _samples_until(self, t_end: float) -> np.ndarray:
        T = self.cfg.T
        n = max(0, int(math.ceil((t_end - self._next_sample) / T)))
        ts = self._next_sample + T * np.arange(n)
        ts = ts[ts < t_end]
        self._next_sample += T * ts.size
        return ts

    def _noisy(self, x: np.ndarray) -> dict:
        z = x + self.rng.standard_normal(4) * self._sig
        return {ch: float(v) for ch, v in zip(CHANNELS, z)}

    def stride(self, u) -> list[Frame]:
        """Simulate stride ``len(self.strides)`` under control ``u = (theta_td, rho_lo)``
        and return its frames: flight samples, the touchdown, stance samples, the liftoff.
        Raises :class:`SimulationError` if the leg cannot reach the ground at that angle or
        the hopper falls."""
        cfg = self.cfg
        th_td, rho_lo = (float(v) for v in u)
        if not (abs(th_td) < 0.5 * math.pi and 0 < rho_lo < 2):
            raise SimulationError(f"control outside the leg's range: {u!r}")
        n = len(self.strides)
        k, c = cfg.true_params(n)
        a = self._anchor
        z_td = math.cos(th_td)
        disc = a.zd**2 + 2.0 * (a.z - z_td)
        if disc < 0 or a.z + 0.5 * a.zd**2 <= z_td:
            raise SimulationError(f"stride {n}: the apex is below the touchdown height")
        tau = a.zd + math.sqrt(disc)
        t_td = a.t + tau
        zd_td = a.zd - tau
        s, co = math.sin(th_td), math.cos(th_td)
        x_td = np.array([th_td, a.yd * co - zd_td * s, 1.0, a.yd * s + zd_td * co])
        tb, _, tlo, x_lo, sols = integrate_stance(x_td, k, c, 1.0, rho_lo, cfg.rtol, cfg.atol,
                                                  dense=True)
        t_lo = t_td + tlo
        yl, ydl, zl, zdl = _liftoff_flight(x_lo)
        if zdl <= 0:
            raise SimulationError(f"stride {n}: liftoff with downward velocity")
        frames = []
        for t in self._samples_until(t_td):  # flight: the leg already at the touchdown angle
            frames.append(self._frame(t, "sample", {
                "theta": th_td + float(self.rng.standard_normal()) * self._sig[0]}))
            self._log_flight(t, a)
        td = self._noisy(x_td)
        # the first flight starts at the initial apex, not at a liftoff: its "time of
        # flight" is measured from the start (the estimators skip it: no liftoff height)
        t_start = 0.0 if self._t_lo is None else self._t_lo
        td["t_flight"] = (t_td - t_start
                          + float(self.rng.standard_normal()) * self.sigma["t_flight"])
        td["u_theta_td"] = th_td
        td["u_rho_lo"] = rho_lo
        frames.append(self._frame(t_td, "touchdown", td))
        for t in self._samples_until(t_lo):
            x = self._stance_at(sols, tb, t - t_td)
            frames.append(self._frame(t, "sample", self._noisy(x)))
            self.truth["t"].append(t)
            self.truth["stance"].append(True)
            self.truth["x"].append(np.asarray(x, dtype=float))
        frames.append(self._frame(t_lo, "liftoff", self._noisy(x_lo)))
        if cfg.event_time_sigma > 0:
            frames = self._stamp_errors(frames)
        self._t_last = frames[-1].t
        y_foot = a.y + a.yd * tau - s
        self._anchor = _Anchor(t_lo, y_foot + yl, ydl, zl, zdl)
        self._t_lo = t_lo
        self.strides.append(StrideTruth(k, c, np.array([th_td, rho_lo]), t_td, t_lo,
                                        np.array([zl + 0.5 * zdl**2, ydl]), cfg.goal(n)))
        return frames

    def _stamp_errors(self, frames: list[Frame]) -> list[Frame]:
        """The event frames' stamps with an error of ``event_time_sigma``, clipped to stay
        strictly between the neighbouring frames' (after a liftoff: the next sample; a
        touchdown before it, after a flight shorter than a sample period, is clipped to stay
        after the liftoff's stamp in turn).  Only the stamps change: readings stay those of
        the true event, drawn from the same stream as without stamp errors."""
        out = []
        for j, f in enumerate(frames):
            if f.kind != "sample":
                lo = out[-1].t if out else self._t_last
                hi = frames[j + 1].t if j + 1 < len(frames) else self._next_sample
                gap = 1e-6 * (hi - lo)
                t = f.t + float(self._stamp_rng.standard_normal()) * self.cfg.event_time_sigma
                f = Frame(float(np.clip(t, lo + gap, hi - gap)), f.kind, f.data, f.index)
            out.append(f)
        return out

    def _log_flight(self, t: float, a: _Anchor) -> None:
        """Truth of a flight sample: ``[y, y_dot, z, z_dot]`` (y absolute)."""
        tau = t - a.t
        self.truth["t"].append(t)
        self.truth["stance"].append(False)
        self.truth["x"].append(np.array([a.y + a.yd * tau, a.yd, a.z + a.zd * tau - 0.5 * tau**2,
                                         a.zd - tau]))

    @property
    def apex(self) -> np.ndarray:
        """The true apex ahead (after the last stride)."""
        a = self._anchor
        return np.array([a.z + 0.5 * a.zd**2, a.yd])

    def describe(self) -> dict:
        return {"problem": "slip_params", "config": asdict(self.cfg), "sigma": self.sigma,
                "T": self.cfg.T, "nominal": self.cfg.nominal}


class DeadbeatController:
    """Seed 002's deadbeat apex controller acting on estimates: for stride ``n``, the apex
    ahead from the latest flight estimate (ballistic: ``z + z_dot^2 / 2``, ``y_dot``), the
    leg parameters from the estimate's ``params`` (``k``, ``c``; the nominal values when it
    has none), and ``u = g^-1(apex, goal(n))`` by exact inversion of the return map
    (:func:`~legfg.problems.slip_hopper.deadbeat_control`).

    Non-physical parameter estimates never reach the inversion: ``k <= 0`` (or non-finite)
    is replaced by the last accepted ``k``, negative damping is clipped to 0 and
    over-critical damping to 0.95 of critical; each case is counted in ``stats["clipped"]``
    (with the stride in ``stats["clipped_strides"]``) and warned about
    (:class:`~legfg.errors.ClippedEstimateWarning`).  When the inversion finds no
    solution the previous control is kept (``stats["control_failures"]``)."""

    def __init__(self, cfg: SlipParamsConfig):
        self.cfg = cfg
        self.k_ok, _ = cfg.nominal
        self.u: np.ndarray | None = None
        self.stats = {"clipped": 0, "clipped_strides": [], "control_failures": 0,
                      "params_used": []}

    def parameters(self, est: GaussianEstimate, n: int) -> tuple[float, float]:
        k, c = self.cfg.nominal if est.params is None else (est.params["k"], est.params["c"])
        clipped = False
        if not (np.isfinite(k) and k > 0):
            k, clipped = self.k_ok, True
        self.k_ok = k
        c_max = 0.95 * 2.0 * math.sqrt(k)
        if not np.isfinite(c) or c < 0:
            c, clipped = 0.0, True
        elif c > c_max:
            c, clipped = c_max, True
        if clipped:
            self.stats["clipped"] += 1
            self.stats["clipped_strides"].append(n)
            warnings.warn(f"stride {n}: non-physical leg estimate clipped to k={k:.4g}, "
                          f"c={c:.4g}", ClippedEstimateWarning, stacklevel=2)
        return float(k), float(c)

    def __call__(self, est: GaussianEstimate, n: int) -> np.ndarray:
        """The control of stride ``n``.  Without a usable flight estimate (the estimator
        ended the previous stride in stance, e.g. after a recovery at the liftoff) or when
        the inversion fails, the previous control is kept (``stats["stale_estimates"]``,
        ``stats["control_failures"]``); before any control, the inversion at the goal
        apex with the nominal leg.  Raises :class:`SimulationError` only if even that
        fails."""
        k, c = self.parameters(est, n)
        self.stats["params_used"].append((k, c))
        goal = self.cfg.goal(n)
        if est.phase != "flight":
            self.stats["stale_estimates"] = self.stats.get("stale_estimates", 0) + 1
            return self.u if self.u is not None else self._fallback(goal)
        _, yd, z, zd = (float(v) for v in est.mean)
        apex = np.array([z + 0.5 * max(zd, 0.0) ** 2, yd])
        try:
            self.u = deadbeat_control(apex, goal, k, c, guess=self.u, rtol=1e-8, atol=1e-10)
        except SimulationError:
            self.stats["control_failures"] += 1
            if self.u is None:
                self.u = self._fallback(goal)
        return self.u

    def _fallback(self, goal: np.ndarray) -> np.ndarray:
        self.u = deadbeat_control(goal, goal, *self.cfg.nominal, rtol=1e-8, atol=1e-10)
        return self.u
