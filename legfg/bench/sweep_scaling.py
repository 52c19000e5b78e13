"""Suite ``sweep-scaling``: throughput of the sweep executors with 1 and 2 workers.

The same slip-table1 EKF tasks (``--runs`` runs per pair in ``--chunk``-run tasks, datasets
read from the cache, which a first untimed pass fills) run on the ``local`` and the
``dask`` executor with one and two workers.  Reported per executor: runs per second, the
parallel efficiency ``throughput(2) / (2 throughput(1))``, and the per-task overhead, the
wall time of a no-op task round trip (submit, run, return) measured on the same executor.
Executors and their workers are started outside the timed part (a LocalCluster takes
about a second to start); the local executor runs a one-process pool for one worker (not
in-process), so both worker counts pay the same pickling costs.

The machine may be shared and its speed drifts: each configuration is timed ``--repeat``
times (default 3), the trials interleaved over the configurations so a slow spell hits
all of them, and the median wall time is reported with every trial's efficiency.  The
time spent inside the tasks per run is reported too: when it rises with two workers, the
loss is contention for the machine (memory bus, shared caches), not the executor.  The
machine's own ceiling is measured in the same run: 8 tasks of plain batched NumPy (the
shape of the EKF's work, no data, no store) on a one- and a two-process pool
(``machine.json``).
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from functools import partial
from pathlib import Path

import numpy as np

from legfg.bench.executor import LocalExecutor, make_executor
from legfg.bench.slip_table1 import _chunk_task, plan
from legfg.bench.store import summary_json


def _noop(task):
    return [], {}


def _probe(n_iter: int) -> float:
    """The machine's own ceiling: batched 4x4 covariance propagations (the shape of the
    batched EKF's work) with no data, no store and no executor work to speak of."""
    rng = np.random.default_rng(0)
    F = np.eye(4) + 0.01 * rng.standard_normal((50, 4, 4))
    P = np.tile(np.eye(4), (50, 1, 1))
    Q = 1e-3 * np.eye(4)
    for _ in range(n_iter):
        P = F @ P @ np.swapaxes(F, -1, -2) + Q
        P = 0.5 * (P + np.swapaxes(P, -1, -2)) / np.trace(P, axis1=-2, axis2=-1)[:, None, None]
    return float(P.sum())


def _probe_trial(workers: int, n_tasks: int = 8, n_iter: int = 40000) -> float:
    """Wall time of ``n_tasks`` probe tasks on a ``workers``-process pool (started and
    warmed up outside the timing)."""
    with LocalExecutor(workers, in_process=False) as ex:
        list(ex.map_unordered(_probe, [10] * workers))
        t0 = time.perf_counter()
        list(ex.map_unordered(_probe, [n_iter] * n_tasks))
        return time.perf_counter() - t0


def _trial(name: str, workers: int, fn, tasks) -> dict:
    """One timed pass of ``tasks`` on a freshly started executor (start-up and a warm-up
    outside the timing), and the no-op task round trip on the same executor."""
    # a one-process pool, not in-process, so 1 and 2 workers pay the same costs
    ex = LocalExecutor(workers, in_process=False) if name == "local" else \
        make_executor(name, workers)
    with ex:
        list(ex.map_unordered(_noop, [None] * 2))  # warm the workers up
        n_noop = 200
        t0 = time.perf_counter()
        list(ex.map_unordered(_noop, [None] * n_noop))
        overhead = (time.perf_counter() - t0) / n_noop
        t0 = time.perf_counter()
        core = sum(m["t_gen"] + m["t_ekf"] for _, (r, m) in ex.map_unordered(fn, tasks))
        wall = time.perf_counter() - t0
    return {"wall_s": wall, "core_s": core, "overhead_ms": 1e3 * overhead}


