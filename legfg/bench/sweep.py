"""Run a suite's tasks through an executor and a result store: finished tasks are read
back, the rest computed and stored as they finish, with a progress bar on long sweeps."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from legfg.bench.executor import Executor
from legfg.bench.store import ResultStore

#: A sweep's progress bar appears once it has run this long [s]: short sweeps stay quiet.
PROGRESS_DELAY_S = 3.0


@dataclass
class SweepStats:
    tasks: int
    computed: int
    reused: int
    wall_s: float


def run_tasks(store: ResultStore, executor: Executor, fn: Callable[[Any], tuple[list, dict]],
              tasks: Sequence[Any], payloads: Sequence[Any], *, sizes: Sequence[int] | None = None,
              desc: str = "sweep", progress: bool | None = None,
              on_stored: Callable[[int], None] | None = None) -> tuple[list[str], SweepStats]:
    """Compute every task not yet in ``store``: ``fn(task) -> (rows, meta)``, stored under
    the content key of its payload.  Returns the tasks' keys (in task order) and counts.

    ``sizes`` (runs per task) drive the progress bar (runs done, rate, ETA), shown only on
    a terminal unless ``progress`` says otherwise, and only once the sweep has run
    :data:`PROGRESS_DELAY_S` seconds; ``on_stored(i)`` is called after task ``i`` is
    written.
    """
    from tqdm import tqdm

    t0 = time.perf_counter()
    keys = [store.key(p) for p in payloads]
    sizes = list(sizes) if sizes is not None else [1] * len(tasks)
    done = store.finished()
    todo = [i for i, k in enumerate(keys) if k not in done]
    if progress is None:
        progress = sys.stderr.isatty()
    bar = tqdm(total=sum(sizes), initial=sum(sizes) - sum(sizes[i] for i in todo), desc=desc,
               unit="run", disable=not progress, delay=PROGRESS_DELAY_S)
    try:
        for j, (rows, meta) in executor.map_unordered(fn, [tasks[i] for i in todo]):
            i = todo[j]
            store.put(keys[i], rows, meta)
            bar.update(sizes[i])
            if on_stored is not None:
                on_stored(i)
    finally:
        bar.close()
    return keys, SweepStats(len(tasks), len(todo), len(tasks) - len(todo),
                            time.perf_counter() - t0)


def run_suite_tasks(args, store: ResultStore, fn, tasks: Sequence[Any], payloads: Sequence[Any],
                    desc: str) -> tuple[list[str], SweepStats, int]:
    """:func:`run_tasks` on the executor the command line chose (``--executor``,
    ``--workers``, ``--scheduler``; a bar unless ``--quiet``): ``(keys, stats, workers)``."""
    from legfg.bench.executor import make_executor

    with make_executor(getattr(args, "executor", None) or "local", args.workers,
                       getattr(args, "scheduler", None)) as ex:
        keys, stats = run_tasks(store, ex, fn, tasks, payloads, desc=desc,
                                progress=False if args.quiet else None)
        return keys, stats, ex.workers


def report_tables(store, write_report, report_name: str, tables: bool = True) -> int:
    """``legfg table/plot`` for a suite that draws no figures: rewrite the newest command's
    outputs with ``write_report(dir, frame, info)`` (which returns the markdown)."""
    info = store.last_run()
    if tables:
        print(write_report(store.root, store.frame(info["keys"]), info))
        print(f"wrote summary.json, runs.parquet, {report_name} in {store.root} from "
              f"{len(info['keys'])} stored task(s)")
    else:
        print(f"{info['suite']} draws no figures")
    return 0


def report_tables_and_plots(store, write_report, plot, tables: bool = True,
                            plots: bool = True) -> int:
    """``legfg table/plot`` for a suite with figures: ``write_report(dir, frame, info,
    plots=...)`` rewrites the tables (and figures, if asked), ``plot(dir, frame)`` the
    figures alone."""
    info = store.last_run()
    df = store.frame(info["keys"])
    if tables:
        print(write_report(store.root, df, info, plots=plots))
    elif plots:
        from legfg.bench.store import split_infeasible

        plot(store.root, split_infeasible(df)[0])
    return 0
