"""legfg.filters.fuzzy: the Sugeno FIS against a direct rule-by-rule evaluation, and ANFIS
training on data from a known function."""

import itertools

import numpy as np
import pytest

from legfg import InvalidDataError
from legfg.filters.fuzzy import SugenoFIS, _initial_mf, train_anfis


def _psig(x, a1, c1, a2, c2):
    return 1 / (1 + np.exp(-a1 * (x - c1))) / (1 + np.exp(a2 * (x - c2)))


def test_fis_output_is_the_weighted_rule_consequents():
    rng = np.random.default_rng(0)
    mf = _initial_mf(3, 3) + 0.1 * rng.normal(size=(3, 3, 4))
    cons = rng.normal(size=(27, 4))
    fis = SugenoFIS(mf, cons, offset=np.array([0.1, -0.2, 0.0]), scale=np.array([1, 2, .5]))
    for x in rng.normal(size=(10, 3)):
        z = (x - fis.offset) / fis.scale
        num = den = 0.0
        for r, combo in enumerate(itertools.product(range(3), repeat=3)):  # rule grid order
            w = np.prod([_psig(z[i], *mf[i, j]) for i, j in enumerate(combo)])
            num += w * (cons[r, :3] @ z + cons[r, 3])
            den += w
        assert fis(x[None])[0] == pytest.approx(num / den, rel=1e-10)


def test_anfis_learns_a_smooth_function_with_checking_data():
    rng = np.random.default_rng(1)

    def f(X):
        return np.sin(X[:, 0]) + 0.5 * X[:, 1] ** 2 - X[:, 2] * (X[:, 0] > 0)

    X, Xc, Xt = (rng.uniform(-2, 2, (n, 3)) for n in (600, 300, 300))
    fis, info = train_anfis(X, f(X), Xc, f(Xc), epochs=8)
    rmse = np.sqrt(np.mean((fis(Xt) - f(Xt)) ** 2))
    assert rmse < 0.25 * f(Xt).std()
    # the returned parameters are the best on the checking data, never worse than the start
    assert info["best_check_rmse"] == min(info["check_rmse"]) <= info["check_rmse"][0]
    assert info["train_rmse"][-1] < info["train_rmse"][0]


def test_bad_training_data():
    X = np.zeros((20, 3))
    with pytest.raises(InvalidDataError):
        train_anfis(X, np.zeros(19), X, np.zeros(20))
    with pytest.raises(InvalidDataError):
        train_anfis(X, np.full(20, np.nan), X, np.zeros(20))
    with pytest.raises(InvalidDataError):
        train_anfis(X, np.zeros(20), X[:, :2], np.zeros(20))
