"""Graph builder of a linear-Gaussian state-space model, ``x_k = F x_{k-1} + w``,
``z_k = H x_k + v``: the cross-check of the smoother against the Kalman filter and the
Rauch-Tung-Striebel smoother (one variable per ``"sample"`` frame, channel ``"z"``)."""

from __future__ import annotations

import gtsam
import numpy as np

from legfg.errors import InvalidDataError
from legfg.factors.base import custom_factor
from legfg.keys import state_key
from legfg.smoothers.fixed_lag import GraphUpdate
from legfg.types import Frame, GaussianEstimate
from legfg.validation import check_prior


class LinearGaussianBuilder:
    def __init__(self, F: np.ndarray, Q: np.ndarray, H: np.ndarray, R: np.ndarray):
        self.F, self.H = np.atleast_2d(F).astype(float), np.atleast_2d(H).astype(float)
        self.q_noise = gtsam.noiseModel.Gaussian.Covariance(np.atleast_2d(Q).astype(float))
        self.r_noise = gtsam.noiseModel.Gaussian.Covariance(np.atleast_2d(R).astype(float))
        self.k = 0
        self.x_guess = None

    def reset(self, prior: GaussianEstimate, restart: bool = False) -> GraphUpdate:
        if not restart:
            check_prior(prior, self.F.shape[0])
        self.k = 0
        key = state_key(0)
        self.x_guess = np.asarray(prior.mean, dtype=float)
        noise = gtsam.noiseModel.Gaussian.Covariance(np.asarray(prior.cov, dtype=float))
        return GraphUpdate([gtsam.PriorFactorVector(key, self.x_guess, noise)],
                           {key: self.x_guess}, {key: prior.t}, key)

    def add(self, frame: Frame, mean_of=None) -> GraphUpdate:
        ki, self.k = state_key(self.k), self.k + 1
        kj = state_key(self.k)
        F, H = self.F, self.H
        factors = [custom_factor(self.q_noise, [ki, kj],
                                 lambda xs: (F @ xs[0] - xs[1], [F, -np.eye(F.shape[0])]))]
        if "z" in frame.data:
            z = np.atleast_1d(np.asarray(frame.data["z"], dtype=float))
            if z.shape != (H.shape[0],) or not np.isfinite(z).all():
                raise InvalidDataError(f"bad measurement {z!r}", index=frame.index, field="z")
            factors.append(custom_factor(self.r_noise, [kj], lambda xs: (H @ xs[0] - z, [H])))
        self.x_guess = F @ self.x_guess
        return GraphUpdate(factors, {kj: self.x_guess}, {kj: frame.t}, kj,
                           record=[(kj, frame.t, frame.index, None, None)])
