"""Suite ``quadruped-odometry``: seed 001's Tables II and III on the simulated quadruped.

Training (once per seed and scenario, stored as an artifact): the legged odometers are
fitted on runs of the training grounds (:data:`TRAIN_GROUNDS`: foil, cardboard,
styrofoam) at the training frequencies (:data:`TRAIN_FREQS`; 1 Hz excluded),
:data:`TRAIN_RUNS_PER_CELL` runs per ground and frequency, each modality
(:data:`MODALITIES`) on the same runs.

Test: ``--runs`` runs per ground on all five grounds of seed 001 at 1 Hz (the right-turning
bounding gait, ``gait="turn"``; linoleum and rubber unseen), each estimator on the same
run:

- ``ins``: the strapdown INS alone (after static alignment);
- ``ekf-frequency``, ``ekf-hips``, ``ekf-knees``, ``ekf-pressure``, ``ekf-multimodal``:
  seed 001's INS-LO EKF with the odometer of that modality (stride-increment aiding and
  the non-holonomic constraints; as in seed 001, the constraints' sigmas come "from
  analysis of the referential trajectory": :func:`legfg.filters.ins.calibrate_nhc` on
  the training runs' truth, the same for every estimator that applies them);
- ``fls-stride-online`` / ``fls-stride-smoothed``: legfg's stride-increment smoother with
  the multimodal odometer, the estimate at each gait-period end when it arrives and at the
  end of the lag; every ``fls-`` row has the EKF's non-holonomic constraints at the EKF's
  rate (:data:`NHC`: lateral and vertical, at the config's ``nhc_hz``, between the 5 Hz
  keyframes through the preintegrated IMU), so that the two estimators assume the same;
- ``fls-stride-contact-online`` / ``fls-stride-contact-smoothed``: the same smoother with,
  in addition, the contact packets' footholds (a foothold per stance, Huber kernel) at
  every :data:`CONTACT_EVERY`-th packet with sigma :data:`CONTACT_SIGMA` -- the settings of
  the ``legged-slip`` suite's ``fls-contact-huber``; leg kinematics observe the body's
  motion within a stride, which the stride odometer's per-period length does not;
- ``fls-stride-contact-between-online`` / ``-smoothed``: the same, and every packet
  between those keyframes as well, tied to the last keyframe through the preintegrated IMU
  (``contact_between``: every packet's leg odometry at the 10 Hz keyframes' cost);
- ``fls-stride-contact-vel-online`` / ``-smoothed``: ``fls-stride-contact`` with slip-mode
  footholds in place of the Huber kernel and each stance foot's kinematic velocity (the
  packet's ``foot_vel``) in the same mode (:data:`SLIP_SIGMA`, :data:`VELOCITY_SIGMA`,
  :data:`SLIP_VELOCITY_SIGMA`; ``legged-slip``'s ``fls-slip-modes-vel`` without its
  HMMs);
- ``fls-stride-contact-vel-ob-online`` / ``-smoothed``: ``fls-stride-contact-vel`` with
  the odometer's bias per gait period a variable
  of the smoother (``StrideSmoother(odometer_bias=...)``, :data:`ODOMETER_BIAS_SIGMA`,
  :data:`ODOMETER_BIAS_WALK`): leg kinematics estimate what the learned odometer is off
  by on unseen ground and speed, and where the feet creep they bias it instead (not run
  by default: ``--estimators``; ``docs/results/quadruped-odometry.md``);
- ``fls-stride-contact-huber-vel-online`` / ``-smoothed``: ``fls-stride-contact`` (Huber
  footholds) with each stance foot's kinematic velocity too (:data:`VELOCITY_SIGMA`, the
  same Huber kernel; ``legged-slip``'s ``fls-contact-huber-vel``): the ``-vel`` row's
  readings without its slip modes (not run by default: ``--estimators``;
  ``docs/results/quadruped-odometry.md``);
- ``ekf-multimodal-2d``, ``fls-stride-2d-online`` / ``-smoothed``: seed 001's EKF and
  legfg's stride smoother (``fls-stride``) with the period's whole horizontal displacement
  ``[forward, lateral]`` in place of ``[length, 0]``: two multimodal odometers
  (:data:`INCREMENT_ODOMETERS`, fitted on the same training runs) read together by an
  :class:`~legfg.filters.legged_odometer.IncrementOdometer`, the sideways sigma the
  lateral one's validation error; the simulated robot crabs, more on slippery ground (not
  run by default: ``--estimators``; ``docs/results/quadruped-odometry.md``);
- ``-vertical`` (``fls-stride-vertical``, ``fls-stride-contact-vertical``, ... : every
  smoother row takes the suffix): the row with the stride smoother's library default
  constraint instead of the EKF's (the vertical body velocity, at the keyframes only:
  :data:`NHC_VERTICAL`), with the calibrated vertical sigma -- the suite's rows until
  the EKF's constraints became theirs, which had ``InsConfig``'s fixed sigmas (not run by
  default: ``--estimators``; ``docs/results/quadruped-odometry.md``);
- ``gtsam-invariant-ekf``, ``gtsam-fixed-lag``, ``gtsam-combined-fixed-lag``: GTSAM's
  ``LeggedInvariantEKF``, ``LeggedFixedLagSmoother`` and ``LeggedCombinedFixedLagSmoother``
  (the only one of them that estimates the IMU bias) fed the same IMU and contact packets
  (foot positions from the noisy joint angles, contact from the noisy pressure), with the
  IMU's datasheet noise and bias random walks, the gyro bias from the static phase (the
  mean gyro reading over the EKF's alignment time, as legfg's estimators get it) and
  GTSAM's example settings otherwise.

Scored at every gait-period end: the mean absolute horizontal position error (seed 001's
MAE; its overhead camera tracked the plane) in m and in % of the trajectory's length, and
evo's APE and RPE (per gait period) of the horizontal position; the mean time per frame
(every estimator sees the same frames).
Outputs in ``--out``: ``summary.json`` (rows with ground, estimator, mae_m,
mae_pct_distance, ape_rmse_m, rpe_rmse_m, us_per_frame, ratio to gtsam-fixed-lag),
``runs.parquet``, ``quadruped-odometry.md``, ``trajectories.png`` (seed 001's Fig. 4) and
``stride_lengths.png`` (Fig. 5).

Also (``--no-staircase`` skips it): every estimator of :data:`STAIRCASE` on GTSAM's
recorded staircase (:mod:`legfg.problems.legged_staircase`; no ground truth): legfg's
smoother with leg odometry from the contact packets and GTSAM's four estimators, compared
by final position, the spread of the stance feet's heights on the flat parts (flatness as
a proxy for accuracy), agreement, and time per frame and per packet.

``--scenario FIELD=VALUE`` sets fields of :class:`legfg.problems.quadruped.QuadrupedConfig`
(test and training runs; ``freq`` sets the test runs' frequency only -- training stays at
:data:`TRAIN_FREQS` --, and ``ground`` / ``friction`` are refused: the suite runs every
ground).
"""

