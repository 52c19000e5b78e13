"""Exploratory check behind quadruped-odometry.md, "What the 0.5 % target needs": which
error source holds legfg's stride smoother at 1.5-4 % of distance.

    python docs/results/exploratory/odometry_oracle.py oracle RUNS [GROUNDS] [OUT]
    python docs/results/exploratory/odometry_oracle.py crab RUNS [GROUNDS]

``crab``: per ground, over runs 0..RUNS-1 of seed 0's test runs, the angle between each
gait period's chord (the truth's horizontal displacement) and the mean of the body's
headings at its two ends (the increment factor's direction), mean and standard deviation
over the periods in degrees, and the mean turn per period.

``oracle``: runs 0..RUNS-1 of seed 0 of the suite's test runs (the default scenario) on GROUNDS
(comma-separated, default ``linoleum,rubber``: the unseen grounds), the odometers trained
as the suite trains them (stored in ``OUT``, default ``/tmp/odometry-oracle``, so a second
call reuses them).  Each of the suite's smoother rows ``fls-stride`` and
``fls-stride-contact-vel`` (online, at the gait-period ends, as the suite scores them) is
run four ways on the same run:

- ``as is``: the suite's estimator;
- ``true stride``: the odometer's prediction replaced by the truth's stride length of the
  period (its sigma unchanged): a perfect odometer;
- ``true increment``: the period's whole horizontal displacement from the truth, along
  and across the truth's mean heading over the period, in place of the increment factor's
  ``[length, 0]`` (the factor and its sigmas unchanged): a perfect odometer of the
  sideways displacement as well, which the suite's factor takes to be zero;
- ``no gyro bias``: the gyro readings less the truth's gyro bias (its white noise kept,
  the estimator's bias model unchanged): a perfect gyro bias;
- ``learned increment``: the increment learned as the suite learns the length: two
  multimodal odometers (:class:`legfg.filters.legged_odometer.LeggedOdometer`, fitted
  with ``fit_table`` on the suite's training runs), one of the displacement along the
  mean heading, one across it, the factor's sideways sigma the latter's validation error.

For each it prints the MAE in % of the trajectory's length (the suite's ``mae_pct_distance``)
and splits the horizontal error at every gait-period end into its along-track part (along
the truth's direction of travel there: stride length, scale) and its cross-track part
(heading), as RMS in % of distance, plus the final heading error in degrees.  Not a suite
output; the draws are the suite's (seeded).
"""

import sys
from dataclasses import replace
from pathlib import Path

import gtsam
import numpy as np

import legfg
import legfg.smoothers.quadruped as sq
from legfg.bench import quadruped_odometry as qo
from legfg.bench.store import ResultStore
from legfg.factors.stride import stride_increment_factor, stride_increment_residual
from legfg.filters.ins import initial_estimate
from legfg.filters.legged_odometer import (
    _STRIDE,
    LeggedOdometer,
    StrideOdometer,
    joint_dt,
    stride_table,
)
from legfg.problems.quadruped import load
from legfg.types import Dataset, FrameTable


def increments(ds: Dataset) -> np.ndarray:
    """(periods, 2): each gait period's horizontal displacement from the truth along and
    across the mean of its end headings (the increment factor's frame)."""
    b = np.nonzero(ds.frames.kind_code == _STRIDE)[0]
    pos, q = ds.truth["pos"], ds.truth["quat"]
    out = []
    for k0, k1 in zip(b[:-1], b[1:]):
        d = pos[k1, :2] - pos[k0, :2]
        psi_i, psi_j = heading(q[[k0, k1]])
        phi = psi_i + 0.5 * np.angle(np.exp(1j * (psi_j - psi_i)))
        c, s = np.cos(phi), np.sin(phi)
        out.append((c * d[0] + s * d[1], -s * d[0] + c * d[1]))
    return np.array(out).reshape(-1, 2)


