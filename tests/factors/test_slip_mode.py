"""factors.slip_mode: the max-mixture factor's error and Jacobians, the mode posterior."""

import gtsam
import numpy as np
import pytest

from legfg import InvalidParameterError
from legfg.factors.base import linearize_numerically
from legfg.factors.slip_mode import (
    Component,
    ModeFilter,
    component_nll,
    max_mixture_factor,
    responsibilities,
)
from legfg.keys import state_key

TIGHT = Component(np.zeros(2), np.diag([1e-2, 4e-2]))
BROAD = Component(np.array([0.3, 0.0]), np.array([[1.0, 0.2], [0.2, 2.0]]))


def _residual(z):
    A = np.array([[1.0, -2.0, 0.5], [0.0, 1.0, 3.0]])

    def r(xs):
        x = xs[0]
        return z - A @ x + 0.1 * np.array([x[0] ** 2, 0.0]), [
            -A + 0.1 * np.array([[2 * x[0], 0, 0], [0, 0, 0]])]
    return r


def test_error_is_the_best_components_nll_and_jacobians_match():
    rng = np.random.default_rng(0)
    k = state_key(0)
    w = [0.8, 0.2]
    for n in range(20):
        z = rng.normal(size=2) * (0.05 if n % 2 else 2.0)  # both components win sometimes
        f = max_mixture_factor([k], _residual(z), [TIGHT, BROAD], w)
        v = gtsam.Values()
        x = rng.normal(size=3) * 0.1
        v.insert(k, x)
        r, _ = _residual(z)([x])
        nll = component_nll(r, [TIGHT, BROAD], w)
        # 0.5 |e|^2 = min NLL - min kappa (kappa: each component's constant)
        kappa = [TIGHT.nll(TIGHT.mean) - np.log(0.8), BROAD.nll(BROAD.mean) - np.log(0.2)]
        assert f.error(v) == pytest.approx(nll.min() - min(kappa), rel=1e-9, abs=1e-12)
        J = f.linearize(v).jacobian()[0]
        num = linearize_numerically(f, v)[0]
        np.testing.assert_allclose(J, num, atol=1e-6)


def test_responsibilities_and_the_mode_filter():
    r = np.array([0.05, 0.0])
    p = responsibilities(r, [TIGHT, BROAD], [0.5, 0.5])
    lik = [np.exp(-c.nll(r)) for c in (TIGHT, BROAD)]
    np.testing.assert_allclose(p, np.array(lik) / sum(lik))
    M = np.array([[0.99, 0.01], [0.005, 0.995]])
    mf = ModeFilter(M, [1.0, 0.0])
    np.testing.assert_allclose(mf.prior(), [0.99, 0.01])
    for _ in range(50):  # readings the tight component cannot explain
        mf.update(np.array([2.0, 2.0]), [TIGHT, BROAD])
    assert mf.p[1] > 0.99


def test_bad_components_and_weights():
    with pytest.raises(InvalidParameterError):
        Component(np.zeros(2), np.diag([1.0, -1.0]))
    with pytest.raises(InvalidParameterError):
        Component(np.zeros(2), np.eye(3))
    with pytest.raises(InvalidParameterError):
        max_mixture_factor([state_key(0)], _residual(np.zeros(2)), [TIGHT, BROAD], [1.0, 0.0])