from __future__ import annotations

import json
import pickle
import sys
import time
from dataclasses import asdict, replace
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
from legfg.errors import SimulationError

GROUNDS = ("foil", "cardboard", "styrofoam", "linoleum", "rubber")
TRAIN_GROUNDS = ("foil", "cardboard", "styrofoam")
TRAIN_FREQS = (0.5, 0.75, 1.25, 1.5, 1.75)  # seed 001's range without 1 Hz (0.25: no gait)
TEST_FREQ = 1.0
TRAIN_DURATION = 40.0
TRAIN_RUNS_PER_CELL = 6  # runs per training ground and frequency (2: the odometers overfit)
MODALITIES = ("frequency", "hips", "knees", "pressure", "multimodal")
ESTIMATORS = ("ins", *(f"ekf-{m}" for m in MODALITIES), "fls-stride", "fls-stride-contact",
              "fls-stride-contact-between", "fls-stride-contact-vel",
              "gtsam-invariant-ekf",
              "gtsam-fixed-lag", "gtsam-combined-fixed-lag")
_SMOOTHERS = ("fls-stride", "fls-stride-contact", "fls-stride-contact-between",
              "fls-stride-contact-vel", "fls-stride-contact-vel-ob", "fls-stride-2d",
              "fls-stride-contact-huber-vel")
#: run only when named in ``--estimators`` (``-vertical``: any smoother row with the
#: stride smoother's default constraint, :data:`NHC_VERTICAL`)
OPTIONAL = ("fls-stride-contact-vel-ob", "ekf-multimodal-2d", "fls-stride-2d",
            "fls-stride-contact-huber-vel",
            *(f"{s}-vertical" for s in _SMOOTHERS))
#: legfg's smoothers (online and smoothed rows)
SMOOTHERS = (*_SMOOTHERS, *(f"{s}-vertical" for s in _SMOOTHERS))
#: the smoothers' non-holonomic constraints: the EKF's (``InsEkf(nhc=True)``: lateral and
#: vertical body velocity at ``InsConfig.nhc_hz``), between keyframes as well
NHC = {"nhc": "full", "nhc_between": True}
#: ``-vertical`` rows: ``StrideSmoother``'s default, the vertical constraint at keyframes
NHC_VERTICAL = {"nhc": "vertical", "nhc_between": False}
#: the odometers of the ``-2d`` rows (name -> target), multimodal, trained with the others
INCREMENT_ODOMETERS = {"multimodal-forward": "forward", "multimodal-lateral": "lateral"}
#: ``-ob`` rows: the odometer's bias a variable of the smoother, prior sigma (m per gait
#: period: a fifth of this robot's ~5 cm strides, several times the odometers' validation
#: error) and random walk per gait period
ODOMETER_BIAS_SIGMA = 0.01
ODOMETER_BIAS_WALK = 0.001
#: slip-mode footholds (``fls-stride-contact-vel`` here, the ``legged-slip`` suite's slip
#: modes; shared): the slipping component's spread, m
SLIP_SIGMA = 0.1
#: m/s per axis, a stance foot's kinematic velocity error (the ``-vel`` rows of both
#: suites): the joint velocities' noise through a 0.1 m leg is ~0.007 m/s; twice that for
#: what the model leaves out (the rolling sphere foot, the period-mean gyro under impacts)
VELOCITY_SIGMA = 0.02
SLIP_VELOCITY_SIGMA = 0.5  # m/s, the slipping component's velocity spread
CONTACT_SIGMA = 0.01  # m per axis, the forward kinematics' error at a packet
CONTACT_EVERY = 5  # legfg's contact smoothers keyframe every 5th packet (10 Hz of 50)
CONTACT_HUBER = 1.345  # the Huber kernel's threshold (in sigmas) on the footholds
ANCHOR = "gtsam-fixed-lag"
#: seed 001's Table II, MAE in % of trajectory length with the multimodal odometer
PAPER_PCT = {"foil": 1.0, "cardboard": 1.5, "styrofoam": 1.2, "linoleum": 1.2, "rubber": 1.4}


def base_config(over: dict):
    from legfg.problems.quadruped import QuadrupedConfig

    return QuadrupedConfig(**{"gait": "turn", "freq": TEST_FREQ, **over})


def training_config(over: dict):
    """The training runs' base: the scenario without its test frequency."""
    return base_config({k: v for k, v in over.items() if k != "freq"})


