"""Suite ``slip-params``: online identification of the SLIP leg's spring and damping
constants in closed loop (seed 002), every estimator on the same scenarios.

Each run draws a scenario (:func:`legfg.problems.slip_params.scenarios`: k in [25, 200],
damping ratio in [0, 0.2], apex goal, sample rate 100-250 Hz, the nominal leg 20 % off in
k and c with random signs; ``--scenario FIELD=VALUE`` overrides) and plays it in four
settings (:data:`SETTINGS`):

- ``constant`` with full-state readings (OSM) and with the event sensors (ESMt): the leg
  does not change; the question is how fast and how well it is identified;
- ``step`` (OSM): the true k and c step by +15 % and +30 % at the middle stride;
- ``sinusoid`` (OSM): sinusoidal apex goals (seed 002's dynamic tracking test).

Estimators (each drives the same deadbeat controller,
:class:`~legfg.problems.slip_params.DeadbeatController`, with its current estimate):

- ``ekf-nominal``: the SLIP EKF with the nominal leg (no identification: the reference);
- ``law-exact`` / ``law-aam``: seed 002's once-per-step adaptive law with the exact or the
  approximate analytic return map (gain 0.5);
- ``ekf-aug``: the EKF with the state augmented by [log k, c];
- ``ekf-aug-events``: the same with the events' conditions as updates (the knowledge
  ``fls`` has: what is left between them is smoothing and relinearisation);
- ``fls``: the fixed-lag smoother with leg-parameter variables (lag 1.5 strides) and the
  events' conditions as factors (the leg at rest length at touchdown, zero leg force at
  liftoff, with the scenario's ``event_time_sigma`` as the stamps' accuracy);
- ``fls-no-events``: the same without the event conditions (what they add);
- ``fls-AAM``: ``fls`` with the AAM stance model instead of RK4 (what the AAM's
  approximations cost an identification).

All but ``fls-AAM`` use the RK4 stance model; ``Q`` is calibrated on a design gait of the
*nominal* leg (what the estimator's designer can simulate), and for the estimators that
keep the nominal leg in their model (``ekf-nominal``, the laws' EKF) on gaits of legs 20 %
off as well (:func:`design_noise`, :data:`FIXED_LEG_SPREAD`). Metrics per stride ``n``: the
estimator's parameter estimate at the controller's decision for stride ``n`` (as estimated:
before the controller clips a non-physical one, which the ``clipped`` column counts)
against the true leg during it (``k_err_pct``; ``d_err_pct`` relative to the true c,
floored at 5 % of critical damping so an undamped leg has a finite figure), and the apex
reached after it against its goal (``apex_err_pct``: RMS of the relative errors of height
and speed). Outputs in ``--out``: ``summary.json`` (rows with setting, estimator,
``k_err_pct``, ``d_err_pct``, ``apex_err_pct``, ``steps_to_1pct``, ...), ``runs.parquet``
(one row per stride), ``slip-params.md`` and ``k_error_vs_stride.png``.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd

from legfg.bench.store import summary_json
from legfg.errors import InvalidParameterError, LegfgError, SimulationError

#: (setting, sensor suite, config overrides given the run's stride count)
SETTINGS = {
    "constant-OSM": ("OSM", lambda n: {}),
    "constant-ESMt": ("ESMt", lambda n: {}),
    "step-OSM": ("OSM", lambda n: {"step_stride": n // 2, "step_k": 0.15, "step_c": 0.3}),
    "sinusoid-OSM": ("OSM", lambda n: {"goal_amp_z": 0.05, "goal_amp_ydot": 0.15,
                                       "goal_period": 6.0}),
}
ESTIMATORS = ("ekf-nominal", "law-exact", "law-aam", "ekf-aug", "ekf-aug-events", "fls",
              "fls-no-events", "fls-AAM")
DEFAULT_STRIDES = 12


#: the calibration uncertainty a fixed-leg estimator's designer allows for (seed 002's
#: 20 %): its Q covers the nominal model's errors on gaits of legs this far off
FIXED_LEG_SPREAD = 0.2
#: the estimators that keep the nominal leg in their stance model between corrections
FIXED_LEG = ("ekf-nominal", "law-exact", "law-aam")


def design_noise(cfg, motion: str, seed: int, spread: float = 0.0):
    """Q of a stance model, calibrated on a noise-free gait of the *nominal* leg at the
    nominal apex goal (the design the estimator's author can simulate).

    ``spread > 0``: for an estimator whose stance model keeps the nominal leg (no leg
    variables), the second moment of the nominal model's one-step errors over gaits of
    the legs ``k (1 +- spread)``, ``c (1 +- spread)`` too (the four corners; a corner
    without a gait is left out): what a leg that far off does to its predictions.  (With
    the RK4 model's errors near 1e-7 since the bottom of the stance is integrated exactly,
    the nominal gait alone leaves such a filter trusting a wrong leg.)"""
    from legfg.bench.slip_table1 import plant_leg
    from legfg.filters.slip_ekf import calibrate_process_noise
    from legfg.problems.slip_hopper import SlipHopperConfig, simulate

    kn, cn = cfg.nominal
    legs = [(kn, cn)]
    if spread > 0:  # the legs this far off that are underdamped (the nominal one is)
        legs += [(kn * (1 + a), cn * (1 + b)) for a in (-spread, spread)
                 for b in (-spread, spread) if (cn * (1 + b))**2 < 4 * kn * (1 + a)]
    Qs = []
    for j, (k, c) in enumerate(legs):
        try:
            design = simulate(SlipHopperConfig(k=k, c=c, apex_z=cfg.apex_z,
                                               apex_ydot=cfg.apex_ydot, freq_hz=cfg.freq_hz,
                                               rho0_m=cfg.rho0_m, n_steps=3),
                              np.random.default_rng([seed, 7] if j == 0 else [seed, 7, j]))
        except SimulationError:
            if j == 0:
                raise
            continue
        leg = {**plant_leg(design), "k": kn, "c": cn}  # the nominal model on this gait
        Qs.append(calibrate_process_noise(design, motion, **leg))
    return np.mean(Qs, axis=0)


def make_estimator(name: str, cfg, sensor: str, sigma: dict, Q: dict):
    from legfg.filters import SlipEKF, SlipEKFConfig
    from legfg.filters.slip_params import AdaptiveLawEKF, AugmentedSlipEKF
    from legfg.smoothers.slip import LegParamsModel, slip_smoother

    kn, cn = cfg.nominal
    motion = "AAM" if name == "fls-AAM" else "RK4"
    q = Q["fixed"] if name in FIXED_LEG else Q[motion]
    ecfg = SlipEKFConfig(motion, sensor, k=kn, c=cn, T=cfg.T, Q=q, sigma=sigma)
    lp = LegParamsModel(kn, cn)
    if name == "ekf-nominal":
        return SlipEKF(ecfg)
    if name.startswith("law-"):
        return AdaptiveLawEKF(ecfg, name.split("-", 1)[1], gain=0.5)
    if name == "ekf-aug":
        return AugmentedSlipEKF(ecfg, lp)
    if name == "ekf-aug-events":
        return AugmentedSlipEKF(ecfg, lp, event_time_sigma=cfg.event_time_sigma)
    # about one stride (flight from an apex at the goal to a touchdown at z ~ 0.95, plus a
    # stance of half a spring period), with a margin: the lag need not be exact
    stride = 2 * np.sqrt(2 * (cfg.apex_z - 0.95)) + np.pi / np.sqrt(kn)
    events = None if name == "fls-no-events" else cfg.event_time_sigma
    return slip_smoother(ecfg, lag=1.5 * stride, leg_params=lp, event_time_sigma=events)


def evaluate_run(i: int, cfg, seed: int, estimators=ESTIMATORS, settings=tuple(SETTINGS)):
    """Rows (one per stride) of every setting x estimator for scenario ``cfg``."""
    from legfg.problems.slip_params import ClosedLoopHopper, DeadbeatController
    from legfg.runner import run_closed_loop

    rows = []
    try:
        Q = {m: design_noise(cfg, m, seed * 100003 + i) for m in ("RK4", "AAM")}
        if any(name in FIXED_LEG for name in estimators):
            Q["fixed"] = design_noise(cfg, "RK4", seed * 100003 + i, FIXED_LEG_SPREAD)
    except SimulationError as e:  # no gait for the nominal leg: the scenario is infeasible,
        # named in the report and left out of its tables (not an estimator's failure)
        return [{"run": i, "setting": s, "estimator": name, "stride": -1, "fell": False,
                 "failed": False, "infeasible": True, "error": f"design gait: {e}"[:200]}
                for s in settings for name in estimators]
    for setting in settings:
        sensor, over = SETTINGS[setting]
        scfg = dataclasses.replace(cfg, **over(cfg.n_strides))
        for name in estimators:
            plant = ClosedLoopHopper(scfg, np.random.default_rng([seed, 2, i]))
            ctl = DeadbeatController(scfg)
            est = make_estimator(name, scfg, sensor, plant.sigma, Q)
            base = {"run": i, "setting": setting, "estimator": name, "k": scfg.k,
                    "zeta": scfg.zeta, "freq_hz": scfg.freq_hz,
                    "step_stride": -1 if scfg.step_stride is None else scfg.step_stride}
            t0 = time.perf_counter()
            try:
                res = run_closed_loop(est, plant, ctl, plant.prior(), scfg.n_strides)
            except LegfgError as e:  # reported: the estimator did not complete
                rows.append({**base, "stride": -1, "fell": False, "failed": True,
                             "error": f"{type(e).__name__}: {e}"[:200]})
                continue
            wall = time.perf_counter() - t0
            stats = res.result.stats
            clipped = int(ctl.stats["clipped"]) + int(stats.get("clipped", 0))
            for n, s in enumerate(plant.strides):
                p = res.decisions[n].params
                k_hat, c_hat = (scfg.nominal if p is None else (p["k"], p["c"]))
                k_sd = np.nan if p is None else p.std("k")
                c_sd = np.nan if p is None else p.std("c")
                d_ref = max(s.c, 0.1 * np.sqrt(s.k))
                rel = (s.apex - s.goal) / s.goal
                rows.append({**base, "stride": n, "fell": False, "failed": False, "error": "",
                             "k_true": s.k, "c_true": s.c, "k_hat": k_hat, "c_hat": c_hat,
                             "k_std": k_sd, "c_std": c_sd,
                             "k_err_pct": 100 * (k_hat - s.k) / s.k,
                             "d_err_pct": 100 * (c_hat - s.c) / d_ref,
                             "apex_err_pct": 100 * float(np.sqrt(np.mean(rel**2))),
                             "clipped": clipped, "recoveries": int(stats.get("recoveries", 0)),
                             "s": wall})
            if res.fell is not None:
                rows.append({**base, "stride": res.fell, "fell": True, "failed": False,
                             "error": res.fall_reason[:200]})
            if res.failed is not None:
                rows.append({**base, "stride": res.failed, "fell": False, "failed": True,
                             "error": res.failure[:200]})
    return rows


def _task(items, seed):
    t0 = time.perf_counter()
    rows = [r for i, cfg in items for r in evaluate_run(i, cfg, seed)]
    return rows, {"core_s": time.perf_counter() - t0}


def _steps_to(err: np.ndarray, tol: float) -> float:
    """The first stride from which ``|err| <= tol`` for every later stride (inf: never)."""
    ok = np.abs(err) <= tol
    if not ok[-1]:
        return float("inf")
    bad = np.nonzero(~ok)[0]
    return float(bad[-1] + 1) if bad.size else 0.0


def summarize(df: pd.DataFrame) -> list[dict]:
    out = []
    df = df.assign(failed=df.failed.fillna(False).astype(bool) if "failed" in df else False,
                   fell=df.fell.astype(bool))
    done = (df.stride >= 0) & ~df.fell & ~df.failed
    ok = df[done] if "k_err_pct" in df else df.iloc[:0]
    for (setting, est), g in df.groupby(["setting", "estimator"], sort=False):
        runs = sorted(g.run.unique())
        fell = {int(r) for r in g[g.fell].run}
        failed = {int(r) for r in g[g.failed].run}
        s = ok[(ok.setting == setting) & (ok.estimator == est)]
        head = {"setting": setting, "estimator": est, "runs": len(runs),
                "fell_pct": 100 * len(fell) / len(runs),
                "failed_pct": 100 * len(failed) / len(runs)}
        if s.empty:
            out.append({**head, "k_err_pct": np.inf, "d_err_pct": np.inf,
                        "apex_err_pct": np.inf, "steps_to_1pct": np.inf})
            continue
        n_str = int(s.stride.max()) + 1
        late = s[s.stride >= n_str // 2]
        steps, k5, d5 = [], [], []
        for run in runs:  # a run that fell or failed counts as never (inf)
            r = s[s.run == run].sort_values("stride")
            at5 = r[r.stride == min(5, n_str - 1)]
            if int(run) in fell | failed or r.empty:
                steps.append(np.inf)
            else:
                steps.append(max(_steps_to(r.k_err_pct.to_numpy(), 1.0),
                                 _steps_to(r.d_err_pct.to_numpy(), 1.0)))
            k5.append(float(np.abs(at5.k_err_pct).iloc[0]) if len(at5) else np.inf)
            d5.append(float(np.abs(at5.d_err_pct).iloc[0]) if len(at5) else np.inf)
        kz = (s.k_hat - s.k_true).abs() / s.k_std
        row = {
            **head,
            "k_err_pct": float(np.abs(late.k_err_pct).mean()),
            "d_err_pct": float(np.abs(late.d_err_pct).mean()),
            "apex_err_pct": float(late.apex_err_pct.mean()),
            "steps_to_1pct": float(np.median(steps)),
            "reached_1pct_pct": 100 * float(np.isfinite(steps).mean()),
            "k_err_at_5_pct": float(np.mean(k5)),
            "d_err_at_5_pct": float(np.mean(d5)),
            "k_within_1pct_at_5_pct": 100 * float((np.array(k5) <= 1).mean()),
            "kd_within_1pct_at_5_pct": 100 * float(((np.array(k5) <= 1)
                                                     & (np.array(d5) <= 1)).mean()),
            "steps_within_5_pct": 100 * float((np.array(steps) <= 5).mean()),
            "k_rel_std_pct": float((100 * s.k_std / s.k_hat)[late.index].mean())
            if np.isfinite(s.k_std).any() else np.nan,
            "k_within_2sd_pct": 100 * float((kz[np.isfinite(kz)] <= 2).mean())
            if np.isfinite(kz).any() else np.nan,
            # d's own sigma on the error's scale (relative to c, floored as d_err_pct)
            "d_rel_std_pct": float((100 * s.c_std / np.maximum(s.c_true, 0.1 * np.sqrt(
                s.k_true)))[late.index].mean()) if np.isfinite(s.c_std).any() else np.nan,
            "clipped_mean": float(s.groupby("run").clipped.first().mean()),
        }
        if setting.startswith("step"):
            step = int(s.step_stride.iloc[0]) if "step_stride" in s else n_str // 2
            after = s[(s.stride > step) & (s.stride <= step + 3)]
            row["k_err_after_step_pct"] = float(np.abs(after.k_err_pct).mean())
            row["k_err_end_pct"] = float(np.abs(s[s.stride >= n_str - 2].k_err_pct).mean())
        out.append(row)
    return out


def _fmt(v, digits=2):
    if v is None or (isinstance(v, float) and np.isnan(v)):
        return "-"
    if isinstance(v, float) and np.isinf(v):
        return "never"
    return f"{v:.{digits}f}"


def markdown(summary: list[dict], info: dict) -> str:
    md = ["# slip-params: identifying the leg's spring and damping in closed loop (seed 002)",
          "", f"Command: `{info['command']}`  ",
          f"Wall time: {info['wall_s']:.1f} s on {info['workers']} worker(s); "
          f"{info['runs']} runs, {info['strides']} strides each, scenario "
          f"{info['scenario']}" + (f" ({info['tasks_reused']} runs read back from the store)"
                                   if info.get("tasks_reused") else "") + ".", "",
          "`fell`: runs in which the hopper fell or no control could be found; `failed`: "
          "the estimator gave up (EstimatorFailure); such runs count as never reaching 1 %.  "
          "Errors over the second half of the strides (steady state); `k at 5`: mean |k "
          "error| of the estimate used for stride 5 (`d at 5` likewise; `k, d <= 1 % at 5`: "
          "runs with both within 1 % there); `steps to 1 %`: median over runs of the "
          "first stride from which both k and d stay within 1 % (`reached`: runs where they "
          "do by the end; `by 5`: runs where they do from stride 5 or earlier); `k sd`, `d "
          "sd`: the estimator's own sigmas of k and c on the errors' scales (steady state); "
          "`k in 2 sd`: strides where the k error is within two of its sigmas."
          + (f"  **With {info['strides']} strides per run, `at 5` is at stride "
             f"{info['strides'] - 1}, the last.**" if info["strides"] < 6 else ""), "",
          "| setting | estimator | runs | fell | failed | k err % | d err % | apex err % "
          "| k at 5 % | d at 5 % | k <= 1 % at 5 | k, d <= 1 % at 5 | steps to 1 % | by 5 "
          "| reached | k sd % | d sd % | k in 2 sd | clipped |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in summary:
        md.append(
            f"| {r['setting']} | {r['estimator']} | {r['runs']} | {r['fell_pct']:.0f} % "
            f"| {r['failed_pct']:.0f} % "
            f"| {_fmt(r['k_err_pct'])} | {_fmt(r['d_err_pct'])} | {_fmt(r['apex_err_pct'])} "
            f"| {_fmt(r.get('k_err_at_5_pct'))} | {_fmt(r.get('d_err_at_5_pct'))} "
            f"| {_fmt(r.get('k_within_1pct_at_5_pct'), 0)} % "
            f"| {_fmt(r.get('kd_within_1pct_at_5_pct'), 0)} % "
            f"| {_fmt(r['steps_to_1pct'], 1)} | {_fmt(r.get('steps_within_5_pct'), 0)} % "
            f"| {_fmt(r.get('reached_1pct_pct'), 0)} % "
            f"| {_fmt(r.get('k_rel_std_pct'))} | {_fmt(r.get('d_rel_std_pct'))} "
            f"| {_fmt(r.get('k_within_2sd_pct'), 0)} % "
            f"| {_fmt(r.get('clipped_mean'), 1)} |")
    steps = [r for r in summary if "k_err_after_step_pct" in r]
    if steps:
        md += ["", "Step change (true k +15 %, c +30 % at the middle stride): mean |k error| "
               "over the three strides after it and over the last two.", "",
               "| estimator | k err after step % | k err at the end % |", "|---|---|---|"]
        for r in steps:
            md.append(f"| {r['estimator']} | {_fmt(r['k_err_after_step_pct'])} "
                      f"| {_fmt(r['k_err_end_pct'])} |")
    return "\n".join(md)


K_BANDS = ((25.0, 80.0), (80.0, 140.0), (140.0, 200.0))
ZETA_BANDS = ((0.0, 0.1), (0.1, 0.2))


def band_table(df: pd.DataFrame, setting: str = "constant-OSM") -> list[str]:
    """Markdown: mean |k| and |d| error of the estimate used for stride 5 (or the last),
    per estimator, by band of the true k and damping ratio (runs that fell or failed are
    left out here; the main table counts them)."""
    bad = df.fell.astype(bool) | (df.failed.fillna(False).astype(bool) if "failed" in df
                                  else False)
    s = df[(df.setting == setting) & (df.stride >= 0) & ~bad]
    if s.empty or "k_err_pct" not in s:
        return []
    at = s[s.stride == min(5, int(s.stride.max()))].reset_index(drop=True)
    bands = [(f"k {a:.0f}-{b:.0f}", "k", a, b) for a, b in K_BANDS]
    bands += [(f"zeta {a:.1f}-{b:.1f}", "zeta", a, b) for a, b in ZETA_BANDS]
    md = ["", f"By band ({setting}, the estimate used for stride 5): mean |k error| % / mean "
          "|d error| %, then the largest of each (runs in the band).", "",
          "| estimator | " + " | ".join(name for name, *_ in bands) + " |",
          "|---|" + "---|" * len(bands)]
    for est, g in at.groupby("estimator", sort=False):
        cells = []
        for _, col, lo, hi in bands:
            x = g[(g[col] >= lo) & (g[col] <= hi)]
            k, d = x.k_err_pct.abs(), x.d_err_pct.abs()
            cells.append(f"{k.mean():.2f} / {d.mean():.2f}, max {k.max():.2f} / {d.max():.2f} "
                         f"({len(x)})" if len(x) else "-")
        md.append(f"| {est} | " + " | ".join(cells) + " |")
    return md


def plot(out: Path, df: pd.DataFrame) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bad = df.fell.astype(bool) | (df.failed.fillna(False).astype(bool) if "failed" in df
                                  else False)
    ok = df[(df.stride >= 0) & ~bad]
    settings = list(dict.fromkeys(ok.setting))
    fig, axes = plt.subplots(2, len(settings), figsize=(4 * len(settings), 6), squeeze=False)
    for j, setting in enumerate(settings):
        s = ok[ok.setting == setting]
        for est, g in s.groupby("estimator", sort=False):
            m = g.groupby("stride")
            axes[0, j].semilogy(m.k_err_pct.apply(lambda v: np.median(np.abs(v))), label=est)
            axes[1, j].semilogy(m.apex_err_pct.median(), label=est)
        axes[0, j].set_title(setting)
        axes[0, j].axhline(1.0, color="k", lw=0.5, ls="--")
        axes[1, j].set_xlabel("stride")
    axes[0, 0].set_ylabel("median |k error| %")
    axes[1, 0].set_ylabel("median apex error %")
    axes[0, -1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "k_error_vs_stride.png", dpi=110)
    plt.close(fig)


def infeasible_runs(df: pd.DataFrame) -> dict[int, str]:
    """``{run: reason}`` of the scenarios with no design gait for the nominal leg."""
    if "infeasible" not in df:
        return {}
    bad = df[df.infeasible.fillna(False).astype(bool)]
    return {int(r): str(e) for r, e in bad.groupby("run").error.first().items()}


def write_report(out: Path, df: pd.DataFrame, info: dict, plots: bool = True) -> str:
    out.mkdir(parents=True, exist_ok=True)
    df.to_parquet(out / "runs.parquet", index=False)
    skipped = infeasible_runs(df)
    if skipped:
        df = df[~df.run.isin(list(skipped))]
    summary = summarize(df)
    (out / "summary.json").write_text(summary_json(
        {"rows": summary, "info": {**{k: v for k, v in info.items() if k != "keys"},
                                   "infeasible_runs": skipped}},
        indent=2, default=str))
    note = ([f"Left out: {len(skipped)} scenario(s) with no gait for the nominal leg "
             f"(infeasible, not an estimator's failure): "
             + "; ".join(f"run {r}: {e}" for r, e in sorted(skipped.items())[:5])
             + (" ..." if len(skipped) > 5 else ""), ""] if skipped else [])
    text = "\n".join([markdown(summary, info), *note, *band_table(df),
                      *band_table(df, "constant-ESMt")])
    (out / "slip-params.md").write_text(text + "\n")
    if plots and "k_err_pct" in df:
        plot(out, df)
    return text


def check_settings(cfgs) -> None:
    """Every setting's overrides applied to every scenario, so that a scenario a setting
    makes invalid (``apex_z=1.05`` with the sinusoid's goal amplitude 0.05) is a typed
    error naming the setting, the run and the field, before any work."""
    for i, cfg in enumerate(cfgs):
        for name, (_, over) in SETTINGS.items():
            o = over(cfg.n_strides)
            try:
                dataclasses.replace(cfg, **o)
            except InvalidParameterError as e:
                sets = ", ".join(f"{k}={v:g}" for k, v in o.items())
                msg = str(e).removeprefix(f"[parameter {e.field!r}] ")
                # a change of the leg the setting owns (its step) cannot be changed from
                # the command line: one that over-damps the leg asks for a lower zeta
                leg = e.field in o and e.field in ("step_k", "step_c", "drift_k", "drift_c")
                field = "zeta" if leg else e.field
                raise InvalidParameterError(
                    f"setting {name!r} (it sets {sets}) makes run {i}'s scenario invalid: "
                    f"{msg}", field=field) from None


def main(args) -> int:
    from functools import partial

    from legfg.bench.slip_table1 import parse_overrides
    from legfg.bench.store import ResultStore
    from legfg.bench.sweep import run_suite_tasks
    from legfg.problems.slip_params import SlipParamsConfig, scenarios

    runs, seed = args.runs, args.seed
    owned = {k: name for name, (_, o) in SETTINGS.items() for k in o(DEFAULT_STRIDES)}
    refused = {k: f"set by the suite's setting {name!r} (and off in the others): the "
                  f"suite plays every scenario in each of {', '.join(SETTINGS)}"
               for k, name in owned.items()}
    over = {"n_strides": DEFAULT_STRIDES,
            **parse_overrides(args.scenario, SlipParamsConfig, refused=refused)}
    cfgs = scenarios(runs, np.random.default_rng([seed, 0]), **over)
    check_settings(cfgs)  # before any work
    out = Path(args.out or "bench-out/slip-params")
    store = ResultStore(out, "slip-params")
    t0 = time.perf_counter()
    tasks = [[(i, c)] for i, c in enumerate(cfgs)]
    payloads = [{"task": "slip-params", "seed": seed, "run": i, "config": asdict(c),
                 "settings": list(SETTINGS), "estimators": list(ESTIMATORS)}
                for i, c in enumerate(cfgs)]
    keys, stats, workers = run_suite_tasks(args, store, partial(_task, seed=seed), tasks,
                                           payloads, "slip-params")
    frame = store.frame(keys)
    skipped = infeasible_runs(frame)
    if len(skipped) == runs:  # nothing to report (the results stay stored)
        r, e = min(skipped.items())
        raise SimulationError(f"every run of the sweep ({runs}) is infeasible; run {r}: {e}")
    info = {"suite": "slip-params", "keys": keys, "runs": runs, "seed": seed,
            "strides": over["n_strides"],
            "scenario": {k: list(v) if isinstance(v, tuple) else v for k, v in over.items()},
            "wall_s": time.perf_counter() - t0, "workers": workers,
            "tasks_computed": stats.computed, "tasks_reused": stats.reused,
            "command": args.command or f"legfg bench slip-params --runs {runs} --seed {seed}"}
    store.record_run(info)
    print(write_report(out, frame, info))
    print(f"\nwrote {out}/summary.json, runs.parquet, slip-params.md ({stats.computed} "
          f"task(s) computed, {stats.reused} reused)", file=sys.stderr)
    return 0


def report_from_store(store, tables: bool = True, plots: bool = True) -> int:
    from legfg.bench.sweep import report_tables_and_plots

    return report_tables_and_plots(store, write_report, plot, tables, plots)
