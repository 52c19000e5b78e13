"""Suite ``faults``: every estimator on corrupted copies of the same runs.

For each run (drawn from the Table I distribution; ``--scenario`` overrides apply; the
default draws the sampling frequency from 100-250 Hz to keep the smoother rows cheap) and
each cell of the fault matrix (:data:`MATRIX`: fault type x severity), the run is corrupted
with :func:`legfg.faults.inject` and every estimator runs on it through ``legfg.run(...,
on_invalid="skip")``.  Estimators (AAM/CAM stance model, ESMt sensors):

- ``ekf-AAM``, ``ekf-CAM``: seed 000's EKF as published (no gate);
- ``ekf-AAM-gated``: the same with a 0.999 chi-square innovation gate;
- ``fls-online`` / ``fls-smoothed``: the fixed-lag smoother (model-error variables, lag
  one stride);
- ``fls-huber-online`` / ``fls-huber-smoothed``: the same with Huber-robust readings;
- the leg-parameter estimators of seed 002, started from a nominal k 20 % off (AAM):
  ``ekf-aug`` (the EKF augmented with [log k, c]) and ``ekf-aug-gated`` (the same with
  the 0.999 gate), ``law-aam`` (seed 002's adaptive law with the approximate analytic
  return map; the exact-map law is the same law with a costlier predictor) and
  ``fls-params-huber-online`` / ``-smoothed`` (the smoother with leg-parameter
  variables and Huber-robust readings: the configuration for faulty sensors).

Every estimator recovers from inconsistent events (see
:func:`legfg.filters.slip_ekf.interpret_frame`) and from non-finite estimates.  The metric
is Es (seed 000's eq. (17)) over the run's samples that produced an estimate, against the
ground truth at the nearest truth sample; ``metric_ratio`` is the mean Es of a cell over
the mean Es of the same estimator on the clean runs.  Outputs in ``--out``:
``summary.json`` (rows with fault, severity, estimator, completed_pct, nonfinite_pct,
recoveries_mean, metric_ratio), ``runs.parquet``, ``faults.md``.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd

import legfg
from legfg import faults as F
from legfg.bench.slip_table1 import (
    event_stamps,
    load_feasible,
    paper_prior,
    parse_overrides,
    plant_leg,
    scenarios,
)
from legfg.bench.store import (
    infeasible_note,
    split_infeasible,
    summary_json,
    with_infeasible_columns,
)
from legfg.filters.slip_ekf import (
    SlipEKF,
    SlipEKFConfig,
    calibrate_model_error,
    calibrate_process_noise,
)
from legfg.metrics.slip import error_series, es

DEFAULT_SCENARIO = {"freq_hz": (100.0, 250.0)}
SENSOR = "ESMt"


def _matrix(T: float):
    """(fault, severity, [faults]) cells for a run with sample period ``T``."""
    return [
        ("drop", "10% bursts of 3", [F.DropSamples(0.1, 3)]),
        ("drop", "30% bursts of 3", [F.DropSamples(0.3, 3)]),
        ("outliers", "5% at 10 sigma", [F.OutlierBursts(0.05, 10.0)]),
        ("outliers", "10% at 10 sigma", [F.OutlierBursts(0.10, 10.0)]),
        ("outliers", "10% bursts of 5 at 5 sigma", [F.OutlierBursts(0.10, 5.0, 5)]),
        ("missed touchdown", "10%", [F.MissedEvents("touchdown", 0.1)]),
        ("missed touchdown", "30%", [F.MissedEvents("touchdown", 0.3)]),
        ("missed liftoff", "10%", [F.MissedEvents("liftoff", 0.1)]),
        ("false events", "0.1 touchdown + 0.1 liftoff per event",
         [F.FalseEvents("touchdown", 0.1), F.FalseEvents("liftoff", 0.1)]),
        ("late touchdown", "1 sample period", [F.LateEvents("touchdown", 1.0 * T)]),
        ("late touchdown", "3 sample periods", [F.LateEvents("touchdown", 3.0 * T)]),
        ("bias step", "theta +3 sigma at mid-run", [F.BiasStep("theta", 3.0, 0.5)]),
        ("bias step", "theta_dot +3 sigma at mid-run", [F.BiasStep("theta_dot", 3.0, 0.5)]),
        ("timestamp jitter", "0.2 period", [F.TimestampJitter(0.2)]),
        ("timestamp jitter", "0.6 period", [F.TimestampJitter(0.6)]),
        ("duplicated frames", "5%", [F.DuplicateFrames(0.05)]),
        ("NaN samples", "5%", [F.NaNSamples(0.05)]),
        ("NaN samples", "20%", [F.NaNSamples(0.20)]),
    ]


#: the fault matrix's (fault, severity) cells (run-independent labels)
MATRIX = [(f, s) for f, s, _ in _matrix(1.0)]


def _estimators(d, leg):
    """name -> (factory, online or smoothed rows)."""
    from legfg.filters.slip_params import AdaptiveLawEKF, AugmentedSlipEKF
    from legfg.smoothers.slip import LegParamsModel, slip_smoother

    out = {}
    for motion in ("AAM", "CAM"):
        Q = calibrate_process_noise(d, motion, **leg)
        cfg = SlipEKFConfig(motion, SENSOR, T=d.meta["T"], Q=Q, sigma=d.meta["sigma"],
                            event_stamps=event_stamps(d), **leg)
        prior = paper_prior(d, Q)
        out[f"ekf-{motion}"] = (lambda cfg=cfg: SlipEKF(cfg), prior, False)
        if motion == "AAM":
            gated = dataclasses.replace(cfg, gate=0.999)
            out["ekf-AAM-gated"] = (lambda c=gated: SlipEKF(c), prior, False)
            me = calibrate_model_error(d, motion, **leg)
            lag = d.meta["stride_period"]
            for name, robust in (("fls", None), ("fls-huber", ("huber", 1.345))):
                out[name] = (lambda robust=robust, cfg=cfg, lag=lag, me=me: slip_smoother(
                    cfg, lag=lag, model_error=me, robust=robust,
                    relinearize_threshold=1e-2, relinearize_skip=10), prior, True)
            # the leg-parameter estimators (seed 002), from a nominal k 20 % off
            lp = LegParamsModel(1.2 * leg["k"], leg["c"])
            pcfg = dataclasses.replace(cfg, k=lp.k)
            out["ekf-aug"] = (lambda c=pcfg, lp=lp: AugmentedSlipEKF(c, lp), prior, False)
            pgated = dataclasses.replace(pcfg, gate=0.999)
            out["ekf-aug-gated"] = (lambda c=pgated, lp=lp: AugmentedSlipEKF(c, lp), prior,
                                    False)
            out["law-aam"] = (lambda c=pcfg: AdaptiveLawEKF(c, "aam"), prior, False)
            out["fls-params-huber"] = (lambda c=pcfg, lag=lag, lp=lp: slip_smoother(
                c, lag=lag, leg_params=lp, robust=("huber", 1.345),
                relinearize_threshold=1e-2, relinearize_skip=10), prior, True)
    return out


def score(d, bad, index, estimates) -> tuple[float, bool]:
    """(Es, any non-finite) of estimates from ``bad``'s sample frames against ``d``'s truth
    at the nearest truth sample (each truth sample scored once)."""
    t_true = d.truth["t"]
    pairs, gap = {}, {}
    nonfinite = False
    for j, e in zip(index, estimates):
        if not (np.isfinite(e.mean).all() and np.isfinite(e.cov).all()):
            nonfinite = True
            continue
        if bad.frames.kind_code[j] != 0:
            continue
        k = int(np.clip(np.searchsorted(t_true, e.t), 1, t_true.size - 1))
        k = k - 1 if abs(t_true[k - 1] - e.t) <= abs(t_true[k] - e.t) else k
        if abs(t_true[k] - e.t) < gap.get(k, np.inf):  # the nearest estimate per sample
            pairs[k], gap[k] = e, abs(t_true[k] - e.t)
    if not pairs:
        return float("inf"), nonfinite
    ks = np.array(sorted(pairs))
    e = [pairs[k] for k in ks]
    ct = d.truth["x_cart"][:, 1:]
    et, _ = error_series(np.array([g.mean for g in e]), np.array([g.cov for g in e]),
                         np.array([g.phase == "stance" for g in e]), ct[ks],
                         np.abs(ct).max(axis=0))
    return (es(et) if np.isfinite(et).all() else float("inf")), nonfinite


def evaluate_run(i, cfg, seed, use_cache=True, fault_seed=0):
    _, datasets, infeasible = load_feasible([(i, cfg)], seed, use_cache)
    if infeasible:  # no gait for the scenario: one row, left out of the matrix
        return infeasible
    d, = datasets
    leg = plant_leg(d)
    ests = _estimators(d, leg)
    cells = [("clean", "", [])] + _matrix(d.meta["T"])
    rows = []
    for c, (fault, severity, spec) in enumerate(cells):
        bad = F.inject(d, spec, seed=1000003 * int(fault_seed) + 7919 * i + c)
        for name, (make, prior, smoother) in ests.items():
            est = make()
            base = {"run": i, "fault": fault, "severity": severity, "freq_hz": cfg.freq_hz,
                    "problems": len(bad.problems)}
            t0 = time.perf_counter()
            try:
                res = legfg.run(est, bad, prior, on_invalid="skip")
            except Exception as e:  # noqa: BLE001 - any escape is "not completed", reported
                for suffix in (("-online", "-smoothed") if smoother else ("",)):
                    rows.append({**base, "estimator": name + suffix, "completed": False,
                                 "nonfinite": False, "es": np.inf, "recoveries": 0,
                                 "skipped": 0, "synthetic": 0, "gated": 0,
                                 "error": f"{type(e).__name__}: {e}"[:200]})
                continue
            st = res.stats
            common = {"completed": True, "recoveries": int(st.get("recoveries", 0))
                      + int(st.get("nis_resets", 0)) + int(st.get("gate_inflations", 0)),
                      "skipped": int(st.get("n_skipped", 0))
                      + len(st.get("rejected_frames", ())),
                      "synthetic": int(st.get("synthetic_events", 0)),
                      "gated": int(st.get("gated", 0)), "error": "",
                      "s": time.perf_counter() - t0}
            es_on, nf_on = score(d, bad, res.frame_index, res.estimates)
            rows.append({**base, **common, "estimator": name + ("-online" if smoother else ""),
                         "es": es_on, "nonfinite": nf_on})
            if smoother:
                try:
                    lagged = est.finish()
                except Exception as e:  # noqa: BLE001 - at the end of the run: not completed
                    rows.append({**base, **common, "estimator": name + "-smoothed",
                                 "completed": False, "es": np.inf, "nonfinite": False,
                                 "error": f"{type(e).__name__}: {e}"[:200]})
                    continue
                idx = np.array(sorted(lagged), dtype=int)
                es_sm, nf_sm = score(d, bad, idx, [lagged[j] for j in idx])
                rows.append({**base, **common, "estimator": name + "-smoothed", "es": es_sm,
                             "nonfinite": nf_sm})
    return rows


def _task(items, seed, use_cache):
    t0 = time.perf_counter()
    rows = [r for i, cfg in items for r in evaluate_run(i, cfg, seed, use_cache)]
    return rows, {"core_s": time.perf_counter() - t0}


def summarize(df: pd.DataFrame) -> list[dict]:
    """One row per (fault, severity, estimator).  The metric ratio pairs each run with the
    same estimator's clean run, over the runs finite in both: mean Es of the cell / mean
    Es of those clean runs, and the median of the per-run ratios."""
    clean = df[df.fault == "clean"].set_index(["estimator", "run"]).es
    out = []
    for (fault, severity, est), g in df.groupby(["fault", "severity", "estimator"], sort=False):
        ref = clean.reindex(list(zip([est] * len(g), g.run))).to_numpy()
        es_cell = np.where(g.completed, g.es, np.inf)
        both = np.isfinite(es_cell) & np.isfinite(ref)
        ratio = (float(es_cell[both].mean() / ref[both].mean()) if both.any()
                 else float("inf"))
        out.append({
            "fault": fault, "severity": severity, "estimator": est, "runs": int(len(g)),
            "completed_pct": 100 * float(g.completed.mean()),
            "nonfinite_pct": 100 * float(g.nonfinite.mean()),
            "infinite_es_pct": 100 * float((~np.isfinite(es_cell)).mean()),
            "recoveries_mean": float(g.recoveries.mean()),
            "skipped_mean": float(g.skipped.mean()),
            "synthetic_mean": float(g.synthetic.mean()),
            "gated_mean": float(g.gated.mean()),
            "es_mean": float(es_cell[both].mean()) if both.any() else float("inf"),
            "metric_ratio": ratio,
            "metric_ratio_median_per_run": float(np.median(es_cell[both] / ref[both]))
            if both.any() else float("inf"),
        })
    return out


def markdown(summary: list[dict], info: dict) -> str:
    md = ["# Fault matrix: every estimator on corrupted copies of the same runs", "",
          f"Command: `{info['command']}`  ",
          f"Wall time: {info['wall_s']:.1f} s on {info['workers']} worker(s); "
          f"{info['runs']} runs per cell, scenario {info['scenario']}"
          + (f" ({info['tasks_reused']} runs read back from the store)"
             if info.get("tasks_reused") else "") + ".", "",
          "metric ratio = mean Es of the cell / mean Es of the same estimator on the same "
          "runs without faults (runs finite in both; Es over the samples that produced an "
          "estimate, against the nearest truth sample).  recoveries = restarts from the "
          "last good estimate + sustained-NIS resets + gate inflations, per run; skipped = "
          "invalid frames skipped by `legfg.run` + frames a smoother rejected after a "
          "restart, per run.", "",
          "| fault | severity | estimator | runs | completed | non-finite | recoveries "
          "| skipped | events made | gated | Es | metric ratio | median per-run ratio |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in summary:
        md.append(f"| {r['fault']} | {r['severity']} | {r['estimator']} | {r['runs']} "
                  f"| {r['completed_pct']:.0f} % | {r['nonfinite_pct']:.0f} % "
                  f"| {r['recoveries_mean']:.2f} | {r['skipped_mean']:.1f} "
                  f"| {r['synthetic_mean']:.2f} | {r['gated_mean']:.1f} | {r['es_mean']:.2f} "
                  f"| {r['metric_ratio']:.2f} | {r['metric_ratio_median_per_run']:.2f} |")
    return "\n".join(md)


def write_report(out: Path, df: pd.DataFrame, info: dict) -> str:
    out.mkdir(parents=True, exist_ok=True)
    df_all, (df, bad) = df, split_infeasible(df)
    left_out = infeasible_note(bad, info["runs"])  # raises if every run is infeasible
    with_infeasible_columns(df_all).to_parquet(out / "runs.parquet", index=False)
    summary = summarize(df)
    infeasible = sorted(int(i) for i in bad.run.unique()) if len(bad) else []
    (out / "summary.json").write_text(summary_json({"rows": summary, "info": {
        **{k: v for k, v in info.items() if k != "keys"}, "infeasible_runs": infeasible}},
        indent=2, default=str))
    text = markdown(summary, info)
    if left_out:
        text += "\n\n" + "\n".join(left_out[:-1])
    (out / "faults.md").write_text(text + "\n")
    return text


def main(args) -> int:
    from functools import partial

    from legfg.bench.store import ResultStore
    from legfg.bench.sweep import run_suite_tasks

    runs, seed = args.runs, args.seed
    over = {**DEFAULT_SCENARIO, **parse_overrides(args.scenario)}
    cfgs = scenarios(runs, seed, over)
    out = Path(args.out or "bench-out/faults")
    store = ResultStore(out, "faults")
    t0 = time.perf_counter()
    tasks = [[(i, c)] for i, c in enumerate(cfgs)]  # one run (all cells) per task
    payloads = [{"task": "faults", "seed": seed, "run": i, "config": asdict(c),
                 "matrix": MATRIX} for i, c in enumerate(cfgs)]
    keys, stats, workers = run_suite_tasks(
        args, store, partial(_task, seed=seed, use_cache=not args.no_cache), tasks, payloads,
        "faults")
    info = {"suite": "faults", "keys": keys, "runs": runs, "seed": seed,
            "scenario": {k: list(v) if isinstance(v, tuple) else v for k, v in over.items()},
            "wall_s": time.perf_counter() - t0, "workers": workers,
            "tasks_computed": stats.computed, "tasks_reused": stats.reused,
            "command": args.command or f"legfg bench faults --runs {runs} --seed {seed}"}
    store.record_run(info)
    print(write_report(out, store.frame(keys), info))
    print(f"\nwrote {out}/summary.json, runs.parquet, faults.md ({stats.computed} task(s) "
          f"computed, {stats.reused} reused)", file=sys.stderr)
    return 0


def report_from_store(store, tables: bool = True, plots: bool = True) -> int:
    """Rewrite the newest command's tables (this suite draws no figures)."""
    from legfg.bench.sweep import report_tables

    return report_tables(store, write_report, "faults.md", tables)