def training_runs(seed: int, over: dict, fallen: list | None = None) -> list:
    """The odometers' training runs; a run whose robot falls (SimulationError) is left out
    and its message appended to ``fallen``; every run fallen is a SimulationError."""
    from legfg.problems.quadruped import load

    base = replace(training_config(over), duration=TRAIN_DURATION)
    cells = [(g, f) for g in TRAIN_GROUNDS for f in TRAIN_FREQS
             for _ in range(TRAIN_RUNS_PER_CELL)]
    fallen = [] if fallen is None else fallen
    runs = []
    for i, (g, f) in enumerate(cells):
        try:
            runs.append(load(replace(base, ground=g, freq=f), seed + 1000, i))
        except SimulationError as e:
            fallen.append(f"training run {i} ({g}, {f:g} Hz): {e}")
    if not runs:
        raise SimulationError(f"every odometer training run ({len(cells)}) fell; e.g. "
                              f"{fallen[0]}")
    return runs


def train_odometers(seed: int, over: dict, fallen: list | None = None,
                    increment: bool = False) -> tuple[dict, dict, dict]:
    """The odometers of every modality, per modality their validation error and stride
    count, and the non-holonomic constraints' sigmas from the same runs' truth
    (:func:`legfg.filters.ins.calibrate_nhc`, seed 001's "from analysis of the referential
    trajectory"); ``fallen`` gets the training runs left out (the robot fell).  With
    ``increment``: the ``-2d`` rows' odometers (:data:`INCREMENT_ODOMETERS`) instead, on
    the same training runs."""
    from legfg.filters.ins import calibrate_nhc
    from legfg.filters.legged_odometer import LeggedOdometer

    runs = training_runs(seed, over, fallen)
    fits = ([(name, "multimodal", target) for name, target in INCREMENT_ODOMETERS.items()]
            if increment else [(m, m, "length") for m in MODALITIES])
    odos, info = {}, {}
    for name, m, target in fits:
        odos[name] = LeggedOdometer(m, target=target).fit(runs)
        info[name] = {"validation_rmse_m": float(odos[name].validation_rmse_),
                      "strides": int(odos[name].n_strides_)}
    return odos, info, calibrate_nhc(runs)


def _stored_odometers(store, seed: int, over: dict, increment: bool = False):
    """:func:`train_odometers`, stored as an artifact of ``store`` (the ``-2d`` rows'
    under their own key, trained only when one of them runs): ``(odometers, info)``,
    ``info["nhc"]`` the constraints' sigmas."""
    from legfg.bench.store import _atomic_write

    spec = {"task": "quadruped-odometers", "seed": seed, "scenario": over,
            "grounds": TRAIN_GROUNDS, "freqs": TRAIN_FREQS,
            "runs_per_cell": TRAIN_RUNS_PER_CELL, "duration": TRAIN_DURATION,
            "nhc": "truth-rms", "support": "freq-range"}
    if increment:
        spec["increment_odometers"] = INCREMENT_ODOMETERS
    key = store.key(spec)
    path = store.dir / "artifacts" / f"odometers-{key}.pkl"
    if path.exists():
        return pickle.loads(path.read_bytes())
    t0 = time.perf_counter()
    fallen: list[str] = []
    odos, info, nhc = train_odometers(seed, over, fallen, increment)
    info = {"modalities": info, "train_s": time.perf_counter() - t0,
            "training_fallen": fallen, "nhc": nhc}
    path.parent.mkdir(parents=True, exist_ok=True)
    _atomic_write(path, lambda p: p.write_bytes(pickle.dumps((odos, info))))
    return odos, info


def gtsam_params(ds, align_s: float, **overrides):
    """GTSAM's legged-estimator parameters for a :mod:`legfg.problems.quadruped` run: the
    IMU's datasheet noise and bias walks, the gyro bias from the static phase (the mean
    gyro reading over ``align_s``, as legfg's estimators get it), GTSAM's example
    settings otherwise."""
    from legfg.filters.gtsam_legged import make_params

    c, fr = ds.meta["config"], ds.frames
    still = (fr.t - fr.t[0] <= align_s) & fr.present["gyro"]
    b_g = fr.channels["gyro"][still].mean(axis=0)
    return make_params(gyro_sigma=c["gyro_noise"] / np.sqrt(c["imu_hz"]),
                       acc_sigma=c["acc_noise"] / np.sqrt(c["imu_hz"]),
                       bias=[0.0, 0.0, 0.0, *b_g], bias_acc_walk=c["acc_bias_walk"],
                       bias_gyro_walk=c["gyro_bias_walk"], **overrides)


def chosen_estimators(args, known: tuple[str, ...],
                      optional: tuple[str, ...] = ()) -> tuple[str, ...]:
    """``--estimators a,b`` (default: all of ``known``), checked against ``known`` and the
    ``optional`` estimators (run only when named)."""
    if getattr(args, "estimators", None) in (None, "ekf"):  # "ekf": the CLI's default
        return known
    chosen = tuple(args.estimators.split(","))
    known = (*known, *optional)
    unknown = set(chosen) - set(known)
    if unknown:
        from legfg.errors import InvalidParameterError

        raise InvalidParameterError(f"unknown {sorted(unknown)}; known: {known}",
                                    field="estimators")
    return chosen


