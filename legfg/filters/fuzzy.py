"""A first-order Sugeno fuzzy inference system and its ANFIS training (seed 004's FIS).

Each input has ``n_mf`` membership functions, each the product of two sigmoids (MATLAB's
``psigmf``): ``mu(x) = s(a1 (x - c1)) s(-a2 (x - c2))`` with ``s(u) = 1 / (1 + e^-u)``, a
soft interval ``[c1, c2]`` with edge slopes ``a1, a2``.  The rules are the full grid
(``n_mf ** n_inputs``, 27 for seed 004's 3 x 3), each with a linear consequent
``f_r(x) = p_r . x + q_r``; the output is ``sum_r w_r f_r / sum_r w_r`` with ``w_r`` the
product of the rule's memberships.

Training is ANFIS's hybrid learning (Jang 1993): for given membership functions the
consequents are the linear least-squares solution; the membership parameters are fitted
by nonlinear least squares on the training error with the consequents re-solved at every
evaluation (``scipy.optimize.least_squares``, the gradient pass of ANFIS by a
trust-region method), and the parameters with the lowest error on the separate checking
data are kept (ANFIS's guard against over-fitting).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from legfg.errors import InvalidDataError, InvalidParameterError


def _sig(u):
    return 0.5 * (1.0 + np.tanh(0.5 * u))  # 1 / (1 + e^-u) without overflow


@dataclass(frozen=True)
class SugenoFIS:
    """``mf (n_inputs, n_mf, 4)``: each membership function's ``(a1, c1, a2, c2)``;
    ``consequents (n_rules, n_inputs + 1)``: each rule's ``(p, q)``; ``scale`` and
    ``offset`` normalise the inputs (``(x - offset) / scale``) before the memberships."""

    mf: np.ndarray
    consequents: np.ndarray
    offset: np.ndarray
    scale: np.ndarray

    @property
    def n_inputs(self) -> int:
        return self.mf.shape[0]

    def firing(self, X: np.ndarray) -> np.ndarray:
        """Normalised rule firing strengths ``(n, n_rules)``."""
        return _firing(self.mf, self._norm(X))

    def _norm(self, X):
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if X.shape[1] != self.n_inputs:
            raise InvalidDataError(f"expected {self.n_inputs} inputs, got {X.shape[1]}",
                                   field="inputs")
        return (X - self.offset) / self.scale

    def __call__(self, X: np.ndarray) -> np.ndarray:
        Z = self._norm(X)
        W = _firing(self.mf, Z)
        A = _design(W, Z)
        return A @ self.consequents.reshape(-1)


def _firing(mf: np.ndarray, Z: np.ndarray) -> np.ndarray:
    a1, c1, a2, c2 = (mf[..., i] for i in range(4))  # (n_inputs, n_mf)
    M = _sig(a1[None] * (Z[:, :, None] - c1[None])) * _sig(-a2[None] * (Z[:, :, None]
                                                                      - c2[None]))
    n_in, n_mf = mf.shape[:2]
    W = np.ones((Z.shape[0],) + (n_mf,) * n_in)
    for i in range(n_in):
        shape = [Z.shape[0]] + [1] * n_in
        shape[1 + i] = n_mf
        W = W * M[:, i, :].reshape(shape)
    W = W.reshape(Z.shape[0], -1)
    return W / np.maximum(W.sum(axis=1, keepdims=True), 1e-300)


def _design(W: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """The linear map from the consequents to the outputs: ``(n, n_rules * (d + 1))``."""
    Z1 = np.hstack([Z, np.ones((Z.shape[0], 1))])
    return (W[:, :, None] * Z1[:, None, :]).reshape(Z.shape[0], -1)


def _initial_mf(n_in: int, n_mf: int) -> np.ndarray:
    """Memberships tiling the normalised range [-1.5, 1.5] evenly (ANFIS's grid start)."""
    edges = np.linspace(-1.5, 1.5, n_mf + 1)
    width = edges[1] - edges[0]
    mf = np.zeros((n_in, n_mf, 4))
    for j in range(n_mf):
        lo, hi = edges[j], edges[j + 1]
        mf[:, j] = (8.0 / width, lo if j > 0 else -50.0, 8.0 / width, hi if j < n_mf - 1
                    else 50.0)
    return mf


def _solve_consequents(mf, Z, y, ridge):
    A = _design(_firing(mf, Z), Z)
    n = A.shape[1]
    p = np.linalg.solve(A.T @ A + ridge * np.eye(n), A.T @ y)
    return p, A


def train_anfis(X: np.ndarray, y: np.ndarray, X_check: np.ndarray, y_check: np.ndarray,
                n_mf: int = 3, epochs: int = 30, ridge: float = 1e-6) -> tuple[SugenoFIS, dict]:
    """ANFIS hybrid training on ``(X, y)`` with checking data ``(X_check, y_check)``.

    ``epochs`` bounds the nonlinear passes (trust-region iterations of the membership
    parameters); the returned FIS has the parameters with the lowest checking error
    seen.  Returns ``(fis, info)`` with the training and checking RMSE before and after
    each epoch (the first entry: before any) and the best checking RMSE."""
    X, y = np.asarray(X, float), np.asarray(y, float).reshape(-1)
    X_check, y_check = np.asarray(X_check, float), np.asarray(y_check, float).reshape(-1)
    if X.ndim != 2 or X.shape[0] != y.size or X.shape[0] < 10:
        raise InvalidDataError("training inputs must be (n >= 10, d) with n targets",
                               field="X")
    if X_check.ndim != 2 or X_check.shape[1] != X.shape[1] or X_check.shape[0] != y_check.size:
        raise InvalidDataError("checking inputs must match the training inputs",
                               field="X_check")
    if not (np.isfinite(X).all() and np.isfinite(y).all() and np.isfinite(X_check).all()
            and np.isfinite(y_check).all()):
        raise InvalidDataError("non-finite training or checking data", field="X")
    if not (isinstance(n_mf, int) and n_mf >= 2 and isinstance(epochs, int) and epochs >= 1):
        raise InvalidParameterError("n_mf >= 2 and epochs >= 1 (integers)", field="n_mf")
    offset = np.median(X, axis=0)
    scale = np.maximum(np.percentile(X, 95, axis=0) - np.percentile(X, 5, axis=0), 1e-9) / 3
    Z, Zc = (X - offset) / scale, (X_check - offset) / scale
    n_in = X.shape[1]
    mf0 = _initial_mf(n_in, n_mf)
    best = {"err": np.inf}
    history = {"train_rmse": [], "check_rmse": []}

    def record(mf):
        p, A = _solve_consequents(mf, Z, y, ridge)
        rc = _design(_firing(mf, Zc), Zc) @ p - y_check
        e, ec = float(np.sqrt(np.mean((A @ p - y) ** 2))), float(np.sqrt(np.mean(rc ** 2)))
        history["train_rmse"].append(e)
        history["check_rmse"].append(ec)
        if ec < best["err"]:
            best.update(err=ec, mf=mf.copy(), p=p.copy())

    def residual(theta):  # the training error, consequents re-solved (no checking here)
        p, A = _solve_consequents(theta.reshape(mf0.shape), Z, y, ridge)
        return A @ p - y

    record(mf0)
    # `epochs` trust-region iterations of the memberships (their finite-difference
    # Jacobians not counted); each iterate's checking error is recorded by the callback
    least_squares(residual, mf0.reshape(-1), method="trf", max_nfev=epochs, x_scale="jac",
                  callback=lambda x: record(np.asarray(x).reshape(mf0.shape)))
    fis = SugenoFIS(best["mf"], best["p"].reshape(n_mf ** n_in, n_in + 1), offset, scale)
    return fis, {**history, "best_check_rmse": best["err"], "rules": n_mf ** n_in,
                 "epochs": len(history["train_rmse"]) - 1}
