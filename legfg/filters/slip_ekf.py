"""Extended Kalman filter for SLIP running, seed 000 (Gür & Saranlı).

Motion models: CAM (eq. (6)) or AAM (eqs. (7)-(15), damped extension) in stance, exact
ballistic flight (eq. (5)).  Sensor suites:

========  ============================  =========================================
suite     stance samples                touchdown event (after the change of chart)
========  ============================  =========================================
OSM       theta, theta_dot, rho, rho_dot theta_dot, rho, rho_dot
RSM       theta, theta_dot              theta_dot
ESM       theta, theta_dot              theta_dot, rho
ESMt      theta, theta_dot              theta_dot, rho, t_flight
========  ============================  =========================================

Events are applied at their own time stamps (asynchronously): the filter predicts to the
event, then changes chart.  At touchdown the flight state becomes a stance state through
``legfg.models.slip.flight_to_stance`` with the *measured* touchdown leg angle (its noise is
propagated into the covariance, so theta is not used a second time in the touchdown update).
At liftoff the stance state becomes a flight state and the liftoff height
``z_lo = rho cos(theta)`` is taken from the leg sensors for the time-of-flight model.  Flight
samples carry no body-state information (seed 000) and only propagate.

Process noise: ``Q`` is given per sampling period ``T`` and scaled by ``dt/T`` for the partial
steps to and from events; flight uses a floor (the ballistic model is exact).

One copy of the equations: :func:`run_batch` steps many runs at once with numpy, and
:class:`SlipEKF` (the :class:`legfg.types.Estimator`) is the same code on a batch of one.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from legfg.errors import InvalidDataError, InvalidParameterError
from legfg.filters.kalman import gated_update, kalman_predict, restart_factor
from legfg.linalg import is_valid_gaussian
from legfg.models import slip
from legfg.types import FRAME_KINDS, Dataset, Frame, GaussianEstimate
from legfg.validation import check_number, check_prior

MOTIONS = ("CAM", "AAM")  # seed 000's stance models (the Table I pairs)
#: every stance model by name: seed 000's, and RK4, the exact dynamics integrated
#: numerically (:func:`legfg.models.slip.rk4_predict`)
STANCE_MODELS = {"CAM": slip.cam_predict, "AAM": slip.aam_predict, "RK4": slip.rk4_predict}
SENSORS = ("OSM", "RSM", "ESM", "ESMt")
#: measurement channel order of the packed frame arrays
CHANNELS = slip.STANCE_NAMES + ("t_flight",)
SAMPLE_SET = {"OSM": slip.OSM, "RSM": slip.RSM, "ESM": slip.RSM, "ESMt": slip.RSM}
TOUCHDOWN_SET = {"OSM": (1, 2, 3), "RSM": (1,), "ESM": (1, 2), "ESMt": (1, 2, 4)}
_SAMPLE, _TD, _LO = (FRAME_KINDS.index(k) for k in ("sample", "touchdown", "liftoff"))
#: noise floor, a variance per dimensionless time unit (``sqrt(rho0 / g)``).  The flight
#: model is exact, and stance noise is calibrated from data; the floor only keeps every
#: covariance and noise model positive definite.  In these units the state is O(1), so a rate
#: at double precision's epsilon (2.2e-16) informs nothing.  A rate, not a variance per
#: sample: its total over a flight or a stance is the same at every sampling frequency (a
#: fixed 1e-12 per sample grew with the frequency and made the smoother's NEES fall with it;
#: ``docs/results/slip-smoother.md``).
NOISE_FLOOR_RATE = 1e-16


def noise_floor(dt) -> np.ndarray:
    """The floor's variance over ``dt`` (either sign; batched): ``NOISE_FLOOR_RATE |dt|``."""
    return NOISE_FLOOR_RATE * np.abs(np.asarray(dt, dtype=float))


def _period(dataset: Dataset) -> float:
    """The sampling period ``T`` of a dataset: ``meta["T"]``, else the median time step of
    its truth."""
    meta = getattr(dataset, "meta", None) or {}
    if "T" in meta:
        return float(meta["T"])
    t = np.asarray(dataset.truth["t"], dtype=float)
    return float(np.median(np.diff(t))) if t.size >= 2 else 1.0