def make_estimator(name: str, ds, odos: dict, nhc_sigmas: dict | None = None):
    """The suite's estimator ``name`` for run ``ds``, with the trained odometers ``odos``
    and the constraints' sigmas ``nhc_sigmas`` (``InsConfig`` fields, from the training
    runs; None: ``InsConfig``'s defaults)."""
    from legfg.filters.ins import InsConfig, InsEkf
    from legfg.filters.legged_odometer import IncrementOdometer, StrideOdometer

    cfg = InsConfig.from_dataset(ds, **(nhc_sigmas or {}))
    nhc = NHC
    if name in SMOOTHERS and name.endswith("-vertical"):  # the row, its constraint changed
        name, nhc = name.removesuffix("-vertical"), NHC_VERTICAL
    if name == "ins":
        return InsEkf(cfg, nhc=False)
    increment = (IncrementOdometer.from_models(*(odos[k] for k in INCREMENT_ODOMETERS))
                 if name.endswith("-2d") else None)
    if name == "ekf-multimodal-2d":
        return InsEkf(cfg, odometer=increment)
    if name.startswith("ekf-"):
        return InsEkf(cfg, odometer=StrideOdometer(odos[name[4:]]))
    if name in SMOOTHERS:
        from legfg.smoothers.quadruped import StrideSmoother

        lag = max(3.0, 2.5 / ds.meta["config"]["freq"])  # more than two gait periods
        kw = {} if name in ("fls-stride", "fls-stride-2d") else {
            "contacts": True, "contact_sigma": CONTACT_SIGMA, "contact_every": CONTACT_EVERY,
            "contact_huber": CONTACT_HUBER,
            "contact_between": name == "fls-stride-contact-between"}
        if name.endswith("-ob"):
            kw.update(odometer_bias=ODOMETER_BIAS_SIGMA, odometer_bias_walk=ODOMETER_BIAS_WALK)
        if name == "fls-stride-contact-huber-vel":  # the feet's velocities, Huber kernel
            kw.update(velocity_sigma=VELOCITY_SIGMA)
        if name.startswith("fls-stride-contact-vel"):  # slip modes, not the Huber kernel
            kw.update(contact_huber=None, slip_sigma=SLIP_SIGMA, velocity_sigma=VELOCITY_SIGMA,
                      slip_velocity_sigma=SLIP_VELOCITY_SIGMA)
        odometer = increment or StrideOdometer(odos["multimodal"])
        return StrideSmoother(cfg, odometer=odometer, lag=lag, **kw, **nhc)
    if name.startswith("gtsam-"):
        from legfg.filters.gtsam_legged import GtsamLeggedEstimator

        return GtsamLeggedEstimator(name[6:], params=gtsam_params(ds, cfg.align_s),
                                    hold="current", lag=1.0)
    raise KeyError(name)


def nhc_used(est) -> dict:
    """The constraints an estimator applies, for its row's stats: their sigmas, and for a
    stride smoother its ``nhc`` mode (``"full+between"``: ``nhc_between`` too); nothing
    for the INS alone and GTSAM's estimators."""
    c = getattr(est, "config", None)
    if c is None or getattr(est, "nhc", None) in (None, False, "none"):
        return {}
    out = {"nhc_sigma": c.nhc_sigma, "nhc_vertical_sigma": c.nhc_vertical_sigma}
    if isinstance(est.nhc, str):
        out["nhc_mode"] = est.nhc + ("+between" if est.nhc_between else "")
    return out


def evaluate_run(ground: str, i: int, cfg, seed: int, odos: dict,
                 estimators=ESTIMATORS, nhc_sigmas: dict | None = None) -> list[dict]:
    from legfg.filters.ins import initial_estimate
    from legfg.metrics.trajectory import ape_rpe
    from legfg.problems.quadruped import load

    try:
        ds = load(cfg, seed, i)
    except SimulationError as e:  # the robot fell or diverged: stored, left out
        return [infeasible_row(f"{ground}, run {i} of seed {seed}: {e}", ground=ground,
                               run=int(i))]
    tr = ds.truth
    si = tr["stride_index"]
    length = float(np.sum(np.linalg.norm(np.diff(tr["pos"][si, :2], axis=0), axis=1)))
    rows = []
    for name in estimators:
        est = make_estimator(name, ds, odos, nhc_sigmas)
        t0 = time.perf_counter()
        res = legfg.run(est, ds, initial_estimate(ds))
        wall = time.perf_counter() - t0
        outs = [(name if name not in SMOOTHERS else f"{name}-online",
                 dict(zip(res.frame_index.tolist(), res.estimates)))]
        if name in SMOOTHERS:
            outs.append((f"{name}-smoothed", est.finish()))
        for label, at in outs:
            ends = [int(k) for k in si[1:] if int(k) in at]
            p = np.array([at[k].mean[:3] for k in ends])
            q = np.array([at[k].mean[6:10] for k in ends])
            err = np.linalg.norm(p[:, :2] - tr["pos"][ends, :2], axis=1)
            m = ape_rpe(tr["t"][ends], p, q, tr["pos"][ends], tr["quat"][ends], planar=True)
            row = {"ground": ground, "run": i, "estimator": label, "length_m": length,
                   "periods": len(ends), "mae_m": float(err.mean()),
                   "final_err_m": float(err[-1]), **m,
                   "us_per_frame": (float("nan") if label.endswith("-smoothed")
                                    else 1e6 * wall / len(ds.frames)),
                   "stats": json.dumps({**{k: v for k, v in res.stats.items()
                                           if isinstance(v, (int, float, type(None)))},
                                        **nhc_used(est), **odometer_counts(est)})}
            if i == 0:  # figures: the trajectory and the odometer's stride lengths
                row["xy"] = p[:, :2].round(4).tolist()
                row["xy_true"] = tr["pos"][ends, :2].round(4).tolist()
            rows.append(row)
    from legfg.filters.legged_odometer import stride_table

    row = {"ground": ground, "run": i, "estimator": "odometer-strides"}
    for m in MODALITIES:  # each odometer's error on this (held-out) run
        X, y, _ = stride_table([ds], m)
        pred = odos[m].predict(X)
        row[f"odo_rmse_{m}_m"] = float(np.sqrt(np.mean((pred - y) ** 2)))
        row[f"odo_bias_{m}_m"] = float(np.mean(pred - y))
        if i == 0 and m == "multimodal":
            row["stride_pred"] = pred.round(5).tolist()
            row["stride_true"] = np.asarray(y).round(5).tolist()
    for name, target in INCREMENT_ODOMETERS.items():  # the -2d rows' odometers, if run
        if name not in odos:
            continue
        X, y, _ = stride_table([ds], "multimodal", target=target)
        pred = odos[name].predict(X)
        row[f"odo_rmse_{name}_m"] = float(np.sqrt(np.mean((pred - y) ** 2)))
        row[f"odo_bias_{name}_m"] = float(np.mean(pred - y))
    rows.append(row)
    return rows


