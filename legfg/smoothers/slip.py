"""Graph builder of the SLIP fixed-lag smoother (seed 000's models and sensors as factors).

Variables (stance chart ``[theta, theta_dot, rho, rho_dot]`` or flight chart
``[y, y_dot, z, z_dot]``) are created at every stance sample and at both sides of every
event; a whole flight is bridged by one exact ballistic factor from the liftoff to the
touchdown, and the estimate at a flight sample is the ballistic prediction from the liftoff
variable (as in the EKF, no measurement in flight informs the body state).

With ``model_error`` (:func:`legfg.filters.slip_ekf.calibrate_model_error`) each stance
also has two model-error variables ``b`` (compressing, extending half), shared by the
half's transitions (``x_j = g(x_i, dt) + (dt/T) b + w``) and tied to the previous stance's
by a random walk: the AAM's and CAM's errors are smooth functions of the state that repeat
from stride to stride, which white noise ``w`` alone (the EKF's model) cannot represent, so
a filter given the one-step Q is overconfident (NEES far above the state dimension).

Factors per frame, on the same channels as :class:`legfg.filters.slip_ekf.SlipEKF`:

- stance sample: stance transition (AAM or CAM, noise ``Q dt / T``) and the suite's sample
  reading (OSM: the state; RSM/ESM/ESMt: theta, theta_dot);
- liftoff: stance transition to the event, the chart change to a flight variable, and for
  ESMt the leg angle and length at liftoff (which fix the liftoff height, as in the EKF);
- touchdown: the ballistic flight factor, the chart change to a stance variable, the
  measured touchdown leg angle, the suite's touchdown channels (theta_dot; + rho for ESM;
  + the time of flight, between the liftoff flight variable and the touchdown stance
  variable, for ESMt).  A touchdown whose leg-length estimate fails the rest-length gate
  (:meth:`SlipGraphBuilder.touchdown_check`) also gets the rest length as a factor; one
  still rejected restarts the smoother in stance (:meth:`SlipGraphBuilder.event_restart`).

With ``event_time_sigma`` (the accuracy of the event frames' time stamps; 0: exact) the
events' own conditions are factors too: the leg at its rest length at touchdown and a zero
leg force at liftoff (:func:`legfg.factors.events.liftoff_force_factor`; on the
leg-parameter variable when there is one), each with the sigma a time error of
``event_time_sigma`` gives it (:func:`legfg.models.slip.event_condition_sigma`).  Off by
default: seed 000's EKF, the Table I baseline, uses neither.  With them on, every touchdown
has the rest length as a factor, so the rest-length gate above has nothing left to repair;
the batch smoother does not take them (Levenberg-Marquardt holds neither a hard condition
nor a 1e-7-sigma one, see ``_chart``).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from legfg.errors import InvalidDataError, InvalidParameterError
from legfg.factors.events import liftoff_factor, liftoff_force_factor, touchdown_factor
from legfg.factors.flight import flight_factor
from legfg.factors.measurement import state_factor, time_of_flight_factor
from legfg.factors.stance import PARAM_MODELS, leg_parameters, stance_factor
from legfg.filters.kalman import kalman_update
from legfg.filters.slip_ekf import (
    _LO,
    _SAMPLE,
    _TD,
    CHANNELS,
    SAMPLE_SET,
    TOUCHDOWN_SET,
    ModelErrorNoise,
    SlipEKFConfig,
    commanded_rest_length,
    flight_from_anchor,
    interpret_frame,
    motion_model,
    noise_floor,
)
from legfg.keys import model_error_key, param_key, state_key
from legfg.models import slip
from legfg.smoothers.fixed_lag import FixedLagSmoother, GraphUpdate, NotInWindow
from legfg.types import Frame, GaussianEstimate, ParameterEstimate
from legfg.validation import check_number, check_prior

CHART_SIGMA = 1e-7  # the incremental smoother's event constraint: a tight Gaussian
#: relative sigma of the leg length at touchdown about the configured rest length: the SLIP
#: leg touches down at its rest length, up to that length's uncertainty.  Used by the
#: touchdown consistency gate and by a restart at a rejected touchdown (see
#: :meth:`SlipGraphBuilder.event_restart`) when the suite does not measure the length
TOUCHDOWN_REST_SIGMA = 0.05
#: the gate: chi-square (1 dof) of the touchdown leg-length estimate against the rest length
#: beyond which the touchdown is taken as diverged (probability 1e-4 for a consistent one)
TOUCHDOWN_GATE_CHI2 = 15.137


def _chart(n: int, hard: bool) -> gtsam.noiseModel.Base:
    """The change of chart at an event is exact.  ``hard``: a hard constraint
    (``noiseModel.Constrained``, zero sigmas), which the batch smoother needs: with a
    1e-7-sigma Gaussian its Levenberg-Marquardt rejected nearly every step after the first
    liftoff (the second-order residual of a step, divided by 1e-7, swamped the error) and
    drifted.  Otherwise a 1e-7-sigma Gaussian, which iSAM2 needs: with hard constraints
    its marginal covariances of the flight variables next to a touchdown came out far too
    small (smoothed NEES in the thousands on some runs)."""
    if hard:
        return gtsam.noiseModel.Constrained.All(n)
    return gtsam.noiseModel.Diagonal.Sigmas(np.full(n, CHART_SIGMA))


def _window_mean(mean_of, key: int | None) -> np.ndarray | None:
    """The estimate of ``key`` if it is still in the smoother's window, else None."""
    if key is None or mean_of is None:
        return None
    try:
        return mean_of(key)
    except NotInWindow:
        return None


