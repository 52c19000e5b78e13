"""legfg.filters.imm against filterpy's IMMEstimator on linear models (to 1e-9)."""

import numpy as np
import pytest
from filterpy.kalman import IMMEstimator, KalmanFilter

from legfg import InvalidParameterError
from legfg.filters.imm import IMM, LinearMode, check_transition

M = np.array([[0.99, 0.01], [0.005, 0.995]])  # seed 004's transition matrix


def _modes(dt=0.1):
    F = np.array([[1.0, dt], [0.0, 1.0]])
    H = np.array([[1.0, 0.0]])
    R = np.array([[0.05]])
    Qs = [np.diag([1e-4, 1e-3]), np.diag([1e-2, 1.0])]  # quiet and manoeuvring
    return F, H, R, Qs


def _switching_data(n=300, seed=0):
    rng = np.random.default_rng(seed)
    F, H, R, Qs = _modes()
    x, mode, zs = np.array([0.0, 1.0]), 0, []
    for _ in range(n):
        mode = rng.choice(2, p=M[mode])
        x = F @ x + rng.multivariate_normal(np.zeros(2), Qs[mode])
        zs.append(H @ x + rng.normal(0, np.sqrt(R[0, 0]), 1))
    return zs


def test_imm_equals_filterpy_imm_estimator():
    F, H, R, Qs = _modes()
    x0, P0, mu0 = np.array([0.0, 1.0]), np.diag([1.0, 1.0]), np.array([0.6, 0.4])
    kfs = []
    for Q in Qs:
        kf = KalmanFilter(dim_x=2, dim_z=1)
        kf.F, kf.H, kf.R, kf.Q = F.copy(), H.copy(), R.copy(), Q.copy()
        kf.x, kf.P = x0.copy(), P0.copy()
        kfs.append(kf)
    ref = IMMEstimator(kfs, mu0.copy(), M.copy())
    imm = IMM([LinearMode(F, Q, H, R) for Q in Qs], M, mu0)
    imm.reset(x0, P0)
    switched = 0
    for z in _switching_data():
        ref.predict()
        ref.update(z)
        imm.cycle(0.1, {"z": z})
        x, P = imm.combined()
        np.testing.assert_allclose(imm.mu, ref.mu, rtol=0, atol=1e-9)
        np.testing.assert_allclose(x, ref.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(P, ref.P, rtol=0, atol=1e-9)
        for j in range(2):
            np.testing.assert_allclose(imm.xs[j], kfs[j].x, rtol=0, atol=1e-9)
        switched += imm.mu[1] > 0.5
    assert 0 < switched < 300  # both modes won at times: the test exercises the mixing


def test_mode_weights_replace_the_likelihoods():
    """FLAIMM's update: mu_j proportional to cbar_j * w_j with the given weights."""
    F, H, R, Qs = _modes()
    imm = IMM([LinearMode(F, Q, H, R) for Q in Qs], M)
    imm.reset(np.zeros(2), np.eye(2))
    cbar = imm.mu @ M
    imm.cycle(0.1, {"z": np.array([0.3])}, mode_weights=[0.2, 0.8])
    np.testing.assert_allclose(imm.mu, cbar * [0.2, 0.8] / (cbar @ [0.2, 0.8]))


def test_a_mode_without_readings_has_likelihood_one():
    F, H, R, Qs = _modes()
    imm = IMM([LinearMode(F, Q, H, R) for Q in Qs], M, [0.5, 0.5])
    imm.reset(np.zeros(2), np.eye(2))
    imm.cycle(0.1, {})
    np.testing.assert_allclose(imm.mu, np.array([0.5, 0.5]) @ M)


@pytest.mark.parametrize("bad", [np.eye(1), [[0.5, 0.6], [0.5, 0.5]], [[1.0, np.nan], [0, 1]],
                                 [[-0.1, 1.1], [0.5, 0.5]]])
def test_bad_transition_matrices(bad):
    with pytest.raises(InvalidParameterError) as e:
        check_transition(bad)
    assert e.value.field == "transition"


def test_bad_filters_and_mode_probabilities():
    F, H, R, Qs = _modes()
    with pytest.raises(InvalidParameterError):
        IMM([LinearMode(F, Qs[0], H, R)], M)
    with pytest.raises(InvalidParameterError):
        IMM([LinearMode(F, Q, H, R) for Q in Qs], M, [0.7, 0.7])
