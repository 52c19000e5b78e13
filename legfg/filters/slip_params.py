"""Baselines for online identification of the SLIP leg's spring and damping (seed 002).

- :class:`AugmentedSlipEKF`: the SLIP EKF with the state augmented by the leg parameters
  ``[log k, c]`` (the same variables, prior and per-stride random walk as the smoother's
  :class:`~legfg.smoothers.slip.LegParamsModel`), so the Kalman gain moves them with every
  reading.
- :class:`AdaptiveLawEKF`: seed 002's once-per-step adaptive law on top of the SLIP EKF:
  after each stride the apex prediction error ``e_n = X_{n+1} - g_p(X_n, u_n)`` corrects the
  parameters, ``p <- p + K_e J^-1 e_n`` with ``J = dg/dp`` (by central differences), and the
  EKF's stance model uses the new ``p``.  ``g`` is the exact return map or the approximate
  analytic one (:func:`legfg.models.slip.apex_return_map`, seed 002's two options); the
  apexes ``X`` are the EKF's own estimates at liftoff (the law has no other sensor).

The augmented EKF shares the SLIP EKF's equations (the model functions, the Kalman
predict/update, the sensor model :func:`~legfg.filters.slip_ekf.measurement_model` and the
liftoff height); only the bookkeeping of the augmented state is its own.

Both implement the estimator interface, read the stride's control from the touchdown
frames (``u_theta_td``, ``u_rho_lo``), and return estimates whose ``params`` carry the
current ``(k, c)`` (the augmented EKF with their marginal covariance, the adaptive law with
none: NaN).  Frames are read and validated by the SLIP EKF's rules
(:func:`~legfg.filters.slip_ekf.interpret_frame`).
"""

from __future__ import annotations

import numpy as np

from legfg.errors import InvalidDataError, InvalidParameterError
from legfg.filters.kalman import gated_update, kalman_predict, kalman_update, restart_factor
from legfg.filters.slip_ekf import (
    _LO,
    _TD,
    CONTROL_THETA_TD,
    SAMPLE_SET,
    TOUCHDOWN_SET,
    SlipEKF,
    SlipEKFConfig,
    commanded_rest_length,
    interpret_frame,
    latched_variance,
    liftoff_height,
    measurement_model,
    motion_model,
    noise_floor,
    tof_defined,
)
from legfg.linalg import is_valid_gaussian
from legfg.models import slip
from legfg.types import Frame, GaussianEstimate, ParameterEstimate
from legfg.validation import check_prior

PARAM_NAMES = ("k", "c")


def _params_of(v: np.ndarray, cov: np.ndarray | None = None) -> ParameterEstimate:
    """``(k, c)`` from ``[log k, c]`` (and its covariance, by the Jacobian diag(k, 1))."""
    k, c = float(np.exp(v[0])), float(v[1])
    if cov is None:
        return ParameterEstimate(PARAM_NAMES, np.array([k, c]), np.full((2, 2), np.nan))
    J = np.diag([k, 1.0])
    return ParameterEstimate(PARAM_NAMES, np.array([k, c]), J @ cov @ J.T)


def _apex(flight_mean: np.ndarray) -> np.ndarray:
    """The apex ``(z, y_dot)`` ahead of a flight state ``[y, y_dot, z, z_dot]``."""
    _, yd, z, zd = (float(v) for v in flight_mean)
    return np.array([z + 0.5 * max(zd, 0.0) ** 2, yd])


