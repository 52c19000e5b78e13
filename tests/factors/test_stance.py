"""legfg.factors.stance"""

import gtsam
import numpy as np
import pytest

from legfg.errors import InvalidParameterError
from legfg.factors.stance import leg_parameters, stance_factor
from legfg.keys import param_key, state_key
from legfg.models import slip
from tests.factors.conftest import check_jacobians, stance_points, values_of

NOISE = gtsam.noiseModel.Isotropic.Sigma(4, 1e-4)


@pytest.mark.parametrize("model", ["AAM", "CAM"])
@pytest.mark.parametrize("c", [0.0, 1.5])
def test_jacobians(model, c):
    rng = np.random.default_rng(1)
    for x in stance_points(rng):
        # one rest length; a rest-length switch (rho_lo != rho_r) makes the transition
        # discontinuous at rho_dot = 0, where no derivative exists
        f = stance_factor(state_key(0), state_key(1), 0.0313, 90.0, NOISE, model, c)
        check_jacobians(f, values_of(x, x + rng.normal(size=4) * 0.01))
        if abs(x[3]) > 1e-3:
            f = stance_factor(state_key(0), state_key(1), 0.0313, 90.0, NOISE, model, c,
                              rho_r=1.0, rho_lo=1.03)
            check_jacobians(f, values_of(x, x + rng.normal(size=4) * 0.01))


