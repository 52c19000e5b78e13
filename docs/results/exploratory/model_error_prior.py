"""Exploratory check behind slip-smoother.md, "What the model-error prior and walk do to the
NEES": the smoothers' mean NEES by sampling rate with the model-error prior scaled, the
trend variant's prior and walk floored, and how large the calibrated walk is.

    python docs/results/exploratory/model_error_prior.py nees VARIANT RUNS [SCALE[,WALK]]
    python docs/results/exploratory/model_error_prior.py walk RUNS
    python docs/results/exploratory/model_error_prior.py probe MOTION RUN FORM PRIOR WALK Q

``nees``: runs 0..RUNS-1 of seed 0 of slip-table1's scenarios, pairs CAM-ESMt and AAM-ESMt,
on two worker processes; VARIANT is ``fls`` (the default smoother), ``fls-trend`` (the
trend variant as it is) or ``fls-trend-floor`` (the trend variant with the smallest
eigenvalue of each prior's and walk's correlation matrix floored at 1e-3 (or the
environment's ``FLOOR``), the level
``test_model_error_prior_is_not_pinned_to_the_steady_gait`` asks of the shrinkage) or
``fls-trend-plainfloor`` (the same floor on the plain second moment, not shrunk); SCALE
multiplies every model-error prior covariance and WALK every walk covariance (default 1).
Prints the mean NEES of the finite runs per estimator row, overall and by sampling rate
(Hz).

``walk``: per run and motion model, the calibrated walk's sigma over the prior's, per
component and half (``calibrate_model_error``, the default constant rate); prints the
median and largest of each run's largest and median ratio, by sampling rate.

``probe``: one run (seed 0, sensor ESMt) of the smoother with model-error variables of
FORM ``const`` (the default) or ``trend`` (floored as ``fls-trend-floor``), its prior, walk
and white remainder multiplied by PRIOR, WALK and Q; prints the run's mean NEES online and
smoothed, and per component (the normalised squared error, stance samples).
"""

import dataclasses
import os
import sys
from multiprocessing import Pool

import numpy as np
import pandas as pd

import legfg.bench.slip_table1 as st
import legfg.filters.slip_ekf as se

BINS = [0, 250, 550, 1000]
FLOOR = float(os.environ.get("FLOOR", "1e-3"))  # the correlation floor (env FLOOR)
_shrunk = se._shrunk_moment


def floor_correlation(C: np.ndarray) -> np.ndarray:
    """``C`` with its correlation matrix's eigenvalues floored at FLOOR (unit diagonal
    kept)."""
    d = np.sqrt(np.clip(np.diag(C), 0.0, None))
    ok = d > 0
    if ok.sum() < 2:
        return C
    R = C[np.ix_(ok, ok)] / np.outer(d[ok], d[ok])
    w, V = np.linalg.eigh(R)
    R = V @ np.diag(np.maximum(w, FLOOR)) @ V.T
    s = np.sqrt(np.diag(R))
    out = C.copy()
    out[np.ix_(ok, ok)] = R / np.outer(s, s) * np.outer(d[ok], d[ok])
    return out


def floored_moment(X: np.ndarray) -> np.ndarray:
    """The shrunk moment, its correlation floored."""
    return floor_correlation(_shrunk(X))


def plain_floored_moment(X: np.ndarray) -> np.ndarray:
    """The plain (not shrunk) second moment, its correlation floored."""
    return floor_correlation(X.T @ X / len(X))


def _setup(variant: str, scale: float, walk_scale: float = 1.0) -> str:
    if variant == "fls-trend-floor":
        se._shrunk_moment = floored_moment
    elif variant == "fls-trend-plainfloor":
        se._shrunk_moment = plain_floored_moment
    if scale != 1.0 or walk_scale != 1.0:
        cal = st.calibrate_model_error

        def scaled(*a, **k):
            me = cal(*a, **k)
            return dataclasses.replace(me, prior=me.prior * scale, walk=me.walk * walk_scale)

        st.calibrate_model_error = scaled
    return "fls" if variant == "fls" else "fls-trend"


def _one(args):
    i, est = args  # the patches of _setup are inherited by the forked workers
    items = [(i, st.scenarios(i + 1, 0)[i])]
    rows, _ = st.evaluate_chunk(items, 0, [("CAM", "ESMt"), ("AAM", "ESMt")],
                                estimators=(est,), with_nees=True)
    return [{k: r[k] for k in ("run", "motion", "estimator", "freq_hz", "nees_mean")}
            for r in rows]


