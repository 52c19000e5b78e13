"""legfg.filters.kalman against filterpy's KalmanFilter on a linear-Gaussian model."""

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter as FPKalmanFilter

import legfg
from legfg import Dataset, FrameTable, GaussianEstimate
from legfg.filters.kalman import KalmanFilter, consistent_inflation, kalman_update


def test_linear_kf_equals_filterpy():
    rng = np.random.default_rng(0)
    d, m, n = 4, 2, 60
    F = np.eye(d) + 0.05 * rng.normal(size=(d, d))
    A = rng.normal(size=(d, d))
    Q = 0.01 * (A @ A.T) + 1e-3 * np.eye(d)
    H = rng.normal(size=(m, d))
    R = np.diag(rng.uniform(0.05, 0.2, size=m))
    x = rng.normal(size=d)
    zs = []
    for _ in range(n):
        x = F @ x + rng.multivariate_normal(np.zeros(d), Q)
        zs.append(H @ x + rng.multivariate_normal(np.zeros(m), R))
    present = np.ones(n, dtype=bool)
    present[::7] = False  # some frames only predict
    ds = Dataset(FrameTable(np.arange(1, n + 1) * 0.1, ["sample"] * n, {"z": np.array(zs)},
                            {"z": present}))
    P0 = np.eye(d)
    res = legfg.run(KalmanFilter(F, Q, H, R), ds, GaussianEstimate(0.0, np.zeros(d), P0))

    ref = FPKalmanFilter(dim_x=d, dim_z=m)
    ref.F, ref.Q, ref.H, ref.R, ref.P = F, Q, H, R, P0.copy()
    ref.x = np.zeros(d)
    for i in range(n):
        ref.predict()
        if present[i]:
            ref.update(zs[i])
        np.testing.assert_allclose(res.estimates[i].mean, ref.x, atol=1e-9, rtol=0)
        np.testing.assert_allclose(res.estimates[i].cov, ref.P, atol=1e-9, rtol=0)


def test_batched_update_equals_one_at_a_time():
    rng = np.random.default_rng(1)
    n = 5
    x = rng.normal(size=(n, 4))
    A = rng.normal(size=(n, 4, 4))
    P = A @ np.swapaxes(A, 1, 2) + np.eye(4)
    H = rng.normal(size=(n, 2, 4))
    R = np.eye(2)[None].repeat(n, 0) * 0.3
    y = rng.normal(size=(n, 2))
    xb, Pb, nis = kalman_update(x, P, y, H, R)
    for i in range(n):
        xi, Pi, ni = kalman_update(x[i : i + 1], P[i : i + 1], y[i : i + 1], H[i : i + 1],
                                   R[i : i + 1])
        np.testing.assert_allclose(xb[i], xi[0], atol=1e-12)
        np.testing.assert_allclose(Pb[i], Pi[0], atol=1e-12)
        S = H[i] @ P[i] @ H[i].T + R[i]
        assert ni[0] == pytest.approx(y[i] @ np.linalg.solve(S, y[i]), rel=1e-12)
        assert nis[i] == pytest.approx(ni[0], rel=1e-12)


def test_spd_inverse_equals_numpy():
    from legfg.filters.kalman import spd_inverse

    rng = np.random.default_rng(2)
    for m in (1, 2, 3, 4, 6):
        A = rng.normal(size=(50, m, m))
        S = A @ np.swapaxes(A, 1, 2) + 1e-3 * np.eye(m)
        np.testing.assert_allclose(spd_inverse(S), np.linalg.inv(S), rtol=1e-8, atol=1e-10)


def test_consistent_inflation_is_the_smallest_factor_passing_the_gate():
    rng = np.random.default_rng(3)
    n, m = 50, 3
    A = rng.normal(size=(n, m, m))
    HPHt = A @ np.swapaxes(A, 1, 2) * 0.01 + 1e-4 * np.eye(m)
    R = np.eye(m) * 0.05 ** 2
    innov = rng.normal(size=(n, m)) * rng.choice([0.05, 1.0, 30.0], size=(n, 1))
    q = 11.34  # chi2(3) at 0.99
    a = consistent_inflation(innov, HPHt, R, q, max_factor=1e12)

    def nis(f):
        return np.einsum("ni,ni->n", innov, np.linalg.solve(
            f[:, None, None] * HPHt + R, innov[..., None])[..., 0])

    passing = nis(np.ones(n)) <= q
    assert passing.any() and (~passing).any()
    np.testing.assert_array_equal(a[passing], 1.0)
    np.testing.assert_allclose(nis(a)[~passing], q, rtol=1e-6)  # exactly at the gate
    assert (nis(a * (1 - 1e-4))[~passing] > q).all()  # and no smaller factor passes
    assert (a >= 1).all()
    capped = consistent_inflation(innov, HPHt, R, q)  # the default cap, 1e4
    np.testing.assert_allclose(capped, np.minimum(a, 1e4), rtol=1e-9)
