"""Suite ``slip-lag``: the SLIP fixed-lag smoother's accuracy and time per sample as
functions of the lag (in strides) and of the sampling frequency, plus its cost per sample
as the run grows (10 vs 100 strides) with the real-time factor.

Runs are drawn from the Table I distribution (``--scenario`` overrides apply); each run is
smoothed once per lag; "online" is the current-time estimate, "smoothed" the estimate as
the variable leaves the window.  Per lag and frequency band: Es, the fraction of runs
whose online Es beats the EKF's, the mean NEES of the EKF and of both estimates (each
run's mean over its samples, averaged over the runs, with the 95 % band of that average:
a lag that breaks consistency shows even where Es does not), and the time per sample.
Outputs in ``--out``: ``summary.json``, ``runs.parquet``, ``slip-lag.md``.
"""

from __future__ import annotations

import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd

import legfg
from legfg.bench.slip_table1 import (
    event_stamps,
    freq_bands,
    load_feasible,
    paper_prior,
    parse_overrides,
    parse_pairs,
    plant_leg,
    sample_metrics,
    scenarios,
)
from legfg.bench.store import (
    infeasible_note,
    split_infeasible,
    summary_json,
    with_infeasible_columns,
)
from legfg.errors import EstimatorFailure, InvalidDataError, InvalidParameterError
from legfg.filters.slip_ekf import (
    SlipEKF,
    SlipEKFConfig,
    calibrate_model_error,
    calibrate_process_noise,
)
from legfg.metrics.slip import es, nees_band

RHO0_TIME_S = 0.319  # one dimensionless time unit in seconds for rho0 = 1 m


def _es_nees_of(d, estimates: dict) -> tuple[float, float]:
    """Es of a run's sample estimates and their mean NEES (of the 4-dim chart state, over
    the samples in the true chart); inf if a sample has no estimate or the error is not
    finite."""
    et, _, ne = sample_metrics(d, estimates)
    if not np.isfinite(et).all():
        return float("inf"), float("inf")
    ok = ~np.isnan(ne)
    return es(et), float(np.mean(ne[ok])) if ok.any() else float("inf")


def _config(d, motion, sensor):
    """The EKF's config and prior, and the smoother's model-error noise, for run ``d``."""
    leg = plant_leg(d)
    Q = calibrate_process_noise(d, motion, **leg)
    return (SlipEKFConfig(motion, sensor, T=d.meta["T"], Q=Q, sigma=d.meta["sigma"],
                          event_stamps=event_stamps(d), **leg),
            paper_prior(d, Q), calibrate_model_error(d, motion, **leg))


def _stance_frames(res) -> np.ndarray:
    """Whether a run result's estimate at each frame is in stance."""
    return np.array([e.phase == "stance" for e in res.estimates])


def evaluate(items, seed, motion, sensor, lags, use_cache=True):
    from legfg.smoothers.slip import slip_smoother

    ok, datasets, infeasible = load_feasible(items, seed, use_cache)
    # an infeasible run (no gait for its scenario): a row per lag, left out of the tables
    rows = [{**bad, "lag_strides": lag} for bad in infeasible for lag in lags]
    for (i, cfg), d in zip(ok, datasets):
        ecfg, prior, me = _config(d, motion, sensor)
        try:
            ekf = legfg.run(SlipEKF(ecfg), d, prior)
        except (InvalidDataError, EstimatorFailure) as e:
            # a clean simulated stream: the EKF's failure, not the data's; the run's EKF
            # columns are not finite (as a failed smoother's), the sweep goes on
            ekf, ekf_error = None, f"{type(e).__name__}: {e}"
        else:
            ekf_error = None
        es_ekf, nees_ekf = ((float("inf"), float("inf")) if ekf is None else _es_nees_of(
            d, dict(zip(ekf.frame_index.tolist(), ekf.estimates))))
        base = {"run": i, "freq_hz": cfg.freq_hz, "k": cfg.k, "es_ekf": es_ekf,
                "nees_ekf": nees_ekf, "ekf_error": ekf_error}
        # the stance frames: the EKF's phases (the smoother's own if the EKF failed)
        st = None if ekf is None else _stance_frames(ekf)
        for lag in lags:
            sm = slip_smoother(ecfg, lag=lag * d.meta["stride_period"], model_error=me,
                               relinearize_threshold=1e-2, relinearize_skip=10)
            try:
                res = legfg.run(sm, d, prior)
                on, nees_on = _es_nees_of(d, dict(zip(res.frame_index.tolist(), res.estimates)))
                lagged, nees_lag = _es_nees_of(d, sm.finish())
                w = res.wall_time
                st_lag = st if st is not None else _stance_frames(res)
            except RuntimeError:
                on = lagged = nees_on = nees_lag = float("inf")
                w = np.full(len(d.frames), np.nan)
                st_lag = np.zeros(len(d.frames), dtype=bool) if st is None else st
            rows.append({**base, "lag_strides": lag, "es_online": on, "es_smoothed": lagged,
                         "nees_online": nees_on, "nees_smoothed": nees_lag,
                         "us_median": 1e6 * float(np.median(w)),
                         "us_mean": 1e6 * float(np.mean(w)),
                         "us_stance_median": (1e6 * float(np.median(w[st_lag]))
                                              if st_lag.any() else float("nan")),
                         "recoveries": int(sm.stats.get("recoveries", 0))})
    return rows


