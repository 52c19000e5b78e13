import numpy as np

from legfg.metrics.trajectory import ape_rpe
from legfg.models.rigid import rot_to_quat, so3_exp


def test_against_a_direct_computation():
    rng = np.random.default_rng(0)
    n = 40
    t = np.arange(n) * 0.5
    yaw = np.cumsum(rng.normal(0, 0.1, n))
    q = np.array([rot_to_quat(so3_exp([0, 0, a])) for a in yaw])
    p_ref = np.cumsum(rng.normal(0, 0.1, (n, 3)), axis=0)
    p_est = p_ref + rng.normal(0, 0.05, (n, 3))
    out = ape_rpe(t, p_est, q, p_ref, q)
    d = p_est - p_ref
    assert np.isclose(out["ape_rmse_m"], np.sqrt(np.mean(np.sum(d ** 2, axis=1))))
    assert np.isclose(out["ape_max_m"], np.linalg.norm(d, axis=1).max())
    # RPE with identical orientations: the error of each consecutive displacement,
    # expressed in the reference's body frame (a rotation: the same norm)
    dd = np.diff(p_est, axis=0) - np.diff(p_ref, axis=0)
    assert np.isclose(out["rpe_rmse_m"], np.sqrt(np.mean(np.sum(dd ** 2, axis=1))))
    flat = ape_rpe(t, p_est, q, p_ref, q, planar=True)
    assert np.isclose(flat["ape_rmse_m"], np.sqrt(np.mean(np.sum(d[:, :2] ** 2, axis=1))))


def test_planar_rpe_ignores_roll_and_pitch():
    rng = np.random.default_rng(1)
    n = 30
    t = np.arange(n) * 0.5
    yaw = np.cumsum(rng.normal(0, 0.1, n))
    q = np.array([rot_to_quat(so3_exp([0, 0, a])) for a in yaw])
    tilt = so3_exp([0, -0.2, 0]) @ so3_exp([0.3, 0, 0])  # Z-Y-X: pitched and rolled
    tilted = np.array([rot_to_quat(so3_exp([0, 0, a]) @ tilt) for a in yaw])
    p_ref = np.cumsum(rng.normal(0, 0.1, (n, 3)), axis=0)
    p_est = p_ref + rng.normal(0, 0.05, (n, 3))
    flat = ape_rpe(t, p_est, q, p_ref, q, planar=True)
    rolled = ape_rpe(t, p_est, tilted, p_ref, q, planar=True)
    assert np.isclose(flat["rpe_rmse_m"], rolled["rpe_rmse_m"])
    assert not np.isclose(ape_rpe(t, p_est, tilted, p_ref, q)["rpe_rmse_m"],
                          ape_rpe(t, p_est, q, p_ref, q)["rpe_rmse_m"])
