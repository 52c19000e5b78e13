"""The one way legfg builds a GTSAM factor from a model function, and the numerical check
of its Jacobians.

A residual function takes the variables' current values (numpy vectors, in key order) and
returns ``(error, [J_1, ..., J_n])``: the *unwhitened* error ``predicted - measured`` and its
analytic Jacobian with respect to each variable.  :func:`custom_factor` wraps it in a
``gtsam.CustomFactor``; GTSAM whitens with the noise model.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import gtsam
import numpy as np

Residual = Callable[[list[np.ndarray]], tuple[np.ndarray, list[np.ndarray]]]


def custom_factor(noise: gtsam.noiseModel.Base, keys: Sequence[int],
                  residual: Residual, kinds: Sequence[str] | None = None) -> gtsam.CustomFactor:
    """A ``gtsam.CustomFactor`` over the variables ``keys`` with error ``residual``.

    ``kinds``: per key, ``"vector"`` (default: a numpy vector is passed to ``residual``)
    or ``"pose3"`` (a ``gtsam.Pose3``; its Jacobian columns in gtsam's tangent order)."""
    keys = list(keys)
    kinds = ["vector"] * len(keys) if kinds is None else list(kinds)
    if len(kinds) != len(keys) or not set(kinds) <= {"vector", "pose3"}:
        raise ValueError(f"kinds must be 'vector' or 'pose3' per key, got {kinds!r}")
    getters = [(lambda v, k: v.atVector(k)) if kind == "vector" else
               (lambda v, k: v.atPose3(k)) for kind in kinds]

    def error_func(this: gtsam.CustomFactor, values: gtsam.Values, H):
        xs = [g(values, k) for g, k in zip(getters, keys)]
        e, J = residual(xs)
        if H is not None:
            for i, Ji in enumerate(J):
                H[i] = np.asarray(Ji, dtype=float)
        return np.asarray(e, dtype=float)

    return gtsam.CustomFactor(noise, keys, error_func)


def tangent_dim(values: gtsam.Values, key: int) -> int:
    """The tangent dimension of a variable: a vector's size, 6 for a Pose3 or an IMU bias,
    3 for a Rot3."""
    for getter, dim in (("atPose3", 6), ("atConstantBias", 6), ("atRot3", 3)):
        try:
            getattr(values, getter)(key)
            return dim
        except (RuntimeError, TypeError, AttributeError):
            continue
    return values.atVector(key).size


def linearize_numerically(factor: gtsam.NonlinearFactor, values: gtsam.Values,
                          delta: float = 1e-6) -> list[np.ndarray]:
    """Central-difference Jacobians of a factor's *unwhitened* error through
    ``Values.retract`` (GTSAM's ``linearizeNumerically``; vector, Pose3, Rot3 and IMU-bias
    variables)."""
    keys = list(factor.keys())
    dims = [tangent_dim(values, k) for k in keys]

    def unwhitened(v: gtsam.Values) -> np.ndarray:
        return np.asarray(factor.unwhitenedError(v), dtype=float)

    out = []
    for key, d in zip(keys, dims):
        cols = []
        for j in range(d):
            step = np.zeros(d)
            step[j] = delta
            plus, minus = gtsam.VectorValues(), gtsam.VectorValues()
            for k2, d2 in zip(keys, dims):
                plus.insert(k2, step if k2 == key else np.zeros(d2))
                minus.insert(k2, -step if k2 == key else np.zeros(d2))
            cols.append((unwhitened(values.retract(plus)) - unwhitened(values.retract(minus)))
                        / (2 * delta))
        out.append(np.stack(cols, axis=-1))
    return out


def analytic_jacobians(factor: gtsam.NonlinearFactor, values: gtsam.Values) -> list[np.ndarray]:
    """The factor's own Jacobians of the unwhitened error (its ``linearize``, un-whitened)."""
    keys = list(factor.keys())
    lin = factor.linearize(values)
    A, _ = lin.jacobian()
    # undo whitening: GTSAM's JacobianFactor holds R^-T-whitened rows (A = W J)
    e = np.asarray(factor.unwhitenedError(values))
    W = factor.noiseModel().Whiten(np.eye(e.size))
    J = np.linalg.solve(W, A)
    out, col = [], 0
    for k in keys:
        d = tangent_dim(values, k)
        out.append(J[:, col : col + d])
        col += d
    return out