class AugmentedSlipEKF:
    """The SLIP EKF on the augmented state ``[x (4), log k, c]``.

    ``config`` gives the motion model (it must have a parameter Jacobian: "AAM" or "RK4"),
    the sensors, ``Q`` and the rest lengths; ``leg_params`` the parameters' prior and
    random walk (a :class:`~legfg.smoothers.slip.LegParamsModel`; its walk is added at each
    touchdown).  In flight the filter propagates the flight state ballistically (exact);
    touchdown and liftoff change the chart of the first four components, the parameters
    carry over.  A non-finite or indefinite estimate, or a state outside the models' domain,
    restarts from the last good estimate with the covariance times
    ``config.recovery_inflation`` (``stats["recoveries"]``).  ``config.gate`` and
    ``config.gate_patience`` gate the readings as in the SLIP EKF
    (:func:`~legfg.filters.kalman.gated_update`; ``stats["gated"]``,
    ``stats["gate_inflations"]``).  ``event_time_sigma`` (None: off) adds the events'
    conditions as updates, as the smoother's factors
    (:class:`~legfg.smoothers.slip.SlipGraphBuilder`): the leg at its rest length after a
    touchdown's chart change, and a zero leg force before a liftoff's, with the sigma of
    :func:`~legfg.models.slip.event_condition_sigma` (once linearised, as every EKF
    update)."""

    def __init__(self, config: SlipEKFConfig, leg_params,
                 event_time_sigma: float | None = None):
        if config.motion not in ("AAM", "RK4"):
            raise InvalidParameterError("the augmented EKF needs a stance model with a "
                                        "parameter Jacobian (AAM or RK4)", field="motion")
        if config.divergence_nis is not None:  # SlipEKF's, not (yet) this filter's
            raise InvalidParameterError("not supported by the augmented EKF",
                                        field="divergence_nis")
        slip.check_event_time_sigma(event_time_sigma)
        self.config, self.leg_params = config, leg_params
        self.event_time_sigma = event_time_sigma
        self.model = motion_model(config.motion)
        self.sig = np.array([config.sigma[ch] for ch in ("theta", "theta_dot", "rho",
                                                         "rho_dot", "t_flight")])
        self.stats: dict = {}

    def reset(self, prior: GaussianEstimate) -> None:
        cfg, lp = self.config, self.leg_params
        mean, cov = check_prior(prior, 4, definite=False, phase=True)
        self.x = np.concatenate([mean, lp.mean])
        self.P = np.zeros((6, 6))
        self.P[:4, :4] = cov
        self.P[4:, 4:] = lp.prior_cov
        self.stance = prior.phase == "stance"
        self.t = float(prior.t)
        self.z_lo = np.nan  # liftoff height for the next time of flight
        self.var_z_lo = np.nan
        self.rho_lo = cfg.rho_r if cfg.rho_lo is None else cfg.rho_lo
        self.gated_run = 0  # consecutive gated updates
        self._restart_factor = 1.0  # product of the restart factors since an accepted frame
        self.stats = {"frames": 0, "recoveries": 0, "failures": [], "synthetic_events": 0,
                      "gated": 0, "gate_inflations": 0, "tof_undefined": 0}

    # -- the filter ---------------------------------------------------------------------
    def _predict(self, F4: np.ndarray, x4: np.ndarray, Q4: np.ndarray,
                 Fp: np.ndarray | None = None) -> None:
        F = np.eye(6)
        F[:4, :4] = F4
        if Fp is not None:
            F[:4, 4:] = Fp
        Q = np.zeros((6, 6))
        Q[:4, :4] = Q4
        self.x = np.concatenate([x4, self.x[4:]])
        _, P = kalman_predict(self.x[None], self.P[None], F[None], Q[None])
        self.P = P[0]

    def _stance_predict(self, t: float) -> None:
        cfg = self.config
        dt = t - self.t
        k, c = float(np.exp(self.x[4])), float(self.x[5])
        x4, F4, Jp = self.model(self.x[:4], dt, k, c, cfg.rho_r, self.rho_lo, params=True)
        self._predict(F4, x4, np.asarray(cfg.Q) * dt / cfg.T,
                      np.column_stack([k * Jp[:, 0], Jp[:, 1]]))

    def _flight_predict(self, t: float) -> None:
        dt = t - self.t
        x4, F4 = slip.flight_predict(self.x[:4], dt)
        self._predict(F4, x4, np.eye(4) * noise_floor(dt))

    def _update(self, z: np.ndarray, channels, time_sigma: float = 0.0) -> None:
        """The readings ``channels``; ``time_sigma``: latched at an event whose time is
        known to that sigma (``event_stamps="sample"``, as in the SLIP EKF)."""
        channels = np.asarray(list(channels), dtype=int)
        if not channels.size:
            return
        h, H4, R = measurement_model(self.x[None, :4], channels, self.sig[None],
                                     np.array([self.z_lo]), np.array([self.var_z_lo]))
        if time_sigma > 0:
            k, c = float(np.exp(self.x[4])), float(self.x[5])
            idx = np.arange(channels.size)
            R[:, idx, idx] += latched_variance(self.x[None, :4], channels,
                                               np.array([time_sigma]), [k], [c],
                                               [self.config.rho_r], [self.rho_lo])
        H = np.zeros((1, channels.size, 6))
        H[:, :, :4] = H4  # the readings do not see the leg parameters directly
        gate = np.nan if self.config.gate is None else self.config.gate
        x, P, _, rejected, inflated = gated_update(
            self.x[None], self.P[None], z[channels][None] - h, H, R, gate,
            np.array([self.gated_run]), self.config.gate_patience)
        self.x, self.P = x[0], P[0]
        self.gated_run = self.gated_run + 1 if rejected[0] else 0
        self.stats["gated"] += int(rejected[0])
        self.stats["gate_inflations"] += int(inflated[0])

    def _condition(self, e: float, H: np.ndarray, rate: float, floor: float,
                   sig_t: float = 0.0) -> None:
        """An event condition ``e(x) = 0`` (``H``: its Jacobian in the 6-dim state);
        ``sig_t``: the event time's own uncertainty (sample stamps)."""
        sig = slip.event_condition_sigma(rate, float(np.hypot(self.event_time_sigma, sig_t)),
                                         floor)
        x, P, _ = kalman_update(self.x[None], self.P[None], np.array([[-e]]), H[None, None],
                                np.array([[[sig * sig]]]))
        self.x, self.P = x[0], P[0]

    def _event_time(self, kind: int, t: float, synthetic) -> tuple[float, float]:
        """An event's own time and its sigma: its stamp, or mid-period before it with
        "sample" stamps (as in the SLIP EKF); a sample's or a synthetic event's, its
        stamp."""
        if kind in (_TD, _LO) and synthetic is None and self.config.event_stamps != "exact":
            te, st = slip.event_time(t, self.t, self.config.T, self.config.event_stamps)
            return float(te), float(st)
        return t, 0.0

    def _touch_down(self, t: float, theta: float, sig_t: float) -> np.ndarray:
        """The touchdown's prediction: flight to ``t``, the change of chart with the
        measured leg angle (its variance latched off the event's time by ``sig_t``) and
        the stride's random walk of the leg parameters; returns the flight state."""
        self._flight_predict(t)
        x_flight = self.x[:4].copy()
        x4, Jx, Jth = slip.flight_to_stance(self.x[:4], theta)
        Q4 = (self.sig[0] ** 2 + (x4[1] * sig_t) ** 2) * np.outer(Jth, Jth)
        self._predict(Jx, x4, Q4)
        self.P[4:, 4:] += self.leg_params.walk_cov  # the stride's random walk
        self.stance = True
        return x_flight

    def _apply(self, kind: int, z: np.ndarray, t: float, synthetic) -> None:
        cfg = self.config
        t, sig_t = self._event_time(kind, t, synthetic)
        if kind == _TD:
            x_flight = self._touch_down(t, z[0], sig_t)
            if self.event_time_sigma is not None and synthetic is None:  # rho = rho_r
                self._condition(self.x[2] - cfg.rho_r, np.eye(6)[2],
                                slip.touchdown_rate(self.x[:4], x_flight), slip.EVENT_SIGMA_FLOOR,
                                sig_t)
            tds = list(TOUCHDOWN_SET[cfg.sensor])
            if not np.isfinite(self.z_lo) or synthetic is not None:
                tds = [ch for ch in tds if ch != 4]
            elif 4 in tds and not tof_defined(self.x[None, :4], np.array([self.z_lo]))[0]:
                tds = [ch for ch in tds if ch != 4]  # no flight from z_lo reaches the state
                self.stats["tof_undefined"] += 1
            self._update(z, tds, sig_t)  # theta entered the chart change (as in the EKF)
        elif kind == _LO:
            self._stance_predict(t)
            if self.event_time_sigma is not None and synthetic is None:  # zero leg force
                k, c = float(np.exp(self.x[4])), float(self.x[5])
                e, Jx, Jp, rate = slip.liftoff_condition(self.x[:4], k, c, self.rho_lo,
                                                         log_k=True)
                self._condition(e, np.r_[Jx, Jp], rate, slip.EVENT_SIGMA_FLOOR * k, sig_t)
            x4, J = slip.stance_to_flight(self.x[:4])
            self._predict(J, x4, np.zeros((4, 4)))
            self.stance = False
            if synthetic is None:
                z_lo, var = liftoff_height(z[None], self.sig[None])
                self.z_lo, self.var_z_lo = float(z_lo[0]), float(var[0])
            else:
                self.z_lo = np.nan
        elif self.stance:
            self._stance_predict(t)
            self._update(z, SAMPLE_SET[cfg.sensor])
        else:
            self._flight_predict(t)  # a flight sample carries no body-state information
        self.t = t

    def step(self, frame: Frame) -> GaussianEstimate:
        cfg = self.config
        kind, z, synthetic = interpret_frame(frame, self.stance, cfg.sensor, self.t,
                                             cfg.recover_events)
        rho_lo = commanded_rest_length(frame)
        self.stats["frames"] += 1
        if rho_lo is not None:  # the stride's command holds whatever happens to the frame
            self.rho_lo = rho_lo
        good = (self.x.copy(), self.P.copy(), self.stance, self.t, self.z_lo, self.var_z_lo)
        if synthetic is not None:
            self.stats["synthetic_events"] += 1
        try:
            with np.errstate(all="ignore"):
                self._apply(kind, z, float(frame.t), synthetic)
            problem = None
            if not is_valid_gaussian(self.x, self.P):
                problem = "non-finite or indefinite estimate"
            elif (self.stance or kind == _LO) and slip.outside_domain(
                    self.x[:4], self.stance, cfg.rho_r) or abs(self.x[4]) > 20:
                # (a flight prediction past a missed touchdown may reach the ground)
                problem = "state outside the model's domain"
        except (ArithmeticError, ValueError) as e:
            problem = f"model failure: {e}"
        if problem is not None:
            (x, P, self.stance, self.t, self.z_lo, self.var_z_lo) = good
            f = restart_factor(self._restart_factor, cfg.recovery_inflation)
            self._restart_factor *= f
            # the body state's block is inflated, the leg parameters (slow variables) not
            D = np.diag(np.r_[np.full(4, np.sqrt(f)), np.ones(2)])
            self.x, self.P = x, D @ P @ D
            if kind == _LO and self.stance:  # the phase follows the data (as in SlipEKF)
                x4, J = slip.stance_to_flight(self.x[:4])
                self._predict(J, x4, np.zeros((4, 4)))
                self.stance, self.z_lo = False, np.nan
            elif kind == _TD and not self.stance and not cfg.recover_events:
                # without synthetic events, a touchdown's too: its prediction (as SlipEKF)
                flight = (self.x.copy(), self.P.copy(), self.t)
                t_ev, sig_t = self._event_time(kind, float(frame.t), synthetic)
                with np.errstate(all="ignore"):
                    self._touch_down(t_ev, z[0], sig_t)
                    ok = (is_valid_gaussian(self.x, self.P)
                          and not slip.outside_domain(self.x[:4], True, cfg.rho_r))
                if ok:
                    self.t = t_ev
                else:  # (the filter stays in flight)
                    self.x, self.P, self.t = flight
                    self.stance = False
            self.stats["recoveries"] += 1
            self.stats["failures"].append((frame.index, problem))
        else:
            self._restart_factor = 1.0
        return GaussianEstimate(frame.t, self.x[:4].copy(), self.P[:4, :4].copy(),
                                phase="stance" if self.stance else "flight",
                                params=_params_of(self.x[4:], self.P[4:, 4:]))


