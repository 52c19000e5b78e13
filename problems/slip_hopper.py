"""SLIP hopper: exact hybrid ground truth and the seed 000 sensor streams.

Ground truth integrates the exact dimensionless stance dynamics (seed 000 eq. (2), with
optional damping ``c``) with ``scipy.integrate.solve_ivp`` (DOP853) and event detection:
maximum compression (``rho_dot = 0``, where the rest length switches from ``rho_td`` to
``rho_lo``) and liftoff (the leg force ``k (rho_r - rho) - c rho_dot`` reaches zero while
extending: ``rho = rho_lo`` when undamped, before full extension when damped).  Flight is
ballistic and solved in closed form (touchdown when ``z = rho_td cos(theta_td)`` descending).

Control is the deadbeat apex controller of SLIP_EQUATIONS.md with *exact* inversion: each
stride, ``u = (theta_td, rho_lo)`` (``rho_td = 1``) solves ``g(apex, u) = apex*`` with ``g`` the
exact apex return map, by ``scipy.optimize.root``.  For an undamped leg started at its target
apex the solution is the symmetric stance (``theta = 0`` at maximum compression,
``rho_lo = rho_td``), found by a one-dimensional secant search and then verified on the full
map; a stride whose touchdown state equals the previous one (to 1e-9) reuses its stance
solution, since the dynamics are deterministic.

Sensors (seed 000): periodic samples at ``T = sqrt(g/rho0)/f`` carry the leg angle, its rate,
leg length and its rate in stance (``theta, theta_dot, rho, rho_dot``; RSM uses the first two,
OSM all four) and the leg angle in flight.  Touchdown events carry the same channels at the
touchdown instant plus the time of flight ``t_flight``; liftoff events carry the four stance
channels.  White Gaussian noise at ``snr_db`` (40 dB: sigma = RMS/100 per channel, the reading
of SNR 40 that SLIP_EQUATIONS.md found consistent with Table I).  Event times are exact.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from functools import lru_cache

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import root, root_scalar

from legfg.errors import InvalidParameterError, SimulationError
from legfg.models.slip import STANCE_NAMES, check_leg
from legfg.types import Dataset, FrameTable, GaussianEstimate
from legfg.validation import check_fields, check_number

G = 9.81  # m/s^2, only for the Hz <-> dimensionless-time conversion

CHANNELS = STANCE_NAMES  # the leg sensors: the stance state's components


@dataclass(frozen=True)
class SlipHopperConfig:
    """One SLIP running scenario (dimensionless units of seed 000 unless stated).

    k : spring constant (> 0).  c : damping (>= 0, underdamped: c^2 < 4k).
    apex_z, apex_ydot : target (and initial) apex height and forward speed.
    freq_hz : sensor sampling frequency; rho0_m : leg rest length in metres (for T only).
    n_steps : strides in the estimation window; n_settle : strides simulated before it.
    rhodot_err : relative error of the prior's radial velocity at the first touchdown.
    snr_db : sensor signal-to-noise ratio in dB (sigma = RMS / 10^(snr_db/20)).
    sample_phase : offset of the first sample after the window's first touchdown, as a
        fraction of T in [0, 1); None draws it uniformly.
    event_timing : "exact" (touchdown/liftoff frames at the event instants) or "sample"
        (detected at the next sampling instant, with the leg sensors latched at the event:
        what a filter that only runs at its sampling rate sees).
    """

    k: float = 100.0
    c: float = 0.0
    apex_z: float = 1.3
    apex_ydot: float = 1.5
    freq_hz: float = 250.0
    rho0_m: float = 1.0
    n_steps: int = 10
    n_settle: int = 1
    rhodot_err: float = 0.1
    snr_db: float = 40.0
    sample_phase: float | None = None
    event_timing: str = "exact"
    rtol: float = 1e-10
    atol: float = 1e-12

    def __post_init__(self) -> None:
        checks = [
            ("k", lambda v: v > 0, "must be > 0"),
            ("c", lambda v: v >= 0, "must be >= 0"),
            ("c", lambda v: v**2 < 4 * self.k, "must satisfy c^2 < 4k (underdamped leg)"),
            ("apex_z", lambda v: v > 1.0, "must exceed the leg rest length 1"),
            ("apex_ydot", lambda v: v > 0, "must be > 0"),
            ("freq_hz", lambda v: v > 0, "must be > 0"),
            ("rho0_m", lambda v: v > 0, "must be > 0"),
            ("n_steps", lambda v: v >= 1, "must be >= 1"),
            ("n_settle", lambda v: v >= 0, "must be >= 0"),
            ("rhodot_err", lambda v: abs(v) < 1, "must be in (-1, 1)"),
            ("snr_db", lambda v: True, ""),
            ("rtol", lambda v: 0 < v < 1e-3, "must be in (0, 1e-3)"),
            ("atol", lambda v: 0 < v < 1e-3, "must be in (0, 1e-3)"),
        ]
        check_fields(self, checks, integers=("n_steps", "n_settle"))
        if not isinstance(self.event_timing, str) or self.event_timing not in ("exact",
                                                                                "sample"):
            raise InvalidParameterError(f"must be 'exact' or 'sample', got {self.event_timing!r}",
                                        field="event_timing")
        if self.sample_phase is not None:
            check_number(self.sample_phase, "sample_phase", lambda v: 0 <= v < 1,
                         "must be in [0, 1)")

    @property
    def T(self) -> float:
        """Dimensionless sampling period ``sqrt(g/rho0)/f`` (0.0313 at 100 Hz, rho0 = 1 m)."""
        return math.sqrt(G / self.rho0_m) / self.freq_hz


# ------------------------------------------------------------------------------------------
# Exact hybrid dynamics
# ------------------------------------------------------------------------------------------
def _stance_rhs(t, x, k, c, rr):
    th, thd, r, rd = x
    return [
        thd,
        -2.0 * rd * thd / r + math.sin(th) / r,
        rd,
        r * thd * thd - math.cos(th) - k * (r - rr) - c * rd,
    ]


def _ev_bottom(t, x, k, c, rr):
    return x[3]


_ev_bottom.terminal = True
_ev_bottom.direction = 1.0


def _ev_liftoff(t, x, k, c, rr):
    return k * (rr - x[2]) - c * x[3]


_ev_liftoff.terminal = True
_ev_liftoff.direction = -1.0


def _ev_fall(t, x, k, c, rr):
    return min(x[2] - 0.05, 1.5 - abs(x[0]))


_ev_fall.terminal = True


@dataclass
class _Stance:
    t_td: float
    x_td: np.ndarray
    y_foot: float
    t_bottom: float
    t_lo: float
    x_lo: np.ndarray
    sols: list = field(default_factory=list)  # [(t_start, t_end, OdeSolution, time_shift)]


def integrate_stance(
    x_td: np.ndarray, k: float, c: float, rho_td: float, rho_lo: float,
    rtol: float, atol: float, dense: bool = False, to_bottom_only: bool = False,
):
    """Integrate one stance from the touchdown state; returns (t_bottom, x_bottom, t_lo, x_lo,
    [solutions]).  Raises SimulationError when the hopper falls or never lifts off.

    Results are memoised on the exact inputs (the dynamics are deterministic), so the dense
    stance that verified a deadbeat solution is not integrated again for the stride."""
    return _integrate_stance(tuple(float(v) for v in x_td), float(k), float(c), float(rho_td),
                             float(rho_lo), rtol, atol, dense, to_bottom_only)


@lru_cache(maxsize=16)
def _integrate_stance(x_td, k, c, rho_td, rho_lo, rtol, atol, dense, to_bottom_only):
    x_td = np.array(x_td)
    opts = dict(method="DOP853", rtol=rtol, atol=atol, dense_output=dense)
    s1 = solve_ivp(_stance_rhs, (0.0, 20.0), x_td, events=(_ev_bottom, _ev_fall),
                   args=(k, c, rho_td), **opts)
    if s1.status != 1 or not s1.t_events[0].size:
        raise SimulationError("stance: no maximum compression (the hopper fell)")
    tb, xb = float(s1.t_events[0][0]), s1.y_events[0][0]
    if to_bottom_only:
        return tb, xb, None, None, [s1.sol]
    s2 = solve_ivp(_stance_rhs, (tb, tb + 20.0), xb, events=(_ev_liftoff, _ev_fall),
                   args=(k, c, rho_lo), **opts)
    if s2.status != 1 or not s2.t_events[0].size:
        raise SimulationError("stance: no liftoff (the hopper fell)")
    return tb, xb, float(s2.t_events[0][0]), s2.y_events[0][0], [s1.sol, s2.sol]


# The simulator writes its own scalar chart maps on purpose: ground truth stays independent
# of the model functions the estimators use (tests compare the two).
def _touchdown_state(apex_z, apex_ydot, theta_td, rho_td):
    z_td = rho_td * math.cos(theta_td)
    if not apex_z > z_td:
        raise SimulationError(f"apex {apex_z:.4f} below the touchdown height {z_td:.4f}")
    zd = -math.sqrt(2.0 * (apex_z - z_td))
    s, co = math.sin(theta_td), math.cos(theta_td)
    x_td = np.array([theta_td, (apex_ydot * co - zd * s) / rho_td, rho_td, apex_ydot * s + zd * co])
    return x_td, -zd  # stance state, fall time from apex


def _liftoff_flight(x_lo):
    th, thd, r, rd = x_lo
    s, co = math.sin(th), math.cos(th)
    return r * s, rd * s + r * thd * co, r * co, rd * co - r * thd * s


def apex_map(apex, u, k, c, rho_td=1.0, rtol=1e-10, atol=1e-12, dense=False):
    """Exact apex return map ``g(apex, u)``: next ``(z_apex, y_dot_apex)`` from
    ``apex = (z, y_dot)`` and ``u = (theta_td, rho_lo)``."""
    x_td, _ = _touchdown_state(apex[0], apex[1], u[0], rho_td)
    *_, x_lo, _ = integrate_stance(x_td, k, c, rho_td, u[1], rtol, atol, dense=dense)
    _, yd, z, zd = _liftoff_flight(x_lo)
    if zd <= 0:
        raise SimulationError("liftoff with downward velocity")
    return np.array([z + 0.5 * zd * zd, yd])


def _aam_symmetric_angle(apex, k, rho_td, theta0):
    """Touchdown angle whose AAM stance (seed 000 eqs. (7)-(14)) reaches maximum compression
    at theta = 0: a cheap, accurate start for the exact symmetric fixed-point search."""
    from legfg.models.slip import aam_predict

    def bottom(th):
        x_td, _ = _touchdown_state(apex[0], apex[1], th, rho_td)
        _, thd0, r0, rd0 = x_td
        p = r0**2 * thd0
        W = k + 3 * p**2 / r0**4
        A = r0 - (k * rho_td - 1 + 4 * p**2 / r0**3) / W
        w = math.sqrt(W)
        t_b = math.atan2(rd0 / w, A) % math.pi / w  # rho_dot = 0 after touchdown
        return float(aam_predict(x_td, t_b, k)[0][0])

    try:
        r = root_scalar(bottom, x0=theta0, x1=theta0 * 0.95, method="secant", xtol=1e-12)
        return r.root if r.converged and -1.2 < r.root < 0 else theta0
    except (SimulationError, ValueError, ZeroDivisionError):
        return theta0


def deadbeat_control(apex, target, k, c, rho_td=1.0, guess=None, rtol=1e-10, atol=1e-12):
    """Exact deadbeat apex control ``u = g^{-1}(apex, target)`` (SLIP_EQUATIONS.md).

    A non-finite ``apex`` or ``target`` (an estimate that diverged) has no control: a
    :class:`~legfg.errors.SimulationError`, as for an apex no control reaches; leg
    parameters out of range are an :class:`~legfg.errors.InvalidParameterError`."""
    k, c = check_leg(k, c, rho_td=rho_td)
    rho_td = float(rho_td)
    for name, v in (("apex", apex), ("target", target)):
        a = np.asarray(v, dtype=float)
        if a.shape != (2,):
            raise InvalidParameterError(f"must be [y_dot, z] at the apex, got shape {a.shape}",
                                        field=name)
        if not np.isfinite(a).all():
            raise SimulationError(f"no deadbeat control from a non-finite {name} {a!r}")
    apex, target = np.asarray(apex, dtype=float), np.asarray(target, dtype=float)
    symmetric = c == 0 and np.allclose(apex, target, rtol=0, atol=1e-9)
    if guess is None:
        s = min(0.9, apex[1] * math.pi / (2.0 * math.sqrt(k)))
        guess = (-math.asin(s), rho_td)
        if symmetric:
            guess = (_aam_symmetric_angle(apex, k, rho_td, guess[0]), rho_td)
    if symmetric:
        # Undamped fixed point: theta = 0 at maximum compression, rho_lo = rho_td.
        def bottom_theta(th):
            x_td, _ = _touchdown_state(apex[0], apex[1], th, rho_td)
            return integrate_stance(x_td, k, c, rho_td, rho_td, rtol, atol,
                                    to_bottom_only=True)[1][0]

        try:
            r = root_scalar(bottom_theta, x0=guess[0], x1=guess[0] + 1e-3, method="secant",
                            xtol=1e-11, maxiter=50)
            u = np.array([r.root, rho_td])
            if r.converged and np.allclose(apex_map(apex, u, k, c, rho_td, rtol, atol, True),
                                           target, rtol=0, atol=1e-8):
                return u
        except SimulationError:
            pass

    def resid(u):
        try:
            return apex_map(apex, u, k, c, rho_td, rtol, atol) - target
        except SimulationError:
            return np.array([1e3, 1e3])

    sol = root(resid, np.asarray(guess, dtype=float), method="hybr", options={"xtol": 1e-12})
    if not sol.success or np.abs(resid(sol.x)).max() > 1e-7:
        raise SimulationError(f"deadbeat control found no solution for apex {apex}")
    return sol.x


@dataclass
class Gait:
    """Exact hybrid trajectory: apexes, stances, and closed-form flights between them."""

    apex_t: list[float]
    apex_y: list[float]
    apex_state: list[np.ndarray]  # (z, y_dot)
    stances: list[_Stance]
    controls: list[np.ndarray]

    def flight_anchor(self, i: int):
        """(t, y, y_dot, z, z_dot) at the start of the flight before stance i."""
        if i == 0:
            return self.apex_t[0], self.apex_y[0], self.apex_state[0][1], self.apex_state[0][0], 0.0
        s = self.stances[i - 1]
        y, yd, z, zd = _liftoff_flight(s.x_lo)
        return s.t_lo, s.y_foot + y, yd, z, zd

    def evaluate(self, t: np.ndarray):
        """Truth at times ``t``: (stance mask, native state, Cartesian [y, y_dot, z, z_dot])."""
        t = np.asarray(t, dtype=float)
        n = t.size
        stance = np.zeros(n, dtype=bool)
        native = np.empty((n, 4))
        cart = np.empty((n, 4))
        t_td = np.array([s.t_td for s in self.stances])
        seg = np.searchsorted(t_td, t, side="right")  # number of touchdowns at or before t
        in_st = np.zeros(n, dtype=bool)
        for i in np.unique(seg[seg > 0]):
            m = seg == i
            in_st[m] = t[m] <= self.stances[i - 1].t_lo
        # stance: one call per distinct ODE solution (periodic strides share theirs)
        groups: dict[int, list] = {}
        for i in np.unique(seg[in_st]):
            for t0, t1, sol, shift in self.stances[i - 1].sols:
                m = np.nonzero(in_st & (seg == i) & (t >= t0) & (t <= t1))[0]
                if m.size:
                    g = groups.setdefault(id(sol), [sol, [], []])
                    g[1].append(m)
                    g[2].append(t[m] - shift)
        for sol, idx, tt in groups.values():
            idx = np.concatenate(idx)
            native[idx] = sol(np.concatenate(tt)).T
        stance[:] = in_st
        foot = np.array([0.0] + [s.y_foot for s in self.stances])[seg]
        th, thd, r, rd = native[in_st].T
        cart[in_st] = np.stack(
            [foot[in_st] + r * np.sin(th), rd * np.sin(th) + r * thd * np.cos(th),
             r * np.cos(th), rd * np.cos(th) - r * thd * np.sin(th)], axis=1)
        for i in np.unique(seg[~in_st]):
            m = np.nonzero((seg == i) & ~in_st)[0]
            t0, y0, yd0, z0, zd0 = self.flight_anchor(i)
            tau = t[m] - t0
            cart[m] = np.stack(
                [y0 + yd0 * tau, yd0 + 0 * tau, z0 + zd0 * tau - 0.5 * tau**2, zd0 - tau], axis=1)
            native[m] = cart[m] - np.array([foot[m[0]], 0, 0, 0])
        return stance, native, cart


def simulate_gait(cfg: SlipHopperConfig, n_strides: int) -> Gait:
    """Integrate ``n_strides`` strides from the target apex under exact deadbeat control."""
    target = np.array([cfg.apex_z, cfg.apex_ydot])
    apex = target.copy()
    t, y = 0.0, 0.0
    gait = Gait([t], [y], [apex.copy()], [], [])
    u = None
    prev = None  # (x_td, u, stance) for reuse of a periodic stride
    for _ in range(n_strides):
        if u is None or not np.allclose(apex, gait.apex_state[-2] if len(gait.apex_state) > 1
                                        else apex, rtol=0, atol=1e-9):
            u = deadbeat_control(apex, target, cfg.k, cfg.c, guess=u, rtol=cfg.rtol,
                                 atol=cfg.atol)
        x_td, t_fall = _touchdown_state(apex[0], apex[1], u[0], 1.0)
        t_td = t + t_fall
        y_foot = y + apex[1] * t_fall - math.sin(u[0])
        if prev is not None and np.allclose(prev[0], x_td, rtol=0, atol=1e-9) and np.array_equal(
            prev[1], u
        ):
            p = prev[2]
            shift = t_td - p.t_td
            st = _Stance(t_td, x_td, y_foot, p.t_bottom + shift, p.t_lo + shift, p.x_lo,
                         [(a + shift, b + shift, sol, s0 + shift) for a, b, sol, s0 in p.sols])
        else:
            tb, _, tlo, x_lo, sols = integrate_stance(x_td, cfg.k, cfg.c, 1.0, u[1], cfg.rtol,
                                                      cfg.atol, dense=True)
            st = _Stance(t_td, x_td, y_foot, t_td + tb, t_td + tlo, x_lo,
                         [(t_td, t_td + tb, sols[0], t_td), (t_td + tb, t_td + tlo, sols[1], t_td)])
        prev = (x_td, u, st)
        gait.stances.append(st)
        gait.controls.append(np.array(u))
        yl, yd, z, zd = _liftoff_flight(st.x_lo)
        if zd <= 0:
            raise SimulationError("liftoff with downward velocity")
        t = st.t_lo + zd
        y = y_foot + yl + yd * zd
        apex = np.array([z + 0.5 * zd * zd, yd])
        gait.apex_t.append(t)
        gait.apex_y.append(y)
        gait.apex_state.append(apex)
    return gait


# ------------------------------------------------------------------------------------------
# Dataset generation
# ------------------------------------------------------------------------------------------
def simulate(cfg: SlipHopperConfig, rng: np.random.Generator) -> Dataset:
    """Simulate one scenario and its noisy sensor streams.

    The estimation window starts at the touchdown of stride ``n_settle`` (time ``t0``, where
    the prior sits, in stance coordinates) and ends just before the touchdown that follows
    ``n_steps`` strides.  Frames are the samples and events strictly inside the window.
    """
    gait = simulate_gait(cfg, cfg.n_settle + cfg.n_steps + 1)
    st = gait.stances
    i0, i1 = cfg.n_settle, cfg.n_settle + cfg.n_steps
    t0, t_end = st[i0].t_td, st[i1].t_td
    T = cfg.T
    phase = rng.uniform(0.0, 1.0) if cfg.sample_phase is None else cfg.sample_phase
    phase = max(phase, 1e-6)
    t_s = t0 + (phase + np.arange(int(math.ceil((t_end - t0) / T)) + 1)) * T
    t_s = t_s[t_s < t_end]
    stance, native, cart = gait.evaluate(t_s)

    t_td = np.array([s.t_td for s in st[i0 + 1 : i1]])
    x_td = np.array([s.x_td for s in st[i0 + 1 : i1]]).reshape(-1, 4)
    t_lo = np.array([s.t_lo for s in st[i0:i1]])
    x_lo = np.array([s.x_lo for s in st[i0:i1]]).reshape(-1, 4)
    t_flight = t_td - t_lo[: t_td.size]
    ev_td, ev_lo = t_td, t_lo  # the event frames' time stamps
    if cfg.event_timing == "sample":
        # detected at the first sample at or after the event; the event frame takes that
        # sample's slot and carries the leg sensors latched at the event itself
        j_td = np.searchsorted(t_s, t_td)
        j_lo = np.searchsorted(t_s, t_lo)
        ok_td, ok_lo = j_td < t_s.size, j_lo < t_s.size
        t_td, x_td, t_flight, j_td = t_td[ok_td], x_td[ok_td], t_flight[ok_td], j_td[ok_td]
        t_lo, x_lo, j_lo = t_lo[ok_lo], x_lo[ok_lo], j_lo[ok_lo]
        ev_td, ev_lo = t_s[j_td], t_s[j_lo]
        keep = np.ones(t_s.size, dtype=bool)
        keep[j_td] = keep[j_lo] = False
        t_s, stance, native, cart = t_s[keep], stance[keep], native[keep], cart[keep]

    if not stance.any():
        raise SimulationError(f"freq_hz = {cfg.freq_hz!r}: sampling this slowly leaves no "
                              "stance sample in the run (the sensors' noise is set from the "
                              "stance samples' RMS); sample faster")
    scale = 10.0 ** (-cfg.snr_db / 20.0)
    sig = {ch: scale * float(np.sqrt(np.mean(native[stance, j] ** 2)))
           for j, ch in enumerate(CHANNELS)}
    sig["t_flight"] = scale * float(np.sqrt(np.mean(t_flight**2))) if t_flight.size else 0.0
    sig_vec = np.array([sig[ch] for ch in CHANNELS])

    # Merge samples and events in time order.
    kinds = np.concatenate([np.zeros(t_s.size, int), np.full(t_td.size, 1), np.full(t_lo.size, 2)])
    times = np.concatenate([t_s, ev_td, ev_lo])
    order = np.argsort(times, kind="stable")
    times, kinds = times[order], kinds[order]
    n = times.size
    truth_ch = np.zeros((n, 4))
    src = np.concatenate([np.where(stance[:, None], native, 0.0), x_td, x_lo])[order]
    truth_ch[:] = src
    # in flight the leg is already at the next touchdown angle
    td_angles = np.array([u[0] for u in gait.controls])
    nxt = np.minimum(i0 + 1 + np.searchsorted(t_td, t_s), td_angles.size - 1)
    leg_angle = np.where(stance, native[:, 0], td_angles[nxt])
    noise = rng.standard_normal((n, 4)) * sig_vec
    meas = truth_ch + noise
    is_sample = kinds == 0
    stance_f = np.zeros(n, dtype=bool)
    stance_f[np.nonzero(np.isin(order, np.nonzero(stance)[0]))[0]] = True
    theta_col = meas[:, 0].copy()
    flight_samples = is_sample & ~stance_f
    fl_idx = order[flight_samples]
    theta_col[flight_samples] = leg_angle[fl_idx] + noise[flight_samples, 0]
    tf_col = np.zeros(n)
    td_rows = kinds == 1
    tf_col[td_rows] = t_flight + rng.standard_normal(t_flight.size) * sig["t_flight"]
    ev = ~is_sample
    present_stance = (is_sample & stance_f) | ev
    channels = {
        "theta": theta_col,
        "theta_dot": meas[:, 1],
        "rho": meas[:, 2],
        "rho_dot": meas[:, 3],
        "t_flight": tf_col,
    }
    present = {
        "theta": np.ones(n, dtype=bool),
        "theta_dot": present_stance,
        "rho": present_stance,
        "rho_dot": present_stance,
        "t_flight": td_rows,
    }
    kind_names = np.array(["sample", "touchdown", "liftoff"])[kinds]
    frames = FrameTable(times, kind_names, channels, present)

    x0 = st[i0].x_td.copy()
    prior_mean = x0.copy()
    prior_mean[3] *= 1.0 + cfg.rhodot_err
    prior_sig = sig_vec.copy()
    prior_sig[3] = max(abs(cfg.rhodot_err), 0.05) * abs(x0[3])
    prior = GaussianEstimate(t0, prior_mean, np.diag(prior_sig**2), phase="stance")

    truth = {
        "t": t_s,
        "stance": stance,
        "x": native,
        "x_cart": cart,
        "t_touchdown": t_td,
        "x_touchdown": x_td,
        "t_liftoff": t_lo,
        "x_liftoff": x_lo,
        "t_flight": t_flight,
    }
    meta = {
        "problem": "slip_hopper",
        "config": asdict(cfg),
        "T": T,
        "t0": t0,
        "t_end": t_end,
        "x0": x0,
        "sigma": sig,
        "stride_period": (t_end - t0) / cfg.n_steps,
        "controls": np.array(gait.controls[i0:i1]),
        "initial_phase": "stance",
        "prior": prior,
    }
    return Dataset(frames, truth, meta)


#: Seed 000's Table I scenario distribution, in the order the fields are drawn.
TABLE1_RANGES = {
    "k": (25.0, 200.0),
    "apex_z": (1.1, 1.5),
    "apex_ydot": (1.0, 2.5),
    "freq_hz": (100.0, 1000.0),
    "rhodot_err": (-0.2, 0.2),
}


def table1_scenario(seed: int, i: int, **overrides) -> SlipHopperConfig:
    """Run ``i`` of seed 000's Table I scenario distribution: k ~ U[25, 200], apex height
    ~ U[1.1, 1.5], apex forward speed ~ U[1.0, 2.5] (illegible in the seed; this is the
    plausible reading), f ~ U[100, 1000] Hz, initial radial-velocity error ~ U[-20 %, 20 %].

    Each run has its own random stream, ``default_rng([seed, 0, i])``, of one uniform
    variate per field of :data:`TABLE1_RANGES` (always all of them, in that order), then
    one per extra drawn field (sorted by name).  So run ``i`` is the same scenario in a
    sweep of any size, and fixing or re-ranging a Table I field leaves the other fields'
    draws alone (an extra drawn field's variate moves if another extra field sorting
    before it is added).

    ``overrides``: a ``(lo, hi)`` tuple replaces a drawn range (or draws a field that is
    otherwise fixed); any other value fixes the field."""
    extra = sorted(k for k, v in overrides.items()
                   if isinstance(v, tuple) and k not in TABLE1_RANGES)
    u = np.random.default_rng([int(seed), 0, int(i)]).random(len(TABLE1_RANGES) + len(extra))
    values = {}
    for j, name in enumerate([*TABLE1_RANGES, *extra]):
        rng = overrides.get(name, TABLE1_RANGES.get(name))
        if isinstance(rng, tuple):
            lo, hi = rng
            values[name] = float(lo + (hi - lo) * u[j])
    fixed = {k: v for k, v in overrides.items() if not isinstance(v, tuple)}
    try:
        return SlipHopperConfig(**{**values, **fixed})
    except InvalidParameterError as e:  # name the run and what it drew: a range can hold
        drawn = ", ".join(f"{k}={v:.4g}" for k, v in values.items())  # both
        raise InvalidParameterError(f"{e.detail} (run {i} of seed {seed}, drawn {drawn})",
                                    field=e.field) from e


def table1_scenarios(n: int, seed: int, **overrides) -> list[SlipHopperConfig]:
    """Runs ``0 .. n-1`` of :func:`table1_scenario`: the first ``m`` scenarios of a sweep of
    ``n >= m`` runs are those of a sweep of ``m``."""
    return [table1_scenario(seed, i, **overrides) for i in range(n)]