@dataclass(frozen=True)
class SlipEKFConfig:
    """EKF configuration.

    motion : "CAM", "AAM" or "RK4" (see ``STANCE_MODELS``).
    sensor : "OSM", "RSM", "ESM" or "ESMt".
    k, c, rho_r : the model's spring constant, damping and rest length (dimensionless).
    T : nominal sampling period that ``Q`` refers to.
    Q : 4x4 stance process-noise covariance per period T (see :func:`calibrate_process_noise`).
    sigma : measurement noise standard deviation per channel (``CHANNELS``).
    rho_lo : leg rest length after maximum compression (the deadbeat controller's liftoff
        length; default ``rho_r``).  The model uses ``rho_r`` while the estimated
        ``rho_dot < 0`` and ``rho_lo`` after, as the simulated leg does.
    event_stamps : how the event frames are stamped (:data:`legfg.models.slip.EVENT_STAMPS`):
        "exact" (default, seed 000: at the event instants) or "sample" (at the first
        sampling instant at or after the event, the leg readings latched at the event; a
        dataset simulated with ``event_timing="sample"``).  With "sample" the filter puts
        each event in the middle of the period before its stamp
        (:func:`legfg.models.slip.event_time`) and adds to each latched touchdown reading
        the variance that time's uncertainty gives it (the reading's rate,
        :func:`legfg.models.slip.reading_rates`, times a uniform's sigma; the time of
        flight: the sigma itself).
    event_force : with "sample" stamps, also add the leg force's variance over the event
        time's error to ``rho_dot`` (:func:`legfg.models.slip.event_force_variance`), as
        the smoother does.  Off by default: in the EKF it made the CAM-RSM filter diverge
        far more often (``docs/results/slip-smoother.md``, "Events stamped at the next
        sample").
    recover_events : recover from an inconsistent event stream (a missed, late or false
        touchdown or liftoff; see :func:`interpret_frame`) instead of rejecting the frames
        that reveal it.  Counted in ``stats["synthetic_events"]``.  A liftoff that finds
        the filter in flight because it could not apply the stance's touchdown (nor the
        touchdowns made from the stance samples after it) is absorbed: its readings kept
        for the next time of flight, counted in ``stats["absorbed_liftoffs"]``.
        ``recover_events``,
        ``divergence_nis`` and the restart on a non-finite estimate are :class:`SlipEKF`'s
        (one run, ``legfg.run``); :func:`run_batch`, the sweep path for clean datasets,
        validates its inputs strictly and has neither.
    gate : probability of the chi-square innovation gate (e.g. 0.999): an update whose
        normalised innovation squared exceeds the gate's quantile is not applied, and
        counted in ``stats["gated"]``.  None (default, seed 000's EKF): no gating.
    gate_patience : after this many consecutive gated updates the next failing one is taken
        as evidence that the filter, not the data, is off (a filter that has drifted would
        otherwise reject every reading from then on): its prior covariance is inflated by
        the smallest factor that makes the innovation pass the gate, and the update is
        applied (:func:`~legfg.filters.kalman.consistent_inflation`; counted in
        ``stats["gate_inflations"]``).
    divergence_nis : sustained-inconsistency check: when the mean normalised innovation
        squared per degree of freedom over the last ``divergence_window`` updates exceeds
        it, the covariance is inflated by that mean (covariance matching) and the event
        counted in ``stats["nis_resets"]``.  None (default): off.  A non-finite state, a
        covariance that is not positive definite, or a state outside the models' domain
        (:func:`legfg.models.slip.outside_domain`: a leg below the horizontal, a leg length
        outside (0, 2 rho_r), a body below the ground) is always caught by
        :class:`SlipEKF`: the frame is not applied and the filter restarts from its last
        good estimate with the covariance times ``recovery_inflation``
        (``stats["recoveries"]``, with the frame index and reason in ``stats["failures"]``);
        over consecutive failed frames the factors multiply up to
        :data:`~legfg.filters.kalman.MAX_RESTART_INFLATION` at most.

    A time of flight the touchdown state cannot predict (the liftoff height above the apex
    of its flight: noisy leg sensors) is left out of that update, in both paths, and
    counted in ``stats["tof_undefined"]`` (:func:`tof_defined`), as if the frame had none.
    """

    motion: str
    sensor: str
    k: float
    T: float
    Q: np.ndarray
    sigma: dict
    c: float = 0.0
    rho_r: float = 1.0
    rho_lo: float | None = None
    recover_events: bool = True
    event_stamps: str = "exact"
    event_force: bool = False
    gate: float | None = None
    gate_patience: int = 5
    divergence_nis: float | None = None
    divergence_window: int = 20
    recovery_inflation: float = 4.0

    def __post_init__(self) -> None:
        slip.check_leg(self.k, self.c, rho_r=self.rho_r, rho_lo=self.rho_lo)
        check_number(self.T, "T", lambda v: v > 0, "must be > 0")
        motion_model(self.motion)
        if not isinstance(self.sensor, str) or self.sensor not in SENSORS:
            raise InvalidParameterError(f"unknown sensor suite {self.sensor!r}", field="sensor")
        if not isinstance(self.recover_events, (bool, np.bool_)):
            raise InvalidParameterError(f"must be a bool, got {self.recover_events!r}",
                                        field="recover_events")
        slip.check_event_stamps(self.event_stamps)
        if not isinstance(self.event_force, (bool, np.bool_)):
            raise InvalidParameterError(f"must be a bool, got {self.event_force!r}",
                                        field="event_force")
        try:
            Q = np.asarray(self.Q, dtype=float)
        except (TypeError, ValueError):
            raise InvalidParameterError("must be a finite 4x4 matrix of numbers",
                                        field="Q") from None
        if Q.shape != (4, 4) or not np.isfinite(Q).all():
            raise InvalidParameterError(f"must be a finite 4x4 matrix, got {Q.shape}", field="Q")
        if not np.allclose(Q, Q.T, rtol=1e-9, atol=1e-12 * np.abs(Q).max()):
            raise InvalidParameterError("must be symmetric", field="Q")
        lam = np.linalg.eigvalsh(0.5 * (Q + Q.T))
        # to the eigen-solver's rounding, as legfg.validation checks a prior: a calibrated Q
        # of rank two plus a 1e-17 floor can come out at -1e-19 (a 14 Hz run)
        if lam.min() < -1e-12 * max(np.abs(lam).max(), 1e-300):
            raise InvalidParameterError(f"must be positive semi-definite (smallest "
                                        f"eigenvalue {lam.min():.3g})", field="Q")
        if not isinstance(self.sigma, Mapping):
            raise InvalidParameterError(f"must be a dict of per-channel sigmas {CHANNELS}, "
                                        f"got {type(self.sigma).__name__}", field="sigma")
        # the leg channels the suite reads: a zero sigma there makes an update singular (a
        # run with no flight between two stances has a zero time-of-flight sigma)
        used = {j for kind in (_SAMPLE, _TD, _LO) for st in (False, True)
                for j in required_channels(kind, st, self.sensor)} - {CHANNELS.index("t_flight")}
        for j, ch in enumerate(CHANNELS):
            s = self.sigma.get(ch)
            check_number(s, f"sigma.{ch}", (lambda v: v > 0) if j in used else (
                lambda v: v >= 0), "must be > 0 (the suite reads it)" if j in used else
                "must be >= 0")
        if self.divergence_nis is not None:
            check_number(self.divergence_nis, "divergence_nis", lambda v: v > 1,
                         "must be > 1 or None")
        if not (isinstance(self.gate_patience, (int, np.integer)) and self.gate_patience >= 1):
            raise InvalidParameterError("must be an integer >= 1", field="gate_patience")
        if not (isinstance(self.divergence_window, (int, np.integer))
                and self.divergence_window >= 1):
            raise InvalidParameterError("must be an integer >= 1", field="divergence_window")
        check_number(self.recovery_inflation, "recovery_inflation", lambda v: v >= 1,
                     "must be >= 1")
        if self.gate is not None and not (isinstance(self.gate, (float, int))
                                          and not isinstance(self.gate, bool)
                                          and 0 < self.gate < 1):
            raise InvalidParameterError(f"must be a probability in (0, 1) or None, got "
                                        f"{self.gate!r}", field="gate")


rest_length = slip.rest_length  # (also importable from here)


def motion_model(motion: str):
    """The stance prediction function of a motion model name (see ``STANCE_MODELS``)."""
    if not isinstance(motion, str) or motion not in STANCE_MODELS:
        raise InvalidParameterError(f"unknown motion model {motion!r}; known: "
                                    f"{tuple(STANCE_MODELS)}", field="motion")
    return STANCE_MODELS[motion]


def _check_calibration(dataset: Dataset, motion: str, k, c, rho_r, rho_lo) -> None:
    """A calibration's inputs: a dataset with the noise-free truth (``t``, ``stance``,
    ``x``), a known motion model and leg parameters as :class:`SlipEKFConfig` takes them;
    typed errors naming the field."""
    motion_model(motion)
    slip.check_leg(k, c, rho_r=rho_r, rho_lo=rho_lo)
    tr = getattr(dataset, "truth", None)
    if not isinstance(tr, Mapping) or any(key not in tr for key in ("t", "stance", "x")):
        raise InvalidDataError("a calibration needs the dataset's noise-free truth ('t', "
                               "'stance', 'x'): simulated data", field="truth")


def _stance_ids(truth: dict) -> np.ndarray:
    """Per truth sample, the index of its stance (by the touchdowns before it); -1 in
    flight."""
    t, st = truth["t"], truth["stance"]
    if "t_touchdown" not in truth:
        return np.where(st, 0, -1)
    return np.where(st, np.searchsorted(truth["t_touchdown"], t, side="right"), -1)


def calibrate_process_noise(dataset: Dataset, motion: str, k: float, c: float = 0.0,
                            rho_r: float = 1.0, rho_lo: float | None = None,
                            horizon: int = 1) -> np.ndarray:
    """Process noise from the motion model's prediction errors on the dataset's noise-free
    stance samples (per period ``T``), plus the noise floor over ``T`` on the diagonal
    (:func:`noise_floor`).

    ``horizon=1`` is seed 000's calibration: the second moment of one-step errors.  A
    model's errors are a smooth function of the state, so they add up coherently over a
    stance rather than like white noise, and a filter given the one-step figure is
    overconfident.  ``horizon=n`` chains ``n`` model steps within one stance and divides
    the second moment of the accumulated error by ``n``: white noise with that intensity
    spreads to the same error over ``n`` steps.  For white errors both give the same Q.
    """
    check_number(horizon, "horizon", lambda v: v >= 1, "must be >= 1", integer=True)
    _check_calibration(dataset, motion, k, c, rho_r, rho_lo)
    tr = dataset.truth
    t, st, x = tr["t"], tr["stance"], tr["x"]
    stance_id = _stance_ids(tr)
    fn = motion_model(motion)
    rl = rho_r if rho_lo is None else rho_lo
    for h in sorted({1, horizon}, reverse=True):
        if t.size <= h:
            continue
        i = np.nonzero((stance_id[h:] == stance_id[:-h]) & st[:-h])[0]
        if i.size >= 2:
            break
    else:
        return np.eye(4) * noise_floor(_period(dataset))
    xp = x[i].copy()
    for m in range(h):
        dt = t[i + m + 1] - t[i + m]
        xp, _ = fn(xp, dt, k, c, rho_r, rl)
    E = x[i + h] - xp
    return E.T @ E / (E.shape[0] * h) + np.eye(4) * noise_floor(_period(dataset))


def _check_rate_form(affine: bool, trend: bool) -> None:
    """A model-error rate is a constant, affine in the state, or a trend in time."""
    if affine and trend:
        raise InvalidParameterError("a model-error rate is affine in the state or a trend "
                                    "in time, not both", field="trend")


