"""legfg.factors.base: the CustomFactor wrapper and the numerical Jacobian check."""

import gtsam
import numpy as np
import pytest

from legfg.factors.base import custom_factor, linearize_numerically
from legfg.keys import describe, state_key
from tests.factors.conftest import values_of


def test_error_is_half_whitened_squared_norm_and_jacobians_agree():
    sig = np.array([0.1, 0.5])

    def residual(xs):
        a, b = xs
        e = np.array([a[0] * b[1], np.sin(a[1])])
        return e, [np.array([[b[1], 0], [0, np.cos(a[1])]]), np.array([[0, a[0]], [0, 0]])]

    f = custom_factor(gtsam.noiseModel.Diagonal.Sigmas(sig), [state_key(0), state_key(1)],
                      residual)
    v = values_of([0.3, 0.7], [1.1, -0.4])
    e, J = residual([v.atVector(state_key(0)), v.atVector(state_key(1))])
    assert f.error(v) == pytest.approx(0.5 * np.sum((e / sig) ** 2))
    for Ja, Jn in zip(J, linearize_numerically(f, v)):
        np.testing.assert_allclose(Ja, Jn, atol=1e-8)


def test_numerical_check_catches_a_wrong_jacobian():
    f = custom_factor(gtsam.noiseModel.Unit.Create(1), [state_key(0)],
                      lambda xs: (np.array([xs[0][0] ** 2]), [np.array([[1.0]])]))
    Jn = linearize_numerically(f, values_of([3.0]))[0]
    assert Jn[0, 0] == pytest.approx(6.0) and not np.isclose(Jn[0, 0], 1.0)


def test_keys():
    assert describe(state_key(12)) == "x12"
    with pytest.raises(ValueError):
        state_key(-1)