STAIRCASE = ("fls-contact", "fls-contact-between", "gtsam-invariant-ekf", "gtsam-invariant-iekf",
             "gtsam-fixed-lag", "gtsam-combined-fixed-lag")


def staircase_estimator(name: str, ds):
    """legfg's smoother with leg odometry from the contact packets (no gait periods in
    this recording; ``fls-contact``: a keyframe at every packet, as GTSAM's estimators;
    ``fls-contact-between``: at every 5th, the packets between tied to it through the
    preintegrated IMU), GTSAM's four estimators with GTSAM's example settings; all with
    the example's IMU noise, its height prior (0 m for 8 s) and a 1 s lag."""
    from legfg.filters.gtsam_legged import GtsamLeggedEstimator, make_params

    m = ds.meta
    gp, ge = m["gtsam_params"], m["gtsam_estimator"]
    if name in ("fls-contact", "fls-contact-between"):
        from legfg.filters.ins import InsConfig
        from legfg.smoothers.quadruped import StrideSmoother

        hz = 100.0  # the densities of GTSAM's example as per-sample sigmas at 100 Hz
        cfg = InsConfig(imu_hz=hz, gyro_noise=gp["gyro_sigma"] * np.sqrt(hz),
                        acc_noise=gp["acc_sigma"] * np.sqrt(hz),
                        gyro_bias_walk=gp["bias_gyro_walk"], acc_bias_walk=gp["bias_acc_walk"],
                        gyro_bias0=1e-3, acc_bias0=0.05, align_s=0.0, g=gp["gravity"])
        return StrideSmoother(cfg, nhc="none", contacts=True,
                              contact_sigma=float(np.max(gp["contact_sigma"])),
                              body_P_imu=m["body_P_imu"], lag=ge["lag"],
                              terrain_height=ge["terrain_height"],
                              height_prior_for=ge["height_prior_for"],
                              hold="previous",  # the example's convention for this data
                              **({"contact_every": CONTACT_EVERY, "contact_between": True}
                                 if name == "fls-contact-between" else {}))
    return GtsamLeggedEstimator(name[6:], params=make_params(**gp), **ge)


def staircase_rows() -> list[dict]:
    """Every estimator on GTSAM's recorded staircase: the final position, the spread of
    the stance feet's heights on each flat part (:data:`FLAT_SEGMENTS`), the time per
    frame and per contact packet (the run's whole time over its packets)."""
    from legfg.problems.legged_staircase import FLAT_SEGMENTS, load_staircase

    ds = load_staircase()
    T = np.asarray(ds.meta["body_P_imu"], float)
    fr = ds.frames
    pk = np.nonzero(fr.present["contact"])[0]
    rows = []
    for name in STAIRCASE:
        est = staircase_estimator(name, ds)
        res = legfg.run(est, ds)
        at = dict(zip(res.frame_index.tolist(), res.estimates))
        heights = {seg: [] for seg in FLAT_SEGMENTS}
        from legfg.models.rigid import quat_to_rot

        for i in pk:
            if int(i) not in at:
                continue
            e = at[int(i)]
            R = quat_to_rot(e.mean[6:10])
            on = fr.channels["contact"][i] > 0.5
            feet = fr.channels["foot_pos"][i].reshape(-1, 3)[on]
            f_imu = (feet - T[:3, 3]) @ T[:3, :3]  # body frame -> IMU frame
            z = e.mean[2] + (f_imu @ R.T)[:, 2]
            for seg, (a, b) in FLAT_SEGMENTS.items():
                if a <= fr.t[i] <= b:
                    heights[seg].extend(z.tolist())
        wall = res.wall_time
        rows.append({"ground": "staircase", "run": 0, "estimator": name,
                     "final_xyz": res.estimates[-1].mean[:3].round(4).tolist(),
                     **{f"spread_{seg.replace(' ', '_')}_m": float(np.std(h)) if h else
                        float("nan") for seg, h in heights.items()},
                     **{f"height_{seg.replace(' ', '_')}_m": float(np.mean(h)) if h else
                        float("nan") for seg, h in heights.items()},
                     "us_per_frame": 1e6 * float(wall.mean()),
                     # the run's whole time per contact packet: an estimator that does
                     # its work at frames without a packet (timer keyframes) pays it here
                     "us_per_packet": 1e6 * float(wall.sum()) / max(1, pk.size)})
    return rows


def _task(items, seed, odo_blob, estimators, nhc_sigmas=None):
    odos = pickle.loads(odo_blob)
    t0 = time.perf_counter()
    rows = [r for ground, i, cfg in items for r in (
        staircase_rows() if ground == "staircase"
        else evaluate_run(ground, i, cfg, seed, odos, estimators, nhc_sigmas))]
    return rows, {"core_s": time.perf_counter() - t0}


def summarize_staircase(df: pd.DataFrame) -> list[dict]:
    g = df[df.ground == "staircase"]
    if g.empty:
        return []
    final = {r.estimator: np.asarray(r.final_xyz, float) for _, r in g.iterrows()}
    peers = [v for k, v in final.items() if k.startswith("gtsam-")]
    centre = np.mean(peers, axis=0) if peers else np.full(3, np.nan)
    anchor = g[g.estimator == ANCHOR]
    out = []
    for _, r in g.iterrows():
        row = {k: r[k] for k in r.index if k.startswith(("spread_", "height_"))}
        out.append({"estimator": r.estimator, "final_xyz": final[r.estimator].tolist(),
                    "final_from_gtsam_mean_m": float(np.linalg.norm(final[r.estimator]
                                                                    - centre)),
                    **row, "us_per_frame": float(r.us_per_frame),
                    "us_per_packet": float(r.us_per_packet),
                    "packet_time_ratio_to_gtsam_fixed_lag": (
                        float(r.us_per_packet / anchor.us_per_packet.iloc[0])
                        if not anchor.empty else None)})
    return out


