"""factors.slip_mode: the max-mixture factor's error and Jacobians, the mode posterior."""

import gtsam
import numpy as np
import pytest

from legfg import InvalidParameterError
from legfg.factors.base import linearize_numerically
from legfg.factors.slip_mode import (
    Component,
    ModeFilter,
    OneSidedComponent,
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


ONE_SIDED = OneSidedComponent(np.array([0.0, 0.1]), np.diag([0.25, 0.04]), 0, 0.02)


def test_a_one_sided_component_is_a_normalised_split_normal():
    from scipy.integrate import quad

    c = ONE_SIDED
    # along its one-sided axis (the other at its mean), exp(-nll) integrates to
    # sqrt(2 pi) / sigma_other: a normalised density
    f = lambda x: np.exp(-c.nll(np.array([x, 0.1])))  # noqa: E731
    total = quad(f, -0.5, 0.0, points=[0.0])[0] + quad(f, 0.0, 5.0)[0]
    assert total == pytest.approx(np.sqrt(2 * np.pi) / 0.2, rel=1e-6)
    # above its mean: the broad spread; below: the narrow one
    assert c.whiten(np.array([0.5, 0.1]))[0] == pytest.approx(1.0)
    assert c.whiten(np.array([-0.02, 0.1]))[0] == pytest.approx(-1.0)
    # the whitened Jacobian is the local scale (both sides)
    J = np.array([[1.0, 2.0], [0.5, -1.0]])
    for r in (np.array([0.3, 0.0]), np.array([-0.3, 0.2])):
        h = 1e-7
        num = np.column_stack([(c.whiten(r + h * J[:, i]) - c.whiten(r - h * J[:, i])) / (2 * h)
                               for i in range(2)])
        np.testing.assert_allclose(c.whiten_jacobian(r, J), num, rtol=1e-6)
    with pytest.raises(InvalidParameterError):
        OneSidedComponent(np.zeros(2), np.array([[1.0, 0.1], [0.1, 1.0]]), 0, 0.1)
    with pytest.raises(InvalidParameterError):
        OneSidedComponent(np.zeros(2), np.eye(2), 0, 0.0)


def test_max_mixture_with_a_one_sided_component_jacobians_match():
    rng = np.random.default_rng(3)
    k = state_key(0)
    for n in range(20):
        z = rng.normal(size=2) * (0.05 if n % 2 else 1.0)
        f = max_mixture_factor([k], _residual(z), [TIGHT, ONE_SIDED], [0.7, 0.3])
        v = gtsam.Values()
        x = rng.normal(size=3) * 0.1
        v.insert(k, x)
        r, _ = _residual(z)([x])
        nll = component_nll(r, [TIGHT, ONE_SIDED], [0.7, 0.3])
        kappa = [TIGHT._half_logdet - np.log(0.7), ONE_SIDED._half_logdet - np.log(0.3)]
        assert f.error(v) == pytest.approx(nll.min() - min(kappa), rel=1e-9, abs=1e-12)
        np.testing.assert_allclose(f.linearize(v).jacobian()[0],
                                   linearize_numerically(f, v)[0], atol=1e-6)