def nees(variant: str, runs: int, scale: float, walk_scale: float = 1.0) -> None:
    if variant not in ("fls", "fls-trend", "fls-trend-floor", "fls-trend-plainfloor"):
        raise SystemExit(f"unknown variant {variant!r}")
    est = _setup(variant, scale, walk_scale)
    with Pool(2) as p:  # forked after the patches
        rows = sum(p.map(_one, [(i, est) for i in range(runs)], chunksize=1), [])
    df = pd.DataFrame(rows)
    df = df[np.isfinite(df.nees_mean)]
    df["rate_hz"] = pd.cut(df.freq_hz, BINS)
    print(f"{variant}, prior x {scale:g}, walk x {walk_scale:g}, runs 0-{runs - 1}")
    print(df.groupby(["motion", "estimator"]).nees_mean.mean().round(2).to_string())
    print(df.pivot_table(index=["motion", "estimator"], columns="rate_hz", values="nees_mean",
                         aggfunc="mean", observed=True).round(2).to_string())


def walk(runs: int) -> None:
    out = []
    for i in range(runs):
        cfg = st.scenarios(i + 1, 0)[i]
        d = st.load_dataset(cfg, 0, i)
        leg = st.plant_leg(d)
        for m in ("CAM", "AAM"):
            me = se.calibrate_model_error(d, m, **leg)
            r = np.concatenate([np.sqrt(np.diag(me.walk[h]) / np.diag(me.prior[h]))
                                for h in (0, 1)])
            out.append((m, cfg.freq_hz, r.max(), np.median(r)))
    df = pd.DataFrame(out, columns=["motion", "freq_hz", "largest", "median"])
    df["rate_hz"] = pd.cut(df.freq_hz, BINS)
    print(df.groupby(["motion", "rate_hz"], observed=True)[["largest", "median"]]
          .agg(["median", "max"]).round(3).to_string())


def probe(motion: str, i: int, form: str, sp: float, sw: float, sq: float) -> None:
    import legfg
    from legfg.smoothers.slip import slip_smoother

    trend = form == "trend"
    if trend:
        se._shrunk_moment = floored_moment
    cfg = st.scenarios(i + 1, 0)[i]
    d = st.load_dataset(cfg, 0, i)
    leg = st.plant_leg(d)
    Q = se.calibrate_process_noise(d, motion, **leg)
    me = se.calibrate_model_error(d, motion, **leg, trend=trend)
    me = dataclasses.replace(me, prior=me.prior * sp, walk=me.walk * sw, Q=me.Q * sq)
    ecfg = se.SlipEKFConfig(motion, "ESMt", T=d.meta["T"], Q=Q, sigma=d.meta["sigma"], **leg)
    sm = slip_smoother(ecfg, lag=d.meta["stride_period"], model_error=me,
                       relinearize_threshold=1e-2,
                       relinearize_skip=st.RELIN_SKIP.get("fls-trend" if trend else "fls", 10))
    res = legfg.run(sm, d, st.paper_prior(d, Q))
    idx = np.nonzero(d.frames.kind_code == 0)[0]
    for name, E in (("online", dict(zip(res.frame_index.tolist(), res.estimates))),
                    ("smoothed", sm.finish())):
        e = [E[int(j)] for j in idx]
        X, P = np.array([g.mean for g in e]), np.array([g.cov for g in e])
        ok = np.array([g.phase == "stance" for g in e]) == d.truth["stance"]
        err = X - d.truth["x"]
        ne = np.einsum("ni,ni->n", err, np.linalg.solve(P, err[..., None])[..., 0])
        z2 = err**2 / np.einsum("nii->ni", P)
        stance = ok & d.truth["stance"].astype(bool)
        print(f"run {i} ({cfg.freq_hz:.0f} Hz) {motion} {form} prior x {sp:g} walk x {sw:g} "
              f"Q x {sq:g} {name}: mean NEES {ne[ok].mean():.2f}; stance per component "
              f"{np.round(z2[stance].mean(axis=0), 2)}")


if __name__ == "__main__":
    if len(sys.argv) >= 4 and sys.argv[1] == "nees":
        scales = [float(v) for v in sys.argv[4].split(",")] if len(sys.argv) > 4 else [1.0]
        nees(sys.argv[2], int(sys.argv[3]), *scales)
    elif len(sys.argv) == 8 and sys.argv[1] == "probe":
        probe(sys.argv[2], int(sys.argv[3]), sys.argv[4], *map(float, sys.argv[5:8]))
    elif len(sys.argv) == 3 and sys.argv[1] == "walk":
        walk(int(sys.argv[2]))
    else:
        raise SystemExit(__doc__)
