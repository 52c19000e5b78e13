"""legfg.factors.events"""

import gtsam
import numpy as np
import pytest

from legfg.errors import InvalidParameterError
from legfg.factors.events import liftoff_factor, liftoff_force_factor, touchdown_factor
from legfg.keys import param_key, state_key
from legfg.models import slip
from legfg.models.slip import event_condition_sigma, touchdown_rate
from legfg.problems.slip_hopper import integrate_stance
from tests.factors.conftest import check_jacobians, flight_points, stance_points, values_of

N3 = gtsam.noiseModel.Isotropic.Sigma(3, 1e-3)
N4 = gtsam.noiseModel.Isotropic.Sigma(4, 1e-3)


def test_jacobians():
    rng = np.random.default_rng(2)
    for xs, xf in zip(stance_points(rng, 22), flight_points(rng)):
        check_jacobians(touchdown_factor(state_key(0), state_key(1), N3), values_of(xf, xs))
        check_jacobians(liftoff_factor(state_key(0), state_key(1), N4), values_of(xs, xf))


def test_zero_error_on_noise_free_events(truth_ds):
    tr = truth_ds.truth
    # the flight state at touchdown, propagated ballistically from the previous liftoff
    x_lo_f, _ = slip.stance_to_flight(tr["x_liftoff"][0])
    x_td_f, _ = slip.flight_predict(x_lo_f, tr["t_touchdown"][0] - tr["t_liftoff"][0])
    e = touchdown_factor(state_key(0), state_key(1), N3).unwhitenedError(
        values_of(x_td_f, tr["x_touchdown"][0]))
    np.testing.assert_allclose(e, 0.0, atol=1e-9)
    # the first flight sample after liftoff, propagated back to the liftoff
    i = np.nonzero((~tr["stance"]) & (tr["t"] > tr["t_liftoff"][0]))[0][0]
    back, _ = slip.flight_predict(tr["x"][i], tr["t_liftoff"][0] - tr["t"][i])
    e = liftoff_factor(state_key(0), state_key(1), N4).unwhitenedError(
        values_of(tr["x_liftoff"][0], back))
    np.testing.assert_allclose(e, 0.0, atol=1e-9)


N1 = gtsam.noiseModel.Isotropic.Sigma(1, 1e-3)


def test_liftoff_force_jacobians_fixed_and_variable_leg():
    rng = np.random.default_rng(3)
    for x in stance_points(rng, 22):
        check_jacobians(liftoff_force_factor(state_key(0), N1, 1.05, k=80.0, c=1.5),
                        values_of(x))
        p = np.array([np.log(rng.uniform(25, 200)), rng.uniform(0.0, 4.0)])
        v = values_of(x)
        v.insert(param_key(0), p)
        check_jacobians(liftoff_force_factor(state_key(0), N1, 1.05,
                                             key_params=param_key(0)), v)


@pytest.mark.parametrize("k,c,rho_lo", [(80.0, 0.0, 1.0), (150.0, 3.0, 1.04),
                                        (30.0, 2.0, 1.1)])
def test_event_conditions_hold_on_the_simulators_events(k, c, rho_lo):
    """At the simulator's liftoff (its own event function, solve_ivp) the force factor's
    error is zero for the true leg, fixed or as the parameter variable; with another
    damping it is not (the force's rate: ``-c rho_dot``)."""
    x_td = np.array([-0.25, 1.6, 1.0, -1.1])
    *_, x_lo, _ = integrate_stance(x_td, k, c, 1.0, rho_lo, 1e-11, 1e-13)
    e = liftoff_force_factor(state_key(0), N1, rho_lo, k=k, c=c).unwhitenedError(
        values_of(x_lo))
    np.testing.assert_allclose(e, 0.0, atol=1e-8 * k)
    v = values_of(x_lo)
    v.insert(param_key(0), np.array([np.log(k), c]))
    f = liftoff_force_factor(state_key(0), N1, rho_lo, key_params=param_key(0))
    np.testing.assert_allclose(f.unwhitenedError(v), 0.0, atol=1e-8 * k)
    v.update(param_key(0), np.array([np.log(k), c + 0.1]))
    np.testing.assert_allclose(f.unwhitenedError(v), -0.1 * x_lo[3], rtol=1e-6)


def test_event_condition_sigma():
    assert event_condition_sigma(-2.0, 0.01, 1e-7) == pytest.approx(0.02)
    assert event_condition_sigma(-2.0, 0.0, 1e-7) == 1e-7  # an exact stamp: the floor
    with pytest.raises(InvalidParameterError):
        event_condition_sigma(1.0, -1e-3, 1e-7)
    with pytest.raises(InvalidParameterError):
        liftoff_force_factor(state_key(0), N1, 1.0)  # no leg at all


def test_event_condition_rates_are_the_time_derivatives_along_the_motion():
    """The rates that turn a stamp error into a condition's sigma: the leg force's time
    derivative at the simulator's liftoff, and rho's on both sides of its touchdown (the
    stance chart of the ballistic flight before it), by central differences in time."""
    k, c, rho_lo = 120.0, 2.5, 1.04
    x_td = np.array([-0.25, 1.6, 1.0, -1.1])
    tb, _, tlo, x_lo, sols = integrate_stance(x_td, k, c, 1.0, rho_lo, 1e-12, 1e-13,
                                              dense=True)
    h = 1e-6
    force = [slip.leg_force(sols[1](t), k, c, rho_lo) for t in (tlo - h, tlo + h)]
    rate = slip.liftoff_condition(x_lo, k, c, rho_lo)[3]
    np.testing.assert_allclose(rate, (force[1] - force[0]) / (2 * h), rtol=1e-5)
    after = (sols[0](h)[2] - sols[0](-h)[2]) / (2 * h)  # (dense output extrapolates back)
    xf = slip.stance_to_flight(x_td)[0]  # the flight state at the touchdown
    before = [slip.flight_to_stance(slip.flight_predict(xf, d)[0], x_td[0])[0][2]
              for d in (-2 * h, 0.0)]
    rate_before = (before[1] - before[0]) / (2 * h)
    np.testing.assert_allclose(after, x_td[3], rtol=1e-5)
    np.testing.assert_allclose(touchdown_rate(x_td, xf),
                               np.sqrt(0.5 * (after**2 + rate_before**2)), rtol=1e-4)