def increment_odometers(runs: list) -> tuple:
    """The forward and sideways multimodal odometers, fitted on ``runs``."""
    Xs, Ys, gs = [], [], []
    for g, ds in enumerate(runs):
        X, y, _ = stride_table([ds], "multimodal")
        inc = increments(ds)
        if len(inc) != len(y):  # stride_table left a period out: no row to pair with
            raise RuntimeError(f"training run {g}: {len(y)} periods in the table, "
                               f"{len(inc)} in the truth")
        Xs.append(X)
        Ys.append(inc)
        gs.append(np.full(len(y), g))
    X, Y, g = np.vstack(Xs), np.vstack(Ys), np.concatenate(gs)
    dt = joint_dt(runs[0])
    out = []
    for j in (0, 1):
        odo = LeggedOdometer("multimodal").fit_table(X, Y[:, j], g)
        odo.dt_ = dt
        out.append(odo)
    return tuple(out)


class LearnedIncrementOdometer(StrideOdometer):
    """The forward odometer's length, the sideways one's reading left in
    :data:`LATERAL` for :func:`true_increment_factor`."""

    def __init__(self, forward, lateral):
        self.lateral = StrideOdometer(lateral)
        super().__init__(forward)

    def reset(self):
        super().reset()
        self.lateral.reset()

    def step(self, frame):
        out = super().step(frame)
        side = self.lateral.step(frame)
        if side is not None:
            LATERAL["m"] = side
        return out


#: the true sideways displacement of the period being added (``true increment``)
LATERAL = {"m": 0.0}


class TrueStrideOdometer(StrideOdometer):
    """The fitted odometer's bookkeeping, its prediction replaced by the true length (or,
    with ``increment``, the true displacement along the mean heading, the sideways one
    left in :data:`LATERAL` for :func:`true_increment_factor`)."""

    def __init__(self, odometer, truth: dict, increment: bool = False):
        super().__init__(odometer)
        self.truth, self.increment = truth, increment
        self._last = None

    def step(self, frame):
        out = super().step(frame)
        if frame.kind == "stride":
            k, self._last = self._last, frame.index
            if out is not None and k is not None:
                pos, q = self.truth["pos"], self.truth["quat"]
                d = pos[frame.index, :2] - pos[k, :2]
                if not self.increment:
                    return float(np.linalg.norm(d))
                psi_i, psi_j = heading(q[[k, frame.index]])
                phi = psi_i + 0.5 * np.angle(np.exp(1j * (psi_j - psi_i)))
                c, s = np.cos(phi), np.sin(phi)
                LATERAL["m"] = float(-s * d[0] + c * d[1])
                out = float(c * d[0] + s * d[1])
        return out


def true_increment_factor(key_i, key_j, length, sigma_length, sigma_lateral):
    """The suite's increment factor measuring ``[length, LATERAL]`` instead of
    ``[length, 0]``."""
    lateral = LATERAL["m"]
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma_length, sigma_lateral], float))

    def error(this, values, H):
        e, J = stride_increment_residual(values.atPose3(key_i), values.atPose3(key_j), length)
        if H is not None:
            H[0], H[1] = J
        return e - np.array([0.0, lateral])

    return gtsam.CustomFactor(noise, [key_i, key_j], error)


def without_gyro_bias(ds: Dataset) -> Dataset:
    ft = ds.frames
    ch = dict(ft.channels)
    ch["gyro"] = ch["gyro"] - ds.truth["gyro_bias"]
    return Dataset(FrameTable(ft.t, ft.kind_code, ch, ft.present), ds.truth, ds.meta)


