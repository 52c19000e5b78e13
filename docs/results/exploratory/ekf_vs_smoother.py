"""Exploratory check behind quadruped-odometry.md, "Why the EKF can beat the stride
smoother": on the straight bound and at 1.5 Hz the INS-LO EKF (``ekf-multimodal``) is
lower than legfg's stride-only smoother (``fls-stride``), which reads the same IMU and
the same odometer.

    python docs/results/exploratory/ekf_vs_smoother.py RUNS GROUNDS OUT [FIELD=VALUE ...]

Runs 0..RUNS-1 of seed 0 of the suite's test runs on GROUNDS (comma-separated), the
scenario's FIELD=VALUE fields as the suite's ``--scenario`` (e.g. ``gait=bound``), the
odometers trained as the suite trains them (stored in ``OUT``, so a second call, or the
suite's own store, reuses them).  Each run is estimated nine ways, scored as the suite
scores the rows (MAE of the online estimate at the gait-period ends, % of distance):

- ``ekf``: the suite's ``ekf-multimodal`` as it was until 5a26ce9 (``InsConfig``'s fixed
  constraint sigmas; the suite now calibrates them from its training runs).  Its static
  alignment puts the whole mean accelerometer reading into roll and pitch, and then sets
  the tilt's and the
  accelerometer bias's covariances independently (seed 001's alignment);
- ``ekf, correlated alignment``: the same, but the alignment's covariance keeps the
  correlation the static phase implies: a tilt error and an accelerometer-bias error that
  cancel in the specific force the accelerometer read (so the horizontal acceleration is
  known to the reading's noise, not to the bias's prior);
- ``fls``: the suite's ``fls-stride`` as it was until 5a26ce9 (``fls-stride-vertical``
  with InsConfig's fixed constraint sigmas), whose graph holds the static phase itself (zero
  velocity and zero motion between keyframes) and so keeps that correlation;
- ``fls from ekf alignment``: the same smoother, started at the end of the EKF's
  alignment from the EKF's estimate and covariance (tilt and bias independent);
- ``fls, 20 Hz, full NHC``: that smoother with keyframes at 20 Hz (the EKF's
  constraint rate; 5 Hz in the suite) and the non-holonomic constraint on the lateral
  body velocity as well as the vertical one (``nhc="full"``, the EKF's);
- ``fls, full NHC between``: that smoother (keyframes at 5 Hz) with ``nhc="full"``
  and ``nhc_between=True`` (the suite's ``fls-stride`` since 5a26ce9, but with the fixed
  sigmas): the same constraints at 20 Hz, those between keyframes tied
  to the last one through the preintegrated IMU;
- ``ekf, true strides`` / ``ekf corr., true strides`` / ``fls, true strides``: the first
  three with the odometer's prediction replaced by the truth's stride length (its sigma
  unchanged).

Prints one row per run and a mean per ground and variant.  Not a suite output; the draws
are the suite's (seeded).  ``fls from ekf alignment`` starts the smoother through its
private ``_start`` (the public ``reset`` takes no bias prior).
"""

import sys
from dataclasses import replace
from pathlib import Path

import gtsam
import numpy as np

import legfg
from legfg.bench import quadruped_odometry as qo
from legfg.bench.store import ResultStore
from legfg.filters.ins import BA, InsEkf, initial_estimate
from legfg.problems.quadruped import load
from legfg.types import GaussianEstimate

sys.path.insert(0, str(Path(__file__).resolve().parent))
from odometry_oracle import TrueStrideOdometer  # noqa: E402  (the truth's stride lengths)

VARIANTS = ("ekf", "ekf, correlated alignment", "fls", "fls from ekf alignment",
            "fls, 20 Hz, full NHC", "fls, full NHC between", "ekf, true strides",
            "ekf corr., true strides", "fls, true strides")


class CorrelatedAlignmentEkf(InsEkf):
    """seed 001's EKF, its alignment's covariance with the tilt-bias correlation: the
    tilt error that an accelerometer-bias error ``db`` (body frame) leaves after the
    alignment cancels it in the horizontal specific force, ``[f]x dtheta = -R db`` with
    ``f = (0, 0, g)``, so ``dtheta_x = -(R db)_y / g`` and ``dtheta_y = (R db)_x / g``, plus
    the mean reading's noise."""

    def _finish_alignment(self) -> None:
        super()._finish_alignment()
        c = self.config
        J = np.zeros((3, 3))
        J[0], J[1] = -self.R[1] / c.g, self.R[0] / c.g
        Pbb = self.P[BA, BA]
        noise = (c.acc_noise / c.g) ** 2 / len(self._align)
        self.P[6:9, 6:9] = J @ Pbb @ J.T + np.diag([noise, noise, self.P[8, 8]])
        self.P[6:9, BA] = J @ Pbb
        self.P[BA, 6:9] = (J @ Pbb).T


