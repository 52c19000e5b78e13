"""Metrics of the seed papers and standard consistency measures."""

from legfg.metrics.slip import (
    ConvergenceResult,
    convergence,
    error_series,
    es,
    nees,
    nees_band,
    nll_gaussian,
)

__all__ = ["ConvergenceResult", "convergence", "error_series", "es", "nees", "nees_band",
           "nll_gaussian"]
