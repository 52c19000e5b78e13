"""legfg: legged-robot state estimation on GTSAM factor graphs."""

from legfg.errors import (
    EstimatorFailure,
    EstimatorStateError,
    ExecutorError,
    InvalidDataError,
    InvalidParameterError,
    LegfgError,
    SimulationError,
    StoreError,
)
from legfg.runner import run
from legfg.types import (
    Dataset,
    Estimator,
    Frame,
    FrameTable,
    GaussianEstimate,
    ParameterEstimate,
    RunResult,
)

__version__ = "0.1.0"

__all__ = [
    "Dataset",
    "Estimator",
    "EstimatorFailure",
    "EstimatorStateError",
    "ExecutorError",
    "Frame",
    "FrameTable",
    "GaussianEstimate",
    "ParameterEstimate",
    "InvalidDataError",
    "InvalidParameterError",
    "LegfgError",
    "RunResult",
    "SimulationError",
    "StoreError",
    "run",
]
