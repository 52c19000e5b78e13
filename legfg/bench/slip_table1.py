"""Suite ``slip-table1``: seed 000's Table I (8 motion/sensor pairs on the same runs).

Every run draws a scenario from the Table I distribution
(:func:`legfg.problems.slip_hopper.table1_scenarios`), simulates it exactly, and runs the
CAM/AAM x OSM/RSM/ESM/ESMt EKFs on the same sensor streams.  Process noise is calibrated per
run and motion model from one-step prediction errors on the run's noise-free stance samples
(seed 000); the prior at the first steady-state touchdown has the true theta, theta_dot, rho
with variances equal to the process noise, and the radial velocity off by ``rhodot_err``
with its standard deviation matched to that error (eq. (16)).

Outputs in ``--out``: ``summary.json`` (one row per pair), ``runs.parquet`` (one row per run
and pair), ``table1.md`` (beside the paper's numbers, with the command and wall time),
``fig3_frequency.png``, ``fig4_cam_vs_aam.png``, ``fig5_rhodot_error.png``.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd

import legfg
from legfg.bench.store import (
    infeasible_note,
    infeasible_row,
    split_infeasible,
    summary_json,
    with_infeasible_columns,
)
from legfg.errors import InvalidParameterError
from legfg.filters.slip_ekf import (
    MOTIONS,
    SENSORS,
    SlipEKFConfig,
    calibrate_model_error,
    calibrate_process_noise,
)
from legfg.filters.slip_ekf import run_batch as ekf_run_batch
from legfg.metrics.slip import convergence, error_series, es, nees, nees_band
from legfg.types import GaussianEstimate

#: seed 000 Table I: (Es mean, Es std, mean NLL, % converged); NLL signs of ESMt unsure.
PAPER = {
    ("CAM", "OSM"): (2.63, 3.38, -5.06, 99.63),
    ("CAM", "RSM"): (27.61, 35.88, 327.3, 33.77),
    ("CAM", "ESM"): (18.62, 17.10, -4.32, 98.87),
    ("CAM", "ESMt"): (12.49, 10.50, 6.35, 99.42),
    ("AAM", "OSM"): (1.62, 1.04, -4.79, 99.91),
    ("AAM", "RSM"): (11.12, 22.18, -0.63, 86.69),
    ("AAM", "ESM"): (4.08, 2.14, -4.90, 99.97),
    ("AAM", "ESMt"): (3.83, 1.96, 6.43, 99.97),
}
def simulator_version() -> str:
    """Hash of the simulator's source: a changed simulator never reads a stale cache."""
    from legfg.cache import source_hash
    from legfg.problems import slip_hopper

    return source_hash(slip_hopper)


# ------------------------------------------------------------------------------------------
# Scenarios and cached datasets
# ------------------------------------------------------------------------------------------
def scenarios(runs: int, seed: int, overrides: dict | None = None):
    """The Table I scenarios of a sweep; ``overrides`` fixes a config field (``k=50``) or
    replaces a drawn range (``freq_hz=(50, 100)``).  Run ``i`` is drawn from its own stream
    (:func:`~legfg.problems.slip_hopper.table1_scenario`), so it is the same scenario
    whatever ``--runs`` is, and a larger sweep reuses a smaller one's stored runs."""
    from legfg.problems.slip_hopper import table1_scenarios

    return table1_scenarios(runs, seed, **(overrides or {}))


def parse_overrides(items: list[str] | None, config_cls=None,
                    refused: dict[str, str] | None = None, option: str = "scenario",
                    ranges: bool = True) -> dict:
    """``["freq_hz=50:100", "event_timing=sample", "n_steps=5"]`` -> overrides of the fields
    of ``config_cls`` (default :class:`~legfg.problems.slip_hopper.SlipHopperConfig`).
    ``refused`` maps the fields a suite iterates over itself to the reason it refuses
    them; ``option`` names the command-line option in errors; ``ranges``: the suite draws
    a numeric field from a range ``LO:HI`` (the SLIP suites), else one value is required.

    Values: a number, or ``LO:HI`` (a drawn range) for a numeric field; text for a text
    field; ``true``/``false`` (or ``1``/``0``) for a bool; ``none`` for an optional field;
    for a field that is a tuple of tuples (the quadruped's ``patches``, ``pushes``), tuples
    separated by ``,`` with their values by ``:`` (``patches=0.15:0.35:0.05,0.6:0.8:0.05``;
    empty: none).  A field no text can give (an object) is refused with a typed error."""
    from dataclasses import fields

    from legfg.problems.slip_hopper import SlipHopperConfig

    cls = config_cls or SlipHopperConfig
    names = [f.name for f in fields(cls)]
    out: dict = {}
    for item in items or []:
        key, sep, val = item.partition("=")
        if not sep or key not in names:
            raise InvalidParameterError(f"expected FIELD=VALUE with FIELD one of "
                                        f"{sorted(names)}, got {item!r}", field=option)
        if key in (refused or {}):
            raise InvalidParameterError(refused[key], field=key)
        if key in out:  # the last one would win, silently
            raise InvalidParameterError(f"given twice (--{option.replace('_', '-')} "
                                        f"{key}=...): give it once", field=key)
        kind = field_kind(cls, key)
        if not ranges and ":" in val and kind[0] in ("int", "float"):
            raise InvalidParameterError(f"this suite draws no field from a range; give one "
                                        f"value, got {val!r}", field=key)
        out[key] = _parse_value(key, val, kind, option)
    return out


def field_kind(cls, name: str) -> tuple[str, bool]:
    """How ``--scenario`` reads field ``name`` of dataclass ``cls``: ``(kind, optional)``,
    kind one of "bool", "str", "int", "float", "tuples" (a tuple of tuples) or "other"
    (no text gives it), ``optional`` whether None is allowed.  From the resolved type hints
    (the configs' annotations are strings under ``from __future__ import annotations``)."""
    import types
    import typing

    t = typing.get_type_hints(cls)[name]
    optional = False
    if typing.get_origin(t) in (typing.Union, types.UnionType):
        args = typing.get_args(t)
        optional = type(None) in args
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1:
            t = rest[0]
        elif set(rest) <= {int, float}:
            t = float
        else:
            return "other", optional
    if t in (bool, str, int, float):
        return t.__name__, optional
    args = typing.get_args(t)
    if typing.get_origin(t) is tuple and args and typing.get_origin(args[0]) is tuple:
        return "tuples", optional
    return "other", optional


def _number(text: str) -> int | float:
    """An integer literal as an int (a foot index), anything else as a float."""
    try:
        return int(text)
    except ValueError:
        return float(text)


def _parse_value(key: str, val: str, kind: tuple[str, bool], option: str):
    """One ``--scenario`` value for a field of kind ``kind`` (:func:`field_kind`)."""
    typ, optional = kind
    if optional and val.strip().lower() == "none":
        return None
    if typ == "other":
        raise InvalidParameterError(f"cannot be set with --{option.replace('_', '-')} (not "
                                    f"a number, text or tuple of tuples); set it from Python",
                                    field=key)
    try:
        if typ == "tuples":
            return tuple(tuple(_number(v) for v in group.split(":"))
                         for group in val.split(",") if group.strip())
        if typ == "bool":
            low = val.strip().lower()
            if low not in ("true", "false", "1", "0"):
                raise ValueError(f"expected true or false, got {val!r}")
            return low in ("true", "1")
        if ":" in val and typ in ("int", "float"):
            lo, hi = (float(v) for v in val.split(":"))
            if not lo <= hi:
                raise ValueError(f"a range LO:HI needs LO <= HI, got {lo!r} > {hi!r}")
            return (lo, hi)
        if typ == "str":
            return val
        if typ == "int":
            return int(val)
        return float(val)
    except ValueError as e:
        raise InvalidParameterError(f"bad value in {key}={val!r}: {e}", field=key) from None


