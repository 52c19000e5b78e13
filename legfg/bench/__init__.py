"""Benchmark suites.  ``SUITES`` maps a suite name to ``module:function``; the function takes
the parsed command-line namespace.  This registry is the only place the core imports
problems."""

from __future__ import annotations

import importlib

SUITES = {
    "slip-table1": "legfg.bench.slip_table1:main",
    "slip-lag": "legfg.bench.slip_lag:main",
    "sweep-scaling": "legfg.bench.sweep_scaling:main",
    "faults": "legfg.bench.faults:main",
    "slip-params": "legfg.bench.slip_params:main",
    "wheeled-slip": "legfg.bench.wheeled_slip:main",
    "quadruped-odometry": "legfg.bench.quadruped_odometry:main",
    "legged-slip": "legfg.bench.legged_slip:main",
}
# suites whose results live in a result store, and their report functions
REPORTS = {
    "slip-table1": "legfg.bench.slip_table1:report_from_store",
    "slip-lag": "legfg.bench.slip_lag:report_from_store",
    "faults": "legfg.bench.faults:report_from_store",
    "slip-params": "legfg.bench.slip_params:report_from_store",
    "wheeled-slip": "legfg.bench.wheeled_slip:report_from_store",
    "quadruped-odometry": "legfg.bench.quadruped_odometry:report_from_store",
    "legged-slip": "legfg.bench.legged_slip:report_from_store",
}


def get_suite(name: str):
    from legfg.errors import InvalidParameterError

    if name not in SUITES:
        raise InvalidParameterError(f"unknown suite {name!r}; known: {sorted(SUITES)}",
                                    field="suite")
    mod, fn = SUITES[name].split(":")
    return getattr(importlib.import_module(mod), fn)


def get_report(out, tables: bool = True, plots: bool = True) -> int:
    """``legfg table DIR`` / ``legfg plot DIR``: rewrite a stored sweep's outputs."""
    from legfg.bench.store import ResultStore
    from legfg.errors import StoreError

    store = ResultStore.open_existing(out)
    if store.suite not in REPORTS:
        raise StoreError(f"suite {store.suite!r} keeps no result store to report from")
    mod, fn = REPORTS[store.suite].split(":")
    return getattr(importlib.import_module(mod), fn)(store, tables=tables, plots=plots)
