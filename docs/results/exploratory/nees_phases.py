"""Exploratory check behind slip-smoother.md, "What the mean NEES is made of".

The default smoother (``fls``: model-error variables, the suite's settings) on runs
0..RUNS-1 of seed 0 of slip-table1's scenarios, pairs {CAM, AAM} x {ESMt, RSM}, on two
worker processes.  Per run and row (online, smoothed), over the samples whose phase the
estimate has right (as the suite counts them): the mean NEES of the 4-dim chart state
over all samples, over the flight samples and over the stance samples, the flight
samples' share, and the NEES of 2-dim blocks of the state -- flight ``[y, y_dot]``
(horizontal) and ``[z, z_dot]`` (vertical), stance ``[theta, theta_dot]`` (angular) and
``[rho, rho_dot]`` (radial), each against its own 2x2 marginal (2 if consistent; the
blocks do not add up to the whole, whose cross terms they leave out).  Prints the means
over runs, overall and by sampling rate (Hz).

    python docs/results/exploratory/nees_phases.py RUNS
    python docs/results/exploratory/nees_phases.py rms MOTION SENSOR RUN

``rms``: one run; per row (online, smoothed) and phase, the RMS error of each state
component against the RMS of its sigma (the square root of the mean marginal variance).
"""

import sys
from multiprocessing import Pool

import numpy as np
import pandas as pd

import legfg
import legfg.bench.slip_table1 as st
import legfg.filters.slip_ekf as se
from legfg.smoothers.slip import slip_smoother

BLOCKS = {"flight_horizontal": (False, [0, 1]), "flight_vertical": (False, [2, 3]),
          "stance_angular": (True, [0, 1]), "stance_radial": (True, [2, 3])}


def _nees(err: np.ndarray, P: np.ndarray) -> np.ndarray:
    return np.einsum("ni,ni->n", err, np.linalg.solve(P, err[..., None])[..., 0])


def setup(motion: str, sensor: str, i: int):
    """Run ``i`` of seed 0 of slip-table1 and what the suite calibrates on it: (scenario,
    dataset, Q, model-error noise, EKF config); also used by ``bridge_remainder.py``."""
    cfg = st.scenarios(i + 1, 0)[i]
    d = st.load_dataset(cfg, 0, i)
    leg = st.plant_leg(d)
    Q = se.calibrate_process_noise(d, motion, **leg)
    me = se.calibrate_model_error(d, motion, **leg)
    ecfg = se.SlipEKFConfig(motion, sensor, T=d.meta["T"], Q=Q, sigma=d.meta["sigma"], **leg)
    return cfg, d, Q, me, ecfg


def _run(motion: str, sensor: str, i: int):
    """(scenario, dataset, online estimates by frame, smoothed estimates by frame)."""
    cfg, d, Q, me, ecfg = setup(motion, sensor, i)
    sm = slip_smoother(ecfg, lag=d.meta["stride_period"], model_error=me,
                       relinearize_threshold=1e-2, relinearize_skip=st.RELIN_SKIP.get("fls", 10))
    res = legfg.run(sm, d, st.paper_prior(d, Q))
    return cfg, d, dict(zip(res.frame_index.tolist(), res.estimates)), sm.finish()


def _samples(d, at: dict):
    """(means, covariances, phase right) at the sample frames."""
    idx = np.nonzero(d.frames.kind_code == 0)[0]
    e = [at[int(j)] for j in idx]
    ok = np.array([g.phase == "stance" for g in e]) == d.truth["stance"]
    return np.array([g.mean for g in e]), np.array([g.cov for g in e]), ok


def rms(motion: str, sensor: str, i: int) -> None:
    cfg, d, online, smoothed = _run(motion, sensor, i)
    stance = d.truth["stance"].astype(bool)
    for name, at in (("online", online), ("smoothed", smoothed)):
        X, P, ok = _samples(d, at)
        err = X - d.truth["x"]
        for phase, sel in (("flight [y y_dot z z_dot]", ok & ~stance),
                           ("stance [theta theta_dot rho rho_dot]", ok & stance)):
            e = np.sqrt(np.mean(err[sel] ** 2, axis=0))
            s = np.sqrt(np.mean(np.einsum("nii->ni", P[sel]), axis=0))
            print(f"run {i} ({cfg.freq_hz:.0f} Hz) {motion}-{sensor} {name} {phase}: RMS error "
                  f"{np.array2string(e, precision=5)} RMS sigma "
                  f"{np.array2string(s, precision=5)}")


def one(args) -> list[dict]:
    motion, sensor, i = args
    cfg, d, online, smoothed = _run(motion, sensor, i)
    stance = d.truth["stance"].astype(bool)
    out = []
    for name, at in (("online", online), ("smoothed", smoothed)):
        X, P, ok = _samples(d, at)
        err = X - d.truth["x"]
        ne = _nees(err, P)
        row = {"motion": motion, "sensor": sensor, "run": i, "freq_hz": cfg.freq_hz,
               "row": name, "all": ne[ok].mean(), "flight": ne[ok & ~stance].mean(),
               "stance": ne[ok & stance].mean(), "flight_share": (ok & ~stance).sum() / ok.sum()}
        for b, (in_stance, c) in BLOCKS.items():
            sel = ok & (stance if in_stance else ~stance)
            row[b] = _nees(err[sel][:, c], P[sel][:, c][:, :, c]).mean()
        out.append(row)
    return out


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "rms":
        rms(sys.argv[2], sys.argv[3], int(sys.argv[4]))
        raise SystemExit(0)
    if len(sys.argv) != 2:
        raise SystemExit(__doc__)
    runs = int(sys.argv[1])
    jobs = [(m, s, i) for m in ("CAM", "AAM") for s in ("ESMt", "RSM") for i in range(runs)]
    with Pool(2) as p:
        df = pd.DataFrame(sum(p.map(one, jobs, chunksize=1), []))
    df["rate_hz"] = pd.cut(df.freq_hz, [0, 250, 550, 1000])
    cols = ["all", "flight", "stance", "flight_share", *BLOCKS]
    pd.set_option("display.width", 250)
    pd.set_option("display.max_columns", 20)
    print(df.groupby(["motion", "sensor", "row"])[cols].mean().round(2).to_string())
    print(df.groupby(["motion", "sensor", "row", "rate_hz"], observed=True)[cols].mean()
          .round(2).to_string())
