"""Batched Kalman-filter primitives (the only copy of the predict/update equations) and a
linear-Gaussian Kalman filter built from them.

All functions take a leading batch axis: ``x (n, d)``, ``P (n, d, d)``, ``F (n, d, d)``,
``H (n, m, d)``, ``R (n, m, m)``.
"""

from __future__ import annotations

import numpy as np

from legfg.errors import InvalidDataError, InvalidParameterError
from legfg.linalg import cholesky_small
from legfg.types import Frame, GaussianEstimate
from legfg.validation import check_prior, frame_order


def _t(a: np.ndarray) -> np.ndarray:
    return np.swapaxes(a, -1, -2)


def kalman_predict(x_pred: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray):
    """Covariance propagation ``P' = F P F^T + Q`` (the mean ``x_pred`` is the model's)."""
    return x_pred, F @ P @ _t(F) + Q


def spd_inverse(S: np.ndarray) -> np.ndarray:
    """Inverse of a batch of small symmetric positive-definite matrices ``(n, m, m)``.

    An element-wise Cholesky factorisation ``S = L L^T`` and ``S^-1 = L^-T L^-1``, vectorised
    over the batch: for m <= 4 this is several times faster than ``np.linalg.inv``, which
    calls LAPACK once per matrix.  Non-positive-definite input gives NaN.
    """
    m = S.shape[-1]
    if m > 4:
        return np.linalg.inv(S)
    L = cholesky_small(S)
    with np.errstate(invalid="ignore", divide="ignore"):
        # W = L^-1 (lower triangular) by forward substitution
        W = [[None] * m for _ in range(m)]
        for i in range(m):
            W[i][i] = 1.0 / L[i][i]
            for j in range(i):
                W[i][j] = -sum((L[i][k] * W[k][j] for k in range(j, i)), 0.0) * W[i][i]
    out = np.empty(S.shape)
    for i in range(m):
        for j in range(i + 1):
            v = sum((W[k][i] * W[k][j] for k in range(i, m)), 0.0)
            out[..., i, j] = v
            out[..., j, i] = v
    return out


def kalman_update(x: np.ndarray, P: np.ndarray, innov: np.ndarray, H: np.ndarray, R: np.ndarray):
    """Kalman update with innovation ``innov = z - h(x)``, Joseph-form covariance.

    ``S = H P H^T + R``, ``K = P H^T S^-1``, ``x' = x + K innov``,
    ``P' = (I - K H) P (I - K H)^T + K R K^T``.  Returns ``(x', P', NIS)``.
    """
    PHt = P @ _t(H)
    S_inv = spd_inverse(H @ PHt + R)
    K = PHt @ S_inv
    x_new = x + np.einsum("nij,nj->ni", K, innov)
    IKH = np.eye(x.shape[-1]) - K @ H
    P_new = IKH @ P @ _t(IKH) + K @ R @ _t(K)
    nis = np.einsum("ni,nij,nj->n", innov, S_inv, innov)
    return x_new, 0.5 * (P_new + _t(P_new)), nis


def consistent_inflation(innov: np.ndarray, HPHt: np.ndarray, R: np.ndarray, target,
                         max_factor: float = 1e4) -> np.ndarray:
    """The smallest factor ``a >= 1`` per batch row with ``innov^T (a HPH^T + R)^-1 innov
    <= target``: how much a prior covariance ``P`` must be inflated (``a P``) for the
    innovation to be consistent with it at the given NIS.  Rows already consistent get 1;
    rows that would need more than ``max_factor`` get ``max_factor`` (a standard deviation
    100x larger by default: one gross outlier must not make the filter forget
    everything).  Bisection on ``log a`` (the NIS decreases monotonically in ``a``)."""
    innov, HPHt, R = (np.asarray(a, dtype=float) for a in (innov, HPHt, R))
    target = np.broadcast_to(np.asarray(target, dtype=float), innov.shape[:1])

    def nis(a):
        S = a[:, None, None] * HPHt + R
        return np.einsum("ni,ni->n", innov, np.linalg.solve(S, innov[..., None])[..., 0])

    lo = np.zeros(innov.shape[0])
    hi = np.full(innov.shape[0], np.log(max_factor))
    ok = nis(np.ones_like(lo)) <= target
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        too_big = nis(np.exp(mid)) > target
        lo, hi = np.where(too_big, mid, lo), np.where(too_big, hi, mid)
    return np.where(ok, 1.0, np.exp(hi))


#: the largest covariance factor an EKF restart applies to its last accepted estimate, over
#: consecutive failed frames (standard deviations 100x): beyond it the covariance only
#: overflows, and one wrong frame must not make a filter forget everything
MAX_RESTART_INFLATION = 1e4


