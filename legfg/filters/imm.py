"""Interacting multiple model (IMM) estimation: one cycle of mixing, mode-matched filtering,
mode-probability update and combination (Bar-Shalom, Li & Kirubarajan, ch. 11.6), over
mode filters that share one state vector.

A mode filter is any object with

- ``predict(x, P, dt, ctx) -> (x, P)``: the mode's prediction over ``dt`` (``ctx``: what
  the cycle's frame and any held inputs carry, e.g. the latest IMU sample);
- ``update(x, P, ctx) -> (x, P, log_likelihood)``: the mode's measurement update and the
  log-likelihood of its innovation (``None``: the mode has no reading this cycle, and its
  likelihood is taken as 1).

:class:`IMM` runs the cycle on arrays; ``likelihoods`` may be replaced per cycle
(``mode_weights``), which is how FLAIMM (seed 004) feeds a fuzzy slip degree into the mode
update instead of the filters' likelihoods.
"""

from __future__ import annotations

import numpy as np

from legfg.errors import InvalidParameterError
from legfg.filters.kalman import kalman_update


def gaussian_loglik(innov: np.ndarray, S: np.ndarray) -> float:
    """log N(innov; 0, S)."""
    innov = np.atleast_1d(innov)
    sign, logdet = np.linalg.slogdet(S)
    if sign <= 0:
        return -np.inf
    return float(-0.5 * (innov @ np.linalg.solve(S, innov) + logdet
                         + innov.size * np.log(2 * np.pi)))


def check_transition(M) -> np.ndarray:
    """A row-stochastic mode transition matrix ``M[i, j] = P(mode j at k | mode i at k-1)``."""
    M = np.asarray(M, dtype=float)
    if M.ndim != 2 or M.shape[0] != M.shape[1] or M.shape[0] < 2:
        raise InvalidParameterError(f"must be a square matrix of >= 2 modes, got shape "
                                    f"{M.shape}", field="transition")
    if not (np.isfinite(M).all() and (M >= 0).all() and np.allclose(M.sum(axis=1), 1.0)):
        raise InvalidParameterError("rows must be probabilities summing to 1",
                                    field="transition")
    return M


class IMM:
    """The IMM cycle over ``filters`` (one per mode) with transition matrix ``transition``
    and initial mode probabilities ``mu0``.  State: ``xs``/``Ps`` per mode, ``mu``; the
    combined estimate is :meth:`combined`."""

    def __init__(self, filters, transition, mu0=None):
        self.filters = list(filters)
        self.M = check_transition(transition)
        if len(self.filters) != self.M.shape[0]:
            raise InvalidParameterError(f"{len(self.filters)} filters for "
                                        f"{self.M.shape[0]} modes", field="filters")
        n = self.M.shape[0]
        mu0 = np.full(n, 1.0 / n) if mu0 is None else np.asarray(mu0, dtype=float)
        if mu0.shape != (n,) or (mu0 < 0).any() or not np.isclose(mu0.sum(), 1.0):
            raise InvalidParameterError("must be n mode probabilities summing to 1",
                                        field="mu0")
        self.mu0 = mu0

    def reset(self, x: np.ndarray, P: np.ndarray) -> None:
        n = len(self.filters)
        self.xs = np.repeat(np.asarray(x, dtype=float)[None], n, axis=0)
        self.Ps = np.repeat(np.asarray(P, dtype=float)[None], n, axis=0)
        self.mu = self.mu0.copy()
        self.likelihood = np.ones(n)

    def mix(self) -> tuple[np.ndarray, np.ndarray]:
        """The mixed initial conditions of every mode filter."""
        cbar = self.mu @ self.M
        with np.errstate(invalid="ignore", divide="ignore"):
            omega = self.M * self.mu[:, None] / cbar[None, :]  # omega[i, j] = P(i | j)
        dead = cbar <= 0  # a mode nothing can reach keeps its own state
        omega[:, dead] = np.eye(len(cbar))[:, dead]
        x0 = omega.T @ self.xs
        P0 = np.empty_like(self.Ps)
        for j in range(len(self.filters)):
            d = self.xs - x0[j]
            P0[j] = np.einsum("i,ikl->kl", omega[:, j], self.Ps + d[:, :, None] * d[:, None, :])
        return x0, P0

    def cycle(self, dt: float, ctx, mode_weights=None) -> None:
        """One IMM cycle.  ``mode_weights``: per-mode weights used instead of the filters'
        likelihoods in the mode-probability update (FLAIMM), or None."""
        x0, P0 = self.mix()
        cbar = self.mu @ self.M
        logl = np.zeros(len(self.filters))
        for j, f in enumerate(self.filters):
            x, P = f.predict(x0[j], P0[j], dt, ctx)
            x, P, ll = f.update(x, P, ctx)
            self.xs[j], self.Ps[j] = x, P
            logl[j] = 0.0 if ll is None else ll
        if mode_weights is None:
            w = np.exp(logl - logl.max()) if np.isfinite(logl.max()) else np.ones_like(logl)
            self.likelihood = np.exp(logl)
        else:
            w = np.asarray(mode_weights, dtype=float)
            self.likelihood = w
        mu = cbar * w
        self.mu = mu / mu.sum() if mu.sum() > 0 and np.isfinite(mu.sum()) else cbar

    def combined(self) -> tuple[np.ndarray, np.ndarray]:
        """The mode-probability-weighted mean and covariance (spread of the means
        included)."""
        x = self.mu @ self.xs
        d = self.xs - x
        P = np.einsum("i,ikl->kl", self.mu, self.Ps + d[:, :, None] * d[:, None, :])
        return x, P


class LinearMode:
    """A linear-Gaussian mode filter ``x' = F x + w``, ``z = H x + v`` (the readings in
    ``ctx["z"]``): the mode model of the cross-check against filterpy's IMMEstimator."""

    def __init__(self, F, Q, H, R):
        self.F, self.Q, self.H, self.R = (np.atleast_2d(np.asarray(a, float))
                                          for a in (F, Q, H, R))

    def predict(self, x, P, dt, ctx):
        return self.F @ x, self.F @ P @ self.F.T + self.Q

    def update(self, x, P, ctx):
        z = ctx.get("z") if ctx is not None else None
        if z is None:
            return x, P, None
        innov = np.atleast_1d(z) - self.H @ x
        S = self.H @ P @ self.H.T + self.R
        xn, Pn, _ = kalman_update(x[None], P[None], innov[None], self.H[None], self.R[None])
        return xn[0], Pn[0], gaussian_loglik(innov, S)