def heading(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q.T
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def score(ds, res, length):
    tr = ds.truth
    si = tr["stride_index"]
    at = dict(zip(res.frame_index.tolist(), res.estimates))
    ends = [int(k) for k in si[1:] if int(k) in at]
    p = np.array([at[k].mean[:2] for k in ends])
    q = np.array([at[k].mean[6:10] for k in ends])
    e = p - tr["pos"][ends, :2]
    v = tr["vel"][ends, :2]
    u = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-9)
    along = np.sum(e * u, axis=1)
    cross = u[:, 0] * e[:, 1] - u[:, 1] * e[:, 0]
    dpsi = np.angle(np.exp(1j * (heading(q[-1:]) - heading(tr["quat"][ends[-1]][None]))))
    pct = 100.0 / length
    return (np.linalg.norm(e, axis=1).mean() * pct, np.sqrt(np.mean(along ** 2)) * pct,
            np.sqrt(np.mean(cross ** 2)) * pct, float(np.degrees(dpsi[0])))


def main(runs: int, grounds: list[str], out: Path) -> None:
    store = ResultStore(out, "quadruped-odometry")
    odos, _ = qo._stored_odometers(store, 0, {})
    forward, lateral = increment_odometers(qo.training_runs(0, {}))
    print(f"increment odometers' validation error: forward {forward.validation_rmse_:.4f} m, "
          f"sideways {lateral.validation_rmse_:.4f} m\n")
    base = qo.base_config({})
    print("| ground | run | estimator | variant | MAE % | along-track RMS % | "
          "cross-track RMS % | final heading error [deg] |")
    print("|---|---|---|---|---|---|---|---|")
    for ground in grounds:
        cfg = replace(base, ground=ground)
        for i in range(runs):
            ds0 = load(cfg, 0, i)
            si = ds0.truth["stride_index"]
            length = float(np.sum(np.linalg.norm(np.diff(ds0.truth["pos"][si, :2], axis=0),
                                                 axis=1)))
            for name in ("fls-stride", "fls-stride-contact-vel"):
                for variant in ("as is", "true stride", "true increment", "no gyro bias",
                                "learned increment"):
                    ds = without_gyro_bias(ds0) if variant == "no gyro bias" else ds0
                    est = qo.make_estimator(name, ds, odos)
                    if variant.startswith("true"):
                        est.odometer = TrueStrideOdometer(odos["multimodal"], ds.truth,
                                                          variant == "true increment")
                    if variant == "learned increment":
                        est.odometer = LearnedIncrementOdometer(forward, lateral)
                        est.lateral_sigma = lateral.validation_rmse_
                    sq.stride_increment_factor = (
                        true_increment_factor if variant.endswith("increment")
                        else stride_increment_factor)
                    res = legfg.run(est, ds, initial_estimate(ds))
                    m, a, c, h = score(ds, res, length)
                    print(f"| {ground} | {i} | {name} | {variant} | {m:.2f} | {a:.2f} | "
                          f"{c:.2f} | {h:+.2f} |", flush=True)


def crab(runs: int, grounds: list[str]) -> None:
    base = qo.base_config({})
    print("| ground | crab angle, mean [deg] | sd [deg] | turn per period [deg] |")
    print("|---|---|---|---|")
    for ground in grounds:
        angles, turns = [], []
        for i in range(runs):
            ds = load(replace(base, ground=ground), 0, i)
            inc = increments(ds)
            angles.append(np.arctan2(inc[:, 1], inc[:, 0]))
            b = np.nonzero(ds.frames.kind_code == _STRIDE)[0]
            psi = np.unwrap(heading(ds.truth["quat"][b]))
            turns.append(np.diff(psi))
        a, tu = np.degrees(np.concatenate(angles)), np.degrees(np.concatenate(turns))
        print(f"| {ground} | {a.mean():+.2f} | {a.std():.2f} | {tu.mean():+.2f} |")


if __name__ == "__main__":
    mode, n = sys.argv[1], int(sys.argv[2])
    grounds = (sys.argv[3] if len(sys.argv) > 3 else "linoleum,rubber").split(",")
    if mode == "crab":
        crab(n, grounds)
    else:
        main(n, grounds, Path(sys.argv[4] if len(sys.argv) > 4 else "/tmp/odometry-oracle"))
