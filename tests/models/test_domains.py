"""Property-based: every SLIP model function returns finite values and finite Jacobians
over its whole valid domain (hypothesis draws the points, boundaries included)."""

import math
import warnings

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from legfg.models import slip
from tests.conftest import numeric_jacobian

HALF_PI = math.pi / 2
angle = st.floats(-HALF_PI + 1e-3, HALF_PI - 1e-3)
rate = st.floats(-20.0, 20.0)
length = st.floats(1e-3, 1.999)
spring = st.floats(1e-2, 1e3)
step = st.floats(0.0, 0.2)


def finite(*arrays):
    return all(np.isfinite(np.asarray(a, dtype=float)).all() for a in arrays)


@st.composite
def damping(draw, k):
    """0 <= c < 2 sqrt(k) (under-damped: the models' domain)."""
    return draw(st.floats(0.0, 0.999)) * 2.0 * math.sqrt(k)


@settings(max_examples=300, deadline=None)
@given(th=angle, thd=rate, r=length, rd=rate, k=spring, dt=step, data=st.data())
def test_stance_models_are_finite_on_their_domain(th, thd, r, rd, k, dt, data):
    c = data.draw(damping(k))
    rr = data.draw(st.floats(0.5, 1.5))
    x = np.array([th, thd, r, rd])
    assert finite(*slip.stance_dynamics(x, k, c, rr))
    assert finite(slip.leg_force(x, k, c, rr))
    for fn in (slip.cam_predict, slip.aam_predict):
        v, J = fn(x, dt, k, c, rr)
        assert v.shape == (4,) and J.shape == (4, 4) and finite(v, J), fn.__name__


@settings(max_examples=300, deadline=None)
@given(y=st.floats(-50, 50), yd=rate, z=st.floats(-50, 50), zd=rate, dt=st.floats(0, 10),
       th=angle)
def test_flight_and_chart_maps_are_finite_on_their_domain(y, yd, z, zd, dt, th):
    x = np.array([y, yd, z, zd])
    v, F = slip.flight_predict(x, dt)
    assert finite(v, F, slip.flight_propagate_cov(np.eye(4), dt))
    c, J = slip.cartesian_velocity_height(x, False)
    assert finite(c, J)
    if z > 1e-3:  # touchdown needs the body above the ground
        assert finite(*slip.flight_to_stance(x, th))


@settings(max_examples=300, deadline=None)
@given(th=angle, thd=rate, r=length, rd=rate, z_lo=st.floats(0.0, 2.0))
def test_stance_charts_sensors_and_time_of_flight_are_finite(th, thd, r, rd, z_lo):
    x = np.array([th, thd, r, rd])
    assert finite(*slip.stance_to_flight(x))
    assert finite(*slip.cartesian_velocity_height(x, True))
    for comps in ((0, 1), (0, 1, 2, 3), (2,)):
        assert finite(*slip.state_measurement(x, comps))
    z, zd = r * math.cos(th), rd * math.cos(th) - r * thd * math.sin(th)
    # the time of flight exists where the ballistic arc through the touchdown state
    # reaches the liftoff height, away from its apex (where d t_f / dx is infinite)
    assume(zd**2 + 2.0 * (z - z_lo) > 1e-9)
    assert finite(*slip.time_of_flight(x, z_lo))


@settings(max_examples=200, deadline=None)
@given(th=angle, thd=rate, r=length, rd=rate, gap=st.floats(0.05, 2.0))
def test_time_of_flight_where_no_flight_reaches_the_touchdown_state(th, thd, r, rd, gap):
    """A liftoff height above the apex of the touchdown state's flight (noisy sensors):
    NaN without a warning (for a filter to leave the reading out), or, extended for a
    factor, the odd continuation of the square root: its derivatives (z_lo's included)
    by central differences, the error increasing towards the boundary, continuous there."""
    x = np.array([th, thd, r, rd])
    z, zd = r * math.cos(th), rd * math.cos(th) - r * thd * math.sin(th)
    z_lo = z + 0.5 * zd**2 + gap  # the discriminant is -2 gap
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tf, J, Jz = slip.time_of_flight(x, z_lo)
        assert np.isnan(tf) and np.isnan(J).all() and np.isnan(Jz)
        tf, J, Jz = slip.time_of_flight(x, z_lo, extend=True)
    assert tf == pytest.approx(-zd - math.sqrt(2 * gap)) and finite(J, Jz)
    np.testing.assert_allclose(J, numeric_jacobian(
        lambda v: slip.time_of_flight(v, z_lo, extend=True)[0], x), rtol=1e-3, atol=1e-6)
    assert Jz == pytest.approx(numeric_jacobian(
        lambda v: slip.time_of_flight(x, v[0], extend=True)[0], [z_lo]).ravel()[0], rel=1e-3)
    assert Jz < 0  # a lower liftoff height (towards a feasible flight) lengthens t_f
    # continuous at the boundary, and the same as the exact model inside it
    below = z + 0.5 * zd**2 - 1e-10
    assert slip.time_of_flight(x, below, extend=True)[0] == pytest.approx(-zd, abs=1e-4)
    assert slip.time_of_flight(x, below - 0.1, extend=True)[0] == \
        slip.time_of_flight(x, below - 0.1)[0]
