"""GTSAM keys: the only place keys are made (never literal integers or ``int(1000*t)``).

A SLIP smoother has one state variable per sample or event, numbered in time order, and
parameter variables (spring, damping) per identification window.
"""

from __future__ import annotations

import gtsam

STATE = "x"  # a SLIP state (stance or flight chart), by its index in the stream
PARAM = "p"  # model parameters, by window index
MODEL_ERROR = "b"  # a motion model's error (bias) variable, by index


def state_key(k: int) -> int:
    """Key of the ``k``-th state variable."""
    if k < 0:
        raise ValueError(f"state index must be >= 0, got {k}")
    return gtsam.symbol(STATE, k)


def param_key(k: int) -> int:
    """Key of the ``k``-th parameter variable."""
    if k < 0:
        raise ValueError(f"parameter index must be >= 0, got {k}")
    return gtsam.symbol(PARAM, k)


def model_error_key(k: int) -> int:
    """Key of the ``k``-th model-error (bias) variable."""
    if k < 0:
        raise ValueError(f"model-error index must be >= 0, got {k}")
    return gtsam.symbol(MODEL_ERROR, k)


def describe(key: int) -> str:
    """Human-readable form of a key, e.g. ``'x12'``."""
    s = gtsam.Symbol(key)
    return f"{chr(s.chr())}{s.index()}"
