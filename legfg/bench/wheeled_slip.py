"""Suite ``wheeled-slip``: seed 004's Table 4 analogue on the simulated course.

FLAIMM's fuzzy system is trained first (ANFIS, 30 epochs) on ``TRAIN_RUNS`` training and
``CHECK_RUNS`` checking runs of layout A drawn with their own seeds; then ``--runs`` test
runs of layout A (alternately counter-clockwise and clockwise, as seed 004's 5 + 5
driving tests for 10) and as many of the held-back layout B run every estimator:

- ``odometry``: the encoders alone;
- ``ekf1``: seed 004's mode-1 (no-slip) EKF;
- ``imm``: the IMM of the no-slip and slip EKFs, transition matrix [[0.99, 0.01],
  [0.005, 0.995]];
- ``flaimm``: the same IMM with the trained FIS's slip degree in the mode update;
- ``fls-slip-online`` / ``fls-slip-smoothed``: legfg's slip-mode fixed-lag smoother
  (:mod:`legfg.smoothers.wheeled`, lag ``LAG_S``; seed 004's transition matrix, nothing
  trained): the estimate at each cycle, and at the end of the lag.

Scored at each run's reference points (``n_ref``, evenly spaced in time: 80 over 10 runs
with the defaults): mean and median position error; slip precision and recall of
``P(slip) > 0.5`` against the true labels at every encoder sample; time per step.
Outputs in ``--out``: ``summary.json`` (rows with layout, estimator, mean_err_m,
median_err_m, slip_precision, slip_recall, us_per_step), ``runs.parquet``,
``wheeled-slip.md`` and ``mode_probabilities.png`` (seed 004's Fig. 16 analogue).
``--scenario FIELD=VALUE`` sets fields of :class:`legfg.problems.wheeled.WheeledConfig`,
``--slip-model FIELD=VALUE`` fields of the smoother's
:class:`legfg.smoothers.wheeled.SlipModeModel`.
"""

from __future__ import annotations

import hashlib
import pickle
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd

import legfg
from legfg.bench.store import summary_json

ESTIMATORS = ("odometry", "ekf1", "imm", "flaimm", "fls-slip")
LAG_S = 1.0  # the slip-mode smoother's lag (s)
TRAIN_RUNS, CHECK_RUNS = 4, 2
#: seed 004's Table 4 (mean position error, m)
PAPER = {"odometry": 0.525, "ekf1": 0.224, "imm": 0.229, "flaimm": 0.062}


def _configs(n: int, layout: str, over: dict):
    from legfg.problems.wheeled import scenarios

    return scenarios(n, layout=layout, **over)


def train_fis(seed: int, over: dict):
    """The FIS of FLAIMM, trained on layout-A runs no test run shares a seed with."""
    from legfg.filters.wheeled import train_slip_fis
    from legfg.problems.wheeled import simulate

    cfgs = _configs(TRAIN_RUNS + CHECK_RUNS, "A", over)
    train = [simulate(c, np.random.default_rng([seed, 1, i]))
             for i, c in enumerate(cfgs[:TRAIN_RUNS])]
    check = [simulate(c, np.random.default_rng([seed, 2, i]))
             for i, c in enumerate(cfgs[TRAIN_RUNS:])]
    return train_slip_fis(train, check, epochs=30, seed=seed)


def _stored_fis(store, seed: int, over: dict):
    """The trained FIS, from the store when this code trained it for this seed and
    scenario before (training is the suite's costliest single step), else trained and
    stored (atomically, like a task)."""
    from legfg.bench.store import _atomic_write

    key = store.key({"task": "wheeled-slip-fis", "seed": seed, "scenario": over,
                     "train_runs": TRAIN_RUNS, "check_runs": CHECK_RUNS})
    path = store.dir / "artifacts" / f"fis-{key}.pkl"
    if path.exists():
        return pickle.loads(path.read_bytes())
    t0 = time.perf_counter()
    fis, info = train_fis(seed, over)
    info = {**info, "train_s": time.perf_counter() - t0}
    path.parent.mkdir(parents=True, exist_ok=True)
    _atomic_write(path, lambda p: p.write_bytes(pickle.dumps((fis, info))))
    return fis, info


def _slip_model(slip: dict | None):
    from legfg.smoothers.wheeled import SlipModeModel

    return SlipModeModel(**(slip or {}))