class AdaptiveLawEKF:
    """Seed 002's adaptive law (see the module docstring) on a :class:`SlipEKF`.

    predictor : "exact" (the return map integrated numerically; seed 002's "ESM" option) or
        "aam" (the approximate analytic map; its "AAS" option).
    gain : ``K_e`` in (0, 1] (seed 002: 0 < K_e < 1).
    k, c : the nominal values the law starts from (default: the EKF config's).

    Non-physical corrections never reach the EKF: a step that would make ``k <= 0`` is
    halved until it does not; negative damping is clipped to 0 (``stats["clipped"]``).  A
    stride whose prediction fails (an impossible stride under the current parameters) or
    whose ``J`` is singular makes no correction (``stats["law_failures"]``); nor does a
    stride whose apexes do not pair cleanly with its control (the liftoff made from a
    sample, or a restart of the EKF within the stride: ``stats["skipped_strides"]``)."""

    def __init__(self, config: SlipEKFConfig, predictor: str = "exact", gain: float = 0.5,
                 k: float | None = None, c: float | None = None):
        if predictor not in ("exact", "aam"):
            raise InvalidParameterError(f"must be 'exact' or 'aam', got {predictor!r}",
                                        field="predictor")
        if not (np.isfinite(gain) and 0 < gain <= 1):
            raise InvalidParameterError(f"must be in (0, 1], got {gain!r}", field="gain")
        self.config, self.predictor, self.gain = config, predictor, float(gain)
        self.p0 = np.array([config.k if k is None else k, config.c if c is None else c])
        self.law_stats: dict = {}
        self.ekf: SlipEKF | None = None

    @property
    def stats(self) -> dict:
        """The EKF's counts and the law's (``updates``, ``clipped``, ``law_failures``)."""
        return {**(self.ekf.stats if self.ekf is not None else {}), **self.law_stats}

    def reset(self, prior: GaussianEstimate) -> None:
        self.ekf = SlipEKF(self.config)
        self.ekf.reset(prior)
        self.p = self.p0.copy()
        self._set_ekf_params()
        self.apex_prev = _apex(prior.mean) if prior.phase == "flight" else None
        self.u = None
        self._clean = True
        self.law_stats = {"updates": 0, "clipped": 0, "law_failures": 0, "skipped_strides": 0}

    def _set_ekf_params(self) -> None:
        b = self.ekf._batch
        b.k[0], b.c[0] = self.p

    def _g(self, apex, u, p) -> np.ndarray:
        return slip.apex_return_map(apex, u, p[0], p[1], self.predictor)

    def _correct(self, apex_now: np.ndarray) -> None:
        p, u = self.p, self.u
        try:
            e = apex_now - self._g(self.apex_prev, u, p)
            h = np.array([1e-4 * p[0], 1e-3 * max(p[1], 0.05 * np.sqrt(p[0]))])
            J = np.empty((2, 2))
            for j in range(2):
                d = np.zeros(2)
                d[j] = h[j]
                J[:, j] = (self._g(self.apex_prev, u, p + d)
                           - self._g(self.apex_prev, u, p - d)) / (2 * h[j])
            step = self.gain * np.linalg.solve(J, e)
        except (ValueError, np.linalg.LinAlgError, ArithmeticError):
            self.law_stats["law_failures"] += 1
            return
        if not np.isfinite(step).all():
            self.law_stats["law_failures"] += 1
            return
        new = p + step
        clipped = False
        while new[0] <= 0:
            step = 0.5 * step
            new, clipped = p + step, True
        if new[1] < 0:
            new[1], clipped = 0.0, True
        if new[1] >= 2 * np.sqrt(new[0]):
            new[1], clipped = 0.95 * 2 * np.sqrt(new[0]), True
        self.law_stats["clipped"] += int(clipped)
        self.law_stats["updates"] += 1
        self.p = new
        self._set_ekf_params()

    def step(self, frame: Frame) -> GaussianEstimate:
        if frame.kind == "touchdown":
            th = frame.data.get(CONTROL_THETA_TD, frame.data.get("theta"))
            rho_lo = commanded_rest_length(frame)
            if th is None:
                raise InvalidDataError("channel missing", index=frame.index, field="theta")
            b = self.ekf._batch
            self._u_next = np.array([float(th), b.rho_lo[0] if rho_lo is None else rho_lo])
        was_stance = bool(self.ekf._batch.stance[0])
        recoveries = self.ekf.stats.get("recoveries", 0)
        est = self.ekf.step(frame)
        if self.ekf.stats.get("recoveries", 0) > recoveries:
            self._clean = False  # a restart inside this stride: its apexes do not pair
        if frame.kind == "touchdown" and est.phase == "stance":
            self.u = self._u_next
        if was_stance and est.phase == "flight":  # a liftoff, read or made from a sample
            apex_now = _apex(est.mean)
            if self.apex_prev is not None and self.u is not None and self._clean \
                    and frame.kind == "liftoff":
                self._correct(apex_now)
            else:
                self.law_stats["skipped_strides"] += 1
            self.apex_prev, self._clean = apex_now, True
        return GaussianEstimate(est.t, est.mean, est.cov, phase=est.phase,
                                params=_params_of(np.array([np.log(self.p[0]), self.p[1]])))
