"""Fixed-lag smoothers: gtsam's IncrementalFixedLagSmoother / BatchFixedLagSmoother fed by a
graph builder that turns the Frame stream into variables and factors."""

from legfg.smoothers.fixed_lag import FixedLagSmoother, GraphUpdate
from legfg.smoothers.linear import LinearGaussianBuilder

__all__ = ["FixedLagSmoother", "GraphUpdate", "LinearGaussianBuilder"]