def restart_factor(so_far: float, inflation: float) -> float:
    """The factor of the next restart after failures whose factors multiply to
    ``so_far``: ``inflation``, capped so the product stays <= :data:`MAX_RESTART_INFLATION`."""
    return max(1.0, min(float(inflation), MAX_RESTART_INFLATION / max(so_far, 1.0)))


def chi2_quantile(p, dof: int) -> np.ndarray:
    """The chi-square quantile of probability ``p`` (per row; NaN: no gate, +inf)."""
    from scipy.stats import chi2

    p = np.asarray(p, dtype=float)
    return np.where(np.isfinite(p), chi2.ppf(np.nan_to_num(p, nan=0.5), dof), np.inf)


def gated_update(x: np.ndarray, P: np.ndarray, innov: np.ndarray, H: np.ndarray,
                 R: np.ndarray, gate, run: np.ndarray, patience):
    """:func:`kalman_update` behind a chi-square innovation gate, per batch row.

    ``gate``: the gate's probability per row (NaN: no gate); ``run``: the row's count of
    consecutive gated updates so far; ``patience``: how many in a row may be rejected.  A
    row whose NIS exceeds the gate's quantile keeps its prior (an outlier, as far as the
    gate can tell) unless its patience ran out: then the filter, not the data, is off, and
    the prior covariance is inflated by the smallest factor that makes the innovation pass
    (:func:`consistent_inflation`) before the update is applied.

    Returns ``(x', P', nis, rejected, inflated)`` (boolean masks per row); the caller
    updates ``run`` to ``where(rejected, run + 1, 0)``."""
    x_new, P_new, nis = kalman_update(x, P, innov, H, R)
    gate = np.broadcast_to(np.asarray(gate, dtype=float), nis.shape)
    if not np.isfinite(gate).any():  # the hot path of ungated sweeps: no quantile
        none = np.zeros(nis.shape, dtype=bool)
        return x_new, P_new, nis, none, none
    q = chi2_quantile(gate, innov.shape[-1])
    fail = nis > q
    rejected = fail & (np.asarray(run) < np.asarray(patience))
    x_new[rejected], P_new[rejected] = x[rejected], P[rejected]
    inflated = fail & ~rejected
    if inflated.any():
        i = inflated
        a = consistent_inflation(innov[i], H[i] @ P[i] @ _t(H[i]), R[i], q[i])
        x_new[i], P_new[i], _ = kalman_update(x[i], P[i] * a[:, None, None], innov[i], H[i],
                                              R[i])
    return x_new, P_new, nis, rejected, inflated


@frame_order
class KalmanFilter:
    """Linear-Gaussian Kalman filter ``x_k = F x_{k-1} + w``, ``z_k = H x_k + v`` as an
    :class:`legfg.types.Estimator`: every ``"sample"`` frame with channel ``"z"`` is one
    predict + update step (a frame without ``"z"`` only predicts)."""

    def __init__(self, F: np.ndarray, Q: np.ndarray, H: np.ndarray, R: np.ndarray):
        self.F, self.Q, self.H, self.R = (np.atleast_2d(np.asarray(a, float)) for a in (F, Q, H, R))
        d, m = self.F.shape[0], self.H.shape[0]
        shapes = {"F": (d, d), "Q": (d, d), "H": (m, d), "R": (m, m)}
        for name, shape in shapes.items():
            if getattr(self, name).shape != shape:
                raise InvalidParameterError(f"expected shape {shape}", field=name)
        self.x = self.P = None
        self.t = -np.inf

    def reset(self, prior: GaussianEstimate) -> None:
        x, P = check_prior(prior, self.F.shape[0], definite=False)
        self.x, self.P, self.t = x[None], P[None], float(prior.t)

    def step(self, frame: Frame) -> GaussianEstimate:
        if not frame.t > self.t:
            raise InvalidDataError("non-monotonic timestamp", index=frame.index, field="t")
        x, P = kalman_predict((self.F @ self.x[0])[None], self.P, self.F[None], self.Q[None])
        if "z" in frame.data:
            z = np.atleast_1d(np.asarray(frame.data["z"], float))
            if z.shape != (self.H.shape[0],) or not np.isfinite(z).all():
                raise InvalidDataError(f"bad measurement {z!r}", index=frame.index, field="z")
            x, P, _ = kalman_update(x, P, (z - self.H @ x[0])[None], self.H[None], self.R[None])
        self.x, self.P, self.t = x, P, frame.t
        return GaussianEstimate(frame.t, x[0].copy(), P[0].copy())