def run_length_speed(motion, sensor, strides=(10, 100), freq_hz=100.0, lag=1.0, seed=0):
    """Time per sample for one scenario simulated with 10 and 100 strides."""
    from legfg.problems.slip_hopper import SlipHopperConfig, simulate
    from legfg.smoothers.slip import slip_smoother

    out = []
    for n in strides:
        d = simulate(SlipHopperConfig(freq_hz=freq_hz, n_steps=n), np.random.default_rng(seed))
        ecfg, prior, me = _config(d, motion, sensor)
        sm = slip_smoother(ecfg, lag=lag * d.meta["stride_period"], model_error=me,
                           relinearize_threshold=1e-2, relinearize_skip=10)
        res = legfg.run(sm, d, prior)
        w = res.wall_time
        sample_s = d.meta["T"] * RHO0_TIME_S
        out.append({"strides": n, "frames": len(d.frames), "us_median": 1e6 * np.median(w),
                    "us_mean": 1e6 * np.mean(w), "us_p95": 1e6 * np.percentile(w, 95),
                    "us_last_stride_median": 1e6 * np.median(w[-len(w) // n:]),
                    "realtime_factor": sample_s * len(w) / w.sum()})
    return out


def _lag_task(items, seed, motion, sensor, lags, use_cache):
    t0 = time.perf_counter()
    rows = evaluate(items, seed, motion, sensor, lags, use_cache)
    return rows, {"core_s": time.perf_counter() - t0}


def parse_lags(text: str | None) -> list[float]:
    """``--lags``: lags in strides, comma-separated (default ``0.25,0.5,1,2``), each a
    finite number > 0 given once, else a typed error naming the option and the value."""
    import math

    out = []
    for item in ("0.25,0.5,1,2" if text is None else text).split(","):
        try:
            v = float(item)
        except ValueError:
            v = math.nan
        if not (math.isfinite(v) and v > 0):
            raise InvalidParameterError(f"each lag must be a number of strides > 0, got "
                                        f"{item.strip()!r} in {text!r}", field="lags")
        if v in out:
            raise InvalidParameterError(f"lag {item.strip()!r} given twice in {text!r}",
                                        field="lags")
        out.append(v)
    return out


def main(args) -> int:
    from functools import partial

    from legfg.bench.store import ResultStore
    from legfg.bench.sweep import run_suite_tasks

    runs, seed = args.runs, args.seed
    pairs = parse_pairs(args.pairs or "AAM-ESMt")
    if len(pairs) != 1:  # (one pair per sweep: its report and store are per pair)
        raise InvalidParameterError(f"slip-lag sweeps one pair, got {args.pairs!r}; run it "
                                    f"once per pair with its own --out", field="pairs")
    (motion, sensor), = pairs
    lags = parse_lags(args.lags)
    out = Path(args.out or "bench-out/slip-lag")
    cfgs = scenarios(runs, seed, parse_overrides(args.scenario))
    store = ResultStore(out, "slip-lag")
    t0 = time.perf_counter()
    # one run per task: a smoother run takes seconds, so the per-task overhead is small
    tasks = [[(i, c)] for i, c in enumerate(cfgs)]
    payloads = [{"task": "slip-lag", "seed": seed, "motion": motion,
                 "sensor": sensor, "lags": lags, "run": i, "config": asdict(c)}
                for i, c in enumerate(cfgs)]
    fn = partial(_lag_task, seed=seed, motion=motion, sensor=sensor, lags=lags,
                 use_cache=not args.no_cache)
    keys, stats, workers = run_suite_tasks(args, store, fn, tasks, payloads, "slip-lag")
    wall = time.perf_counter() - t0
    speed = [] if args.no_anchor else run_length_speed(motion, sensor)
    info = {"suite": "slip-lag", "keys": keys, "runs": runs, "seed": seed, "motion": motion,
            "sensor": sensor, "lags": lags, "wall_s": wall, "workers": workers,
            "tasks_computed": stats.computed, "tasks_reused": stats.reused,
            "run_length": speed,
            "command": args.command or f"legfg bench slip-lag --runs {runs} --seed {seed}"}
    store.record_run(info)
    md = write_report(out, store.frame(keys), info)
    print(md)
    print(f"\nwrote {out}/summary.json, runs.parquet, slip-lag.md ({stats.computed} task(s) "
          f"computed, {stats.reused} reused)", file=sys.stderr)
    return 0


def write_report(out: Path, df: pd.DataFrame, info: dict) -> str:
    """summary.json, runs.parquet and slip-lag.md of a finished sweep (no computing)."""
    out.mkdir(parents=True, exist_ok=True)
    df = df.sort_values(["lag_strides", "run"]).reset_index(drop=True)
    for col in ("nees_ekf", "nees_online", "nees_smoothed"):  # rows stored without them
        if col not in df:
            df[col] = np.nan
    df_all, (df, bad) = df, split_infeasible(df)
    left_out = infeasible_note(bad, info["runs"])  # raises if every run is infeasible
    with_infeasible_columns(df_all).to_parquet(out / "runs.parquet", index=False)
    n_bad = int(bad.run.nunique()) if len(bad) else 0
    df["band"] = freq_bands(df.freq_hz)
    summary = []
    for (lag, band), g in df.groupby(["lag_strides", "band"], observed=True):
        fin = g[np.isfinite(g.es_smoothed) & np.isfinite(g.es_online)]
        ekf = fin[np.isfinite(fin.es_ekf)]  # a run whose EKF failed: not in its means
        summary.append({"lag_strides": lag, "freq_band_hz": str(band), "runs": int(len(g)),
                        "ekf_failed_runs": int(len(fin) - len(ekf)),
                        "es_ekf_mean": float(ekf.es_ekf.mean()),
                        "es_online_mean": float(fin.es_online.mean()),
                        "es_smoothed_mean": float(fin.es_smoothed.mean()),
                        "online_beats_ekf_pct": 100 * float((fin.es_online < fin.es_ekf).mean()),
                        # mean over the finite runs of each run's mean NEES (4-dim state),
                        # with the 95 % band of that average for as many runs
                        "nees_ekf_mean": float(ekf.nees_ekf.mean()),
                        "nees_online_mean": float(fin.nees_online.mean()),
                        "nees_smoothed_mean": float(fin.nees_smoothed.mean()),
                        "nees_band": list(nees_band(4, len(fin))) if len(fin) else None,
                        "us_per_sample_median": float(g.us_median.median()),
                        "us_per_sample_mean": float(g.us_mean.mean()),
                        "us_per_stance_sample_median": float(g.us_stance_median.median()),
                        "nonfinite_runs": int(len(g) - len(fin)),
                        "runs_infeasible": n_bad})
    speed = info.get("run_length") or []
    (out / "summary.json").write_text(summary_json({"rows": summary, "run_length": speed},
                                                 indent=2))
    md = [f"# slip-lag ({info['motion']} + {info['sensor']})", "",
          f"Command: `{info['command']}`  ",
          f"Wall time: {info['wall_s']:.1f} s on {info['workers']} worker(s); "
          f"{info['runs']} runs, lags {info['lags']} strides"
          + (f" ({info['tasks_reused']} runs read back from the store)"
             if info.get("tasks_reused") else "") + ".",
          *([""] + left_out[:-1] if left_out else []),
          "", "| lag [strides] | f band [Hz] | runs | Es EKF | Es online | Es smoothed "
          "| online beats EKF | NEES EKF | NEES online | NEES smoothed | 95 % band "
          "| µs/sample median | µs/sample mean | µs/stance sample median |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in summary:
        band = ("" if r["nees_band"] is None else
                f"[{r['nees_band'][0]:.2f}, {r['nees_band'][1]:.2f}]")
        md.append(f"| {r['lag_strides']:g} | {r['freq_band_hz']} | {r['runs']} "
                  f"| {r['es_ekf_mean']:.2f} | {r['es_online_mean']:.2f} "
                  f"| {r['es_smoothed_mean']:.2f} | {r['online_beats_ekf_pct']:.0f} % "
                  f"| {r['nees_ekf_mean']:.3g} | {r['nees_online_mean']:.3g} "
                  f"| {r['nees_smoothed_mean']:.3g} | {band} "
                  f"| {r['us_per_sample_median']:.0f} | {r['us_per_sample_mean']:.0f} "
                  f"| {r['us_per_stance_sample_median']:.0f} |")
    failed = sum(r["ekf_failed_runs"] for r in summary)
    if failed:
        md += ["", f"The EKF failed on {failed} run-lag row(s) of finite smoother runs "
               f"(`ekf_error` in runs.parquet): left out of its Es and NEES columns, and "
               f"counted as beaten by the smoother."]
    if speed:
        md += ["", "Run length (one scenario, 100 Hz, lag 1 stride; real-time factor with "
               "rho0 = 1 m, one time unit = 0.319 s):", "",
               "| strides | frames | µs/sample median | mean | p95 | last stride median "
               "| real-time factor |", "|---|---|---|---|---|---|---|"]
        for r in speed:
            md.append(f"| {r['strides']} | {r['frames']} | {r['us_median']:.0f} "
                      f"| {r['us_mean']:.0f} | {r['us_p95']:.0f} "
                      f"| {r['us_last_stride_median']:.0f} | {r['realtime_factor']:.1f} |")
    text = "\n".join(md)
    (out / "slip-lag.md").write_text(text + "\n")
    return text


def report_from_store(store, tables: bool = True, plots: bool = True) -> int:
    """Rewrite the newest command's tables (this suite draws no figures)."""
    from legfg.bench.sweep import report_tables

    return report_tables(store, write_report, "slip-lag.md", tables)
