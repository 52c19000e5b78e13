"""Benchmark suites.  ``SUITES`` maps a suite name to ``module:function``; the function takes
the parsed command-line namespace.  This registry is the only place the core imports
problems."""

from __future__ import annotations

import importlib

SUITES = {
    "slip-table1": "legfg.bench.slip_table1:main",
    "slip-lag": "legfg.bench.slip_lag:main",
}


def get_suite(name: str):
    from legfg.errors import InvalidParameterError

    if name not in SUITES:
        raise InvalidParameterError(f"unknown suite {name!r}; known: {sorted(SUITES)}",
                                    field="suite")
    mod, fn = SUITES[name].split(":")
    return getattr(importlib.import_module(mod), fn)