@pytest.mark.parametrize("model", ["AAM", "CAM"])
def test_jacobians_with_a_model_error_variable(model):
    rng = np.random.default_rng(2)
    T = 0.01
    for x in stance_points(rng):
        f = stance_factor(state_key(0), state_key(1), 0.0313, 90.0, NOISE, model, 0.7,
                          key_bias=state_key(2), T=T)
        v = values_of(x, x + rng.normal(size=4) * 0.01, rng.normal(size=4) * 1e-3)
        check_jacobians(f, v)
        # the bias enters as (dt / T) b on top of the plain transition
        plain = stance_factor(state_key(0), state_key(1), 0.0313, 90.0, NOISE, model, 0.7)
        np.testing.assert_allclose(
            f.unwhitenedError(v) - plain.unwhitenedError(v),
            0.0313 / T * v.atVector(state_key(2)), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("model", ["AAM", "CAM"])
def test_jacobians_with_an_affine_model_error_variable(model):
    """The 12-vector [b, s_rho, s_rhodot]: its rate depends on x_i too, so the Jacobian in
    x_i gains (dt / T) [0, 0, s_rho, s_rhodot]; both against central differences, and the
    error is the plain transition's plus (dt / T) (b + (rho - rho_r) s_rho + rho_dot
    s_rhodot) written out here."""
    rng = np.random.default_rng(5)
    T, dt, rho_r = 0.01, 0.0313, 1.02
    for x in stance_points(rng):
        f = stance_factor(state_key(0), state_key(1), dt, 90.0, NOISE, model, 0.7,
                          rho_r=rho_r, key_bias=state_key(2), T=T, bias_affine=True)
        v12 = rng.normal(size=12) * np.r_[np.full(4, 1e-3), np.full(8, 1e-2)]
        v = values_of(x, x + rng.normal(size=4) * 0.01, v12)
        check_jacobians(f, v)
        plain = stance_factor(state_key(0), state_key(1), dt, 90.0, NOISE, model, 0.7,
                              rho_r=rho_r)
        rate = v12[:4] + (x[2] - rho_r) * v12[4:8] + x[3] * v12[8:12]
        np.testing.assert_allclose(f.unwhitenedError(v) - plain.unwhitenedError(v),
                                   dt / T * rate, rtol=1e-10, atol=1e-15)
    # with the slopes at zero it is the constant-rate factor
    const = stance_factor(state_key(0), state_key(1), dt, 90.0, NOISE, model, 0.7,
                          rho_r=rho_r, key_bias=state_key(2), T=T)
    v12[4:] = 0.0
    np.testing.assert_allclose(f.unwhitenedError(values_of(x, x, v12)),
                               const.unwhitenedError(values_of(x, x, v12[:4])), atol=1e-15)


@pytest.mark.parametrize("model", ["AAM", "CAM"])
def test_jacobians_with_a_trend_model_error_variable(model):
    """The 8-vector [b, s] with the time tau: its rate b + tau s does not depend on x_i;
    Jacobians against central differences (tau of either sign: measured from the half's
    centre), the error written out, and tau = 0 is the constant-rate factor."""
    rng = np.random.default_rng(8)
    T, dt = 0.01, 0.0313
    for x in stance_points(rng):
        tau = rng.uniform(-0.3, 0.3)
        f = stance_factor(state_key(0), state_key(1), dt, 90.0, NOISE, model, 0.7,
                          key_bias=state_key(2), T=T, bias_tau=tau)
        v8 = rng.normal(size=8) * np.r_[np.full(4, 1e-3), np.full(4, 1e-2)]
        v = values_of(x, x + rng.normal(size=4) * 0.01, v8)
        check_jacobians(f, v)
        plain = stance_factor(state_key(0), state_key(1), dt, 90.0, NOISE, model, 0.7)
        np.testing.assert_allclose(f.unwhitenedError(v) - plain.unwhitenedError(v),
                                   dt / T * (v8[:4] + tau * v8[4:]), rtol=1e-10, atol=1e-15)
    zero = stance_factor(state_key(0), state_key(1), dt, 90.0, NOISE, model, 0.7,
                         key_bias=state_key(2), T=T, bias_tau=0.0)
    const = stance_factor(state_key(0), state_key(1), dt, 90.0, NOISE, model, 0.7,
                          key_bias=state_key(2), T=T)
    np.testing.assert_allclose(zero.unwhitenedError(values_of(x, x, v8)),
                               const.unwhitenedError(values_of(x, x, v8[:4])), atol=1e-15)
    for kw in ({"bias_tau": np.nan}, {"bias_tau": 0.1, "bias_affine": True}):
        with pytest.raises(InvalidParameterError):
            stance_factor(state_key(0), state_key(1), dt, 90.0, NOISE, model,
                          key_bias=state_key(2), T=T, **kw)
    with pytest.raises(InvalidParameterError):  # the trend needs the variable
        stance_factor(state_key(0), state_key(1), dt, 90.0, NOISE, model, bias_tau=0.1)


@pytest.mark.parametrize("model", ["AAM", "RK4"])
@pytest.mark.parametrize("bias", [False, True, "affine", "trend"])
def test_jacobians_with_a_parameter_variable(model, bias):
    """[log k, c] as a variable: Jacobians against central differences (undamped and
    damping ratios up to 0.2), and the same error as the fixed-parameter factor."""
    rng = np.random.default_rng(3)
    kb = state_key(2) if bias else None
    for x in stance_points(rng):
        k = rng.uniform(25, 200)
        c = rng.choice([0.0, 0.1, 0.4]) * np.sqrt(k)
        par = np.array([np.log(k), c])
        aff = bias == "affine"
        tau = 0.17 if bias == "trend" else None
        f = stance_factor(state_key(0), state_key(1), 0.0313, k, NOISE, model, key_bias=kb,
                          T=0.01, key_params=param_key(0), bias_affine=aff, bias_tau=tau)
        xs = [x, x + rng.normal(size=4) * 0.01] + (
            [rng.normal(size={"affine": 12, "trend": 8}.get(bias, 4)) * 1e-3] if bias else [])
        v = values_of(*xs)
        v.insert(param_key(0), par)
        check_jacobians(f, v)
        fixed = stance_factor(state_key(0), state_key(1), 0.0313, k, NOISE, model, c=c,
                              key_bias=kb, T=0.01, bias_affine=aff, bias_tau=tau)
        np.testing.assert_allclose(f.unwhitenedError(v), fixed.unwhitenedError(v), rtol=1e-12,
                                   atol=1e-15)
    assert leg_parameters(par) == pytest.approx((k, c))
    with pytest.raises(InvalidParameterError):
        stance_factor(state_key(0), state_key(1), 0.01, 1.0, NOISE, "CAM",
                      key_params=param_key(0))


def test_error_is_the_model_and_small_on_exact_data(truth_ds):
    tr, k = truth_ds.truth, truth_ds.meta["config"]["k"]
    i = np.nonzero(tr["stance"][:-1] & tr["stance"][1:])[0][5]
    dt = tr["t"][i + 1] - tr["t"][i]
    f = stance_factor(state_key(0), state_key(1), dt, k, NOISE)
    pred, _ = slip.aam_predict(tr["x"][i], dt, k)
    np.testing.assert_allclose(f.unwhitenedError(values_of(tr["x"][i], pred)), 0, atol=1e-14)
    e = f.unwhitenedError(values_of(tr["x"][i], tr["x"][i + 1]))
    # the AAM's one-step error at 300 Hz: tiny in theta and rho; in theta_dot it is the
    # neglected gravity torque sin(theta)/rho over dt (SLIP_EQUATIONS.md)
    th, r = tr["x"][i][0], tr["x"][i][2]
    assert abs(e[0]) < 1e-4 and abs(e[2]) < 1e-5
    assert abs(e[1]) <= 1.2 * abs(np.sin(th)) / r * dt + 1e-6
    r = e / 1e-4
    assert f.error(values_of(tr["x"][i], tr["x"][i + 1])) == pytest.approx(0.5 * r @ r)


def test_bad_parameters():
    for kw in ({"model": "XYZ"}, {"k": 0.0}):
        args = {"key_i": state_key(0), "key_j": state_key(1), "dt": 0.01, "k": 50.0,
                "noise": NOISE, **kw}
        with pytest.raises(InvalidParameterError):
            stance_factor(**args)


def test_an_over_damped_leg_estimate_is_an_arithmetic_failure():
    """A parameter variable the AAM cannot describe (c^2 >= 4 w0^2) raises an
    ArithmeticError, which the smoother treats as a divergence (not a ValueError, which
    would escape it)."""
    f = stance_factor(state_key(0), state_key(1), 0.0313, 80.0, NOISE,
                      key_params=param_key(0))
    v = values_of(np.array([0.1, 1.5, 0.9, -0.5]), np.array([0.1, 1.5, 0.9, -0.5]))
    v.insert(param_key(0), np.array([np.log(80.0), 100.0]))
    with pytest.raises(ArithmeticError):
        f.unwhitenedError(v)


@pytest.mark.parametrize("affine", [False, True])
def test_model_error_with_a_step_power(affine):
    """``bias_power`` p: the model-error term is (dt/T)^p_m per component instead of dt/T
    (a partial step next to an event takes its share of a rate that grows as a power of
    the step); Jacobians against central differences, the error written out, and p = 1
    is the linear factor."""
    rng = np.random.default_rng(6)
    T, dt, p = 0.01, 0.004, np.array([3.0, 2.0, 3.0, 2.0])
    d = 12 if affine else 4
    for x in stance_points(rng):
        v = rng.normal(size=d) * 1e-2
        vals = values_of(x, x + rng.normal(size=4) * 0.01, v)
        f = stance_factor(state_key(0), state_key(1), dt, 90.0, NOISE, "CAM", key_bias=state_key(2),
                          T=T, bias_affine=affine, bias_power=p)
        check_jacobians(f, vals)
        plain = stance_factor(state_key(0), state_key(1), dt, 90.0, NOISE, "CAM")
        rate = v[:4] + ((x[2] - 1.0) * v[4:8] + x[3] * v[8:12] if affine else 0.0)
        np.testing.assert_allclose(f.unwhitenedError(vals) - plain.unwhitenedError(vals),
                                   (dt / T) ** p * rate, rtol=1e-10, atol=1e-16)
        lin = stance_factor(state_key(0), state_key(1), dt, 90.0, NOISE, "CAM",
                            key_bias=state_key(2), T=T, bias_affine=affine)
        ones = stance_factor(state_key(0), state_key(1), dt, 90.0, NOISE, "CAM",
                             key_bias=state_key(2), T=T, bias_affine=affine,
                             bias_power=np.ones(4))
        np.testing.assert_allclose(ones.unwhitenedError(vals), lin.unwhitenedError(vals),
                                   rtol=1e-12, atol=1e-16)
    # a powered step is defined forwards only, and the options need the variable
    with pytest.raises(ValueError):
        slip.bias_step_scale(-0.004, T, p)
    with pytest.raises(InvalidParameterError):
        stance_factor(state_key(0), state_key(1), dt, 90.0, NOISE, "CAM", bias_power=p)