def _diag(sig: np.ndarray) -> gtsam.noiseModel.Base:
    return gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sig, dtype=float))


@dataclass(frozen=True)
class LegParamsModel:
    """The leg-parameter variables of seed 002's identification: ``[log k, c]`` (spring
    and damping constants; the log keeps k > 0 and makes its sigma relative), one per
    stride, shared by every stance factor of the stride and tied stride to stride by a
    random walk, so they follow a slow drift and stay alive however long the run.

    k, c : the nominal values (the prior's mean).
    sigma_log_k : prior sigma of log k (0.25: a 20 % miscalibration is 0.8 sigma).
    sigma_c : prior sigma of c; default ``max(0.25 c, 0.1 sqrt(k))`` (a quarter of the
        nominal, at least 5 % of critical damping, so an undamped nominal can learn some).
    walk_log_k, walk_c : random-walk sigma per stride: the drift the smoother can follow.
        Default 0.5 % of k, and 0.5 % of c with c's floor above (``0.005 max(c, 0.1
        sqrt(k))``): the same relative drift for both.  (Until 2026-12-18 ``walk_c`` was
        0.5 % of critical damping ``2 sqrt(k)``, 2.5-10 % of c per stride for damping ratios
        0.2-0.05, which kept c's estimate from settling below ~1.5 %.)
    walk_huber : the smoother's walk factor is Huber-robust with this threshold (in walk
        sigmas; None: Gaussian): a slow drift stays inside it and is followed as by a
        Gaussian walk, a step change of the leg costs linearly instead of quadratically, so
        the data move the estimate within a stride or two instead of a 0.5 % walk's many.
        The weight is frozen when the older variable leaves the window, so this needs a
        lag of more than a stride (the slip-params suite's 1.5 strides).  (The augmented
        EKF has no such walk: its process noise is Gaussian.)
    """

    k: float
    c: float
    sigma_log_k: float = 0.25
    sigma_c: float | None = None
    walk_log_k: float = 0.005
    walk_c: float | None = None
    walk_huber: float | None = 1.345

    def __post_init__(self) -> None:
        if not (np.isfinite(self.k) and self.k > 0):
            raise InvalidParameterError(f"must be > 0, got {self.k!r}", field="k")
        if not (np.isfinite(self.c) and 0 <= self.c < 2 * np.sqrt(self.k)):
            raise InvalidParameterError(f"must be in [0, 2 sqrt(k)), got {self.c!r}",
                                        field="c")
        for name in ("sigma_log_k", "sigma_c", "walk_log_k", "walk_c", "walk_huber"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v > 0):
                raise InvalidParameterError(f"must be > 0, got {v!r}", field=name)

    @property
    def mean(self) -> np.ndarray:
        return np.array([np.log(self.k), self.c])

    @property
    def prior_cov(self) -> np.ndarray:
        sc = self.sigma_c if self.sigma_c is not None else max(0.25 * self.c,
                                                               0.1 * np.sqrt(self.k))
        return np.diag([self.sigma_log_k**2, sc**2])

    @property
    def walk_cov(self) -> np.ndarray:
        wc = (self.walk_c if self.walk_c is not None
              else 0.005 * max(self.c, 0.1 * np.sqrt(self.k)))
        return np.diag([self.walk_log_k**2, wc**2])

    @staticmethod
    def variable(p: ParameterEstimate) -> tuple[np.ndarray, np.ndarray]:
        """The ``[log k, c]`` mean and covariance of a ``(k, c)`` estimate (the inverse of
        :meth:`estimate`)."""
        k, c = p["k"], p["c"]
        J = np.diag([1.0 / k, 1.0])
        return np.array([np.log(k), c]), J @ np.asarray(p.cov, dtype=float) @ J.T

    @staticmethod
    def estimate(mean: np.ndarray, cov: np.ndarray) -> ParameterEstimate:
        """``(k, c)`` and their covariance from the variable's ``[log k, c]`` marginal
        (``k = exp(log k)``, covariance by the Jacobian ``diag(k, 1)``)."""
        k, c = leg_parameters(mean)
        J = np.diag([k, 1.0])
        return ParameterEstimate(("k", "c"), np.array([k, c]), J @ cov @ J.T)


