"""filterpy's ExtendedKalmanFilter driven through the SLIP EKF's models: the independent
reference for cross-checks and the speed anchor of the ``slip-table1`` suite.

Only the hybrid glue (chart changes at touchdown/liftoff, the time-of-flight noise) is
written here; the predict and update equations are filterpy's own.
"""

from __future__ import annotations

import numpy as np

from legfg.filters.slip_ekf import (
    _SAMPLE_SET,
    _TOUCHDOWN_SET,
    CHANNELS,
    Q_FLOOR,
    SlipEKFConfig,
    pack_frames,
)
from legfg.models import slip
from legfg.types import Dataset, GaussianEstimate


def run_filterpy_ekf(dataset: Dataset, config: SlipEKFConfig,
                     prior: GaussianEstimate | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Run filterpy's EKF on ``dataset``; returns the means (L, 4) and covariances (L, 4, 4)
    after every frame."""
    from filterpy.kalman import ExtendedKalmanFilter

    class _EKF(ExtendedKalmanFilter):
        fx = None

        def predict_x(self, u=0):
            self.x = self.fx(self.x)

    prior = prior or dataset.meta["prior"]
    model = slip.aam_predict if config.motion == "AAM" else slip.cam_predict
    sig = np.array([config.sigma[ch] for ch in CHANNELS])
    f = _EKF(dim_x=4, dim_z=1)
    f.x = np.asarray(prior.mean, float).reshape(4, 1).copy()
    f.P = np.asarray(prior.cov, float).copy()
    stance, t_prev, z_lo, var_z_lo = prior.phase == "stance", prior.t, np.nan, np.nan
    t_all, kind_all, z_all = pack_frames(dataset)
    means = np.empty((t_all.size, 4))
    covs = np.empty((t_all.size, 4, 4))

    def update(channels, z):
        x = f.x[:, 0]
        H = np.zeros((len(channels), 4))
        h = np.empty(len(channels))
        R = np.zeros((len(channels), len(channels)))
        for j, ch in enumerate(channels):
            if ch < 4:
                H[j, ch], h[j], R[j, j] = 1.0, x[ch], sig[ch] ** 2
            else:
                tf, Jtf, Jz = slip.time_of_flight(x, z_lo)
                H[j], h[j], R[j, j] = Jtf, tf, sig[4] ** 2 + Jz**2 * var_z_lo
        f.update(z[list(channels)].reshape(-1, 1), lambda _x: H, lambda _x: h.reshape(-1, 1), R=R)

    anchor = None  # flight: the filter keeps its liftoff estimate, predictions start there
    for i, (t, kind, z) in enumerate(zip(t_all, kind_all, z_all)):
        if not stance:
            if anchor is None:
                anchor = (f.x.copy(), f.P.copy(), t_prev)
            f.x, f.P, t_prev = anchor[0].copy(), anchor[1].copy(), anchor[2]
        dt = t - t_prev
        if stance:
            _, F = model(f.x[:, 0], dt, config.k, config.c, config.rho_r)
            f.fx = lambda x, dt=dt: model(x[:, 0], dt, config.k, config.c,
                                          config.rho_r)[0].reshape(4, 1)
            f.Q = np.asarray(config.Q) * dt / config.T
        else:
            _, F = slip.flight_predict(f.x[:, 0], dt)
            f.fx = lambda x, dt=dt: slip.flight_predict(x[:, 0], dt)[0].reshape(4, 1)
            f.Q = np.eye(4) * Q_FLOOR * dt / config.T
        f.F = F
        f.predict()
        t_prev = t
        if kind == 1:  # touchdown
            x, Jx, Jth = slip.flight_to_stance(f.x[:, 0], z[0])
            f.x = x.reshape(4, 1)
            f.P = Jx @ f.P @ Jx.T + sig[0] ** 2 * np.outer(Jth, Jth)
            stance, anchor = True, None
            update(_TOUCHDOWN_SET[config.sensor], z)
        elif kind == 2:  # liftoff
            x, J = slip.stance_to_flight(f.x[:, 0])
            f.x, f.P, stance = x.reshape(4, 1), J @ f.P @ J.T, False
            z_lo = z[2] * np.cos(z[0])
            var_z_lo = (np.cos(z[0]) * sig[2]) ** 2 + (z[2] * np.sin(z[0]) * sig[0]) ** 2
        elif stance:
            update(_SAMPLE_SET[config.sensor], z)
        means[i], covs[i] = f.x[:, 0], f.P
    return means, covs
