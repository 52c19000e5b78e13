"""Exploratory check behind wheeled-slip.md, "Known defect: the IMM's IMU timing".

The IMM (``WheeledEstimator(cfg, "imm")``) on layout B's test runs 0-1 of the suite's seed
0, with the sensor rates of each argument (fields of ``WheeledConfig``, e.g.
``"imu_hz=100"``), as simulated and with every IMU sample's time stamp moved half an IMU
period later (the encoder samples unchanged).  A later stamp gives an estimator no
information it did not have; if the IMM's slip detection improves with it, it depends on
how the IMU samples fall against the encoder cycles, not on what they read.  Prints the
mean position error at the reference points and the slip calls' precision and recall
against the labels, at each encoder frame.  With ``--smoother`` first, the same for the
suite's slip-mode smoother (``fls-slip``, lag ``LAG_S``, the default slip model).

    python docs/results/exploratory/imm_imu_timing.py [--smoother] "" "imu_hz=100" ...
"""

import sys

import numpy as np

import legfg
from legfg.bench.wheeled_slip import LAG_S
from legfg.filters.wheeled import WheeledEstimator, WheeledFilterConfig, initial_estimate
from legfg.problems.wheeled import scenarios, simulate
from legfg.types import Dataset, FrameTable


def later_imu(ds: Dataset, shift: float) -> Dataset:
    """``ds`` with every IMU sample stamped ``shift`` s later (one stream again: an encoder
    and an IMU sample at the same instant are one frame)."""
    f = ds.frames
    pe, pi = f.present["enc"], f.present["gyro"]
    te, ti = np.round(f.t[pe], 9), np.round(f.t[pi] + shift, 9)
    times = np.union1d(te, ti)
    ie, ii = np.searchsorted(times, te), np.searchsorted(times, ti)
    n = times.size
    ch = {"enc": np.zeros((n, 2)), "gyro": np.zeros(n), "acc": np.zeros((n, 2))}
    present = {k: np.zeros(n, dtype=bool) for k in ch}
    ch["enc"][ie], present["enc"][ie] = f.channels["enc"][pe], True
    for c in ("gyro", "acc"):
        ch[c][ii], present[c][ii] = f.channels[c][pi], True
    return Dataset(FrameTable(times, np.zeros(n, dtype=int), ch, present), ds.truth, ds.meta)


def estimator(ds: Dataset, smoother: bool):
    cfg = WheeledFilterConfig.from_dataset(ds)
    if not smoother:
        return WheeledEstimator(cfg, "imm")
    from legfg.smoothers.wheeled import SlipModeModel, wheeled_smoother

    return wheeled_smoother(cfg, lag=LAG_S, slip=SlipModeModel())


def score(over: dict, shift_periods: float, smoother: bool = False
          ) -> tuple[float, float, float]:
    tp = fp = fn = 0
    errs = []
    for i, cfg in enumerate(scenarios(2, layout="B", **over)):
        ds = simulate(cfg, np.random.default_rng([0, 3, i]))  # the suite's test runs of B
        tr = ds.truth
        if shift_periods:
            ds = later_imu(ds, shift_periods / cfg.imu_hz)
        res = legfg.run(estimator(ds, smoother), ds, initial_estimate(ds))
        k = np.searchsorted(tr["t"], res.times() - 1e-9)
        call = np.array([e.modes["slip"][0] for e in res.estimates]) > 0.5
        lab = tr["slip"][k]
        tp, fp, fn = tp + (call & lab).sum(), fp + (call & ~lab).sum(), fn + (~call & lab).sum()
        at = {int(j): e for j, e in zip(k, res.estimates)}
        errs += [np.hypot(at[int(r)].mean[0] - tr["x"][r], at[int(r)].mean[1] - tr["y"][r])
                 for r in tr["ref_index"] if int(r) in at]
    return float(np.mean(errs)), tp / max(tp + fp, 1), tp / max(tp + fn, 1)


if __name__ == "__main__":
    args = sys.argv[1:]
    smoother = bool(args) and args[0] == "--smoother"
    name = "smoother" if smoother else "IMM"
    for arg in args[smoother:]:
        over = {k: float(v) for k, v in (a.split("=") for a in arg.split())}
        for shift in (0.0, 0.5):
            err, prec, rec = score(over, shift, smoother)
            print(f"{arg or 'default rates':24s} IMU stamps +{shift:.1f} period: {name} error "
                  f"{err:.3f} m, slip precision {prec:.2f}, recall {rec:.2f}", flush=True)