def mae_pct(ds, at: dict, length: float) -> float:
    si = ds.truth["stride_index"]
    ends = [int(k) for k in si[1:] if int(k) in at]
    p = np.array([at[k].mean[:2] for k in ends])
    return float(100 * np.linalg.norm(p - ds.truth["pos"][ends, :2], axis=1).mean() / length)


def from_ekf_alignment(ds, odos) -> dict:
    """The suite's ``fls-stride``, started where the EKF's alignment ends, from its
    estimate (frame index -> online estimate)."""
    ekf = qo.make_estimator("ekf-multimodal", ds, odos)
    ekf.reset(initial_estimate(ds))
    k = -1
    while ekf.stats["aligned_at"] is None:
        k += 1
        ekf.step(ds.frames[k])
    a = ekf.estimate()
    fls = qo.make_estimator("fls-stride-vertical", ds, odos)
    fls.config = replace(fls.config, align_s=0.0)  # the EKF aligned it
    fls.reset(GaussianEstimate(a.t, a.mean, a.cov))
    fls._start(a.t, a.mean, a.cov, gtsam.imuBias.ConstantBias(a.params.mean[:3],
                                                              a.params.mean[3:]),
               a.params.cov)
    fls._t0 = a.t
    return {j: fls.step(ds.frames[j]) for j in range(k + 1, len(ds.frames))}


def run_variant(variant: str, ds, odos) -> dict:
    if variant == "fls from ekf alignment":
        return from_ekf_alignment(ds, odos)
    # the suite's rows until 5a26ce9: the smoother's default constraint, InsConfig's sigmas
    name = "fls-stride-vertical" if variant.startswith("fls") else "ekf-multimodal"
    est = qo.make_estimator(name, ds, odos)
    if "20 Hz" in variant:
        est.keyframe_hz, est.nhc = 20.0, "full"
    if "between" in variant:
        est.nhc, est.nhc_between = "full", True
    if "corr" in variant:
        est = CorrelatedAlignmentEkf(est.config, odometer=est.odometer)
    if "true" in variant:
        est.odometer = TrueStrideOdometer(odos["multimodal"], ds)
    res = legfg.run(est, ds, initial_estimate(ds))
    return dict(zip(res.frame_index.tolist(), res.estimates))


def main(runs: int, grounds: list[str], out: Path, over: dict) -> None:
    store = ResultStore(out, "quadruped-odometry")
    odos, _ = qo._stored_odometers(store, 0, over)
    base = qo.base_config(over)
    print(f"scenario {over or 'default'}")
    print("| ground | run | " + " | ".join(VARIANTS) + " |")
    print("|---|---|" + "---|" * len(VARIANTS))
    means = {}
    for ground in grounds:
        cells = []
        for i in range(runs):
            ds = load(replace(base, ground=ground), 0, i)
            si = ds.truth["stride_index"]
            length = float(np.sum(np.linalg.norm(np.diff(ds.truth["pos"][si, :2], axis=0),
                                                 axis=1)))
            cells.append([mae_pct(ds, run_variant(v, ds, odos), length) for v in VARIANTS])
            print(f"| {ground} | {i} | " + " | ".join(f"{c:.2f}" for c in cells[-1]) + " |",
                  flush=True)
        means[ground] = np.mean(cells, axis=0)
    print("\nmean per ground:\n")
    print("| ground | " + " | ".join(VARIANTS) + " |")
    print("|---|" + "---|" * len(VARIANTS))
    for ground, m in means.items():
        print(f"| {ground} | " + " | ".join(f"{c:.2f}" for c in m) + " |")
    allm = np.mean(list(means.values()), axis=0)
    print("| all | " + " | ".join(f"{c:.2f}" for c in allm) + " |")


if __name__ == "__main__":
    n, grounds, out = int(sys.argv[1]), sys.argv[2].split(","), Path(sys.argv[3])
    from legfg.bench.slip_table1 import parse_overrides
    from legfg.problems.quadruped import QuadrupedConfig

    main(n, grounds, out, parse_overrides(sys.argv[4:], QuadrupedConfig, {}, ranges=False))