@dataclass(frozen=True)
class ModelErrorNoise:
    """Noise of a stance model written as ``x_j = g(x_i, dt) + (dt/T) b_h + w``: ``b_h`` a
    model-error variable per stance half ``h`` (0 compressing, 1 extending), ``w`` white.
    With ``affine`` the rate is an affine function of the leg's length and radial velocity
    within the half, ``b_h + (rho - rho_r) s_rho + rho_dot s_rhodot``, and the variable is
    the 12-vector ``[b_h, s_rho, s_rhodot]`` (:func:`legfg.models.slip.bias_rate`).  With
    ``trend`` the rate is a trend in the time ``tau`` since the stance's touchdown,
    ``b_h + tau s_h``, and the variable the 8-vector ``[b_h, s_h]``.

    prior : (2, d, d) second moment of the variable (per period ``T``) over the stances,
        ``d`` = 4, 12 with ``affine`` or 8 with ``trend``;
    walk : (2, d, d) second moment of its change from one stance to the next;
    Q : 4x4 white remainder per period ``T``;
    affine : the rate's form (False: a constant per half);
    dt_power : None (a step of ``dt`` takes ``dt / T`` of the rate) or per component the
        power ``p`` of ``(dt / T)^p`` (:func:`legfg.models.slip.bias_step_scale`);
    trend : the rate's form is ``b_h + tau s_h`` (not with ``affine``);
    tau_center : with ``trend``, per half the mean time since touchdown of the
        calibration's samples: ``tau`` is the time since touchdown less it (None: 0).
    """

    prior: np.ndarray
    walk: np.ndarray
    Q: np.ndarray
    affine: bool = False
    dt_power: np.ndarray | None = None
    trend: bool = False
    tau_center: np.ndarray | None = None

    def __post_init__(self):
        _check_rate_form(self.affine, self.trend)

    @property
    def dim(self) -> int:
        """Dimension of a model-error variable."""
        return 12 if self.affine else 8 if self.trend else 4