def load_dataset(cfg, seed: int, i: int, use_cache: bool = True):
    """The dataset of run ``i``: simulated with ``default_rng([seed, 1, i])``, cached on disk
    under ``$LEGFG_CACHE`` (default ``~/.cache/legfg``) keyed by config, seed, legfg version,
    the data classes' format and a hash of the simulator's source (:mod:`legfg.cache`)."""
    from legfg.cache import cached
    from legfg.errors import SimulationError
    from legfg.problems.slip_hopper import simulate
    from legfg.types import DATA_FORMAT

    try:
        return cached("slip_hopper",
                      [simulator_version(), legfg.__version__, DATA_FORMAT, asdict(cfg), seed,
                       i], lambda: simulate(cfg, np.random.default_rng([seed, 1, i])),
                      use_cache)
    except SimulationError as e:  # name the run and its scenario: a range can hold both
        raise SimulationError(f"run {i} of seed {seed} (k={cfg.k:.4g}, c={cfg.c:.4g}, "
                              f"apex_z={cfg.apex_z:.4g}, apex_ydot={cfg.apex_ydot:.4g}, "
                              f"freq_hz={cfg.freq_hz:.4g}): {e}") from e


def load_feasible(items, seed: int, use_cache: bool = True):
    """The datasets of the runs ``items = [(i, cfg)]`` the simulator can produce, and a row
    (:func:`infeasible_fields`) for each it cannot: a scenario drawn from a range can
    have no deadbeat gait (or fall), and one such run must not abort a sweep of hundreds.
    Returns ``(feasible_items, datasets, infeasible_rows)``."""
    from legfg.errors import SimulationError

    ok, datasets, bad = [], [], []
    for i, cfg in items:
        try:
            datasets.append(load_dataset(cfg, seed, i, use_cache))
            ok.append((i, cfg))
        except SimulationError as e:
            bad.append(infeasible_fields(i, cfg, e))
    return ok, datasets, bad


def infeasible_fields(i: int, cfg, err: Exception) -> dict:
    """:func:`legfg.bench.store.infeasible_row` of run ``i`` whose scenario ``cfg`` the
    simulator could not run (``err`` names the run and scenario)."""
    return infeasible_row(str(err), run=int(i), freq_hz=float(cfg.freq_hz), k=float(cfg.k))


def plant_leg(ds) -> dict:
    """The leg the EKF models: the plant's k and c, touchdown rest length 1 and the deadbeat
    controller's liftoff rest length (constant in a steady gait; the median otherwise)."""
    cfg = ds.meta["config"]
    return {"k": cfg["k"], "c": cfg["c"], "rho_r": 1.0,
            "rho_lo": float(np.median(ds.meta["controls"][:, 1]))}


#: ``--initial-errors``: "paper" (seed 000: theta, theta_dot and rho start exactly at the
#: truth, their prior variances those of Q) or "prior" (the consistency protocol: those three
#: errors drawn from the prior they are given, :func:`initial_draws`)
INITIAL_ERRORS = ("paper", "prior")


def event_stamps(ds) -> str:
    """How the run's event frames are stamped, for the estimators' ``event_stamps`` (a
    property of the event detector, known to the estimator's designer as the sensors'
    sigmas are): the simulator's ``event_timing``, "exact" for data without it."""
    cfg = (ds.meta or {}).get("config") or {}
    return str(cfg.get("event_timing", "exact"))


def paper_prior(ds, Q: np.ndarray, draw: np.ndarray | None = None) -> GaussianEstimate:
    """Eq. (16): process-noise variances for theta, theta_dot, rho; rho_dot's standard
    deviation matched to its initial error (at least 1 % of |rho_dot0|).

    The paper's mean is the truth but for rho_dot, so three of the four initial errors
    are exactly zero while their variances are not; a NEES test assumes the initial error
    is a draw from the prior, and in this nearly deterministic system that bias lasts
    (``docs/results/slip-smoother.md``, consistency).  ``draw``, three standard normal
    variates (:func:`initial_draws`), shifts the mean of theta, theta_dot and rho by
    ``draw`` times their prior sigmas: the initial error is then a draw from the prior the
    estimator is given (rho_dot keeps the scenario's error, exactly one sigma)."""
    prior = ds.meta["prior"]
    x0 = ds.meta["x0"]
    var = np.diag(Q).copy()
    var[3] = max(abs(prior.mean[3] - x0[3]), 0.01 * abs(x0[3])) ** 2
    mean = np.array(prior.mean, dtype=float)
    if draw is not None:
        draw = np.asarray(draw, dtype=float)
        if draw.shape != (3,) or not np.isfinite(draw).all():
            raise InvalidParameterError(f"must be 3 finite numbers, got {draw!r}",
                                        field="draw")
        mean[:3] = x0[:3] + draw * np.sqrt(var[:3])
    return GaussianEstimate(prior.t, mean, np.diag(var), phase="stance")


def initial_draws(seed: int, i: int) -> np.ndarray:
    """Run ``i``'s three standard normal variates for ``paper_prior(draw=)``, from
    ``default_rng([seed, 2, i])`` (its own stream: the scenario draws ``[seed, 0, i]``
    and the simulation ``[seed, 1, i]``), the same for every estimator of the run."""
    return np.random.default_rng([int(seed), 2, int(i)]).standard_normal(3)


# per-sample 95 % interval of a chi-square with the state dimension (4) of degrees of freedom
_NEES_SAMPLE_BAND = nees_band(4, 1)

# ------------------------------------------------------------------------------------------
# One chunk of runs through every pair
# ------------------------------------------------------------------------------------------
def run_row(d, cfg, et: np.ndarray, nll: np.ndarray, ne: np.ndarray | None = None) -> dict:
    """Per-run metrics of one estimator from its per-sample E_T, NLL and (optionally) NEES
    (NaN at samples where the estimate's chart is not the true one)."""
    t = d.truth["t"]
    finite = bool(np.isfinite(et).all()) and et.size == t.size
    after = t > d.meta["t0"] + d.meta["stride_period"]
    conv = convergence(et, d.meta["T"], d.meta["stride_period"]) if finite else None
    extra = {}
    if ne is not None:
        ok = ~np.isnan(ne)
        lo, hi = _NEES_SAMPLE_BAND
        extra = {
            "nees_mean": float(np.mean(ne[ok])) if finite and ok.any() else np.inf,
            "nees_in_band_pct": (100.0 * float(np.mean((ne[ok] >= lo) & (ne[ok] <= hi)))
                                 if finite and ok.any() else 0.0),
        }
    return {
        "k": cfg.k, "apex_z": cfg.apex_z, "apex_ydot": cfg.apex_ydot,
        "freq_hz": cfg.freq_hz, "rhodot_err": cfg.rhodot_err,
        "finite": finite,
        "es": es(et) if finite else np.inf,
        # (a one-stride run has no sample after its first stride: undefined, NaN)
        "es_after_first_stride": (es(et[after]) if after.any() else np.nan) if finite
        else np.inf,
        "es_first_stride": es(et[~after]) if finite and (~after).any() else np.inf,
        "nll_mean": float(np.mean(nll)) if finite else np.inf,
        "converged": bool(conv and conv.converged),
        "converged_final_only": bool(conv and conv.converged_final_only),
        "converged_per_stride": bool(conv and conv.converged_per_stride),
        "final_ef": conv.final_ef if conv else np.inf,
        "n_frames": len(d.frames),
        **extra,
    }