def staircase_markdown(rows: list[dict]) -> list[str]:
    if not rows:
        return []
    from legfg.problems.legged_staircase import FLAT_SEGMENTS

    segs = [s.replace(" ", "_") for s in FLAT_SEGMENTS]
    md = ["", "## GTSAM's recorded staircase (no ground truth)", "",
          "legfg's smoother with leg odometry from the contact packets (a foothold per "
          "stance episode), side by side with GTSAM's four estimators, all with GTSAM's "
          "example settings.  Flatness proxy: the standard deviation of the stance feet's "
          "estimated heights on each flat part (" + ", ".join(
              f"{k} {a:g}-{b:g} s" for k, (a, b) in FLAT_SEGMENTS.items()) + ").", "",
          "| estimator | final x, y, z [m] | from GTSAM's mean [m] | "
          + " | ".join(f"spread {s.replace('_', ' ')} [m]" for s in segs)
          + " | us/frame | us/packet | x gtsam-fixed-lag |",
          "|---|---|---|" + "---|" * len(segs) + "---|---|---|"]
    for r in rows:
        md.append(f"| {r['estimator']} | " + ", ".join(f"{v:.2f}" for v in r["final_xyz"])
                  + f" | {r['final_from_gtsam_mean_m']:.2f} | "
                  + " | ".join(f"{r[f'spread_{s}_m']:.3f}" for s in segs)
                  + f" | {r['us_per_frame']:.0f} | {r['us_per_packet']:.0f} | "
                  + f"{_fmt(r['packet_time_ratio_to_gtsam_fixed_lag'], '.2f')} |")
    return md


def summarize(df: pd.DataFrame) -> list[dict]:
    df = df[(df.estimator != "odometer-strides") & (df.ground != "staircase")]
    out = []
    anchor = {g: float(d.us_per_frame.mean()) for g, d in df[df.estimator == ANCHOR]
              .groupby("ground")}
    for (ground, est), g in df.groupby(["ground", "estimator"], sort=False):
        us = float(g.us_per_frame.mean())
        out.append({"ground": ground, "estimator": est, "runs": int(len(g)),
                    "periods": int(g.periods.sum()),
                    "mae_m": float(np.average(g.mae_m, weights=g.periods)),
                    "mae_pct_distance": float(100 * np.mean(g.mae_m / g.length_m)),
                    "final_err_m": float(g.final_err_m.mean()),
                    "ape_rmse_m": float(g.ape_rmse_m.mean()),
                    "rpe_rmse_m": float(g.rpe_rmse_m.mean()),
                    "length_m": float(g.length_m.mean()),
                    "us_per_frame": None if not np.isfinite(us) else us,
                    "time_ratio_to_gtsam_fixed_lag": (us / anchor[ground]
                                                      if np.isfinite(us) and ground in anchor
                                                      else None),
                    "paper_pct": PAPER_PCT.get(ground) if est == "ekf-multimodal" else None})
    return out


def odometer_counts(est) -> dict:
    """The stride odometer's periods left unread outside its training frequencies (a
    :class:`~legfg.filters.legged_odometer.StrideOdometer`'s; an increment odometer's
    stats are its forward one's), for a row's stats; {} for an estimator without one."""
    st = getattr(getattr(est, "odometer", None), "stats", None)
    if not isinstance(st, dict) or "out_of_range_periods" not in st:
        return {}
    return {"odometer_out_of_range_periods": int(st["out_of_range_periods"])}


def _fmt(v, spec):
    return "n/a" if v is None or not np.isfinite(v) else format(v, spec)


