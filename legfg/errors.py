"""Typed errors.  Every invalid input raises one of these, naming the frame index or field."""

from __future__ import annotations


class LegfgError(Exception):
    """Base class of every error legfg raises on purpose."""


class InvalidDataError(LegfgError, ValueError):
    """A dataset or frame is malformed (non-finite value, bad time order, wrong shape, ...)."""

    def __init__(self, message: str, *, index: int | None = None, field: str | None = None):
        where = []
        if index is not None:
            where.append(f"frame {index}")
        if field is not None:
            where.append(f"field {field!r}")
        prefix = f"[{', '.join(where)}] " if where else ""
        super().__init__(prefix + message)
        self.index = index
        self.field = field
        self.detail = message  # without the location prefix


class InvalidParameterError(LegfgError, ValueError):
    """A model, problem or estimator parameter is outside its physical domain."""

    def __init__(self, message: str, *, field: str | None = None):
        super().__init__(f"[parameter {field!r}] {message}" if field else message)
        self.field = field
        self.detail = message  # without the location prefix


class SimulationError(LegfgError, RuntimeError):
    """The exact simulator could not produce a valid gait (the hopper fell, no fixed point)."""


class EstimatorFailure(LegfgError, RuntimeError):
    """An estimator could not process a frame even after re-initialising itself."""

    def __init__(self, message: str, *, index: int | None = None):
        super().__init__(f"[frame {index}] {message}" if index is not None else message)
        self.index = index


class EstimatorStateError(LegfgError, RuntimeError):
    """An estimator was used out of order: ``step()`` before ``reset()``, or after
    ``finish()`` (which ends a run: ``reset()`` starts the next)."""

    def __init__(self, message: str, *, index: int | None = None):
        super().__init__(f"[frame {index}] {message}" if index is not None else message)
        self.index = index


class ExecutorError(LegfgError, RuntimeError):
    """A sweep executor could not start or lost its cluster (e.g. an unreachable scheduler)."""


class StoreError(LegfgError, RuntimeError):
    """A result store cannot be used as asked (written by an incompatible version, another
    suite, or damaged); nothing in it is changed."""


class ClippedEstimateWarning(UserWarning):
    """A non-physical estimate (e.g. a negative spring constant) was kept away from a
    consumer (a controller) by clipping or rejection; the event is also counted in the
    run's statistics."""
