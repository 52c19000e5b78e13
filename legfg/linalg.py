"""Small dense linear algebra vectorised over a batch (element-wise formulas).

For the 2x2-4x4 matrices of the filters and metrics, element-wise formulas over a batch are
several times faster than numpy's stacked LAPACK calls, which run once per matrix.
"""

from __future__ import annotations

import numpy as np


def cholesky_small(S: np.ndarray) -> list[list[np.ndarray | None]]:
    """Lower Cholesky factor of a batch of SPD matrices ``(..., m, m)`` as nested lists of
    arrays ``L[i][j]`` (``j <= i``); NaN where a matrix is not positive definite."""
    m = S.shape[-1]
    L: list[list[np.ndarray | None]] = [[None] * m for _ in range(m)]
    with np.errstate(invalid="ignore", divide="ignore"):
        for i in range(m):
            for j in range(i + 1):
                acc = S[..., i, j] - sum((L[i][k] * L[j][k] for k in range(j)), 0.0)
                L[i][j] = np.sqrt(acc) if i == j else acc / L[j][j]
    return L


def is_valid_gaussian(mean: np.ndarray, cov: np.ndarray) -> bool:
    """A finite mean and a finite, positive-definite covariance (one estimate)."""
    if not (np.isfinite(mean).all() and np.isfinite(cov).all()):
        return False
    try:
        np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        return False
    return True