def odometer_table(df: pd.DataFrame, test_freq: float) -> list[str]:
    g = df[(df.estimator == "odometer-strides") & (df.ground != "staircase")]
    if g.empty or "odo_rmse_multimodal_m" not in g:
        return []
    inc = [k for k in INCREMENT_ODOMETERS if f"odo_rmse_{k}_m" in g]
    cols = [*MODALITIES, *inc]
    held = "" if test_freq in TRAIN_FREQS else f"{test_freq:g} Hz, and "
    md = ["", f"Odometers on the test runs (held out: {held}two unseen grounds): stride "
          "RMSE (bias) per stride, cm, mean over runs" + (
              " (`multimodal-forward` and `-lateral`: the `-2d` rows' components along and "
              "across the mean heading)" if inc else ""),
          "", "| ground | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for ground in [x for x in GROUNDS if x in set(g.ground)]:
        h = g[g.ground == ground]
        md.append(f"| {ground} | " + " | ".join(
            f"{100 * h[f'odo_rmse_{m}_m'].mean():.2f} ({100 * h[f'odo_bias_{m}_m'].mean():+.2f})"
            for m in cols) + " |")
    return md


#: a ground's mean advance per gait period under this many times the multimodal
#: odometer's validation RMSE gets a warning in the report
SHORT_STRIDE_RATIO = 5.0


def _scenario_notes(summary: list[dict], test_freq: float,
                    odometer_rmse_m: float | None = None) -> list[str]:
    """What a reader of another scenario's table needs before its percentages: each
    ground's mean track length (the % column divides by it, so a robot that barely
    advances has large percentages for small errors in metres) and advance per gait
    period, a warning where that advance is under :data:`SHORT_STRIDE_RATIO` times
    ``odometer_rmse_m`` (the multimodal odometer's validation RMSE per stride: there a
    stride reading errs by more than a fifth of the travel), and, outside the training
    frequencies' range, that the odometers do not read there
    (:class:`~legfg.filters.legged_odometer.StrideOdometer`'s ``outside="drop"``)."""
    lengths, advance = {}, {}
    for r in summary:
        v = r.get("length_m")
        if r["ground"] != "staircase" and v is not None and np.isfinite(v):
            lengths.setdefault(r["ground"], v)
            if r.get("periods") and r.get("runs"):
                advance.setdefault(r["ground"], v * r["runs"] / r["periods"])
    md = []
    if lengths:
        md += ["Track length (mean over the test runs; the % column's denominator): " + ", ".join(
            f"{g} {v:.2f} m" + (f" ({100 * advance[g]:.1f} cm per gait period)"
                                if g in advance else "")
            for g, v in lengths.items()) + ".", ""]
    short = [g for g, a in advance.items()
             if odometer_rmse_m is not None and a < SHORT_STRIDE_RATIO * odometer_rmse_m]
    if short:
        md += [f"**On {', '.join(short)} the robot advances less per gait period than "
               f"{SHORT_STRIDE_RATIO:g} times the multimodal odometer's validation error "
               f"({100 * odometer_rmse_m:.2f} cm per stride): a stride reading there errs by "
               f"more than 1/{SHORT_STRIDE_RATIO:g} of the travel, and the % column is large "
               f"for errors of a few centimetres; read the metres.**", ""]
    lo, hi = min(TRAIN_FREQS), max(TRAIN_FREQS)
    if not lo <= test_freq <= hi:
        md += [f"**The test frequency, {test_freq:g} Hz, is outside the training "
               f"frequencies' range ({lo:g}-{hi:g} Hz): the odometers do not read its gait "
               f"periods (an extrapolated regression can be off by many strides), so the "
               f"EKFs and the stride-only smoothers run on the IMU and their constraints "
               f"alone.**", ""]
    return md


def _test_freq(info: dict) -> float:
    """The scenario's test frequency (Hz)."""
    return float(info["scenario"].get("freq", TEST_FREQ))


def markdown(summary: list[dict], info: dict) -> str:
    test_freq = _test_freq(info)
    md = ["# quadruped-odometry: seed 001's Tables II and III on the simulated quadruped", "",
          f"Command: `{info['command']}`  ",
          f"Wall time: {info['wall_s']:.1f} s on {info['workers']} worker(s), odometer "
          f"training {info['train_s']:.1f} s ({len(TRAIN_GROUNDS)} grounds x "
          f"{len(TRAIN_FREQS)} frequencies x {TRAIN_RUNS_PER_CELL} runs, "
          f"{TRAIN_DURATION:.0f} s each); {info['runs']} "
          f"test run(s) per ground at {test_freq:g} Hz ("
          f"{'a' if test_freq in TRAIN_FREQS else 'not a'} training frequency), scenario "
          f"{info['scenario']}.", "",
          "Odometer validation RMSE per stride (grouped by run): " + ", ".join(
              f"{m} {v['validation_rmse_m'] * 100:.2f} cm" for m, v in
              info["odometers"].items()) + ".", "",
          *([f"Non-holonomic constraints (the EKF's and the smoothers'), from the training "
             f"runs' truth: lateral sigma {info['nhc']['nhc_sigma']:.3f} m/s, vertical "
             f"{info['nhc']['nhc_vertical_sigma']:.3f} m/s.", ""] if info.get("nhc") else []),
          *_scenario_notes(summary, test_freq,
                           info["odometers"].get("multimodal", {}).get("validation_rmse_m")),
          "Horizontal position error at every gait-period end: MAE (m and % of the "
          "trajectory's length; seed 001's Table II value for the multimodal EKF in "
          "brackets), evo APE and RPE per period; time per frame (mean; ratio to "
          f"{ANCHOR} on the same runs).  Linoleum and rubber were not seen in training.", "",
          "| ground | estimator | MAE [m] | MAE [% dist] (seed) | APE RMSE [m] "
          "| RPE RMSE [m] | final [m] | us/frame | x gtsam-fixed-lag |",
          "|---|---|---|---|---|---|---|---|---|"]
    for r in summary:
        paper = f" ({r['paper_pct']:.1f})" if r["paper_pct"] is not None else ""
        md.append(f"| {r['ground']} | {r['estimator']} | {r['mae_m']:.3f} "
                  f"| {r['mae_pct_distance']:.2f}{paper} | {r['ape_rmse_m']:.3f} "
                  f"| {r['rpe_rmse_m']:.4f} | {r['final_err_m']:.3f} "
                  f"| {_fmt(r['us_per_frame'], '.0f')} "
                  f"| {_fmt(r['time_ratio_to_gtsam_fixed_lag'], '.2f')} |")
    return "\n".join(md)


def _xy(v) -> np.ndarray:
    """A stored list of points (a list, or an array of arrays after Parquet) as (n, 2)."""
    return np.array([np.asarray(p, dtype=float) for p in v]).reshape(-1, 2)


def plot(out: Path, df: pd.DataFrame) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = df[(df.run == 0) & (df.estimator != "odometer-strides") & (df.ground != "staircase")]
    if "xy" not in df or g.empty:
        return
    grounds = [x for x in GROUNDS if x in set(g.ground)]
    fig, axes = plt.subplots(1, len(grounds), figsize=(3.4 * len(grounds), 3.4))
    axes = np.atleast_1d(axes)
    for ax, ground in zip(axes, grounds):
        h = g[g.ground == ground]
        ref = _xy(h.iloc[0].xy_true)
        ax.plot(ref[:, 0], ref[:, 1], "k-", lw=2, label="reference")
        for _, r in h.iterrows():
            if r.estimator in ("ins",):
                continue
            xy = _xy(r.xy)
            ax.plot(xy[:, 0], xy[:, 1], lw=0.9, label=r.estimator)
        ax.set_title(ground)
        ax.set_aspect("equal", "datalim")
        ax.set_xlabel("x [m]")
    axes[0].set_ylabel("y [m]")
    axes[-1].legend(fontsize=6, loc="best")
    fig.tight_layout()
    fig.savefig(out / "trajectories.png", dpi=110)
    plt.close(fig)
    s = df[(df.run == 0) & (df.estimator == "odometer-strides")]
    if s.empty:
        return
    fig, axes = plt.subplots(len(s), 1, figsize=(8, 1.6 * len(s)), sharex=True)
    for ax, (_, r) in zip(np.atleast_1d(axes), s.iterrows()):
        ax.plot(100 * np.asarray(r.stride_true), "k.-", label="reference")
        ax.plot(100 * np.asarray(r.stride_pred), "r.-", label="odometer (multimodal)")
        ax.set_ylabel(f"{r.ground}\n[cm]")
    np.atleast_1d(axes)[0].legend(fontsize=7)
    np.atleast_1d(axes)[-1].set_xlabel("gait period")
    fig.suptitle("stride length per gait period, run 0")
    fig.tight_layout()
    fig.savefig(out / "stride_lengths.png", dpi=110)
    plt.close(fig)


def write_report(out: Path, df: pd.DataFrame, info: dict, plots: bool = True) -> str:
    out.mkdir(parents=True, exist_ok=True)
    drop = [c for c in ("xy", "xy_true", "stride_pred", "stride_true", "final_xyz")
            if c in df]
    kept = df[df.estimator != "odometer-strides"] if "estimator" in df else df
    with_infeasible_columns(kept.drop(columns=drop)).to_parquet(out / "runs.parquet",
                                                                index=False)
    df, bad = split_infeasible(df)
    left_out = infeasible_note(bad, info["runs"] * len(GROUNDS), keys=("ground", "run"),
                               what="the robot fell or its simulation diverged")
    info = {**info, "infeasible_runs": bad[["ground", "run"]].to_dict("records")}
    summary = summarize(df)
    stairs = summarize_staircase(df)
    (out / "summary.json").write_text(summary_json({"rows": summary, "staircase": stairs,
                                                  "info": {k: v for k, v in info.items()
                                                           if k != "keys"}},
                                                 indent=2, default=str))
    text = "\n".join([markdown(summary, info),  # the tables each open with ""
                      *odometer_table(df, _test_freq(info)), *staircase_markdown(stairs)])
    if left_out:
        text += "\n\n" + "\n".join(left_out[:-1])
    fallen = info.get("training_fallen") or []
    if fallen:
        text += (f"\n\n**{len(fallen)} odometer training run(s) left out** (the robot fell):"
                 "\n\n" + "\n".join(f"- {m}" for m in fallen))
    (out / "quadruped-odometry.md").write_text(text + "\n")
    if plots:
        plot(out, df)
    return text


def main(args) -> int:
    from functools import partial

    from legfg.bench.slip_table1 import parse_overrides
    from legfg.bench.store import ResultStore
    from legfg.bench.sweep import run_suite_tasks
    from legfg.problems.quadruped import QuadrupedConfig

    runs, seed = args.runs, args.seed
    why = "the suite runs every ground of seed 001 (set friction_sd or other fields instead)"
    over = parse_overrides(args.scenario, QuadrupedConfig, {"ground": why, "friction": why},
                           ranges=False)
    base_config(over)  # its checks, before any work
    estimators = chosen_estimators(args, ESTIMATORS, OPTIONAL)
    out = Path(args.out or "bench-out/quadruped-odometry")
    store = ResultStore(out, "quadruped-odometry")
    t0 = time.perf_counter()
    odos, odo_info = _stored_odometers(store, seed, over)
    odometers = dict(odo_info["modalities"])
    train_s = odo_info["train_s"]
    if any(e.removesuffix("-vertical").endswith("-2d") for e in estimators):
        inc, inc_info = _stored_odometers(store, seed, over, increment=True)
        odos = {**odos, **inc}
        odometers.update(inc_info["modalities"])
        train_s += inc_info["train_s"]
    blob = pickle.dumps(odos)
    base = base_config(over)
    tasks, payloads = [], []
    for ground in GROUNDS:
        cfg = replace(base, ground=ground)
        for i in range(runs):
            tasks.append([(ground, i, cfg)])
            payloads.append({"task": "quadruped-odometry", "seed": seed, "ground": ground,
                             "run": i, "config": asdict(cfg), "estimators": list(estimators),
                             "odometers": odometers, "nhc": odo_info["nhc"]})
    if not getattr(args, "no_staircase", False):
        tasks.insert(0, [("staircase", 0, None)])
        payloads.insert(0, {"task": "quadruped-odometry-staircase",
                            "estimators": list(STAIRCASE)})
    keys, stats, workers = run_suite_tasks(
        args, store, partial(_task, seed=seed, odo_blob=blob, estimators=estimators,
                             nhc_sigmas=odo_info["nhc"]),
        tasks, payloads, "quadruped-odometry")
    info = {"suite": "quadruped-odometry", "keys": keys, "runs": runs, "seed": seed,
            "scenario": over, "wall_s": time.perf_counter() - t0, "workers": workers,
            "train_s": train_s, "odometers": odometers, "nhc": odo_info["nhc"],
            "training_fallen": odo_info.get("training_fallen", []),
            "tasks_computed": stats.computed, "tasks_reused": stats.reused,
            "command": args.command or f"legfg bench quadruped-odometry --runs {runs} "
                                       f"--seed {seed}"}
    store.record_run(info)
    print(write_report(out, store.frame(keys), info))
    print(f"\nwrote {out}/summary.json, runs.parquet, quadruped-odometry.md "
          f"({stats.computed} task(s) computed, {stats.reused} reused)", file=sys.stderr)
    return 0


def report_from_store(store, tables: bool = True, plots: bool = True) -> int:
    from legfg.bench.sweep import report_tables_and_plots

    return report_tables_and_plots(store, write_report, plot, tables, plots)