def evaluate_run(layout: str, i: int, cfg, seed: int, fis, slip: dict | None = None
                 ) -> list[dict]:
    from legfg.filters.wheeled import (
        FuzzySlipDetector,
        SlipFeatures,
        WheeledEstimator,
        WheeledFilterConfig,
        WheelOdometry,
        initial_estimate,
    )
    from legfg.problems.wheeled import simulate

    ds = simulate(cfg, np.random.default_rng([seed, 0 if layout == "A" else 3, i]))
    tr = ds.truth
    fc = WheeledFilterConfig.from_dataset(ds)
    rows = []
    for name in ESTIMATORS:
        if name == "fls-slip":
            from legfg.smoothers.wheeled import wheeled_smoother

            est = wheeled_smoother(fc, lag=LAG_S, slip=_slip_model(slip))
        elif name == "odometry":
            est = WheelOdometry(fc)
        elif name == "flaimm":
            est = WheeledEstimator(fc, "flaimm",
                                   slip_degree=FuzzySlipDetector(fis, SlipFeatures(fc)))
        else:
            est = WheeledEstimator(fc, name)
        t0 = time.perf_counter()
        res = legfg.run(est, ds, initial_estimate(ds))
        wall = time.perf_counter() - t0
        k = np.searchsorted(tr["t"], res.times() - 1e-9)
        p = np.array([e.modes["slip"][0] for e in res.estimates])
        call, lab = p > 0.5, tr["slip"][k]
        common = {"layout": layout, "run": i, "clockwise": cfg.clockwise,
                  "duration_s": ds.meta["duration"], "tp": int((call & lab).sum()),
                  "fp": int((call & ~lab).sum()), "fn": int((~call & lab).sum()),
                  "slip_frac": float(lab.mean()),
                  "us_per_step": 1e6 * wall / max(1, len(ds.frames)),
                  "p_slip": p[:: max(1, p.size // 2000)].tolist() if i == 0 else [],
                  "t_p": res.times()[:: max(1, p.size // 2000)].tolist() if i == 0 else []}
        at = {int(kk): e for kk, e in zip(k, res.estimates)}
        outs = [(name if name != "fls-slip" else "fls-slip-online", at)]
        if name == "fls-slip":
            lagged = est.finish()
            by_frame = dict(zip(res.frame_index.tolist(), k.tolist()))
            outs.append(("fls-slip-smoothed", {by_frame[j]: e for j, e in lagged.items()
                                               if j in by_frame}))
        for label, est_at in outs:
            ref = [r for r in tr["ref_index"] if int(r) in est_at]
            err = [float(np.hypot(est_at[int(r)].mean[0] - tr["x"][r],
                                  est_at[int(r)].mean[1] - tr["y"][r])) for r in ref]
            row = {**common, "estimator": label, "ref_err_m": err, "n_ref": len(err)}
            if label.endswith("-smoothed"):  # no modes of its own, no time of its own
                row.update(tp=-1, fp=-1, fn=-1, us_per_step=float("nan"), p_slip=[], t_p=[])
            rows.append(row)
    return rows


LONG_LAPS = 18  # about 10.2 minutes of driving with the default course


def long_run(cfg, seed: int, slip: dict | None = None) -> list[dict]:
    """Time per update of the slip-mode smoother over one long run (``LONG_LAPS`` laps),
    over the first minute and a minute around 5 and 10 minutes: the median over the
    frames that update it (those with an IMU sample: an encoder reading waits for the
    sample that covers its cycle, and that sample's frame adds the one or two cycles it
    completes) and the mean cost per encoder cycle (every step() of the minute, encoder
    frames' predictions included, over its encoder readings)."""
    from legfg.filters.wheeled import WheeledFilterConfig, initial_estimate
    from legfg.problems.wheeled import simulate
    from legfg.smoothers.wheeled import wheeled_smoother

    ds = simulate(cfg, np.random.default_rng([seed, 4, 0]))
    res = legfg.run(wheeled_smoother(WheeledFilterConfig.from_dataset(ds), lag=LAG_S,
                                     slip=_slip_model(slip)), ds, initial_estimate(ds))
    enc, imu = ds.frames.present["enc"], ds.frames.present["gyro"]
    t, wall = ds.frames.t, res.wall_time
    row = {"layout": "long", "run": 0, "estimator": "fls-slip-online",
           "duration_s": ds.meta["duration"], "frames": int(enc.sum())}
    for minute in (1, 5, 10):
        a, b = (0.0, 60.0) if minute == 1 else (60.0 * minute - 30, 60.0 * minute + 30)
        sel = (t >= a) & (t < b)
        upd = sel & imu
        row[f"us_per_step_{minute}min"] = (float(1e6 * np.median(wall[upd]))
                                           if upd.any() else float("nan"))
        row[f"us_per_step_mean_{minute}min"] = (float(1e6 * wall[sel].sum() / enc[sel].sum())
                                                if enc[sel].any() else float("nan"))
    return [row]


def _task(items, seed, fis_blob, slip=None):
    fis = pickle.loads(fis_blob)
    t0 = time.perf_counter()
    rows = [r for layout, i, cfg in items for r in (
        long_run(cfg, seed, slip) if layout == "long"
        else evaluate_run(layout, i, cfg, seed, fis, slip))]
    return rows, {"core_s": time.perf_counter() - t0}


def summarize(df: pd.DataFrame) -> list[dict]:
    out = []
    for (layout, est), g in df[df.layout.isin(["A", "B"])].groupby(["layout", "estimator"],
                                                                     sort=False):
        err = np.concatenate([np.asarray(e, float) for e in g.ref_err_m])
        tp, fp, fn = int(g.tp.sum()), int(g.fp.sum()), int(g.fn.sum())
        na = bool((g.tp < 0).any())  # rows without a mode posterior (smoothed)
        out.append({"layout": layout, "estimator": est, "runs": int(len(g)),
                    "points": int(err.size), "mean_err_m": float(err.mean()),
                    "median_err_m": float(np.median(err)), "max_err_m": float(err.max()),
                    "slip_precision": None if na else (tp / (tp + fp) if tp + fp else 0.0),
                    "slip_recall": None if na else (tp / (tp + fn) if tp + fn else 0.0),
                    "us_per_step": None if na else float(g.us_per_step.median()),
                    "paper_mean_err_m": PAPER.get(est)})
    return out


def _fmt(v, spec: str) -> str:
    return "n/a" if v is None or not np.isfinite(v) else format(v, spec)


def long_table(df: pd.DataFrame) -> list[str]:
    g = df[df.layout == "long"]
    if g.empty:
        return []
    r = g.iloc[0]
    return ["", f"Slip-mode smoother over one long run ({r.duration_s / 60:.1f} min, "
            f"{int(r.frames)} encoder cycles): time per update, the median over a minute's "
            "frames with an IMU sample (each adds the encoder cycles it completes), and in "
            "brackets all step() time per encoder cycle", "",
            "| at | 1 min | 5 min | 10 min |", "|---|---|---|---|",
            "| us/update | " + " | ".join(_at_minute(r, m) for m in (1, 5, 10)) + " |"]


def _at_minute(r, m: int) -> str:
    """The long run's time per update at minute ``m``; n/a if the run is shorter."""
    a, b = r[f"us_per_step_{m}min"], r[f"us_per_step_mean_{m}min"]
    return f"{a:.0f} ({b:.0f})" if np.isfinite(a) and np.isfinite(b) else "n/a"


def markdown(summary: list[dict], info: dict) -> str:
    md = ["# wheeled-slip: seed 004's Table 4 on the simulated course", "",
          f"Command: `{info['command']}`  ",
          f"Wall time: {info['wall_s']:.1f} s on {info['workers']} worker(s) (FIS training "
          f"{info['fis_train_s']:.1f} s: {TRAIN_RUNS} training and {CHECK_RUNS} checking "
          f"runs of layout A, best checking RMSE {info['fis_check_rmse']:.3f} after "
          f"{info['fis_epochs']} epochs); {info['runs']} test runs per layout, scenario "
          f"{info['scenario']}"
          + (f", slip model {info['slip_model']}" if info.get("slip_model") else "")
          + ".", "",
          "Position error at the reference points (m); slip calls P(slip) > 0.5 against "
          "the true labels at every encoder sample; time per frame (median over runs).  "
          "Layout B was not seen in training.", "",
          "| layout | estimator | points | mean err [m] (seed 004) | median [m] | max [m] "
          "| slip precision | slip recall | us/frame |", "|---|---|---|---|---|---|---|---|---|"]
    for r in summary:
        paper = f" ({r['paper_mean_err_m']:.3f})" if r["paper_mean_err_m"] is not None else ""
        md.append(f"| {r['layout']} | {r['estimator']} | {r['points']} "
                  f"| {r['mean_err_m']:.3f}{paper} | {r['median_err_m']:.3f} "
                  f"| {r['max_err_m']:.3f} | {_fmt(r['slip_precision'], '.2f')} "
                  f"| {_fmt(r['slip_recall'], '.2f')} | {_fmt(r['us_per_step'], '.0f')} |")
    return "\n".join(md)


def plot(out: Path, df: pd.DataFrame) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = df[(df.run == 0) & (df.layout == "A") & df.estimator.isin(["imm", "flaimm"])]
    if g.empty:
        return
    fig, ax = plt.subplots(2, 1, figsize=(9, 4.5), sharex=True)
    for a, (_, r) in zip(ax, g.iterrows()):
        a.plot(r.t_p, r.p_slip, lw=0.8)
        a.set_ylabel(f"{r.estimator}\nP(slip)")
        a.set_ylim(-0.05, 1.05)
    ax[-1].set_xlabel("t [s]")
    fig.suptitle("mode-2 (slip) probability, layout A, run 0")
    fig.tight_layout()
    fig.savefig(out / "mode_probabilities.png", dpi=110)
    plt.close(fig)


def write_report(out: Path, df: pd.DataFrame, info: dict, plots: bool = True) -> str:
    out.mkdir(parents=True, exist_ok=True)
    df.drop(columns=["p_slip", "t_p"]).to_parquet(out / "runs.parquet", index=False)
    summary = summarize(df)
    (out / "summary.json").write_text(summary_json({"rows": summary, "info": {
        k: v for k, v in info.items() if k != "keys"}}, indent=2, default=str))
    long = long_table(df)
    text = markdown(summary, info) + ("\n" + "\n".join(long) if long else "")
    (out / "wheeled-slip.md").write_text(text + "\n")
    if plots:
        plot(out, df)
    return text


def main(args) -> int:
    from functools import partial

    from legfg.bench.slip_table1 import parse_overrides
    from legfg.bench.store import ResultStore
    from legfg.bench.sweep import run_suite_tasks
    from legfg.problems.wheeled import WheeledConfig

    runs, seed = args.runs, args.seed
    from legfg.smoothers.wheeled import SlipModeModel

    why = ("the suite runs layouts A and B, alternately counter-clockwise and clockwise; "
           "it cannot be set")
    over = parse_overrides(args.scenario, WheeledConfig, {"layout": why, "clockwise": why},
                           ranges=False)
    slip = parse_overrides(getattr(args, "slip_model", None), SlipModeModel,
                           option="slip_model", ranges=False)
    _slip_model(slip)  # (its checks, before any work)
    _configs(1, "A", over)  # (the scenario's checks, before any work)
    out = Path(args.out or "bench-out/wheeled-slip")
    store = ResultStore(out, "wheeled-slip")
    t0 = time.perf_counter()
    fis, fis_info = _stored_fis(store, seed, over)
    t_fis = fis_info["train_s"]
    blob = pickle.dumps(fis)
    fis_hash = hashlib.sha256(blob).hexdigest()[:16]
    tasks, payloads = [], []
    for layout in ("A", "B"):
        for i, c in enumerate(_configs(runs, layout, over)):
            tasks.append([(layout, i, c)])
            payloads.append({"task": "wheeled-slip", "seed": seed, "layout": layout, "run": i,
                             "config": asdict(c), "fis": fis_hash,
                             "estimators": list(ESTIMATORS),
                             **({"slip_model": slip} if slip else {})})
    if not args.no_long:
        c = _configs(1, "A", {**over, "laps": LONG_LAPS})[0]
        tasks.insert(0, [("long", 0, c)])  # the longest task first
        payloads.insert(0, {"task": "wheeled-slip-long", "seed": seed, "config": asdict(c),
                            "lag": LAG_S, **({"slip_model": slip} if slip else {})})
    keys, stats, workers = run_suite_tasks(args, store, partial(_task, seed=seed,
                                                                fis_blob=blob, slip=slip),
                                           tasks, payloads, "wheeled-slip")
    info = {"suite": "wheeled-slip", "keys": keys, "runs": runs, "seed": seed,
            "scenario": over, "slip_model": slip, "wall_s": time.perf_counter() - t0,
            "workers": workers,
            "fis_train_s": t_fis, "fis_check_rmse": fis_info["best_check_rmse"],
            "fis_epochs": fis_info["epochs"], "tasks_computed": stats.computed,
            "tasks_reused": stats.reused,
            "command": args.command or f"legfg bench wheeled-slip --runs {runs} --seed {seed}"}
    store.record_run(info)
    print(write_report(out, store.frame(keys), info))
    print(f"\nwrote {out}/summary.json, runs.parquet, wheeled-slip.md ({stats.computed} "
          f"task(s) computed, {stats.reused} reused)", file=sys.stderr)
    return 0


def report_from_store(store, tables: bool = True, plots: bool = True) -> int:
    from legfg.bench.sweep import report_tables_and_plots

    return report_tables_and_plots(store, write_report, plot, tables, plots)
