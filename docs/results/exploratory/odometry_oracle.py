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
``fls-stride-contact-vel`` as they were until 5a26ce9 (the vertical constraint at
keyframes, InsConfig's default sigmas: their ``-vertical`` variants now), online at the
gait-period ends as the suite scores them, is run five ways on the same run:

- ``as is``: the suite's estimator;
- ``true stride``: the odometer's prediction replaced by the truth's stride length of the
  period (its sigma unchanged): a perfect odometer;
- ``true increment``: the period's whole horizontal displacement from the truth, along
  and across the truth's mean heading over the period, in place of the increment factor's
  ``[length, 0]`` (the factor and its sigmas unchanged): a perfect odometer of the
  sideways displacement as well, which the suite's factor takes to be zero;
- ``no gyro bias``: the gyro readings less the truth's gyro bias (its white noise kept,
  the estimator's bias model unchanged): a perfect gyro bias;
- ``learned increment``: the increment learned as the suite learns the length: the
  suite's two ``-2d`` odometers (``LeggedOdometer(target="forward")`` and
  ``target="lateral"``, multimodal, on the suite's training runs) read by an
  :class:`legfg.filters.legged_odometer.IncrementOdometer`, the sigmas their validation
  errors (for ``fls-stride`` this is the suite's ``fls-stride-2d`` row).

For each it prints the MAE in % of the trajectory's length (the suite's ``mae_pct_distance``)
and splits the horizontal error at every gait-period end into its along-track part (along
the truth's direction of travel there: stride length, scale) and its cross-track part
(heading), as RMS in % of distance, plus the final heading error in degrees.  Not a suite
output; the draws are the suite's (seeded).
"""

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

import legfg
from legfg.bench import quadruped_odometry as qo
from legfg.bench.store import ResultStore
from legfg.filters.ins import initial_estimate
from legfg.filters.legged_odometer import (
    _STRIDE,
    IncrementOdometer,
    StrideOdometer,
    _boundary_heading,
    increment_in_heading_frame,
)
from legfg.models.rigid import yaw_of_quats
from legfg.problems.quadruped import load
from legfg.types import Dataset, FrameTable


def increments(ds: Dataset) -> np.ndarray:
    """(periods, 2): each gait period's horizontal displacement from the truth along and
    across the mean of its end headings (the increment factor's frame)."""
    b = np.nonzero(ds.frames.kind_code == _STRIDE)[0]
    psi, xy = _boundary_heading(ds, b), ds.truth["pos"][b, :2]
    return np.array([increment_in_heading_frame(xy[p + 1] - xy[p], psi[p], psi[p + 1])
                     for p in range(b.size - 1)]).reshape(-1, 2)


class TrueStrideOdometer(StrideOdometer):
    """The fitted odometer's bookkeeping, its prediction replaced by the truth's length
    (or, with ``increment``, by the truth's ``[forward, lateral]``)."""

    def __init__(self, odometer, ds: Dataset, increment: bool = False):
        super().__init__(odometer)
        self.ds, self.increment = ds, increment
        self._last = None

    def reset(self):
        super().reset()
        self._last = None

    def step(self, frame):
        out = super().step(frame)
        if frame.kind == "stride":
            k, self._last = self._last, frame.index
            if out is not None and k is not None:
                pos = self.ds.truth["pos"]
                d = pos[frame.index, :2] - pos[k, :2]
                if not self.increment:
                    return float(np.linalg.norm(d))
                psi = _boundary_heading(self.ds, np.array([k, frame.index]))
                return increment_in_heading_frame(d, *psi)
        return out


def without_gyro_bias(ds: Dataset) -> Dataset:
    ft = ds.frames
    ch = dict(ft.channels)
    ch["gyro"] = ch["gyro"] - ds.truth["gyro_bias"]
    return Dataset(FrameTable(ft.t, ft.kind_code, ch, ft.present), ds.truth, ds.meta)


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
    psi = yaw_of_quats(np.array([q[-1], tr["quat"][ends[-1]]]))
    dpsi = np.angle(np.exp(1j * (psi[:1] - psi[1:])))
    pct = 100.0 / length
    return (np.linalg.norm(e, axis=1).mean() * pct, np.sqrt(np.mean(along ** 2)) * pct,
            np.sqrt(np.mean(cross ** 2)) * pct, float(np.degrees(dpsi[0])))


def main(runs: int, grounds: list[str], out: Path) -> None:
    store = ResultStore(out, "quadruped-odometry")
    odos, _ = qo._stored_odometers(store, 0, {})
    inc, _ = qo._stored_odometers(store, 0, {}, increment=True)
    forward, lateral = inc["multimodal-forward"], inc["multimodal-lateral"]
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
                    # the suite's rows until 5a26ce9 (vertical constraint, InsConfig's
                    # sigmas)
                    est = qo.make_estimator(f"{name}-vertical", ds, odos)
                    if variant.startswith("true"):  # the suite's sigmas
                        est.odometer = TrueStrideOdometer(odos["multimodal"], ds,
                                                          variant == "true increment")
                    if variant == "learned increment":
                        est.odometer = IncrementOdometer.from_models(forward, lateral)
                        est.stride_sigma = est.odometer.sigma
                        est.lateral_sigma = est.odometer.lateral_sigma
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
            psi = np.unwrap(yaw_of_quats(ds.truth["quat"][b]))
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