class SlipGraphBuilder:
    """Turns a SLIP frame stream into variables and factors (see the module docstring).

    ``config`` is the EKF's configuration (motion and sensor models, k, c, rest lengths,
    ``Q`` per period ``T``, sensor sigmas): the smoother and the filter see the same model.
    """

    def __init__(self, config: SlipEKFConfig, model_error: ModelErrorNoise | None = None,
                 robust: tuple[str, float] | None = None,
                 hard_events: bool = False, leg_params: LegParamsModel | None = None,
                 event_time_sigma: float | None = None):
        self.cfg = config
        slip.check_event_time_sigma(event_time_sigma)
        self.event_time_sigma = event_time_sigma
        if leg_params is not None and config.motion not in PARAM_MODELS:
            raise InvalidParameterError(f"leg-parameter variables need a stance model with "
                                        f"a parameter Jacobian {PARAM_MODELS}",
                                        field="leg_params")
        self.leg_params = leg_params
        self.param, self.np_ = None, -1
        self.param_mean = None if leg_params is None else leg_params.mean
        self.param_cov = None  # the last marginal (None: not seen yet)
        self.sig = np.array([config.sigma[ch] for ch in CHANNELS])
        self.rho_lo = config.rho_r if config.rho_lo is None else config.rho_lo
        self.model = motion_model(config.motion)
        self.model_error = model_error
        self.Q = np.asarray(config.Q if model_error is None else model_error.Q)
        self.affine = model_error is not None and model_error.affine
        self.trend = model_error is not None and model_error.trend
        self.t_td = None  # the current stance's touchdown (the trend's origin)
        # the model-error variables' last means, kept across a re-initialisation
        self.bias_mean = self._zero_biases()
        if robust is not None:
            kind, k = robust
            if kind not in ("huber", "cauchy") or not (np.isfinite(k) and k > 0):
                raise InvalidParameterError(f"must be ('huber' | 'cauchy', k > 0), got "
                                            f"{robust!r}", field="robust")
        self.robust = robust
        self._readings: list = []
        self.hard_events = bool(hard_events)  # event constraints as noiseModel.Constrained
        self.synthetic: dict = {}  # frame index -> event made from it (see interpret_frame)

    # -- model-error variables --------------------------------------------------------------
    def _zero_biases(self) -> list:
        d = 4 if self.model_error is None else self.model_error.dim
        return [np.zeros(d), np.zeros(d)]

    def _tau(self, t: float, h: int) -> float | None:
        """The trend's time at ``t`` in half ``h`` (since the stance's touchdown, less the
        half's calibrated centre; 0, the half's middle, with no touchdown known; None
        without a trend)."""
        if not self.trend:
            return None
        if self.t_td is None:
            return 0.0
        c = self.model_error.tau_center
        return t - self.t_td - (0.0 if c is None else float(c[h]))

    def _rate(self, h: int, x: np.ndarray, t: float) -> np.ndarray:
        """The model error per period ``T`` at stance state ``x`` and time ``t`` of half
        ``h``'s variable at its last mean."""
        if not (self.affine or self.trend):  # the constant rate: the mean itself
            return self.bias_mean[h]
        return slip.bias_rate(self.bias_mean[h], x, self.cfg.rho_r, self.affine,
                              self._tau(t, h))[0]

    def _new_biases(self, t: float, mean_of) -> tuple[list, dict, dict]:
        """The two model-error variables (compressing, extending) of a new stance, tied to
        the previous stance's by a random walk while those are still in the window (they
        are at a touchdown whatever the lag: the flight adds no update, see
        :class:`~legfg.smoothers.fixed_lag.NotInWindow`), else (after a restart) started
        from their last mean (zero at first) with the prior."""
        me = self.model_error
        factors, values, stamps = [], {}, {}
        keys = []
        for h in (0, 1):
            self.nb += 1
            kb = model_error_key(self.nb)
            old = self.bias[h] if self.bias is not None else None
            mean = _window_mean(mean_of, old)
            if mean is not None:
                factors.append(gtsam.BetweenFactorVector(
                    old, kb, np.zeros(me.dim),
                    gtsam.noiseModel.Gaussian.Covariance(me.walk[h])))
            else:
                mean = self.bias_mean[h]
                factors.append(gtsam.PriorFactorVector(
                    kb, mean, gtsam.noiseModel.Gaussian.Covariance(me.prior[h])))
            values[kb], stamps[kb] = mean, t
            keys.append(kb)
        self.bias = keys
        return factors, values, stamps

    # -- leg-parameter variables ----------------------------------------------------------
    def _new_params(self, t: float, mean_of) -> tuple[list, dict, dict]:
        """The next stride's leg-parameter variable: a random walk from the previous one
        while it is in the window (as the model-error variables, :meth:`_new_biases`); else
        (after a restart) a prior at the last marginal plus one step of the walk, or at
        first the nominal prior."""
        lp = self.leg_params
        self.np_ += 1
        kp = param_key(self.np_)
        mean = _window_mean(mean_of, self.param)
        if mean is not None:
            noise = gtsam.noiseModel.Gaussian.Covariance(lp.walk_cov)
            if lp.walk_huber is not None:
                noise = gtsam.noiseModel.Robust.Create(
                    gtsam.noiseModel.mEstimator.Huber.Create(lp.walk_huber), noise)
            f = gtsam.BetweenFactorVector(self.param, kp, np.zeros(2), noise)
        else:
            mean = self.param_mean
            cov = lp.prior_cov if self.param_cov is None else self.param_cov + lp.walk_cov
            f = gtsam.PriorFactorVector(kp, mean, gtsam.noiseModel.Gaussian.Covariance(cov))
        self.param = kp
        return [f], {kp: mean}, {kp: t}

    def param_key(self) -> int | None:
        """The current leg-parameter variable (None without ``leg_params``)."""
        return self.param

    def param_estimate(self, mean: np.ndarray, cov: np.ndarray) -> ParameterEstimate:
        """The leg estimate; one the stance model cannot describe (``|c| >= 2 sqrt(k)``:
        over-damped, or as strongly negative) raises ``FloatingPointError``, a divergence
        the smoother restarts from, with the last good estimate's leg."""
        k, c = leg_parameters(mean)
        if not (np.isfinite(k) and np.isfinite(c) and abs(c) < 2.0 * np.sqrt(k)):
            raise FloatingPointError(f"leg estimate outside the model's domain: k={k:.4g}, "
                                     f"c={c:.4g}")
        self.param_mean = np.asarray(mean, dtype=float).copy()
        self.param_cov = np.asarray(cov, dtype=float).copy()
        return LegParamsModel.estimate(mean, cov)

    # -- event conditions -----------------------------------------------------------------
    def _liftoff_condition(self, ks: int, x: np.ndarray, sig_t: float = 0.0
                           ) -> gtsam.CustomFactor:
        """Zero leg force at the liftoff state ``ks`` (``x``: its initial guess, which sets
        the sigma through the force's rate, :func:`legfg.models.slip.liftoff_condition`;
        ``sig_t``: the event time's own uncertainty, :meth:`_event_time`)."""
        c = self.cfg
        k, cc = (c.k, c.c) if self.leg_params is None else leg_parameters(self.param_mean)
        rate = slip.liftoff_condition(x, k, cc, self.rho_lo)[3]
        sig = slip.event_condition_sigma(rate, float(np.hypot(self.event_time_sigma, sig_t)),
                                         slip.EVENT_SIGMA_FLOOR * k)
        noise = _diag([sig])
        if self.leg_params is None:
            return liftoff_force_factor(ks, noise, self.rho_lo, k=c.k, c=c.c)
        return liftoff_force_factor(ks, noise, self.rho_lo, key_params=self.param)

    # -- event times ------------------------------------------------------------------------
    def _event_time(self, t: float, synthetic, t_prev: float | None = None
                    ) -> tuple[float, float]:
        """An event frame's own time and its sigma (:func:`legfg.models.slip.event_time`
        with the config's ``event_stamps``; after ``t_prev``, default the last variable's
        time ``self.t``).  An event made from a sample (``synthetic``) is at that sample."""
        if synthetic is not None or self.cfg.event_stamps == "exact":
            return t, 0.0
        te, st = slip.event_time(t, self.t if t_prev is None else t_prev, self.cfg.T,
                                 self.cfg.event_stamps)
        return float(te), float(st)

    def _event_force_var(self, x: np.ndarray, sig_t: float, rest: float) -> float:
        """:func:`legfg.models.slip.event_force_variance` at stance state ``x`` (0 for an
        exact time)."""
        if sig_t <= 0:
            return 0.0
        c = self.cfg
        k, cc = (c.k, c.c) if self.leg_params is None else leg_parameters(self.param_mean)
        return float(slip.event_force_variance(x, sig_t, k, cc, rest))

    def _latched(self, x: np.ndarray, sig_t: float) -> np.ndarray:
        """The sensor sigmas of readings latched at an event whose time is known to
        ``sig_t``, at the stance state ``x`` there: each stance reading's sigma with its
        rate times ``sig_t`` added in quadrature (:func:`legfg.models.slip.reading_rates`)."""
        if sig_t <= 0:
            return self.sig
        c = self.cfg
        k, cc = (c.k, c.c) if self.leg_params is None else leg_parameters(self.param_mean)
        rate = slip.reading_rates(x, range(4), k, cc, c.rho_r, self.rho_lo)
        out = self.sig.copy()
        out[:4] = np.sqrt(out[:4] ** 2 + (rate * sig_t) ** 2)
        return out

    # -- helpers --------------------------------------------------------------------------
    def _robust(self, noise: gtsam.noiseModel.Base) -> gtsam.noiseModel.Base:
        """``noise`` wrapped in the configured M-estimator (sensor readings only)."""
        if self.robust is None:
            return noise
        kind, k = self.robust
        est = {"huber": gtsam.noiseModel.mEstimator.Huber,
               "cauchy": gtsam.noiseModel.mEstimator.Cauchy}[kind].Create(k)
        return gtsam.noiseModel.Robust.Create(est, noise)

    def _reading(self, key: int, comps, z: np.ndarray, sig: np.ndarray):
        """A reading of state components ``comps`` (a state factor, robust if configured)."""
        comps = list(comps)
        f = state_factor(key, comps, z[comps], self._robust(_diag(sig[comps])))
        self._readings.append(f)
        return f

    def _new_key(self) -> int:
        self.n += 1
        return state_key(self.n)

    def _q(self, dt: float, event_var: float = 0.0) -> gtsam.noiseModel.Base:
        """The stance step's white noise over ``dt``; ``event_var``: the variance an event
        time's uncertainty adds to its ``rho_dot``
        (:func:`legfg.models.slip.event_force_variance`)."""
        Q = self.Q * dt / self.cfg.T
        if event_var > 0:
            Q = Q.copy()
            Q[3, 3] += event_var
        return gtsam.noiseModel.Gaussian.Covariance(Q)

    def _flight_predict(self, t: float, t_anchor: float | None = None):
        """Ballistic estimate at ``t`` from a flight variable at ``t_anchor`` (default: the
        liftoff; backwards in time from the touchdown end)."""
        dt = t - (self.t_lo if t_anchor is None else t_anchor)
        return lambda mean, cov: flight_from_anchor(mean, cov, dt)

    def _stance_step(self, t: float, mean_of, liftoff_sigma: float = 0.0
                     ) -> tuple[int, list, np.ndarray, dict]:
        """A new stance variable at ``t`` tied to the previous one by the stance model (and
        the stance half's model-error variable); returns its key, the factors, its initial
        value and time stamps to refresh.  A liftoff at ``t`` known to ``liftoff_sigma``
        (and a touchdown's pending variance, ``self.event_var``) adds to the step's
        ``rho_dot`` noise (:meth:`_q`, :meth:`_event_force_var`)."""
        event_var, self.event_var = self.event_var, 0.0
        ki, dt = self.key, t - self.t
        x0 = mean_of(ki)
        kj = self._new_key()
        c = self.cfg
        k, cc, kp, stamps = c.k, c.c, None, {}
        if self.leg_params is not None:  # the stride's parameter variable, kept in the window
            kp = self.param
            k, cc = leg_parameters(mean_of(kp))
            stamps[kp] = t
        guess, _ = self.model(x0, dt, k, cc, c.rho_r, self.rho_lo)
        event_var += self._event_force_var(guess, liftoff_sigma, self.rho_lo)
        if self.model_error is None:
            f = stance_factor(ki, kj, dt, c.k, self._q(dt, event_var), c.motion, c.c,
                              c.rho_r, self.rho_lo, key_params=kp)
            return kj, [f], guess, stamps
        h = int(x0[3] >= 0)
        kb = self.bias[h]
        # the variable's current mean: this step's initial guess (below), a liftoff
        # restart's prediction and the next prior after a restart use it
        self.bias_mean[h] = mean_of(kb)
        me = self.model_error
        guess = guess + slip.bias_step_scale(dt, c.T, me.dt_power) * self._rate(h, x0, self.t)
        f = stance_factor(ki, kj, dt, c.k, self._q(dt, event_var), c.motion, c.c, c.rho_r,
                          self.rho_lo, key_bias=kb, T=c.T, key_params=kp, bias_affine=self.affine,
                          bias_power=me.dt_power, bias_tau=self._tau(self.t, h))
        # both halves' variables stay in the window while the stance lasts
        return kj, [f], guess, {**stamps, **{b: t for b in self.bias}}

    def stats(self) -> dict:
        """Counts for the run result: events made from samples (see
        :func:`~legfg.filters.slip_ekf.interpret_frame`)."""
        return {"synthetic_events": len(self.synthetic),
                "synthetic": sorted(self.synthetic.items())}

    def outside_domain(self, mean: np.ndarray, upd: GraphUpdate) -> bool:
        """A diverged estimate of a state variable (see
        :func:`legfg.models.slip.outside_domain`); a flight sample's ballistic prediction
        is not checked (past a missed touchdown it may legitimately reach the ground)."""
        if upd.predict is not None:
            return False
        return bool(slip.outside_domain(mean, upd.phase == "stance", self.cfg.rho_r))

    def event_restart(self, frame: Frame, last: GaussianEstimate) -> GaussianEstimate | None:
        """The estimate to restart from in the phase the data say, when the smoother has
        rejected ``frame`` (it failed again after re-initialising from ``last``, the last
        good estimate, already inflated): None unless ``frame`` is a phase change.

        - A touchdown (or a stance sample in flight, see
          :func:`~legfg.filters.slip_ekf.interpret_frame`) whose flight estimate cannot
          reach the measured leg (a body below the ground, say, after a bad liftoff
          estimate).  Without this, every later stance sample retries the same touchdown
          from the same flight and the smoother never regains stance.  The stance estimate
          at the event: ``last`` predicted ballistically to the event time, its height
          replaced by the one the measured leg angle gives with the leg at touchdown length
          (the suite's leg-length reading; without one, the rest length ``rho_r`` with a
          relative sigma :data:`TOUCHDOWN_REST_SIGMA`), mapped to the stance chart and
          updated with the frame's other touchdown channels (theta_dot, which with the
          horizontal speed fixes the vertical one; rho_dot for OSM).  The leg length is
          held out of that update (it would otherwise be moved through the flight
          velocities, which are what went wrong).  The time of flight is not used.
        - A liftoff in stance: ``last`` predicted by the stance model to the event (in
          steps of at most one period, with the model-error variables' last means and
          prior where the smoother has them) and mapped to the flight chart; its leg
          readings are not used.  (The EKF lifts off from its last good stance state
          without the prediction.)
        """
        stance = last.phase == "stance"
        try:
            kind, z, synthetic = interpret_frame(frame, stance, self.cfg.sensor, -np.inf,
                                                 self.cfg.recover_events)
        except InvalidDataError:
            return None
        c = self.cfg
        # the event's own time (sample stamps: mid-period, as in add); the restart's
        # reset finds it by the frame's stamp, the estimate's label (self.event_stamp)
        t_ev, sig_t = float(frame.t), 0.0
        if kind in (_TD, _LO):
            t_ev, sig_t = self._event_time(t_ev, synthetic, float(last.t))
        self.event_stamp = (float(frame.t), t_ev, 0.0) if sig_t > 0 else None
        dt = t_ev - float(last.t)
        x, P = np.asarray(last.mean, dtype=float), np.asarray(last.cov, dtype=float)
        if kind == _TD and not stance:
            xf, Pf = flight_from_anchor(x, P, dt)
            th = z[0]
            lin = [ch for ch in TOUCHDOWN_SET[c.sensor] if ch < 4]
            measured = 2 in lin
            rho = z[2] if measured else c.rho_r
            s_rho = self.sig[2] if measured else TOUCHDOWN_REST_SIGMA * c.rho_r
            co = np.cos(th)
            if not (abs(th) < 0.5 * np.pi and rho > 0):
                return None
            xf = xf.copy()
            xf[2] = rho * co  # the height the measured leg gives: known only through it
            Pf = Pf.copy()
            Pf[2, :] = Pf[:, 2] = 0.0
            Pf[2, 2] = (s_rho * co) ** 2
            xs, Jx, Jth = slip.flight_to_stance(xf, th)
            sg = self._latched(xs, sig_t)  # (the sensor sigmas with exact stamps)
            if measured:
                s_rho = sg[2]
            Ps = Jx @ Pf @ Jx.T + sg[0] ** 2 * np.outer(Jth, Jth)
            Ps[2, :] = Ps[:, 2] = 0.0  # the leg length is the reading or the rest length,
            Ps[2, 2] = s_rho**2  # whatever the flight said
            Ps[3, 3] += self._event_force_var(xs, sig_t, c.rho_r)
            upd = [ch for ch in lin if ch in (1, 3)]
            if upd:
                H = np.eye(4)[upd]
                xs, Ps, _ = kalman_update(xs[None], Ps[None], (z[upd] - xs[upd])[None],
                                          H[None], np.diag(sg[upd] ** 2)[None])
                xs, Ps = xs[0], Ps[0]
            return GaussianEstimate(frame.t, xs, 0.5 * (Ps + Ps.T), phase="stance",
                                    params=last.params)
        if kind == _LO and stance:
            k, cc = c.k, c.c
            if last.params is not None:
                k, cc = last.params["k"], last.params["c"]
            me = self.model_error
            n = max(1, int(np.ceil(abs(dt) / c.T - 1e-9)))
            step = dt / n
            # the affine / powered variable's map into the prediction, summed over the steps
            general = me is not None and (self.affine or self.trend or
                                          me.dt_power is not None)
            J_sum = np.zeros((4, me.dim)) if general else None
            for m in range(n):
                h = int(x[3] >= 0)
                if me is not None:
                    rate, _, Jb = slip.bias_rate(self.bias_mean[h], x, c.rho_r, self.affine,
                                                 self._tau(float(last.t) + m * step, h))
                    scale = slip.bias_step_scale(step, c.T, me.dt_power)
                x, F = self.model(x, step, k, cc, c.rho_r, self.rho_lo)
                P = F @ P @ F.T + self.Q * abs(step) / c.T
                if me is not None:  # x_j = g(x_i) + (dt/T) b_h + w, b_h at its last mean
                    x = x + scale * rate
                if general:
                    J_sum += np.multiply(scale, Jb.T).T
            if me is not None:  # ...and its prior: one variable over the whole prediction
                h = int(x[3] >= 0)
                if general:
                    P = P + J_sum @ me.prior[h] @ J_sum.T
                else:
                    P = P + (dt / c.T) ** 2 * me.prior[h]
            xs, Ps = x, P.copy()
            Ps[3, 3] += self._event_force_var(xs, sig_t, self.rho_lo)
            xf, J = slip.stance_to_flight(xs)
            return GaussianEstimate(frame.t, xf, J @ Ps @ J.T, phase="flight",
                                    params=last.params)
        return None

    def touchdown_check(self, mean: np.ndarray, cov: np.ndarray) -> str | None:
        """A touchdown's consistency gate (``GraphUpdate.check``): the leg touches down at
        its rest length, so a leg-length estimate with ``(rho - rho_r)^2 / (P_rho +
        (TOUCHDOWN_REST_SIGMA rho_r)^2) > TOUCHDOWN_GATE_CHI2`` is a flight that met the
        ground where the leg cannot (a body nearly on the ground, after a wrong liftoff
        estimate).  The smoother then adds the rest length as a factor
        (``GraphUpdate.repair``) and iterates, so that the window moves the flight; if the
        estimate still fails, the frame is rejected and the smoother restarts in stance at
        it (:meth:`event_restart`).  A confident estimate passes within about 0.2 ``rho_r``
        of the rest length.

        Why a gate and not the factor at every touchdown: seed 000's EKF does not use the
        rest length as a reading, and the smoother is compared with it on the same
        information.  (An estimate that passes, the EKF's case too, is left alone.)"""
        r = self.cfg.rho_r
        d2 = (mean[2] - r) ** 2 / (cov[2, 2] + (TOUCHDOWN_REST_SIGMA * r) ** 2)
        if d2 > TOUCHDOWN_GATE_CHI2:
            return f"touchdown leg length {mean[2]:.3g} inconsistent with the rest length {r:.3g}"
        return None

    # -- builder protocol -----------------------------------------------------------------
    def forget(self) -> None:
        """Before a cold restart: the model-error means and the leg's parameters back to
        their priors (the commanded rest length, a control input, is kept)."""
        self.bias_mean = self._zero_biases()
        if self.leg_params is not None:
            self.param_mean, self.param_cov = self.leg_params.mean, None

    def reset(self, prior: GaussianEstimate, restart: bool = False) -> GraphUpdate:
        """The first variable and its prior; ``restart`` (a re-initialisation after a
        gtsam failure, not a new run) keeps the model-error variables' learned means and
        takes the leg variable from the prior's ``params`` (the last good estimate's)."""
        if not restart:  # (a restart's is the last good estimate)
            check_prior(prior, 4, phase=True)
        self.n = 0
        self.key = state_key(0)
        self.t = float(prior.t)
        # a restart from an event frame's estimate (labelled with the frame's stamp): the
        # event's own time and its pending rho_dot variance (sample stamps, _event_time)
        ev = getattr(self, "event_stamp", None) if restart else None
        self.event_stamp, pending = None, 0.0
        if ev is not None and ev[0] == self.t:
            self.t, pending = ev[1], ev[2]
        self.stance = prior.phase == "stance"
        if not self.stance:
            self.t_td = None
        elif not restart or self.t_td is None:  # a first stance prior: its own time
            self.t_td = self.t
        self.key_lo, self.t_lo = (None, None) if self.stance else (self.key, self.t)
        self.sig_t_lo = 0.0  # the liftoff time's sigma (see _event_time)
        self.event_var = pending  # a touchdown's rho_dot variance for the next step
        # a time of flight needs a liftoff frame's leg readings (not a flight prior)
        self.liftoff_read = False
        mean = np.asarray(prior.mean, dtype=float)
        noise = gtsam.noiseModel.Gaussian.Covariance(np.asarray(prior.cov, dtype=float))
        factors = [gtsam.PriorFactorVector(self.key, mean, noise)]
        values, stamps = {self.key: mean}, {self.key: self.t}
        self.nb, self.bias = -1, None
        if not restart:
            self.bias_mean = self._zero_biases()
            self.synthetic = {}
            c = self.cfg
            self.rho_lo = c.rho_r if c.rho_lo is None else c.rho_lo  # until a command
        if self.model_error is not None and self.stance:
            f, v, st = self._new_biases(self.t, None)
            factors += f
            values.update(v)
            stamps.update(st)
        if self.leg_params is not None:
            if not restart:
                self.param_mean, self.param_cov = self.leg_params.mean, None
            elif prior.params is not None:  # the last good estimate's leg, not the last one
                self.param_mean, self.param_cov = LegParamsModel.variable(prior.params)
            self.param = None
            f, v, st = self._new_params(self.t, None)
            factors += f
            values.update(v)
            stamps.update(st)
        return GraphUpdate(factors, values, stamps, self.key, phase=prior.phase)

    def add(self, frame: Frame, mean_of) -> GraphUpdate:
        kind, z, synthetic = interpret_frame(frame, self.stance, self.cfg.sensor, self.t,
                                             self.cfg.recover_events)
        rho_lo = commanded_rest_length(frame)
        if rho_lo is not None:  # this stride's command (a closed-loop controller's)
            self.rho_lo = rho_lo
        if synthetic is not None:  # by frame: a retried frame (after a restart) counts once
            self.synthetic[frame.index] = synthetic
        self._readings = []  # this frame's sensor-reading factors
        t = float(frame.t)
        if kind == _SAMPLE and not self.stance:  # flight sample: predicted from the liftoff
            pred = self._flight_predict(t)
            return GraphUpdate(key=self.key_lo, predict=pred, phase="flight",
                               record=[(self.key_lo, t, frame.index, pred, "flight")])
        sig = self.sig
        if kind == _SAMPLE:
            kj, factors, guess, stamps = self._stance_step(t, mean_of)
            factors.append(self._reading(kj, SAMPLE_SET[self.cfg.sensor], z, sig))
            self.key, self.t = kj, t
            return GraphUpdate(factors, {kj: guess}, {kj: t, **stamps}, kj, phase="stance",
                               record=[(kj, t, frame.index, None, "stance")],
                               readings=self._readings)
        if kind == _LO:
            t, sig_t = self._event_time(t, synthetic)
            ks, factors, guess, stamps = self._stance_step(t, mean_of, sig_t)
            if 4 in TOUCHDOWN_SET[self.cfg.sensor] and synthetic is None:
                # ESMt: leg angle and length at liftoff
                factors.append(self._reading(ks, (0, 2), z, self._latched(guess, sig_t)))
            kf = self._new_key()
            xf, _ = slip.stance_to_flight(guess)
            factors.append(liftoff_factor(ks, kf, _chart(4, self.hard_events)))
            if self.event_time_sigma is not None and synthetic is None:
                factors.append(self._liftoff_condition(ks, guess, sig_t))
            self.key, self.t, self.stance = kf, t, False
            self.key_lo, self.t_lo, self.liftoff_read = kf, t, synthetic is None
            self.sig_t_lo = sig_t
            self.event_stamp = (float(frame.t), t, 0.0) if sig_t > 0 else None
            # a liftoff made from a sample is that sample's estimate too
            record = ([] if synthetic is None else
                      [(kf, t, frame.index, self._flight_predict(t), "flight")])
            return GraphUpdate(factors, {ks: guess, kf: xf}, {ks: t, kf: t, **stamps}, kf,
                               phase="flight", record=record, readings=self._readings)
        # touchdown
        assert kind == _TD
        t, sig_t = self._event_time(t, synthetic)
        x_lo = mean_of(self.key_lo)
        dt = t - self.t_lo
        xf, _ = slip.flight_predict(x_lo, dt)
        kf, ks = self._new_key(), self._new_key()
        xs, _, _ = slip.flight_to_stance(xf, z[0])
        floor = _diag(np.full(4, np.sqrt(noise_floor(dt))))
        sig = self._latched(xs, sig_t)
        if sig_t > 0:  # the time of flight, from two states each off its event's time
            sig = sig.copy()
            sig[4] = np.sqrt(sig[4] ** 2 + sig_t**2 + self.sig_t_lo**2)
        factors = [
            flight_factor(self.key_lo, kf, dt, floor),
            touchdown_factor(kf, ks, _chart(3, self.hard_events)),
            self._reading(ks, (0,), z, sig),
        ]
        lin = [c for c in TOUCHDOWN_SET[self.cfg.sensor] if c < 4]
        factors.append(self._reading(ks, lin, z, sig))
        if 4 in TOUCHDOWN_SET[self.cfg.sensor] and self.liftoff_read and synthetic is None:
            tof = time_of_flight_factor(self.key_lo, ks, z[4], self._robust(_diag(sig[[4]])))
            factors.append(tof)
            self._readings.append(tof)
        values, stamps = {kf: xf, ks: xs}, {kf: t, ks: t}
        if self.model_error is not None:
            f, v, st = self._new_biases(t, mean_of)
            factors += f
            values.update(v)
            stamps.update(st)
        if self.leg_params is not None:
            f, v, st = self._new_params(t, mean_of)
            factors += f
            values.update(v)
            stamps.update(st)
        self.key, self.t, self.stance, self.t_td = ks, t, True, t
        self.event_var = self._event_force_var(xs, sig_t, self.cfg.rho_r)  # the next step's
        self.event_stamp = (float(frame.t), t, self.event_var) if sig_t > 0 else None
        reanchor = (self.key_lo, kf, lambda t_frame: self._flight_predict(t_frame, t))
        # a touchdown made from a stance sample is that sample's estimate too
        record = [] if synthetic is None else [(ks, t, frame.index, None, "stance")]
        r = self.cfg.rho_r
        if self.event_time_sigma is not None and synthetic is None:
            # the event's condition, the leg at its rest length; a stamp error moves rho by
            # rho_dot per unit time after the event and by z_dot / cos(theta) before it
            sig = slip.event_condition_sigma(slip.touchdown_rate(xs, xf),
                                             np.hypot(self.event_time_sigma, sig_t),
                                             slip.EVENT_SIGMA_FLOOR)
            factors.append(state_factor(ks, [2], np.array([r]), _diag([sig])))
        # the same as a repair: added only if the estimate fails the gate (or leaves the
        # domain), so that the window can fix the flight
        rest = state_factor(ks, [2], np.array([r]), _diag([TOUCHDOWN_REST_SIGMA * r]))
        return GraphUpdate(factors, values, stamps, ks, phase="stance", reanchor=reanchor,
                           record=record, readings=self._readings, check=self.touchdown_check,
                           repair=[rest])