def main(args) -> int:
    out = Path(args.out or "bench-out/sweep-scaling")
    out.mkdir(parents=True, exist_ok=True)
    args.estimators = args.estimators or "ekf"
    executors = ["local", "dask"] if getattr(args, "executor", "local") in (None, "local") \
        else [args.executor]
    # the same tasks for every configuration: chunked for two workers
    tasks, _, settings, chunk, _ = plan(args, 2)
    if len(tasks) < 4:
        args.chunk = max(1, -(-args.runs // 8))
        tasks, _, settings, chunk, _ = plan(args, 2)
    fn = partial(_chunk_task, settings=settings, use_cache=True)
    with make_executor("local", 2) as ex:  # fill the dataset cache, untimed
        list(ex.map_unordered(fn, tasks))
    repeat = max(1, int(getattr(args, "repeat", 1) or 1))
    configs = [(name, workers) for name in executors for workers in (1, 2)]
    trials = {c: [] for c in configs}
    probe = {1: [], 2: []}
    n_iter = min(40000, 2000 * args.runs)  # ~1 s per probe task at full size; less in tests
    for _ in range(repeat):  # interleaved, so a slow spell of the machine hits every config
        for name, workers in configs:
            trials[(name, workers)].append(_trial(name, workers, fn, tasks))
        for workers in (1, 2):
            probe[workers].append(_probe_trial(workers, n_iter=n_iter))
    # the ceiling: the same 8 probe tasks on 1 and on 2 processes, trial by trial
    ceiling = [100.0 * w1 / (2 * w2) for w1, w2 in zip(probe[1], probe[2])]
    rows = []
    for (name, workers), ts in trials.items():
        wall = statistics.median(t["wall_s"] for t in ts)
        rows.append({"executor": name, "workers": workers, "tasks": len(tasks),
                     "runs": args.runs, "trials": len(ts), "wall_s": wall,
                     "wall_s_trials": [t["wall_s"] for t in ts],
                     "task_core_s": statistics.median(t["core_s"] for t in ts),
                     "runs_per_s": args.runs / wall,
                     "per_task_overhead_ms": statistics.median(t["overhead_ms"] for t in ts)})
        print(f"{name} x{workers}: median {wall:.1f} s over {len(ts)} trial(s), "
              f"{args.runs / wall:.1f} runs/s", file=sys.stderr)
    for r in rows:
        one = next(x for x in rows if x["executor"] == r["executor"] and x["workers"] == 1)
        r["efficiency_pct"] = 100.0 * r["runs_per_s"] / (r["workers"] * one["runs_per_s"])
        # the same ratio trial by trial (trial i of N workers against trial i of one)
        r["efficiency_pct_trials"] = [100.0 * w1 / (r["workers"] * w) for w, w1 in
                                      zip(r["wall_s_trials"], one["wall_s_trials"])]
        # time inside the tasks per run: its rise with 2 workers is contention for the
        # machine (memory bus, caches), not the executor
        r["task_core_ms_per_run"] = 1e3 * r["task_core_s"] / args.runs
    machine = {"probe_wall_s_1": probe[1], "probe_wall_s_2": probe[2],
               "ceiling_efficiency_pct_trials": ceiling,
               "ceiling_efficiency_pct": statistics.median(ceiling)}
    command = args.command or f"legfg bench sweep-scaling --runs {args.runs}"
    md = ["# sweep-scaling", "", f"Command: `{command}`  ",
          f"{args.runs} runs x {len(settings['pairs'])} pairs, EKF, in {len(tasks)} tasks of "
          f"up to {chunk} runs; datasets from the cache; {repeat} timed trial(s) per row, "
          "interleaved over the rows, median reported.  Efficiency = throughput with N "
          "workers / (N x throughput with 1 worker), same executor, same run.", "",
          "| executor | workers | wall [s] (median) | runs/s | efficiency | efficiency per "
          "trial | task time per run | per-task overhead (no-op round trip) |",
          "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ok = "" if r["workers"] == 1 or r["efficiency_pct"] >= 80 else " **< 80 %**"
        per = ", ".join(f"{e:.0f}" for e in r["efficiency_pct_trials"]) + " %"
        md.append(f"| {r['executor']} | {r['workers']} | {r['wall_s']:.1f} "
                  f"| {r['runs_per_s']:.1f} | {r['efficiency_pct']:.0f} %{ok} | {per} "
                  f"| {r['task_core_ms_per_run']:.1f} ms "
                  f"| {r['per_task_overhead_ms']:.2f} ms |")
    md += ["", f"Machine ceiling (same run, no executor work): 8 tasks of batched 4x4 "
           f"covariance propagations on a 1- and a 2-process pool, efficiency "
           f"**{machine['ceiling_efficiency_pct']:.0f} %** (median; per trial "
           + ", ".join(f"{e:.0f}" for e in ceiling) + " %).  The executors' efficiency "
           "cannot exceed what two processes of plain NumPy reach on this machine."]
    text = "\n".join(md) + "\n"
    (out / "summary.json").write_text(summary_json(rows, indent=2))
    (out / "machine.json").write_text(json.dumps(machine, indent=2))
    (out / "sweep-scaling.md").write_text(text)
    print(text)
    return 0