def calibrate_model_error(dataset: Dataset, motion: str, k: float, c: float = 0.0,
                          rho_r: float = 1.0, rho_lo: float | None = None,
                          bandwidth: str | int = "segment",
                          affine: bool = False, step_power: bool = False,
                          trend: bool = False) -> ModelErrorNoise:
    """Split the one-step prediction errors of the motion model on the dataset's noise-free
    stance samples (the data :func:`calibrate_process_noise` uses) into a mean per stance
    half (the model-error variable ``b_h``, in error per period ``T``) and a white
    remainder; see :class:`ModelErrorNoise`.  The model's error is a smooth function of the
    state, so it is nearly constant over half a stance and repeats from stride to stride of
    a steady gait: a variable shared by the half's transitions captures what white noise
    cannot.

    ``bandwidth``: the lags of the white remainder's long-run (Newey-West, Bartlett-weighted)
    covariance within each half-stance segment of ``n`` samples.  ``"segment"`` (default):
    every lag up to ``n - 1`` (white noise whose random walk over the half has the mean
    square of the remainder's partial sums, at any sampling rate:
    :func:`long_run_covariance`); ``"nw94"``: Newey and West's (1994) rule of thumb,
    ``floor(4 (n/100)^(2/9))``; an integer ``L >= 0``: lags up to ``L`` (0: the one-step
    covariance).  The more lags, the larger the remainder and the more conservative the
    smoother: the benchmarks use the default, which leaves it slightly conservative
    (``docs/results/slip-smoother.md``); the one-step covariance makes it overconfident.

    ``affine``: the variable is the half's rate as an affine function of ``rho - rho_r``
    and ``rho_dot`` (least squares per half; see :class:`ModelErrorNoise`; its prior and
    walk moments shrunk towards their diagonals, :func:`_shrunk_moment`), whose remainder
    is one to three orders of magnitude smaller on Table I runs than the mean rate's
    (the default, a constant per half).

    ``trend``: the variable is the half's rate as a straight line in the time since the
    stance's touchdown, less the half's mean such time (``ModelErrorNoise.tau_center``, so
    that the intercept is the rate mid-half; least squares per half): a stance
    model's error changes smoothly over a half (the CAM's, nearly linearly in time), and a
    white remainder cannot stand for such a trend both forwards and backwards in time,
    as a smoother needs (``docs/results/slip-smoother.md``).

    ``step_power``: also measure how the model's one-step error grows with the step, per
    component, so that the partial steps next to touchdown and liftoff get their share of
    the rate (``ModelErrorNoise.dt_power``): ``log2`` of the RMS error over ``T`` against
    over ``T / 2``, from every ``max(1, n // 64)``-th of the ``n`` stance samples (64 to
    127 of them, or all if fewer), with the exact stance dynamics
    (:func:`legfg.models.slip.rk4_predict`, fine sub-steps) as reference; clipped to
    ``[1, 4]``.  Without it a step of ``dt`` takes ``dt / T`` of the rate (the CAM's
    error in fact grows as ``dt^3`` in positions and ``dt^2`` in velocities)."""
    check_bandwidth(bandwidth)
    _check_calibration(dataset, motion, k, c, rho_r, rho_lo)
    for name, v in (("affine", affine), ("step_power", step_power), ("trend", trend)):
        if not isinstance(v, (bool, np.bool_)):
            raise InvalidParameterError(f"must be a bool, got {v!r}", field=name)
    _check_rate_form(affine, trend)
    d = 12 if affine else 8 if trend else 4
    n_coef = d // 4
    tr = dataset.truth
    t, st, x = tr["t"], tr["stance"], tr["x"]
    stance_id = _stance_ids(tr)
    i = np.nonzero((stance_id[1:] == stance_id[:-1]) & st[:-1])[0]
    T = _period(dataset)
    floor, floor_d = np.eye(4) * noise_floor(T), np.eye(d) * noise_floor(T)
    if i.size < 2:
        return ModelErrorNoise(np.stack([floor_d] * 2), np.stack([floor_d] * 2), floor,
                               bool(affine), trend=bool(trend))
    dt = t[i + 1] - t[i]
    fn = motion_model(motion)
    pred, _ = fn(x[i], dt, k, c, rho_r, rho_r if rho_lo is None else rho_lo)
    b = (x[i + 1] - pred) * (T / dt)[:, None]  # error per period T
    half = (x[i, 3] >= 0).astype(int)
    sid = stance_id[i]
    tau = np.zeros(i.size)
    if trend:  # the time since the stance's touchdown
        if "t_touchdown" not in tr:
            raise InvalidDataError("a trend model error needs the truth's touchdown times "
                                   "('t_touchdown')", field="truth")
        t_td = np.asarray(tr["t_touchdown"], dtype=float)
        meta = getattr(dataset, "meta", {}) or {}
        # a run that starts in stance: its first stance from the run's start, where the
        # smoother's stance prior puts it (else from its first sample)
        t_first = (float(meta["t0"]) if meta.get("initial_phase") == "stance" and "t0" in meta
                   else None)
        for u in np.unique(sid):
            sel = sid == u
            origin = t_td[u - 1] if u >= 1 else (t[i[sel]].min() if t_first is None
                                                 else t_first)
            tau[sel] = t[i[sel]] - origin
        # per half, time measured from the half's mean time: the intercept is then the
        # rate in the middle of the half, nearly uncorrelated with the slope (from the
        # touchdown, the extending half's intercept is an extrapolation that the slope
        # cancels, and shrinking that correlation would inflate the rate)
        center = np.array([tau[half == h].mean() if (half == h).any() else 0.0
                           for h in (0, 1)])
        tau = tau - center[half]
    prior, walk = [], []
    S, n_tot = np.zeros((4, 4)), 0
    for h in (0, 1):
        means = []
        for u in np.unique(sid[half == h]):
            sel = (sid == u) & (half == h)
            if n_coef == 1 or sel.sum() < n_coef + 1:
                m = b[sel].mean(axis=0)
                r = b[sel] - m
                coef = np.r_[m, np.zeros(d - 4)]
            else:  # b + (rho - rho_r) s_rho + rho_dot s_rhodot, or b + tau s, at each
                xi = x[i[sel]]  # step's start
                A = (np.column_stack([np.ones(xi.shape[0]), tau[sel]]) if trend else
                     np.column_stack([np.ones(xi.shape[0]), xi[:, 2] - rho_r, xi[:, 3]]))
                cf, *_ = np.linalg.lstsq(A, b[sel], rcond=None)
                r = b[sel] - A @ cf
                coef = cf.reshape(-1)  # [b, s_rho, s_rhodot] (4 each)
            means.append(coef)
            # long-run (Newey-West, Bartlett-weighted) covariance of the remainder within
            # the segment: what is left is still correlated from sample to sample
            n = r.shape[0]
            C = _long_run_sum(r, bandwidth)
            if n_coef > 1 and n > n_coef:  # the residual of n_coef fitted coefficients
                C *= n / (n - n_coef)
            S += C
            n_tot += n
        M = np.array(means) if means else np.zeros((1, d))
        D = np.diff(M, axis=0)
        # shrunk: the rates of a steady gait's stances are nearly equal, so their plain
        # moment is close to rank one (and the affine one's 12 coefficients come from ~10
        # stances): a variable with a singular prior is pinned off its span
        prior.append(_shrunk_moment(M) + floor_d)
        walk.append((_shrunk_moment(D) if len(D) else np.zeros((d, d))) + floor_d)
    Q = S / max(n_tot, 1)
    Q = 0.5 * (Q + Q.T) + floor
    power = None
    if step_power:
        power = _step_power(x[i[:: max(1, i.size // 64)]], T, fn, k, c, rho_r,
                            rho_r if rho_lo is None else rho_lo)
    return ModelErrorNoise(np.array(prior), np.array(walk), Q, bool(affine), power,
                           bool(trend), center if trend else None)


def long_run_covariance(r: np.ndarray, bandwidth: str | int = "segment") -> np.ndarray:
    """Newey-West (Bartlett-weighted) long-run covariance, per sample, of the rows of ``r``
    (``n`` samples of one segment, not demeaned here), with lags up to ``L``:
    ``"segment"`` ``n - 1``, ``"nw94"`` ``floor(4 (n/100)^(2/9))``, an integer ``L >= 0``
    (capped at ``n - 1``).

    For a zero-sum ``r`` (a remainder about its segment's mean or least-squares fit) the
    whole-segment estimate is ``2 / n^2`` times the sum over ``t`` of ``S_t S_t^T``, ``S_t``
    the partial sums of ``r``: white noise of that intensity accumulates, over the
    segment, a random walk whose mean square equals that of the remainder's partial sums.
    That holds in time at any sampling rate.  ``"nw94"``'s lags grow only as ``n^(2/9)``,
    so they cover a shorter and shorter time as the rate grows, and the white noise they
    give a smooth remainder falls short of its accumulated error by a factor that grows
    with ``n`` (about as ``n^(7/18)``; ``docs/results/slip-smoother.md``)."""
    check_bandwidth(bandwidth)
    return _long_run_sum(r, bandwidth) / np.asarray(r).shape[0]


def check_bandwidth(bandwidth) -> None:
    """A long-run covariance's bandwidth: "segment", "nw94" or an integer >= 0, else a
    typed error naming ``bandwidth``."""
    if not (isinstance(bandwidth, str) and bandwidth in ("segment", "nw94") or (
            isinstance(bandwidth, (int, np.integer)) and not isinstance(bandwidth, bool)
            and bandwidth >= 0)):
        raise InvalidParameterError(f"must be 'segment', 'nw94' or an integer >= 0, got "
                                    f"{bandwidth!r}", field="bandwidth")


def _long_run_sum(r: np.ndarray, bandwidth: str | int) -> np.ndarray:
    """``n`` times :func:`long_run_covariance` (what the calibration sums over segments;
    ``bandwidth`` already checked)."""
    r = np.asarray(r, dtype=float)
    n = r.shape[0]
    if n == 0:
        raise InvalidDataError("no samples for a long-run covariance", field="r")
    if bandwidth == "segment":
        L = n - 1
    elif bandwidth == "nw94":
        L = int(np.floor(4.0 * (n / 100.0) ** (2.0 / 9.0)))
    else:
        L = int(bandwidth)
    L = min(L, n - 1)
    C = r.T @ r
    for lag in range(1, L + 1):
        G = r[lag:].T @ r[:-lag]
        C += (1 - lag / (L + 1)) * (G + G.T)
    return C


def _shrunk_moment(X: np.ndarray) -> np.ndarray:
    """Second moment (about zero) of the rows of ``X``, shrunk towards its diagonal by the
    Ledoit-Wolf estimate (scikit-learn, ``assume_centered``) on the columns scaled to unit
    RMS: with fewer rows than columns the plain moment is singular, and a variable with a
    singular prior or walk is pinned in the directions the calibration stances did not
    span (an affine smoother started 30 % off then was confidently wrong).  From a single
    row (one stance, or the walk of two) no correlation can be estimated: the diagonal."""
    from sklearn.covariance import ledoit_wolf

    S = X.T @ X / len(X)
    rms = np.sqrt(np.diag(S))
    ok = rms > 0
    if len(X) < 2 or ok.sum() < 2:  # no correlation can be estimated: the variances alone
        return np.diag(np.diag(S))
    Z = X[:, ok] / rms[ok]
    C, _ = ledoit_wolf(Z, assume_centered=True)
    out = np.zeros_like(S)
    out[np.ix_(ok, ok)] = C * np.outer(rms[ok], rms[ok])
    return out


def _step_power(xs: np.ndarray, T: float, fn, k, c, rho_r, rho_lo) -> np.ndarray:
    """Per component, ``log2`` of the motion model's RMS one-step error over ``T``
    against over ``T / 2`` from the states ``xs`` (reference: the exact dynamics, RK4 in
    fine sub-steps), clipped to ``[1, 4]``."""
    rms = []
    for dt in (T, 0.5 * T):
        sub = 8 * slip.rk4_substeps(dt, k)
        ex = np.array([slip.rk4_predict(x, dt, k, c, rho_r, rho_lo, substeps=sub)[0]
                       for x in xs])
        e = ex - fn(xs, dt, k, c, rho_r, rho_lo)[0]
        rms.append(np.sqrt(np.mean(e**2, axis=0)) + 1e-300)
    return np.clip(np.log2(rms[0] / rms[1]), 1.0, 4.0)


# ------------------------------------------------------------------------------------------
# Batched core: the only copy of the filter equations
# ------------------------------------------------------------------------------------------
def flight_from_anchor(x: np.ndarray, P: np.ndarray, dt):
    """Ballistic prediction over ``dt`` (either sign) from a flight estimate, with the
    noise floor over ``dt`` (:func:`noise_floor`; the model is exact).  Batched or single."""
    x_new, _ = slip.flight_predict(x, dt)
    floor = noise_floor(dt)
    return x_new, slip.flight_propagate_cov(P, dt) + np.eye(4) * floor[..., None, None]


class _Batch:
    """Filter state and per-run parameters of N runs."""

    def __init__(self, configs: Sequence[SlipEKFConfig], priors: Sequence[GaussianEstimate]):
        n = len(configs)
        m0 = configs[0]
        if any(c.motion != m0.motion or c.sensor != m0.sensor for c in configs):
            raise InvalidParameterError("a batch must share motion and sensor", field="configs")
        self.motion, self.sensor = m0.motion, m0.sensor
        self.k = np.array([c.k for c in configs])
        self.c = np.array([c.c for c in configs])
        self.rho_r = np.array([c.rho_r for c in configs])
        self.rho_lo = np.array([c.rho_r if c.rho_lo is None else c.rho_lo for c in configs])
        self.T = np.array([c.T for c in configs])
        self.Q = np.array([np.asarray(c.Q, dtype=float) for c in configs])
        self.sig = np.array([[c.sigma[ch] for ch in CHANNELS] for c in configs])
        self.sample_stamps = np.array([c.event_stamps == "sample" for c in configs])
        self.any_sample_stamps = bool(self.sample_stamps.any())
        self.event_force = np.array([bool(c.event_force) for c in configs])
        self.x = np.empty((n, 4))
        self.P = np.empty((n, 4, 4))
        self.stance = np.empty(n, dtype=bool)
        self.t = np.empty(n)
        self.z_lo = np.full(n, np.nan)
        self.var_z_lo = np.full(n, np.nan)
        self.gate = np.array([np.nan if c.gate is None else c.gate for c in configs])
        self.gated = np.zeros(n, dtype=int)  # updates not applied (innovation gate)
        self.gated_run = np.zeros(n, dtype=int)  # consecutive ones
        self.patience = np.array([c.gate_patience for c in configs])
        self.inflations = np.zeros(n, dtype=int)  # forced updates after the patience ran out
        self.tof_undefined = np.zeros(n, dtype=int)  # times of flight left out (undefined)
        self.last_nis = np.full(n, np.nan)  # NIS per degree of freedom of the last update
        for i, p in enumerate(priors):
            mean, cov = check_prior(p, 4, phase=True)
            self.x[i], self.P[i] = mean, cov
            self.stance[i] = p.phase == "stance"
            self.t[i] = p.t
        self.sample_set = np.array(SAMPLE_SET[self.sensor])
        self.td_set = np.array(TOUCHDOWN_SET[self.sensor])
        self.model = motion_model(self.motion)

    _STATE = ("x", "P", "stance", "t", "z_lo", "var_z_lo")

    def save(self, r: int) -> dict:
        """A copy of run ``r``'s filter state (see :meth:`restore`)."""
        return {k: np.copy(getattr(self, k)[r]) for k in self._STATE}

    def restore(self, r: int, state: dict, inflation: float = 1.0) -> None:
        for k in self._STATE:
            getattr(self, k)[r] = state[k]
        self.P[r] *= inflation

    def event_times(self, rows: np.ndarray, t: np.ndarray, kind: np.ndarray,
                    exact: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(t, sigma_t)``: the frames' times with each event's own time -- its stamp, or
        mid-period before it with "sample" stamps (:func:`legfg.models.slip.event_time`)
        unless ``exact`` -- and that time's sigma (0 at a stamp)."""
        sig_t = np.zeros(np.shape(t))
        if self.any_sample_stamps:
            late = ((kind == _TD) | (kind == _LO)) & self.sample_stamps[rows]
            if exact is not None:
                late &= ~np.asarray(exact, dtype=bool)
            if late.any():
                r = rows[late]
                t = np.array(t, dtype=float)
                t[late], sig_t[late] = slip.event_time(t[late], self.t[r], self.T[r],
                                                       "sample")
        return t, sig_t

    def touch_down(self, r: np.ndarray, t: np.ndarray, theta: np.ndarray,
                   s_t: np.ndarray) -> None:
        """Flight ``r`` to its touchdown at ``t`` and the change of chart with the measured
        leg angle ``theta`` (the touchdown's prediction, before its update); ``s_t`` the
        event time's sigma."""
        x, P = self.flight_estimate(r, t)
        x, Jx, Jth = slip.flight_to_stance(x, theta)
        # the touchdown angle, latched at the event: off the state's time, it is off
        # by theta_dot times the time's error
        var_th = self.sig[r, 0] ** 2 + (x[:, 1] * s_t) ** 2
        Q = var_th[:, None, None] * Jth[:, :, None] * Jth[:, None, :]
        f = self.event_force[r]
        if f.any():  # (opt-in) the leg force the flight lacks over the time error
            Q[f, 3, 3] += slip.event_force_variance(x[f], s_t[f], self.k[r][f],
                                                    self.c[r][f], self.rho_r[r][f])
        self.x[r], self.P[r] = kalman_predict(x, P, Jx, Q)
        self.stance[r] = True
        self.t[r] = t

    def flight_estimate(self, rows: np.ndarray, t: np.ndarray):
        """Estimate of flight ``rows`` at times ``t``, in closed form from the liftoff state
        (the filter state does not change in flight: no measurement informs it)."""
        return flight_from_anchor(self.x[rows], self.P[rows], t - self.t[rows])

    def step(self, rows: np.ndarray, t: np.ndarray, kind: np.ndarray, z: np.ndarray,
             exact: np.ndarray | None = None) -> None:
        """Process a stance sample, a touchdown or a liftoff for each of ``rows`` at ``t``.
        ``exact`` (per row): an event at its stamp whatever the config's ``event_stamps``
        (one made from a sample).

        Flight samples are not passed here (see :meth:`flight_estimate`)."""
        td = kind == _TD
        if (self.stance[rows] == td).any():
            raise InvalidDataError("touchdown in stance, or a stance frame in flight",
                                   field="kind")
        t, sig_t = self.event_times(rows, t, kind, exact)
        st = ~td
        if st.any():  # stance prediction to the frame time
            r = rows[st]
            d = t[st] - self.t[r]
            x, F = self.model(self.x[r], d, self.k[r], self.c[r], self.rho_r[r],
                              self.rho_lo[r])
            Q = self.Q[r] * (d / self.T[r])[:, None, None]
            self.x[r], self.P[r] = kalman_predict(x, self.P[r], F, Q)
        if td.any():  # flight to the touchdown, then the change of chart
            r, zz, s_t = rows[td], z[td], sig_t[td]
            self.touch_down(r, t[td], zz[:, 0], s_t)
            if 4 in self.td_set:  # no time of flight without a liftoff height, or with
                # one no ballistic flight to this state rises from
                known = tof_defined(self.x[r], self.z_lo[r])
                self.tof_undefined[r[~known & np.isfinite(self.z_lo[r])]] += 1
            if 4 not in self.td_set or known.all():
                self._update(r, zz, self.td_set, s_t)
            else:
                self._update(r[known], zz[known], self.td_set, s_t[known])
                self._update(r[~known], zz[~known], self.td_set[self.td_set != 4],
                             s_t[~known])
        self.t[rows] = t
        lo = kind == _LO
        if lo.any():
            r, zz = rows[lo], z[lo]
            f = self.event_force[r]
            if f.any():  # (opt-in) the leg force the stance has over the time error
                rf = r[f]
                self.P[rf, 3, 3] += slip.event_force_variance(
                    self.x[rf], sig_t[lo][f], self.k[rf], self.c[rf], self.rho_lo[rf])
            x, J = slip.stance_to_flight(self.x[r])
            self.x[r], self.P[r] = kalman_predict(x, self.P[r], J, 0.0)
            self.stance[r] = False
            self.z_lo[r], self.var_z_lo[r] = liftoff_height(zz, self.sig[r])
        sm = kind == _SAMPLE
        if sm.any():
            self._update(rows[sm], z[sm], self.sample_set)

    def _update(self, r: np.ndarray, z: np.ndarray, channels: np.ndarray,
                time_sigma: np.ndarray | None = None) -> None:
        """EKF update (Joseph form) with the given channels; channel 4 is the time of flight.
        ``time_sigma`` (per row): the readings were latched at an event whose time is known
        to that sigma (:meth:`step`), which adds ``(rate sigma)^2`` to each reading's
        variance (:func:`latched_variance`)."""
        n, m = r.size, channels.size
        if n == 0 or m == 0:
            return
        x, P = self.x[r], self.P[r]
        h, H, R = measurement_model(x, channels, self.sig[r], self.z_lo[r], self.var_z_lo[r])
        if time_sigma is not None and np.any(time_sigma > 0):
            idx = np.arange(m)
            R[:, idx, idx] += latched_variance(x, channels, time_sigma, self.k[r], self.c[r],
                                               self.rho_r[r], self.rho_lo[r])
        innov = z[:, channels] - h
        x_new, P_new, nis, bad, lost = gated_update(x, P, innov, H, R, self.gate[r],
                                                    self.gated_run[r], self.patience[r])
        self.last_nis[r] = nis / m
        self.gated[r[bad]] += 1  # rejected: an outlier, as far as the gate can tell
        self.inflations[r[lost]] += 1  # patience exhausted: prior inflated, then applied
        self.gated_run[r] = np.where(bad, self.gated_run[r] + 1, 0)
        self.x[r], self.P[r] = x_new, P_new


def latched_variance(x: np.ndarray, channels, time_sigma, k, c, rho_r, rho_lo) -> np.ndarray:
    """``(n, m)``: the variance a time error of ``time_sigma`` (per row) adds to readings
    ``channels`` latched at an event, for stance states ``x (n, 4)`` at the event: each
    stance reading's rate (:func:`legfg.models.slip.reading_rates`) times the sigma, and
    for the time of flight (channel 4) the sigma itself."""
    channels = np.asarray(channels)
    s = np.asarray(time_sigma, dtype=float)[:, None]
    rate = np.ones((x.shape[0], channels.size))
    lin = np.nonzero(channels < 4)[0]
    if lin.size:
        k, c, rho_r, rho_lo = (np.asarray(v, dtype=float)[:, None] for v in (k, c, rho_r,
                                                                              rho_lo))
        rate[:, lin] = slip.reading_rates(x[:, None, :], channels[lin], k, c, rho_r,
                                          rho_lo)[:, 0]
    return (rate * s) ** 2


def measurement_model(x: np.ndarray, channels: np.ndarray, sig: np.ndarray, z_lo: np.ndarray,
                      var_z_lo: np.ndarray):
    """``(h, H, R)`` of a batch of stance states ``x (n, 4)`` for the readings ``channels``
    (indices into ``CHANNELS``; 4 is the time of flight from the liftoff height ``z_lo``,
    its variance ``var_z_lo`` added to the reading's).  ``sig (n, 5)``: the sensor sigmas.
    The one copy of the SLIP sensor equations every SLIP filter uses.

    A time of flight the state cannot predict (no ballistic flight from ``z_lo`` reaches
    it: :func:`legfg.models.slip.time_of_flight`) is NaN: the callers leave such a reading
    out (:func:`tof_defined`)."""
    channels = np.asarray(channels)
    n, m = x.shape[0], channels.size
    lin = channels[channels < 4]  # stance-state components: OSM/RSM/ESM sensors
    h_lin, H_lin = slip.state_measurement(x, lin)
    H = np.zeros((n, m, 4))
    h = np.empty((n, m))
    R = np.zeros((n, m, m))
    rows = np.nonzero(channels < 4)[0]
    H[:, rows], h[:, rows] = H_lin, h_lin
    R[:, rows, rows] = sig[:, lin] ** 2
    for j in np.nonzero(channels == 4)[0]:  # time of flight (ESMt)
        tf, Jtf, Jz = slip.time_of_flight(x, z_lo)
        H[:, j] = Jtf
        h[:, j] = tf
        R[:, j, j] = sig[:, 4] ** 2 + Jz**2 * var_z_lo
    return h, H, R


def tof_defined(x: np.ndarray, z_lo: np.ndarray) -> np.ndarray:
    """Per row, whether a time of flight from the liftoff height ``z_lo`` to the stance
    state ``x (n, 4)`` can be predicted: a liftoff height is known (finite) and a
    ballistic flight from it reaches ``x`` (:func:`legfg.models.slip.time_of_flight`).
    Where not, the reading is left out, as if the frame had none (the update's degrees of
    freedom, and so its gate, those of the readings used)."""
    ok = np.isfinite(z_lo)
    if ok.any():
        ok[ok] = np.isfinite(slip.time_of_flight(x[ok], z_lo[ok])[0])
    return ok


def liftoff_height(z: np.ndarray, sig: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The liftoff height ``rho cos(theta)`` from liftoff readings ``z (n, 5)`` and its
    variance from the leg sensors' sigmas ``sig (n, 5)`` (for the next time of flight)."""
    th, rho = z[:, 0], z[:, 2]
    return rho * np.cos(th), (np.cos(th) * sig[:, 2]) ** 2 + (rho * np.sin(th) * sig[:, 0]) ** 2


def pack_frames(dataset: Dataset) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, kind code, z) arrays of a dataset: z has one column per ``CHANNELS`` entry (0 where
    a channel is absent)."""
    fr = dataset.frames
    n = len(fr)
    z = np.zeros((n, len(CHANNELS)))
    for j, ch in enumerate(CHANNELS):
        if ch in fr.channels:
            z[:, j] = np.where(fr.present[ch], fr.channels[ch], 0.0)
    return fr.t, fr.kind_code.astype(int), z


def required_channels(kind: int, stance: bool, sensor: str) -> tuple[int, ...]:
    """Channels (indices into ``CHANNELS``) a frame must carry, given the phase before it:
    stance samples the suite's sample set, flight samples none, touchdowns the leg angle and
    the suite's touchdown set, liftoffs the leg angle and length (for the liftoff height)."""
    if kind == _SAMPLE:
        return SAMPLE_SET[sensor] if stance else ()
    if kind == _TD:
        return (0,) + TOUCHDOWN_SET[sensor]
    if kind == _LO:
        return (0, 2)
    raise InvalidParameterError(f"the SLIP EKF does not handle {FRAME_KINDS[kind]!r} frames",
                                field="kind")


def run_batch(
    datasets: Sequence[Dataset],
    configs: Sequence[SlipEKFConfig],
    priors: Sequence[GaussianEstimate] | None = None,
    observer: Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], None]
    | None = None,
    block: int = 200_000,
) -> None:
    """Run one EKF per dataset, all at once (the fast path for sweeps).

    Stance samples and events are processed in lockstep across runs; flight samples, which
    carry no body-state information, are estimated afterwards in closed form from each
    flight's liftoff estimate, in blocks of ``block`` samples.  ``observer(rows, frames, x,
    P, stance)`` receives the estimate of every periodic sample: run indices ``rows``, frame
    indices ``frames`` (in no particular order across calls).  Datasets whose touchdowns
    carry a per-stride rest-length command (``u_rho_lo``, closed-loop data) are refused:
    :class:`SlipEKF` applies it.
    """
    if not len(datasets):
        raise InvalidParameterError("no datasets to run", field="datasets")
    for d in datasets:  # a corrupted (non-strict) dataset: its first problem
        if not (d.strict and d.frames.strict) and d.problems:
            raise d.problems[0].error()
    if priors is None:
        priors = [d.meta["prior"] for d in datasets]
    if not (len(datasets) == len(configs) == len(priors)):
        raise InvalidParameterError("datasets, configs and priors differ in length",
                                    field="datasets")
    batch = _Batch(configs, priors)
    n = len(datasets)
    active, flights = [], []
    n_lo = 0
    for i, d in enumerate(datasets):
        if CONTROL_RHO_LO in d.frames.channels:  # per-stride commands: SlipEKF reads them
            raise InvalidParameterError(f"dataset {i} carries per-stride control "
                                        f"({CONTROL_RHO_LO!r}): run it with SlipEKF",
                                        field="datasets")
        t, kc, z = pack_frames(d)
        ev = (kc == _TD) | (kc == _LO)
        stance = batch.stance[i] ^ (np.cumsum(ev) % 2 == 1)  # phase after each frame
        before = np.r_[batch.stance[i], stance[:-1]] if kc.size else stance
        _check_dataset(d, kc, before, batch.t[i], batch.sensor)
        act = np.nonzero(ev | stance)[0]
        fl = np.nonzero((kc == _SAMPLE) & ~stance)[0]
        slot = np.cumsum(kc == _LO)  # liftoffs so far: 0 = the prior's flight
        active.append((act, t[act], kc[act], z[act], slot[act]))
        flights.append((fl, t[fl], slot[fl]))
        n_lo = max(n_lo, int(slot[-1]) if slot.size else 0)
    # liftoff (flight anchor) estimates: slot 0 is the prior when it is a flight state
    A_x = np.zeros((n, n_lo + 1, 4))
    A_P = np.tile(np.eye(4), (n, n_lo + 1, 1, 1))
    A_t = np.zeros((n, n_lo + 1))
    A_x[:, 0], A_P[:, 0], A_t[:, 0] = batch.x, batch.P, batch.t
    L = max((a[0].size for a in active), default=0)
    J = np.full((n, L), -1, dtype=int)
    T = np.zeros((n, L))
    K = np.full((n, L), -1, dtype=int)
    S = np.zeros((n, L), dtype=int)
    Z = np.zeros((n, L, len(CHANNELS)))
    for i, (act, t, kc, z, slot) in enumerate(active):
        m = act.size
        J[i, :m], T[i, :m], K[i, :m], Z[i, :m], S[i, :m] = act, t, kc, z, slot
    for j in range(L):
        rows = np.nonzero(K[:, j] >= 0)[0]
        if rows.size == 0:
            continue
        kind = K[rows, j]
        batch.step(rows, T[rows, j], kind, Z[rows, j])
        lo = kind == _LO
        if lo.any():
            r = rows[lo]
            A_x[r, S[r, j]], A_P[r, S[r, j]], A_t[r, S[r, j]] = batch.x[r], batch.P[r], batch.t[r]
        if observer is not None:
            s = kind == _SAMPLE
            if s.any():
                r = rows[s]
                observer(r, J[r, j], batch.x[r], batch.P[r], np.ones(r.size, dtype=bool))
    if observer is None:
        return
    rows = np.concatenate([np.full(f[0].size, i) for i, f in enumerate(flights)] or [[]])
    rows = rows.astype(int)
    cols = np.concatenate([f[0] for f in flights] or [[]]).astype(int)
    ts = np.concatenate([f[1] for f in flights] or [[]])
    slots = np.concatenate([f[2] for f in flights] or [[]]).astype(int)
    for a in range(0, rows.size, block):
        r, c, tt, sl = rows[a : a + block], cols[a : a + block], ts[a : a + block], \
            slots[a : a + block]
        x, P = flight_from_anchor(A_x[r, sl], A_P[r, sl], tt - A_t[r, sl])
        observer(r, c, x, P, np.zeros(r.size, dtype=bool))


def _check_dataset(d: Dataset, kc: np.ndarray, stance_before: np.ndarray, t_prior: float,
                   sensor: str) -> None:
    """The checks :class:`SlipEKF.step` makes frame by frame, vectorised over a dataset."""
    fr = d.frames
    if fr.t.size and fr.t[0] <= t_prior:
        raise InvalidDataError(f"time {fr.t[0]!r} not after the prior's {t_prior!r}", index=0,
                               field="t")
    bad = np.nonzero((kc != _SAMPLE) & (kc != _TD) & (kc != _LO))[0]
    if bad.size:
        raise InvalidDataError(f"the SLIP EKF does not handle {FRAME_KINDS[kc[bad[0]]]!r} "
                               "frames", index=int(bad[0]), field="kind")
    wrong = np.nonzero(((kc == _TD) & stance_before) | ((kc == _LO) & ~stance_before))[0]
    if wrong.size:
        i = int(wrong[0])
        raise InvalidDataError("touchdown without a preceding liftoff" if kc[i] == _TD else
                               "liftoff without a preceding touchdown", index=i, field="kind")
    for j, ch in enumerate(CHANNELS):
        need = np.zeros(kc.size, dtype=bool)
        for kind in (_SAMPLE, _TD, _LO):
            for st in (False, True):
                if j in required_channels(kind, st, sensor):
                    need |= (kc == kind) & (stance_before == st)
        have = fr.present.get(ch, np.zeros(kc.size, dtype=bool))
        missing = np.nonzero(need & ~have)[0]
        if missing.size:
            raise InvalidDataError("channel missing", index=int(missing[0]), field=ch)


def read_frame(frame: Frame, stance: bool, sensor: str, t_last: float) -> tuple[int, np.ndarray]:
    """Validate one frame for a SLIP estimator in phase ``stance`` (the rules of
    :func:`required_channels`) and pack it: returns ``(kind code, z)`` with ``z`` one value
    per ``CHANNELS`` entry (0 where absent).  Shared by every SLIP estimator."""
    if not np.isfinite(frame.t):
        raise InvalidDataError("non-finite timestamp", index=frame.index, field="t")
    if frame.t <= t_last:
        raise InvalidDataError(f"time {frame.t!r} not after {t_last!r}", index=frame.index,
                               field="t")
    if frame.kind not in ("sample", "touchdown", "liftoff"):
        raise InvalidDataError(f"the SLIP estimators do not handle {frame.kind!r} frames",
                               index=frame.index, field="kind")
    kind = FRAME_KINDS.index(frame.kind)
    z = np.zeros(len(CHANNELS))
    present = {}
    for j, ch in enumerate(CHANNELS):
        if ch in frame.data:
            try:
                v = np.asarray(frame.data[ch], dtype=float)
            except (TypeError, ValueError):
                raise InvalidDataError(f"not a number: {frame.data[ch]!r}",
                                       index=frame.index, field=ch) from None
            if v.shape != ():
                raise InvalidDataError(f"expected a scalar, got shape {v.shape}",
                                       index=frame.index, field=ch)
            if not np.isfinite(v):
                raise InvalidDataError("non-finite value", index=frame.index, field=ch)
            z[j], present[ch] = float(v), True
    if kind == _TD and stance:
        raise InvalidDataError("touchdown without a preceding liftoff", index=frame.index,
                               field="kind")
    if kind == _LO and not stance:
        raise InvalidDataError("liftoff without a preceding touchdown", index=frame.index,
                               field="kind")
    for ch in required_channels(kind, stance, sensor):
        if not present.get(CHANNELS[ch]):
            raise InvalidDataError("channel missing", index=frame.index, field=CHANNELS[ch])
    return kind, z


STANCE_ONLY = ("theta_dot", "rho", "rho_dot")  # channels only a stance sample carries

#: a touchdown frame's optional control channels: the commanded touchdown angle and the
#: leg's rest length from maximum compression to liftoff (a closed-loop controller's
#: ``u``; see :mod:`legfg.problems.slip_params`)
CONTROL_THETA_TD, CONTROL_RHO_LO = "u_theta_td", "u_rho_lo"


def commanded_rest_length(frame: Frame) -> float | None:
    """The rest length after maximum compression a touchdown frame commands (None if it
    carries none); raises :class:`InvalidDataError` outside (0, 2)."""
    if frame.kind != "touchdown" or CONTROL_RHO_LO not in frame.data:
        return None
    v = frame.data[CONTROL_RHO_LO]
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise InvalidDataError(f"not a number: {v!r}", index=frame.index,
                               field=CONTROL_RHO_LO) from None
    if not (np.isfinite(v) and 0 < v < 2):
        raise InvalidDataError(f"rest length outside (0, 2): {v!r}", index=frame.index,
                               field=CONTROL_RHO_LO)
    return v


def interpret_frame(frame: Frame, stance: bool, sensor: str, t_last: float,
                    recover: bool = True) -> tuple[int, np.ndarray, str | None]:
    """:func:`read_frame` with recovery from an inconsistent event stream: returns
    ``(kind code, z, synthetic)`` where ``synthetic`` names the event made from a sample:

    - ``"touchdown"``: a stance sample (one carrying theta_dot, rho or rho_dot) in flight --
      the touchdown was missed or is late.  The sample is taken as the touchdown, with the
      channels it carries and no time of flight (ESMt falls back to ESM for this stride).
    - ``"liftoff"``: a sample without stance channels in stance -- the liftoff was missed or
      is late.  It is taken as a liftoff without leg readings (no time of flight at the
      next touchdown).

    A touchdown in stance or a liftoff in flight (a false, repeated or late event) still
    raises :class:`InvalidDataError`; ``legfg.run(..., on_invalid="skip")`` skips it.
    ``recover=False``: :func:`read_frame` alone (``synthetic`` is None)."""
    if recover and frame.kind == "sample":
        has_stance = any(ch in frame.data for ch in STANCE_ONLY)
        if has_stance and not stance:
            data = {k: v for k, v in frame.data.items() if k != "t_flight"}
            td = Frame(frame.t, "touchdown", data, frame.index)
            kind, z = read_frame(td, stance, "ESM" if sensor == "ESMt" else sensor, t_last)
            return kind, z, "touchdown"
        if stance and not has_stance:
            _, z = read_frame(frame, False, sensor, t_last)  # a flight sample's checks
            return _LO, z, "liftoff"
    kind, z = read_frame(frame, stance, sensor, t_last)
    return kind, z, None


class SlipEKF:
    """The SLIP EKF as an :class:`legfg.types.Estimator` (a batch of one of :func:`run_batch`).

    ``step`` returns the estimate after every frame, in the current chart (``phase``).
    """

    def __init__(self, config: SlipEKFConfig):
        self.config = config
        self._batch: _Batch | None = None
        self._rows = np.array([0])
        self.stats: dict = {}

    def reset(self, prior: GaussianEstimate) -> None:
        self._batch = _Batch([self.config], [prior])
        self._t_last = float(prior.t)
        self.stats = {"frames": 0, "synthetic_events": 0, "synthetic": [], "gated": 0,
                      "gate_inflations": 0, "recoveries": 0, "failures": [], "nis_resets": 0,
                      "tof_undefined": 0, "absorbed_liftoffs": 0}
        self._nis: deque = deque(maxlen=self.config.divergence_window)
        self._restart_factor = 1.0  # product of the restart factors since an accepted frame
        # in flight because a touchdown failed (not because the data said so): the
        # stance's liftoff then finds the filter in flight already
        self._failed_touchdown = False

    def step(self, frame: Frame) -> GaussianEstimate:
        b = self._batch
        if b is None:
            raise InvalidDataError("step() before reset()", index=frame.index)
        if frame.kind == "liftoff" and self._failed_touchdown and not b.stance[0]:
            # the leg lifts off from a stance the filter never regained (its touchdown
            # failed, and so did every stance sample's since): it is in flight already, so
            # the frame is checked as the liftoff it is and gives the flight estimate
            _, z = read_frame(frame, True, self.config.sensor, self._t_last)
            # its leg readings are the next time of flight's liftoff height, as at a
            # liftoff applied (the time of flight reads from this liftoff)
            b.z_lo[:1], b.var_z_lo[:1] = liftoff_height(z[None], b.sig[:1])
            self._t_last = frame.t
            self.stats["frames"] += 1
            self.stats["absorbed_liftoffs"] += 1
            self._failed_touchdown = False
            x, P = b.flight_estimate(self._rows, np.array([frame.t]))
            return GaussianEstimate(frame.t, x[0], P[0], phase="flight")
        kind, z, synthetic = interpret_frame(frame, bool(b.stance[0]), self.config.sensor,
                                             self._t_last, self.config.recover_events)
        rho_lo = commanded_rest_length(frame)
        if rho_lo is not None:  # this stride's command (a closed-loop controller's)
            b.rho_lo[0] = rho_lo
        self._t_last = frame.t
        self.stats["frames"] += 1
        t = np.array([frame.t])
        if kind == _SAMPLE and not b.stance[0]:
            x, P = b.flight_estimate(self._rows, t)
            return GaussianEstimate(frame.t, x[0], P[0], phase="flight")
        if synthetic is not None:
            self.stats["synthetic_events"] += 1
            self.stats["synthetic"].append((frame.index, synthetic))
            b.z_lo[0] = np.nan  # no liftoff reading: no time of flight at this touchdown
        good = b.save(0)
        b.last_nis[0] = np.nan
        # (an event made from a sample is at that sample, whatever the stamps)
        b.step(self._rows, t, np.array([kind]), z[None],
               exact=np.array([synthetic is not None]))
        if synthetic == "liftoff":
            b.z_lo[0] = np.nan  # nor at the next one
        self.stats["gated"] = int(b.gated[0])
        self.stats["gate_inflations"] = int(b.inflations[0])
        self.stats["tof_undefined"] = int(b.tof_undefined[0])
        self._check_divergence(b, good, frame, kind, z, synthetic is not None)
        if kind == _TD:  # a genuine touchdown the filter could not apply leaves it in
            # flight, and so does each stance sample's touchdown after it that fails; a
            # failed touchdown made from a flight sample alone (a fault) does not count
            self._failed_touchdown = not b.stance[0] and (synthetic is None
                                                          or self._failed_touchdown)
        # (labelled with the frame's time, as the smoother's; with "sample" stamps an
        # event's estimate is of the state at the event's mid-period time)
        return GaussianEstimate(frame.t, b.x[0].copy(), b.P[0].copy(),
                                phase="stance" if b.stance[0] else "flight")

    def _touch_down(self, b, t: float, theta: float, exact: bool) -> None:
        """Restarted at a touchdown that failed: the (restored, inflated) flight state
        takes the touchdown's prediction (:meth:`_Batch.touch_down`, at the event's own
        time, without the update) if that gives a valid state in the model's domain (else
        the filter stays in flight)."""
        flight = b.save(0)
        rows, kind = self._rows, np.array([_TD])
        t_ev, s_t = b.event_times(rows, np.array([t]), kind, np.array([exact]))
        with np.errstate(all="ignore"):
            b.touch_down(rows, t_ev, np.array([theta]), s_t)
            ok = (is_valid_gaussian(b.x[0], b.P[0])
                  and not slip.outside_domain(b.x[0], True, self.config.rho_r))
        if not ok:
            b.restore(0, flight)

    def _check_divergence(self, b, good: dict, frame: Frame, kind: int,
                          z: np.ndarray, exact: bool = False) -> None:
        cfg = self.config
        with np.errstate(all="ignore"):
            if not is_valid_gaussian(b.x[0], b.P[0]):
                problem = "non-finite or indefinite estimate"
            elif slip.outside_domain(b.x[0], b.stance[0], cfg.rho_r):
                problem = "state outside the model's domain"
            else:
                problem = None
        if problem is not None:  # restart from the last good, less confident
            f = restart_factor(self._restart_factor, cfg.recovery_inflation)
            self._restart_factor *= f
            b.restore(0, good, f)  # the frame is not applied...
            if kind == _LO and b.stance[0]:  # ...but the phase follows the data: the leg
                # left the ground, so the last good stance state lifts off where it is
                # (else every later flight sample would retry the liftoff from it)
                x, J = slip.stance_to_flight(b.x[0])
                b.x[0], b.P[0] = x, J @ b.P[0] @ J.T
                b.stance[0], b.z_lo[0] = False, np.nan
            elif kind == _TD and not b.stance[0] and not cfg.recover_events:
                # the leg touched down: without synthetic events the filter takes the
                # touchdown's prediction (else the next liftoff would be refused as an
                # event out of order).  With them it stays in flight and touches down at
                # the next stance sample, with that sample's angle: the failed frame's
                # own angle may be what made it fail (on the faults suite's runs, taking
                # it changed 23 of 3420 EKF rows, all of runs already far off, 1.08x
                # worse in geometric mean)
                self._touch_down(b, frame.t, z[0], exact)
            self.stats["recoveries"] += 1
            self.stats["failures"].append((frame.index, problem))
            self._nis.clear()
            return
        self._restart_factor = 1.0
        if cfg.divergence_nis is None or not np.isfinite(b.last_nis[0]):
            return
        self._nis.append(float(b.last_nis[0]))
        if len(self._nis) == cfg.divergence_window:
            m = float(np.mean(self._nis))
            if m > cfg.divergence_nis:
                b.P[0] *= m
                self.stats["nis_resets"] += 1
                self._nis.clear()