def slip_smoother(config: SlipEKFConfig, lag: float, kind: str = "incremental",
                  model_error: ModelErrorNoise | None = None,
                  robust: tuple[str, float] | None = None,
                  leg_params: LegParamsModel | None = None,
                  event_time_sigma: float | None = None, **kwargs) -> FixedLagSmoother:
    """The SLIP fixed-lag smoother: :class:`SlipGraphBuilder` in a
    :class:`~legfg.smoothers.fixed_lag.FixedLagSmoother` with lag ``lag`` (dimensionless
    time; e.g. one stride period).  With ``model_error`` (see
    :func:`legfg.filters.slip_ekf.calibrate_model_error`) the stance model's error is a
    variable per stance half instead of white noise alone.  ``robust=("huber", 1.345)``
    (or ``"cauchy"``) wraps every sensor reading's noise in that M-estimator (gtsam
    ``noiseModel.Robust``): outliers are down-weighted instead of trusted.
    ``leg_params`` (a :class:`LegParamsModel`): the leg's spring and damping constants are
    variables estimated with the state (seed 002); every estimate then carries ``params``
    (their marginal), and ``config.k``/``config.c`` are not used by the stance model.
    ``event_time_sigma`` (dimensionless time; 0: the event frames' stamps are exact): adds
    the touchdown and liftoff conditions as factors (see the module docstring); None: not.

    Variables leave the window in blocks of a quarter lag by default
    (``marginalize_every``, see :class:`~legfg.smoothers.fixed_lag.FixedLagSmoother`): at
    1000 Hz this makes a run about 8x faster than marginalising at every sample, with the
    same online estimate, and every lagged estimate still has at least ``lag`` behind it.
    Pass ``marginalize_every=None`` for an exact window."""
    if kind == "batch" and event_time_sigma is not None:
        raise InvalidParameterError("the event conditions are not supported by the batch "
                                    "smoother (Levenberg-Marquardt does not hold a hard "
                                    "condition, and a 1e-7 sigma stalls it, see _chart): "
                                    "use kind='incremental'", field="event_time_sigma")
    if not kwargs.get("qr", True):
        raise InvalidParameterError("the SLIP smoother's event constraints (hard, or "
                                    "1e-7-sigma) need QR factorisation: Cholesky fails on "
                                    "them", field="qr")
    lag = check_number(lag, "lag", lambda v: v > 0, "must be > 0")
    kwargs.setdefault("marginalize_every", lag / 4)
    builder = SlipGraphBuilder(config, model_error, robust, hard_events=kind == "batch",
                               leg_params=leg_params, event_time_sigma=event_time_sigma)
    return FixedLagSmoother(builder, lag, kind, **kwargs)
