"""filterpy's ExtendedKalmanFilter driven through the SLIP models: the reference for the EKF
cross-check and the speed anchor of the ``slip-table1`` suite.

The predict and update equations are filterpy's own; the hybrid glue (chart changes at
touchdown and liftoff, which channels each suite uses, the liftoff height and its noise in
the time-of-flight model) is written here again from the documented behaviour, frame by
frame from ``Frame`` objects, independently of ``legfg.filters.slip_ekf``'s batched code.
Only the model functions of ``legfg.models.slip`` are shared, on purpose: they are what the
filter and the smoother must agree on.
"""

from __future__ import annotations

import numpy as np

from legfg.models import slip
from legfg.types import Dataset, GaussianEstimate

# channel names used by each suite (see the SLIP EKF's documentation)
SAMPLE_CHANNELS = {"OSM": ("theta", "theta_dot", "rho", "rho_dot"),
                   "RSM": ("theta", "theta_dot"), "ESM": ("theta", "theta_dot"),
                   "ESMt": ("theta", "theta_dot")}
TOUCHDOWN_CHANNELS = {"OSM": ("theta_dot", "rho", "rho_dot"), "RSM": ("theta_dot",),
                      "ESM": ("theta_dot", "rho"), "ESMt": ("theta_dot", "rho", "t_flight")}
STATE_INDEX = {"theta": 0, "theta_dot": 1, "rho": 2, "rho_dot": 3}
FLOOR_RATE = 1e-16  # the documented flight noise floor, a variance per dimensionless time unit


def run_filterpy_ekf(dataset: Dataset, config,
                     prior: GaussianEstimate | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Run filterpy's EKF with ``config`` (a ``SlipEKFConfig``) on ``dataset``; returns the
    means (L, 4) and covariances (L, 4, 4) after every frame."""
    from filterpy.kalman import ExtendedKalmanFilter

    class _EKF(ExtendedKalmanFilter):
        fx = None

        def predict_x(self, u=0):
            self.x = self.fx(self.x)

    prior = prior or dataset.meta["prior"]
    model = slip.aam_predict if config.motion == "AAM" else slip.cam_predict
    rho_lo = config.rho_r if config.rho_lo is None else config.rho_lo
    sig = config.sigma
    f = _EKF(dim_x=4, dim_z=1)
    f.x = np.asarray(prior.mean, float).reshape(4, 1).copy()
    f.P = np.asarray(prior.cov, float).copy()
    stance, t_prev = prior.phase == "stance", prior.t
    z_lo = var_z_lo = None
    anchor = None  # in flight the filter keeps its liftoff estimate
    means = np.empty((len(dataset.frames), 4))
    covs = np.empty((len(dataset.frames), 4, 4))

    def update(names, data):
        x = f.x[:, 0]
        # no liftoff height yet, or none a ballistic flight to this state could have
        # risen from: no time of flight
        if "t_flight" in names and (z_lo is None
                                    or not np.isfinite(slip.time_of_flight(x, z_lo)[0])):
            names = tuple(n for n in names if n != "t_flight")
        H = np.zeros((len(names), 4))
        h = np.empty(len(names))
        R = np.zeros((len(names), len(names)))
        for j, name in enumerate(names):
            if name == "t_flight":
                tf, Jtf, Jz = slip.time_of_flight(x, z_lo)
                H[j], h[j], R[j, j] = Jtf, tf, sig["t_flight"] ** 2 + Jz**2 * var_z_lo
            else:
                i = STATE_INDEX[name]
                H[j, i], h[j], R[j, j] = 1.0, x[i], sig[name] ** 2
        z = np.array([float(data[n]) for n in names]).reshape(-1, 1)
        f.update(z, lambda _x: H, lambda _x: h.reshape(-1, 1), R=R)

    for i, frame in enumerate(dataset.frames):
        if not stance:
            if anchor is None:
                anchor = (f.x.copy(), f.P.copy(), t_prev)
            f.x, f.P, t_prev = anchor[0].copy(), anchor[1].copy(), anchor[2]
        dt = frame.t - t_prev
        if stance:
            rr = config.rho_r if f.x[3, 0] < 0 else rho_lo
            _, F = model(f.x[:, 0], dt, config.k, config.c, rr)
            f.fx = lambda x, dt=dt, rr=rr: model(x[:, 0], dt, config.k, config.c,
                                                 rr)[0].reshape(4, 1)
            f.Q = np.asarray(config.Q) * dt / config.T
        else:
            _, F = slip.flight_predict(f.x[:, 0], dt)
            f.fx = lambda x, dt=dt: slip.flight_predict(x[:, 0], dt)[0].reshape(4, 1)
            f.Q = np.eye(4) * FLOOR_RATE * dt
        f.F = F
        f.predict()
        t_prev = frame.t
        d = frame.data
        if frame.kind == "touchdown":
            x, Jx, Jth = slip.flight_to_stance(f.x[:, 0], float(d["theta"]))
            f.x = x.reshape(4, 1)
            f.P = Jx @ f.P @ Jx.T + sig["theta"] ** 2 * np.outer(Jth, Jth)
            stance, anchor = True, None
            update(TOUCHDOWN_CHANNELS[config.sensor], d)
        elif frame.kind == "liftoff":
            x, J = slip.stance_to_flight(f.x[:, 0])
            f.x, f.P, stance = x.reshape(4, 1), J @ f.P @ J.T, False
            th, rho = float(d["theta"]), float(d["rho"])
            z_lo = rho * np.cos(th)
            var_z_lo = (np.cos(th) * sig["rho"]) ** 2 + (rho * np.sin(th) * sig["theta"]) ** 2
        elif stance:
            update(SAMPLE_CHANNELS[config.sensor], d)
        means[i], covs[i] = f.x[:, 0], f.P
    return means, covs