SMOOTHERS = ("fls", "fls-white", "fls-affine", "fls-trend")
VARIANTS = ("fls-white", "fls-affine", "fls-trend")  # compared run by run with "fls" too


# iSAM2 relinearisation every RELIN_SKIP updates (above a 0.01 step); the affine
# model-error factor is bilinear in the state and its variable, and after a touchdown a
# stale linearisation left its online estimate overconfident for a few samples (AAM-ESMt
# run 13: mean NEES 14.0 with 10, 3.4 with 1), so it is relinearised at every update
RELIN_SKIP = {"fls-affine": 1, "fls-trend": 1}


def sample_metrics(d, estimates: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-sample E_T, NLL and NEES of a run's estimates by frame index (NaN everywhere if
    a sample has none; the NEES NaN where the estimate's chart is not the true one)."""
    idx = np.nonzero(d.frames.kind_code == 0)[0]
    if not all(int(j) in estimates for j in idx):
        return (np.full(idx.size, np.nan),) * 3
    e = [estimates[int(j)] for j in idx]
    X, P = np.array([g.mean for g in e]), np.array([g.cov for g in e])
    st = np.array([g.phase == "stance" for g in e])
    ct = d.truth["x_cart"][:, 1:]
    et, nll = error_series(X, P, st, ct, np.abs(ct).max(axis=0))
    ne = np.where(st == d.truth["stance"], nees(X, P, d.truth["x"]), np.nan)
    return et, nll, ne


def _smoother_rows(d, ecfg, prior, lag_strides: float, model_error=None,
                   relinearize_skip: int = 10):
    """Online and lagged estimates of the SLIP fixed-lag smoother on one run, as two rows'
    metrics (``None`` where gtsam failed) and the time spent."""
    from legfg.smoothers.slip import slip_smoother

    sm = slip_smoother(ecfg, lag=lag_strides * d.meta["stride_period"],
                       model_error=model_error, relinearize_threshold=1e-2,
                       relinearize_skip=relinearize_skip)
    t1 = time.perf_counter()
    try:
        res = legfg.run(sm, d, prior)
        online = dict(zip(res.frame_index.tolist(), res.estimates))
        lagged = sm.finish()
    except RuntimeError:  # a gtsam linear-system failure: the run counts as not finite
        online = lagged = {}
    return sample_metrics(d, online), sample_metrics(d, lagged), time.perf_counter() - t1


def evaluate_chunk(items, seed: int, pairs, use_cache: bool = True, q_scale: float = 1.0,
                   estimators=("ekf",), lag_strides: float = 1.0, with_nees: bool = False,
                   combos=None, initial_errors: str = "paper",
                   bandwidth: str | int = "segment"):
    """Simulate (or load) the runs ``items = [(i, cfg)]`` and evaluate every pair on them
    with each of ``estimators`` ("ekf"; "fls": the fixed-lag smoother with model-error
    variables, giving rows "fls-online" and "fls-smoothed"; "fls-white": the smoother with
    the EKF's white process noise only, rows "fls-white-online" and "fls-white-smoothed";
    "fls-affine": model-error variables affine in the leg's length and radial velocity,
    with the step's share of the rate by the model's measured error order,
    ``calibrate_model_error(affine=True, step_power=True)``, rows "fls-affine-online" and
    "fls-affine-smoothed"; "fls-trend": model-error variables whose rate is a straight line
    in time over each stance half, ``calibrate_model_error(trend=True)``, rows
    "fls-trend-online" and "fls-trend-smoothed").
    The EKF's NEES costs a second factorisation per sample on the sweep's hot path, so it
    is computed only ``with_nees`` (always with a smoother).  ``combos``, a set of
    ``(motion, sensor, estimator)``, restricts the work to those (default: every pair with
    every estimator).  ``initial_errors`` (``INITIAL_ERRORS``): "prior" starts every
    estimator of a run from ``paper_prior(draw=initial_draws(seed, i))``.  ``bandwidth``:
    the model-error variables' white remainder's (``calibrate_model_error(bandwidth=)``).

    A run the simulator cannot produce (:func:`load_feasible`) gets rows of
    :func:`infeasible_fields` instead, and the others are evaluated.

    Returns (rows, timing) with one row per run, pair and estimator."""
    if combos is None:
        combos = {(m, s_, e) for m, s_ in pairs for e in estimators}
    combos = {tuple(c) for c in combos}
    pairs = sorted({(m, s_) for m, s_, _ in combos})
    estimators = {e for _, _, e in combos}
    t0 = time.perf_counter()
    n_items = len(items)  # the task's size, infeasible runs included
    items, datasets, infeasible = load_feasible(items, seed, use_cache)
    t_gen = time.perf_counter() - t0
    rows = [{**bad, "motion": m, "sensor": s_, "estimator": name}
            for bad in infeasible for m, s_, e in sorted(combos)
            for name in ((e,) if e == "ekf" else (f"{e}-online", f"{e}-smoothed"))]
    n = len(datasets)
    if n == 0:
        return rows, {"t_gen": t_gen, "t_ekf": 0.0, "t_fls": 0.0, "steps": 0,
                      "runs": n_items}
    L = max(len(d.frames) for d in datasets)
    c_true = np.ones((n, L, 3))
    # the chart-state truth for the NEES only when asked: (runs x frames x 4) is large
    x_true = np.ones((n, L, 4)) if with_nees else None
    st_true = np.zeros((n, L), dtype=bool) if with_nees else None
    scale = np.empty((n, 3))
    sample_cols = []
    for r, d in enumerate(datasets):
        cols = np.nonzero(d.frames.kind_code == 0)[0]
        ct = d.truth["x_cart"][:, 1:]
        c_true[r, cols] = ct
        if with_nees:
            x_true[r, cols] = d.truth["x"]
            st_true[r, cols] = d.truth["stance"]
        scale[r] = np.abs(ct).max(axis=0)
        sample_cols.append(cols)
    t_ekf, t_fls, steps = 0.0, 0.0, 0
    legs = [plant_leg(d) for d in datasets]
    for motion in sorted({m for m, _ in pairs}):
        Qs = [q_scale * calibrate_process_noise(d, motion, **leg)
              for d, leg in zip(datasets, legs)]
        priors = [paper_prior(d, Q, None if initial_errors == "paper"
                              else initial_draws(seed, i))
                  for (i, _), d, Q in zip(items, datasets, Qs)]
        # per run and motion model, like Q (shared by the sensor suites)
        mes = {name: ([calibrate_model_error(d, motion, **leg, affine=name == "fls-affine",
                                             step_power=name == "fls-affine",
                                             trend=name == "fls-trend",
                                             bandwidth=bandwidth)
                       for d, leg in zip(datasets, legs)]
                      if any(m == motion and e == name for m, _, e in combos) else [None] * n)
               for name in ("fls", "fls-affine", "fls-trend")}
        mes["fls-white"] = [None] * n
        for sensor in [s for m, s in pairs if m == motion]:
            cfgs = [SlipEKFConfig(motion, sensor, T=d.meta["T"], Q=Q, sigma=d.meta["sigma"],
                                  event_stamps=event_stamps(d), **leg)
                    for d, Q, leg in zip(datasets, Qs, legs)]
            key = {"motion": motion, "sensor": sensor}
            if (motion, sensor, "ekf") in combos:
                ET = np.full((n, L), np.nan)
                NLL = np.full((n, L), np.nan)
                NE = np.full((n, L), np.nan) if with_nees else None

                def observer(r, j, x, P, stance, ET=ET, NLL=NLL, NE=NE):
                    ET[r, j], NLL[r, j] = error_series(x, P, stance, c_true[r, j], scale[r])
                    if with_nees:
                        NE[r, j] = np.where(stance == st_true[r, j],
                                            nees(x, P, x_true[r, j]), np.nan)

                t1 = time.perf_counter()
                with np.errstate(all="ignore"):
                    ekf_run_batch(datasets, cfgs, priors, observer)
                t_ekf += time.perf_counter() - t1
                steps += sum(len(d.frames) for d in datasets)
                for r, ((i, cfg), d) in enumerate(zip(items, datasets)):
                    cols = sample_cols[r]
                    rows.append({"run": i, **key, "estimator": "ekf",
                                 **run_row(d, cfg, ET[r, cols], NLL[r, cols],
                                           NE[r, cols] if with_nees else None)})
            for name in [e for e in SMOOTHERS if (motion, sensor, e) in combos]:
                for (i, cfg), d, ecfg, prior, me in zip(items, datasets, cfgs, priors,
                                                        mes[name]):
                    with np.errstate(all="ignore"):
                        on, lag, dt = _smoother_rows(d, ecfg, prior, lag_strides, me,
                                                     RELIN_SKIP.get(name, 10))
                    t_fls += dt
                    rows.append({"run": i, **key, "estimator": f"{name}-online",
                                 **run_row(d, cfg, *on)})
                    rows.append({"run": i, **key, "estimator": f"{name}-smoothed",
                                 **run_row(d, cfg, *lag)})
    return rows, {"t_gen": t_gen, "t_ekf": t_ekf, "t_fls": t_fls, "steps": steps,
                  "runs": n_items}


# ------------------------------------------------------------------------------------------
# Summary, tables and figures
# ------------------------------------------------------------------------------------------
def summarize(df: pd.DataFrame) -> list[dict]:
    out = []
    ekf_rows = df[df.estimator == "ekf"].set_index(["motion", "sensor", "run"])
    ekf, ekf1 = ekf_rows.es, ekf_rows.es_first_stride
    for (motion, sensor, est), g in df.groupby(["motion", "sensor", "estimator"], sort=False):
        # seed 000: runs that did not converge are left out of the average errors
        fin = g[g.finite & g.converged]
        p = PAPER[(motion, sensor)]
        extra = {}
        if est != "ekf" and len(ekf):
            keys = list(zip(g.motion, g.sensor, g.run))
            base = ekf.reindex(keys).to_numpy()
            extra["beats_ekf_pct"] = 100.0 * float(np.mean(g.es.to_numpy() < base))
            base1 = ekf1.reindex(keys).to_numpy()
            extra["beats_ekf_first_stride_pct"] = 100.0 * float(
                np.mean(g.es_first_stride.to_numpy() < base1))
        variant = next((v for v in VARIANTS if est.startswith(v + "-")), None)
        if variant is not None:  # paired against the constant-rate smoother's same row
            ref = df[df.estimator == "fls" + est[len(variant):]].set_index(
                ["motion", "sensor", "run"]).es
            if len(ref):
                keys = list(zip(g.motion, g.sensor, g.run))
                base = ref.reindex(keys).to_numpy()
                extra["beats_fls_pct"] = 100.0 * float(np.mean(g.es.to_numpy() < base))
        if "nees_mean" in g and g.nees_mean.notna().any():
            # all runs whose estimates stayed finite (not only converged ones): a filter
            # that diverges is inconsistent, and that belongs in its figure
            ne = g.nees_mean[g.finite & g.nees_mean.notna()]
            lo, hi = nees_band(4, max(1, len(ne)))
            extra.update({
                "nees_mean": float(ne.mean()), "nees_median": float(ne.median()),
                "nees_band_lo": lo, "nees_band_hi": hi,
                "nees_in_band": bool(lo <= ne.mean() <= hi),
                "nees_samples_in_band_pct": float(g.nees_in_band_pct[ne.index].mean()),
            })
        out.append({
            "motion": motion, "sensor": sensor, "estimator": est, "runs": int(len(g)), **extra,
            "es_mean": float(fin.es.mean()), "es_std": float(fin.es.std(ddof=1)),
            "es_median": float(fin.es.median()),
            "es_median_all_runs": float(g.es.median()),
            "es_after_first_stride_mean": float(fin.es_after_first_stride.mean()),
            "es_first_stride_mean": float(fin.es_first_stride.mean()),
            "nll_mean": float(fin.nll_mean.mean()),
            "nll_median": float(fin.nll_mean.median()),
            "converged_pct": 100.0 * float(g.converged.mean()),
            "converged_final_only_pct": 100.0 * float(g.converged_final_only.mean()),
            "converged_per_stride_pct": 100.0 * float(g.converged_per_stride.mean()),
            "nonfinite_runs": int((~g.finite).sum()),
            "paper_es_mean": p[0], "paper_es_std": p[1], "paper_nll_mean": p[2],
            "paper_converged_pct": p[3],
            "es_rel_diff_pct": 100.0 * (float(fin.es.mean()) - p[0]) / p[0],
        })
    order = {(m, s): i for i, (m, s) in enumerate(PAPER)}
    est_order = {"ekf": 0, "fls-online": 1, "fls-smoothed": 2, "fls-affine-online": 3,
                 "fls-affine-smoothed": 4, "fls-trend-online": 5, "fls-trend-smoothed": 6,
                 "fls-white-online": 7, "fls-white-smoothed": 8}
    return sorted(out, key=lambda r: (order[(r["motion"], r["sensor"])],
                                      est_order.get(r["estimator"], 9)))


def _na(v: float, spec: str = ".2f") -> str:
    """``v`` formatted, or "n/a" when undefined (NaN)."""
    return "n/a" if np.isnan(v) else format(v, spec)


def markdown_table(summary: list[dict]) -> str:
    lines = [
        "| motion | sensor | estimator | runs | Es mean (paper) | Es std (paper) "
        "| Es after 1st stride "
        "| mean NLL (paper) | % conv. (paper) | % conv. clause 1 only | % conv. per stride "
        "| Es vs paper | beats EKF (paired) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in summary:
        d = r["es_rel_diff_pct"]  # NaN: no finite run
        vs = "n/a" if np.isnan(d) else f"{d:+.0f} %" + ("" if abs(d) <= 25 else " **>25 %**")
        lines.append(
            f"| {r['motion']} | {r['sensor']} | {r['estimator']} | {r['runs']} "
            f"| {_na(r['es_mean'])} ({r['paper_es_mean']:.2f}) "
            f"| {_na(r['es_std'])} "
            f"({r['paper_es_std']:.2f}) "
            f"| {_na(r['es_after_first_stride_mean'])} "
            f"| {_na(r['nll_mean'])} ({r['paper_nll_mean']:.2f}) "
            f"| {r['converged_pct']:.2f} ({r['paper_converged_pct']:.2f}) "
            f"| {r['converged_final_only_pct']:.2f} | {r['converged_per_stride_pct']:.2f} "
            f"| {vs} "
            f"| {'' if 'beats_ekf_pct' not in r else format(r['beats_ekf_pct'], '.1f') + ' %'} |"
        )
    return "\n".join(lines)


FREQ_BANDS = (100.0, 250.0, 550.0, 1000.0)
#: |initial rho_dot error| bands [%] (Table I draws 0-20 %)
RHODOT_BANDS = (0.0, 5.0, 10.0, 15.0, 20.001)


def bands(values, edges, low: str, high: str) -> pd.Categorical:
    """``values`` cut into ``[edges[i], edges[i+1])`` labelled ``"a-b"``, with a band below
    and one above for values outside (a ``--scenario`` range can leave Table I's), so that
    no run is dropped from a table."""
    labels = [low] + [f"{a:.0f}-{b:.0f}" for a, b in zip(edges[:-1], edges[1:])] + [high]
    return pd.cut(values, (-np.inf, *edges, np.inf), right=False, labels=labels)


def freq_bands(freq_hz) -> pd.Categorical:
    """Sampling rates in Table I's bands (:data:`FREQ_BANDS`, Hz) or below / above them."""
    return bands(freq_hz, FREQ_BANDS, f"<{FREQ_BANDS[0]:.0f}", f">={FREQ_BANDS[-1]:.0f}")


def consistency_table(summary: list[dict]) -> str:
    """First-stride errors and NEES of every estimator (rows that have a NEES)."""
    rows = [r for r in summary if "nees_mean" in r]
    if not rows:
        return ""
    lines = [
        "| motion | sensor | estimator | Es 1st stride | beats EKF 1st stride (paired) "
        "| mean NEES [95 % band] | median NEES | % samples in the per-sample 95 % band |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ok = "" if r["nees_in_band"] or np.isnan(r["nees_mean"]) else " **out**"
        b1 = r.get("beats_ekf_first_stride_pct")
        lines.append(
            f"| {r['motion']} | {r['sensor']} | {r['estimator']} "
            f"| {_na(r['es_first_stride_mean'])} "
            f"| {'' if b1 is None else format(b1, '.1f') + ' %'} "
            f"| {_na(r['nees_mean'], '.3g')} [{r['nees_band_lo']:.2f}, "
            f"{r['nees_band_hi']:.2f}]{ok} "
            f"| {_na(r['nees_median'], '.3g')} | {_na(r['nees_samples_in_band_pct'], '.1f')} |")
    return "\n".join(lines)


def variant_table(summary: list[dict]) -> str:
    """The smoother variants against the constant-rate smoother ("fls") on the same runs."""
    rows = [r for r in summary if "beats_fls_pct" in r]
    if not rows:
        return ""
    ref = {(r["motion"], r["sensor"], r["estimator"]): r for r in summary}
    lines = ["| motion | sensor | estimator | Es mean | Es mean of fls | beats fls (paired) |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        kind = r["estimator"].rsplit("-", 1)[1]
        b = ref.get((r["motion"], r["sensor"], f"fls-{kind}"))
        lines.append(f"| {r['motion']} | {r['sensor']} | {r['estimator']} "
                     f"| {r['es_mean']:.2f} | {'' if b is None else format(b['es_mean'], '.2f')} "
                     f"| {r['beats_fls_pct']:.1f} % |")
    return "\n".join(lines)


def nees_band_table(df: pd.DataFrame) -> str:
    """Mean NEES of the finite runs by sampling-frequency band, per pair and estimator."""
    if "nees_mean" not in df or not df.nees_mean.notna().any():
        return ""
    ok = df[df.finite & df.nees_mean.notna()]
    fb = freq_bands(ok.freq_hz)
    tab = ok.groupby([ok.motion, ok.sensor, ok.estimator, fb], observed=True).nees_mean \
        .mean().unstack()
    if tab.empty:
        return ""
    cols = [str(c) for c in tab.columns]
    lines = ["Mean NEES of finite runs by sampling frequency [Hz]:", "",
             "| motion | sensor | estimator | " + " | ".join(cols) + " |",
             "|---|---|---|" + "---|" * len(cols)]
    for (m, sn, e), row in tab.iterrows():
        lines.append(f"| {m} | {sn} | {e} | " + " | ".join(f"{v:.3g}" for v in row.values)
                     + " |")
    return "\n".join(lines + [""])


def band_tables(df: pd.DataFrame) -> str:
    """Median Es (converged runs) by sampling-frequency band and by initial radial-velocity
    error, per pair: the numbers behind Figs. 3-5, as markdown."""
    ok = df[df.finite & df.converged]
    fb = freq_bands(ok.freq_hz)
    eb = bands(100 * ok.rhodot_err.abs(), RHODOT_BANDS, "<0", ">=20")
    lines = []
    for title, key in (("sampling frequency [Hz]", fb), ("|initial rho_dot error| [%]", eb)):
        tab = ok.groupby([ok.motion, ok.sensor, ok.estimator, key], observed=True).es \
            .median().unstack()
        if tab.empty:  # no converged run
            continue
        cols = [str(c) for c in tab.columns]
        lines += [f"Median Es [%] of converged runs by {title}:", "",
                  "| motion | sensor | estimator | " + " | ".join(cols) + " |",
                  "|---|---|---|" + "---|" * len(cols)]
        for (m, sn, e), row in tab.iterrows():
            lines.append(f"| {m} | {sn} | {e} | " + " | ".join(f"{v:.2f}" for v in row.values)
                         + " |")
        lines.append("")
    return "\n".join(lines)


FIGURE_NAMES = ("fig3_frequency", "fig4_cam_vs_aam", "fig5_rhodot_error")


def _cover(edges: np.ndarray, values) -> np.ndarray:
    """Table I's bin ``edges`` with one more bin below and above for values outside them (a
    ``--scenario`` range), so that a figure draws such runs where they are, not in the edge
    bins."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size and v.min() < edges[0]:
        edges = np.r_[v.min(), edges]
    if v.size and v.max() >= edges[-1]:
        edges = np.r_[edges, np.nextafter(v.max(), np.inf)]
    return edges


def figures(df: pd.DataFrame, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fin = df[df.finite & df.converged].copy()
    bins = _cover(np.array([100, 175, 250, 400, 550, 700, 850, 1000.0]), df.freq_hz)
    mids = 0.5 * (bins[1:] + bins[:-1])
    df = df.assign(fbin=np.clip(np.digitize(df.freq_hz, bins) - 1, 0, len(mids) - 1))
    fin = fin.assign(fbin=np.clip(np.digitize(fin.freq_hz, bins) - 1, 0, len(mids) - 1))
    paths = []

    fig, axes = plt.subplots(2, 4, figsize=(14, 6), sharex=True)
    for j, sensor in enumerate(SENSORS):
        for motion, style in (("CAM", "s--"), ("AAM", "o-")):
            g = fin[(fin.motion == motion) & (fin.sensor == sensor)].groupby("fbin").es.median()
            axes[0, j].plot(mids[g.index], g.values, style, label=motion)
            c = df[(df.motion == motion) & (df.sensor == sensor)].groupby("fbin").converged
            axes[1, j].plot(mids[c.mean().index], 100 * c.mean().values, style, label=motion)
        axes[0, j].set_title(sensor)
        axes[0, j].set_yscale("log")
        axes[1, j].set_xlabel("sampling frequency [Hz]")
    axes[0, 0].set_ylabel("median Es [%]")
    axes[1, 0].set_ylabel("converged [%]")
    axes[0, 0].legend()
    fig.suptitle("Es and convergence vs sampling frequency (seed 000, Fig. 3)")
    fig.tight_layout()
    paths.append(out / f"{FIGURE_NAMES[0]}.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4))
    for motion, style in (("CAM", "s--"), ("AAM", "o-")):
        g = fin[(fin.motion == motion) & (fin.sensor == "ESMt")].groupby("fbin").es
        ax.errorbar(mids[g.median().index], g.median().values,
                    yerr=[g.median().values - g.quantile(0.25).values,
                          g.quantile(0.75).values - g.median().values], fmt=style, capsize=3,
                    label=f"{motion} + ESMt")
    ax.set_xlabel("sampling frequency [Hz]")
    ax.set_ylabel("Es [%] (median, IQR)")
    ax.set_yscale("log")
    ax.legend()
    ax.set_title("CAM vs AAM with ESMt (seed 000, Fig. 4)")
    fig.tight_layout()
    paths.append(out / f"{FIGURE_NAMES[1]}.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    ebins = _cover(np.linspace(-0.2, 0.2, 9), df.rhodot_err)
    emids = 0.5 * (ebins[1:] + ebins[:-1])
    fin = fin.assign(ebin=np.clip(np.digitize(fin.rhodot_err, ebins) - 1, 0, len(emids) - 1))
    for ax, motion in zip(axes, MOTIONS):
        for sensor in SENSORS:
            g = fin[(fin.motion == motion) & (fin.sensor == sensor)].groupby("ebin").es.median()
            ax.plot(100 * emids[g.index], g.values, "o-", label=sensor)
        ax.set_title(motion)
        ax.set_xlabel("initial radial-velocity error [%]")
        ax.set_yscale("log")
    axes[0].set_ylabel("median Es [%]")
    axes[0].legend()
    fig.suptitle("Es vs initial radial-velocity error (seed 000, Fig. 5)")
    fig.tight_layout()
    paths.append(out / f"{FIGURE_NAMES[2]}.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def filterpy_anchor(runs: int, seed: int, use_cache: bool, batch_runs: int = 500) -> dict:
    """The speed anchor, measured now (the machine is shared: compare ratios).

    filterpy's EKF and legfg's single-run EKF on the same ``runs`` AAM + ESMt datasets, and
    legfg's batched EKF alone (no metric computation, as for the other two) on
    ``batch_runs`` datasets of the same distribution whose first ``runs`` are those."""
    try:
        import filterpy  # noqa: F401
    except ImportError:
        return {"filterpy": "not installed (pip install 'legfg[test]')"}
    from legfg.bench.reference import run_filterpy_ekf
    from legfg.filters.slip_ekf import SlipEKF

    n = max(runs, batch_runs, 1)
    cfgs = scenarios(n, seed + 7919)
    dss = [load_dataset(c, seed + 7919, i, use_cache) for i, c in enumerate(cfgs)]
    ecfgs = [SlipEKFConfig("AAM", "ESMt", T=d.meta["T"], sigma=d.meta["sigma"],
                           Q=calibrate_process_noise(d, "AAM", **plant_leg(d)), **plant_leg(d))
             for d in dss]
    few = list(zip(dss[:runs], ecfgs[:runs]))
    steps = sum(len(d.frames) for d, _ in few)
    t = time.perf_counter()
    for d, c in few:
        run_filterpy_ekf(d, c)
    t_fp = time.perf_counter() - t
    t = time.perf_counter()
    for d, c in few:
        legfg.run(SlipEKF(c), d)
    t_single = time.perf_counter() - t
    order = sorted(range(n), key=lambda i: -cfgs[i].freq_hz)  # as the sweep batches them
    b_steps = sum(len(dss[i].frames) for i in order)
    t = time.perf_counter()
    ekf_run_batch([dss[i] for i in order], [ecfgs[i] for i in order])
    t_batch = time.perf_counter() - t
    return {"runs": runs, "run_steps": steps, "batch_runs": n, "batch_run_steps": b_steps,
            "filterpy_steps_per_s": steps / t_fp,
            "legfg_single_steps_per_s": steps / t_single,
            "legfg_batch_steps_per_s": b_steps / t_batch}


def parse_pairs(text: str | None) -> list[tuple[str, str]]:
    """``--pairs`` (``"AAM-ESMt,CAM-RSM"``) as (motion, sensor) tuples, each one of Table
    I's; None or empty: all eight."""
    from legfg.errors import InvalidParameterError

    if not text:
        return [(m, s) for m in MOTIONS for s in SENSORS]
    names = text.split(",")
    bad = [p for p in names if tuple(p.split("-")) not in PAPER]
    if bad:
        raise InvalidParameterError(f"unknown pairs {bad}; use e.g. AAM-ESMt,CAM-RSM",
                                    field="pairs")
    return [tuple(p.split("-")) for p in names]


def _parse_pairs_estimators(args):
    from legfg.errors import InvalidParameterError

    pairs = parse_pairs(args.pairs)
    _initial_errors(args)
    _bandwidth(args)
    estimators = tuple(e.strip() for e in (args.estimators or "ekf").split(","))
    bad = [e for e in estimators if e not in ("ekf", *SMOOTHERS)]
    if bad or not estimators:
        raise InvalidParameterError(f"unknown estimators {bad}; use ekf,fls,fls-white,"
                                    f"fls-affine,fls-trend",
                                    field="estimators")
    return pairs, estimators


def _initial_errors(args) -> str:
    """The ``--initial-errors`` protocol, validated (``INITIAL_ERRORS``)."""
    proto = getattr(args, "initial_errors", None) or "paper"
    if proto not in INITIAL_ERRORS:
        raise InvalidParameterError(f"unknown protocol {proto!r}; use one of "
                                    f"{', '.join(INITIAL_ERRORS)}", field="initial_errors")
    return proto


def _bandwidth(args) -> str | int:
    """The ``--bandwidth`` of the model-error remainder, validated: "segment" (default),
    "nw94" or an integer number of lags >= 0 (:func:`calibrate_model_error`)."""
    import re

    from legfg.filters.slip_ekf import check_bandwidth

    value = getattr(args, "bandwidth", None)
    if value is None:
        return "segment"
    if isinstance(value, str):  # from the command line: a name or a count of lags
        value = value.strip()
        value = int(value) if re.fullmatch(r"[0-9]+", value) else value
    check_bandwidth(value)
    return value


def run_digest(seed: int, i: int, cfg) -> str:
    """Hash of run ``i``'s identity: the seed, its index and its scenario config."""
    import hashlib

    text = json.dumps([int(seed), int(i), asdict(cfg)], sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def unit_payload(settings: dict, run: str, motion: str, sensor: str, estimator: str) -> dict:
    """What one result (a *unit*: one run, one pair, one estimator) depends on, for its
    store key: the run (:func:`run_digest`) and only the settings that estimator uses."""
    p = {"unit": "slip-table1", "run": run, "motion": motion, "sensor": sensor,
         "estimator": estimator, "q_scale": settings["q_scale"]}
    if settings["initial_errors"] != "paper":
        p["initial_errors"] = settings["initial_errors"]
    if estimator == "ekf":
        p["with_nees"] = settings["with_nees"]
    else:
        p["lag_strides"] = settings["lag_strides"]
        if estimator != "fls-white" and settings.get("bandwidth", "segment") != "segment":
            p["bandwidth"] = settings["bandwidth"]  # only off the default: old keys hold
    return p


def _row_estimator(name: str) -> str:
    """The estimator a row's ``estimator`` field comes from ("fls-online" -> "fls")."""
    for suffix in ("-online", "-smoothed"):
        if name.endswith(suffix):
            return name[: -len(suffix)]
    return name


def plan(args, workers: int, store=None):
    """The sweep's units (one run x pair x estimator each) and the tasks that compute those
    not yet in ``store`` (all of them without one): chunks of runs, each with the
    (motion, sensor, estimator) combinations its runs miss.  Returns ``(tasks, payloads,
    settings, chunk, units)``, ``units`` the keys of every unit of the sweep."""
    from legfg.bench.store import content_key

    runs, seed = args.runs, args.seed
    pairs, estimators = _parse_pairs_estimators(args)
    settings = {
        "seed": seed, "pairs": [list(p) for p in pairs], "estimators": list(estimators),
        "q_scale": float(args.q_scale), "lag_strides": float(args.lag_strides),
        "with_nees": bool(getattr(args, "nees", False))
        or any(e in estimators for e in SMOOTHERS),
        "initial_errors": _initial_errors(args),
        "bandwidth": _bandwidth(args),
    }
    cfgs = scenarios(runs, seed, parse_overrides(args.scenario))
    combos = [(m, s_, e) for m, s_ in pairs for e in estimators]
    done = store.units() if store is not None else {}
    units, keys, groups = [], {}, {}
    with_nees = {**settings, "with_nees": True}
    for i, cfg in enumerate(cfgs):
        missing = []
        run = run_digest(seed, i, cfg)
        for c in combos:
            k = content_key("slip-table1", unit_payload(settings, run, *c))
            if k not in done and c[2] == "ekf" and not settings["with_nees"]:
                # an EKF result stored with its NEES (by a sweep with a smoother) serves;
                # main drops the NEES columns
                k2 = content_key("slip-table1", unit_payload(with_nees, run, *c))
                k = k2 if k2 in done else k
            units.append(k)
            keys[(i, *c)] = k
            if k not in done:
                missing.append(c)
        if missing:
            groups.setdefault(tuple(missing), []).append(i)
    n_todo = sum(len(g) for g in groups.values())
    # the task size for the runs left to do (for all of them when nothing is left)
    chunk = max(1, min(args.chunk, -(-(n_todo or runs) // workers)))
    tasks, payloads = [], []
    for missing, idx in groups.items():
        # long runs (high sampling rates) together, so lockstep batches waste little work
        order = sorted(idx, key=lambda i: -cfgs[i].freq_hz)
        # about equal chunks (sorted by length) rather than a short remainder chunk
        c = -(-len(order) // -(-len(order) // chunk))
        for a in range(0, len(order), c):
            items = [(i, cfgs[i]) for i in order[a : a + c]]
            ukeys = {(i, *m): keys[(i, *m)] for i, _ in items for m in missing}
            tasks.append((items, missing, ukeys))
            payloads.append({"task": "evaluate_chunk", "units": sorted(ukeys.values())})
    return tasks, payloads, settings, chunk, units


NEES_COLUMNS = ("nees_mean", "nees_in_band_pct")


def frame(store, units: list[str], with_nees: bool, index: dict | None = None):
    """The stored rows of ``units``; without ``with_nees``, without the NEES columns that
    EKF results reused from a sweep with a smoother carry."""
    df = store.frame_units(units, index)
    return df if with_nees else df.drop(columns=list(NEES_COLUMNS), errors="ignore")


def _chunk_task(task, settings: dict, use_cache: bool):
    items, combos, ukeys = task
    rows, meta = evaluate_chunk(items, settings["seed"], [tuple(p) for p in settings["pairs"]],
                                use_cache, settings["q_scale"], tuple(settings["estimators"]),
                                settings["lag_strides"], settings["with_nees"], combos,
                                settings["initial_errors"],
                                settings.get("bandwidth", "segment"))
    for r in rows:
        r["unit"] = ukeys[(r["run"], r["motion"], r["sensor"], _row_estimator(r["estimator"]))]
    meta["units"] = sorted(set(ukeys.values()))
    return rows, meta


def main(args) -> int:
    from functools import partial

    from legfg.bench.executor import make_executor
    from legfg.bench.store import ResultStore
    from legfg.bench.sweep import run_tasks

    runs, seed = args.runs, args.seed
    out = Path(args.out or "bench-out/slip-table1")
    use_cache = not args.no_cache
    t_start = time.perf_counter()
    executor_name = getattr(args, "executor", None) or "local"
    scheduler = getattr(args, "scheduler", None)
    _parse_pairs_estimators(args)  # bad input fails before a cluster starts
    parse_overrides(args.scenario)
    store = ResultStore(out, "slip-table1")
    with make_executor(executor_name, args.workers, scheduler) as ex:
        tasks, payloads, settings, chunk, units = plan(args, ex.workers, store)
        _, stats = run_tasks(store, ex, partial(_chunk_task, settings=settings,
                                                use_cache=use_cache),
                             tasks, payloads, sizes=[len(t[0]) for t in tasks],
                             desc="slip-table1", progress=False if args.quiet else None)
        workers = ex.workers
    index = store.units()
    df = frame(store, units, settings["with_nees"], index)
    # the tasks that hold this command's units (computed now or by an earlier command)
    keys = sorted({index[u] for u in units})
    timing = [store.meta(k) for k in keys]
    chunk = max(t["runs"] for t in timing)
    n_new = sum(len(t[2]) for t in tasks)
    wall = time.perf_counter() - t_start
    anchor = {} if args.no_anchor else filterpy_anchor(
        args.anchor_runs, seed, use_cache, args.anchor_batch or args.chunk)
    info = {
        "suite": "slip-table1", "keys": keys,
        "command": args.command or f"legfg bench slip-table1 --runs {runs} --seed {seed}",
        "runs": runs, "chunk": chunk, "workers": workers, "executor": executor_name,
        "wall_s": wall, "tasks": len(keys), "tasks_computed": stats.computed,
        "tasks_reused": len(keys) - stats.computed, "units": units,
        "units_computed": n_new, "units_reused": len(units) - n_new, **settings,
        "steps": sum(t["steps"] for t in timing), "t_ekf": sum(t["t_ekf"] for t in timing),
        "t_gen": sum(t["t_gen"] for t in timing), "t_fls": sum(t["t_fls"] for t in timing),
        "anchor": anchor,
    }
    store.record_run(info)
    header, table, cons = write_report(out, df, info)
    print("\n".join(header))
    print()
    print(table)
    if cons:
        print()
        print(cons)
    print(f"\nwrote {out}/summary.json, runs.parquet, table1.md, speed.json and figures; "
          f"store {out}/store: {n_new} of {len(units)} run x pair x estimator results "
          f"computed ({stats.computed} task(s)), {len(units) - n_new} reused")
    return 0


def write_report(out: Path, df: pd.DataFrame, info: dict, tables: bool = True,
                 plots: bool = True):
    """Write summary.json, speed.json, runs.parquet, table1.md (``tables``) and the
    figures (``plots``) of a finished sweep from its rows and run info; no computing."""
    out.mkdir(parents=True, exist_ok=True)
    df = df.sort_values(["motion", "sensor", "estimator", "run"]).reset_index(drop=True)
    df_all, (df, bad) = df, split_infeasible(df)
    left_out = infeasible_note(bad, info["runs"])
    estimators, anchor = info["estimators"], info.get("anchor") or {}
    steps, t_ekf, t_gen, t_fls = info["steps"], info["t_ekf"], info["t_gen"], info["t_fls"]
    wall, workers, runs, chunk = info["wall_s"], info["workers"], info["runs"], info["chunk"]
    summary = summarize(df)
    n_bad = int(bad.run.nunique()) if len(bad) else 0
    for r in summary:
        r["runs_infeasible"] = n_bad
    speed = {
        "wall_s": wall, "workers": workers, "executor": info.get("executor", "local"),
        "tasks": info.get("tasks"), "tasks_computed": info.get("tasks_computed"),
        "tasks_reused": info.get("tasks_reused"), "units": len(info.get("units", [])),
        "units_computed": info.get("units_computed"),
        "units_reused": info.get("units_reused"), "run_steps": steps,
        "ekf_core_s": t_ekf, "generation_core_s": t_gen,
        "ekf_steps_per_core_s": steps / t_ekf if t_ekf else float("nan"),
        "ekf_steps_per_wall_s": steps / wall,
        "fls_core_s": t_fls,
        **{f"anchor_{k}": v for k, v in anchor.items()},
        "infeasible_runs": sorted(int(i) for i in bad.run.unique()) if n_bad else [],
    }
    if "filterpy_steps_per_s" in anchor:
        speed["speedup_vs_filterpy_per_core"] = (
            anchor["legfg_batch_steps_per_s"] / anchor["filterpy_steps_per_s"])
        if t_ekf:
            speed["sweep_with_metrics_vs_filterpy_per_core"] = (
                speed["ekf_steps_per_core_s"] / anchor["filterpy_steps_per_s"])
    command = info["command"]
    table = markdown_table(summary)
    cons = consistency_table(summary)
    reused = (f" ({info['units_reused']} of {len(info['units'])} run x pair x estimator "
              "results read back from the store)" if info.get("units_reused") else "")
    md = [
        "# slip-table1",
        "",
        f"Estimators: {', '.join(estimators)}"
        + (f" (smoother lag {info['lag_strides']:g} stride(s), {t_fls:.1f} core-s)"
           if any(e in estimators for e in SMOOTHERS) else "") + ".  ",
        "",
        f"Command: `{command}`  ",
        *([f"Initial errors: **{info['initial_errors']}** protocol (theta, theta_dot and rho "
           "start at a draw from the prior the estimators are given; see "
           "`paper_prior`).  "] if info.get("initial_errors", "paper") != "paper" else []),
        *([f"Model-error remainder bandwidth: **{info['bandwidth']}** (see "
           "`calibrate_model_error`).  "] if info.get("bandwidth", "segment") != "segment"
          else []),
        f"Wall time: {wall:.1f} s on {workers} worker(s) ({info.get('executor', 'local')} "
        f"executor){reused}; {runs} runs per pair in tasks of up to {chunk} runs, "
        f"{steps} EKF run-steps in all.  ",
        f"EKF throughput: {speed['ekf_steps_per_core_s']:.3g} run-steps/s per core "
        f"(ground truth: {t_gen:.1f} core-s).",
    ]
    if "speedup_vs_filterpy_per_core" in speed:
        md.append(
            f"Speed anchor, AAM+ESMt EKF only, one core, measured in this run: filterpy "
            f"ExtendedKalmanFilter {anchor['filterpy_steps_per_s']:.3g} run-steps/s "
            f"({anchor['runs']} runs); legfg single-run Estimator "
            f"{anchor['legfg_single_steps_per_s']:.3g}; legfg batched "
            f"{anchor['legfg_batch_steps_per_s']:.3g} ({anchor['batch_runs']} runs) -> "
            f"**{speed['speedup_vs_filterpy_per_core']:.0f}x filterpy**"
            + (f"; the sweep itself, metrics included: "
               f"{speed['sweep_with_metrics_vs_filterpy_per_core']:.0f}x."
               if "sweep_with_metrics_vs_filterpy_per_core" in speed else ".")
        )
    if left_out:
        md += ["", *left_out[:-1]]
    header = list(md)
    if tables:
        (out / "summary.json").write_text(summary_json(summary, indent=2))
        (out / "speed.json").write_text(summary_json(speed, indent=2))
        with_infeasible_columns(df_all).to_parquet(out / "runs.parquet", index=False)
    fig_paths = []
    if plots:
        fig_paths = figures(df[df.estimator == df.estimator.iloc[0]]
                            if "ekf" not in estimators else df[df.estimator == "ekf"], out)
    else:
        fig_paths = [p for p in (out / f"{n}.png" for n in FIGURE_NAMES) if p.exists()]
    if tables:
        md += ["", table, ""]
        if cons:
            md += ["NEES of the 4-dim chart state over all finite runs (not only converged "
                   "ones); first stride = samples before the first stride period has "
                   "passed.", "", cons, ""]
        var = variant_table(summary)
        if var:
            md += ["Smoother variants against the constant-rate smoother (fls) on the same "
                   "runs (Es of converged runs; paired: all runs):", "", var, ""]
        nb = nees_band_table(df)
        if nb:
            md += [nb]
        md += [band_tables(df), *[f"![{p.stem}]({p.name})" for p in fig_paths], ""]
        (out / "table1.md").write_text("\n".join(md))
    return header, table, cons


def report_from_store(store, tables: bool = True, plots: bool = True) -> int:
    """Rewrite the tables (and/or figures) of the store's newest completed command."""
    from legfg.errors import StoreError

    info = store.last_run()
    if "units" not in info:
        raise StoreError(f"{store.dir} was written by an older legfg (results not stored per "
                         "run x pair x estimator): re-run the sweep command with a new --out")
    df = frame(store, info["units"], info["with_nees"])
    header, table, cons = write_report(store.root, df, info, tables=tables, plots=plots)
    if tables:
        print(table)
        if cons:
            print()
            print(cons)
    what = "summary.json, speed.json, runs.parquet, table1.md" if tables else "figures"
    print(f"wrote {what} in {store.root} from {len(info['units'])} stored results "
          f"({len(info['keys'])} task(s))")
    return 0
