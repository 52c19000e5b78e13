"""legfg.models.slip: analytic Jacobians, the AAM against exact integration, invariants."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from legfg.models import slip
from tests.conftest import numeric_jacobian


def stance_points(rng, n=24):
    """Random stance states, including near-singular ones: theta_dot ~ 0, rho ~ 1,
    near-vertical leg (theta ~ 0)."""
    pts = [
        np.array([rng.uniform(-0.6, 0.6), rng.uniform(0.3, 2.5), rng.uniform(0.6, 1.0),
                  rng.uniform(-1.5, 1.5)])
        for _ in range(n - 4)
    ]
    pts += [
        np.array([0.2, 1e-7, 0.9, -0.5]),  # theta_dot ~ 0
        np.array([-0.3, 1.4, 1.0 - 1e-9, -1.0]),  # rho ~ 1 (touchdown)
        np.array([1e-8, 1.5, 0.85, 1e-8]),  # vertical leg at maximum compression
        np.array([1e-9, 1e-6, 1.0, 0.0]),  # all of them
    ]
    return pts


@pytest.mark.parametrize("fn", [slip.aam_predict, slip.cam_predict])
@pytest.mark.parametrize("c", [0.0, 1.5])
def test_motion_model_jacobians(fn, c):
    rng = np.random.default_rng(1)
    for x in stance_points(rng):
        k = rng.uniform(25, 200)
        for dt in (0.00313, 0.0313, 0.2):
            _, J = fn(x, dt, k, c, 1.02)
            Jn = numeric_jacobian(lambda xx: fn(xx, dt, k, c, 1.02)[0], x)
            np.testing.assert_allclose(J, Jn, atol=2e-7, rtol=1e-6)


@pytest.mark.parametrize("zeta", [0.0, 0.05, 0.2])
def test_aam_parameter_jacobian(zeta):
    """d X(dt) / d(k, c, rho_r) against central differences, scalar and batched paths,
    undamped and damped (damping ratio zeta = c / (2 sqrt k))."""
    rng = np.random.default_rng(5)
    pts = stance_points(rng)
    for x in pts:
        k = rng.uniform(25, 200)
        c = 2 * zeta * math.sqrt(k)
        for dt in (0.00313, 0.0313, 0.2):
            out, J, Jp = slip.aam_predict(x, dt, k, c, 1.02, params=True)
            np.testing.assert_array_equal(out, slip.aam_predict(x, dt, k, c, 1.02)[0])
            np.testing.assert_array_equal(J, slip.aam_predict(x, dt, k, c, 1.02)[1])
            Jn = numeric_jacobian(lambda v: slip.aam_predict(x, dt, v[0], v[1], v[2])[0],
                                  np.array([k, c, 1.02]))
            np.testing.assert_allclose(Jp, Jn, atol=2e-7, rtol=1e-6)
    X = np.array(pts)
    ks = rng.uniform(25, 200, len(pts))
    _, Jb, Jpb = slip.aam_predict(X, 0.0313, ks, 2 * zeta * np.sqrt(ks), 1.02, params=True)
    for i, x in enumerate(pts):
        _, Ji, Jpi = slip.aam_predict(x, 0.0313, ks[i], 2 * zeta * math.sqrt(ks[i]), 1.02,
                                      params=True)
        np.testing.assert_allclose(Jb[i], Ji, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(Jpb[i], Jpi, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("zeta", [0.0, 0.2])
def test_rk4_jacobians_and_exactness(zeta):
    """RK4: state and parameter Jacobians against central differences (scalar and batched
    paths agree), and the map against solve_ivp on the exact dynamics, far closer than the
    AAM."""
    from scipy.integrate import solve_ivp

    rng = np.random.default_rng(6)
    pts = stance_points(rng)
    for x in pts:
        k = rng.uniform(25, 200)
        c = 2 * zeta * math.sqrt(k)
        for dt in (0.00313, 0.0313):
            out, J, Jp = slip.rk4_predict(x, dt, k, c, 1.02, params=True)
            Jn = numeric_jacobian(lambda v: slip.rk4_predict(v, dt, k, c, 1.02)[0], x)
            np.testing.assert_allclose(J, Jn, atol=2e-7, rtol=1e-6)
            n = slip.rk4_substeps(dt, k)
            Jpn = numeric_jacobian(
                lambda v: slip.rk4_predict(x, dt, v[0], v[1], v[2], substeps=n)[0],
                np.array([k, c, 1.02]))
            np.testing.assert_allclose(Jp, Jpn, atol=2e-7, rtol=1e-6)
            ref = solve_ivp(lambda t, y: slip.stance_dynamics(y, k, c, 1.02)[0], (0, dt), x,
                            method="DOP853", rtol=1e-12, atol=1e-13).y[:, -1]
            np.testing.assert_allclose(out, ref, atol=2e-5)
        _, Jb, Jpb = slip.rk4_predict(np.array([x, x]), 0.0313, np.array([k, k]), c, 1.02,
                                      params=True)
        np.testing.assert_allclose(Jb[0], J, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(Jpb[1], Jp, rtol=1e-12, atol=1e-14)
    # over a 100 Hz period at k = 200 the RK4 is orders of magnitude closer than the AAM
    x = np.array([-0.25, 2.0, 0.98, -1.4])
    ref = solve_ivp(lambda t, y: slip.stance_dynamics(y, 200.0, 0.0)[0], (0, 0.0313), x,
                    method="DOP853", rtol=1e-12, atol=1e-13).y[:, -1]
    e_rk4 = np.abs(slip.rk4_predict(x, 0.0313, 200.0)[0] - ref).max()
    e_aam = np.abs(slip.aam_predict(x, 0.0313, 200.0)[0] - ref).max()
    assert e_rk4 < 1e-3 * e_aam


def test_rk4_switches_the_rest_length_at_the_bottom_of_the_stance():
    """A damped stance with rho_lo > rho_r (the deadbeat controller injecting energy):
    chained RK4 steps at 100 Hz from touchdown follow the exact solution (rest length
    switched at the event rho_dot = 0) to the integrator's own accuracy, the step that
    crosses the bottom included (it is split there); the Jacobians match central
    differences away from the switch and across it."""
    from legfg.problems.slip_hopper import integrate_stance

    k, c, rlo = 80.0, 2.0, 1.05
    x_td = np.array([-0.2, 2.0, 1.0, -1.3])
    tb, _, tlo, x_lo, sols = integrate_stance(x_td, k, c, 1.0, rlo, 1e-12, 1e-13, dense=True)
    dt = 0.0313
    x_sw, x_fix = x_td.copy(), x_td.copy()
    for _ in range(int(tlo / dt)):
        x_sw = slip.rk4_predict(x_sw, dt, k, c, 1.0, rlo)[0]
        x_fix = slip.rk4_predict(x_fix, dt, k, c, float(slip.rest_length(x_fix, 1.0, rlo)))[0]
    t_end = int(tlo / dt) * dt
    ref = sols[1](t_end) if t_end > tb else sols[0](t_end)
    e_sw, e_fix = np.abs(x_sw - ref).max(), np.abs(x_fix - ref).max()
    assert e_sw < 2e-5 and e_sw < 1e-3 * e_fix  # (2e-3 with the old stage-wise switch)
    # one step across the bottom, from just before it (the split near either end of the
    # step too), against the exact solution and its Jacobians against central differences
    n = slip.rk4_substeps(dt, k)
    for frac in (0.01, 0.3, 0.5, 0.97):
        x = sols[0](tb - frac * dt)
        out, J, Jp = slip.rk4_predict(x, dt, k, c, 1.0, rlo, params=True)
        np.testing.assert_allclose(out, sols[1](tb + (1 - frac) * dt), atol=1e-5)
        np.testing.assert_allclose(J, numeric_jacobian(
            lambda v: slip.rk4_predict(v, dt, k, c, 1.0, rlo)[0], x), atol=1e-8, rtol=1e-6)
        np.testing.assert_allclose(Jp, numeric_jacobian(
            lambda v: slip.rk4_predict(x, dt, v[0], v[1], v[2], rlo, substeps=n)[0],
            np.array([k, c, 1.0])), atol=1e-8, rtol=1e-6)
        ob, Jb, Jpb = slip.rk4_predict(np.array([x, x]), dt, np.array([k, k]), c, 1.0, rlo,
                                       params=True)  # the batched path splits it as well
        np.testing.assert_allclose(ob[1], out, atol=1e-14)
        np.testing.assert_allclose(Jpb[0], Jp, atol=1e-12)
    # a diverged state in a batch propagates NaN (as the batched path does), no exception
    bad = np.array([sols[0](tb - 0.5 * dt), [np.nan, 1.0, 0.9, -0.5], [0.1, 1e200, 0.9, -0.5]])
    with np.errstate(all="ignore"):
        ob = slip.rk4_predict(bad, dt, k, c, 1.0, rlo)[0]
    assert np.isfinite(ob[0]).all() and np.isnan(ob[1:]).any(axis=-1).all()
    rng = np.random.default_rng(7)
    for x in stance_points(rng):
        if abs(x[3]) < 0.3:  # the switch would fall inside the difference stencil
            continue
        _, J, Jp = slip.rk4_predict(x, 0.00313, k, c, 1.0, rlo, params=True)
        np.testing.assert_allclose(
            J, numeric_jacobian(lambda v: slip.rk4_predict(v, 0.00313, k, c, 1.0, rlo)[0], x),
            atol=2e-7, rtol=1e-6)
        n = slip.rk4_substeps(0.00313, k)
        np.testing.assert_allclose(Jp, numeric_jacobian(
            lambda v: slip.rk4_predict(x, 0.00313, v[0], v[1], v[2], rlo, substeps=n)[0],
            np.array([k, c, 1.0])), atol=2e-7, rtol=1e-6)


def test_coordinate_and_sensor_jacobians():
    rng = np.random.default_rng(2)
    for x in stance_points(rng):
        for fn in (slip.stance_to_flight, lambda v: slip.stance_dynamics(v, 80.0, 0.7, 1.0)):
            _, J = fn(x)
            np.testing.assert_allclose(J, numeric_jacobian(lambda v: fn(v)[0], x), atol=1e-7)
        z_lo = x[2] * math.cos(x[0]) - 0.05
        _, Jt, Jz = slip.time_of_flight(x, z_lo)
        np.testing.assert_allclose(
            Jt, numeric_jacobian(lambda v: slip.time_of_flight(v, z_lo)[0], x), atol=1e-7)
        np.testing.assert_allclose(
            Jz, numeric_jacobian(lambda v: slip.time_of_flight(x, v[0])[0], [z_lo])[0],
            atol=1e-7)
        for stance in (True, False):
            _, Jc = slip.cartesian_velocity_height(x, stance)
            Jn = numeric_jacobian(lambda v: slip.cartesian_velocity_height(v, stance)[0], x)
            np.testing.assert_allclose(Jc, Jn, atol=1e-7)
        xf = np.array([0.1, rng.uniform(0.5, 2.5), rng.uniform(0.7, 1.0), rng.uniform(-2, 0)])
        th = x[0]
        _, Jx, Jth = slip.flight_to_stance(xf, th)
        np.testing.assert_allclose(
            Jx, numeric_jacobian(lambda v: slip.flight_to_stance(v, th)[0], xf), atol=1e-7)
        np.testing.assert_allclose(
            Jth, numeric_jacobian(lambda v: slip.flight_to_stance(xf, v[0])[0], [th])[:, 0],
            atol=1e-7)
        _, F = slip.flight_predict(xf, 0.05)
        np.testing.assert_allclose(
            F, numeric_jacobian(lambda v: slip.flight_predict(v, 0.05)[0], xf), atol=1e-8)


def test_flight_and_stance_charts_are_inverse():
    rng = np.random.default_rng(3)
    for x in stance_points(rng)[:-1]:
        xf, _ = slip.stance_to_flight(x)
        back, _, _ = slip.flight_to_stance(xf, x[0])
        np.testing.assert_allclose(back, x, atol=1e-12)


def test_aam_equals_polar_form_of_the_paper():
    """Eqs. (7)-(14) written with M, phi = atan2(-B, A), independently of aam_predict."""
    rng = np.random.default_rng(4)
    for x in stance_points(rng):
        k, t = rng.uniform(25, 200), rng.uniform(0.001, 0.3)
        th0, thd0, r0, rd0 = x
        pm = r0**2 * thd0
        w0 = math.sqrt(k + 3 * pm**2 / r0**4)
        F = k - 1 + 4 * pm**2 / r0**3
        A, B = r0 - F / w0**2, rd0 / w0
        M, phi = math.hypot(A, B), math.atan2(-B, A)
        Y = -2 * F * pm / (w0**2 * r0**3) + 3 * pm / r0**2
        Z = 2 * M * pm / r0**3
        ref = [
            th0 + Y * t + Z / w0 * (math.sin(phi) - math.sin(w0 * t + phi)),
            Y - Z * math.cos(w0 * t + phi),
            M * math.cos(w0 * t + phi) + F / w0**2,
            -M * w0 * math.sin(w0 * t + phi),
        ]
        np.testing.assert_allclose(slip.aam_predict(x, t, k)[0], ref, atol=1e-12)


def test_batched_calls_equal_single_calls():
    rng = np.random.default_rng(5)
    X = np.array(stance_points(rng))
    k = rng.uniform(25, 200, size=len(X))
    dt = rng.uniform(0.001, 0.05, size=len(X))
    for fn in (slip.aam_predict, slip.cam_predict):
        v, J = fn(X, dt, k, 0.3)
        for i in range(len(X)):
            vi, Ji = fn(X[i], dt[i], k[i], 0.3)  # the scalar path (math module) for AAM
            np.testing.assert_allclose(v[i], vi, rtol=1e-13, atol=1e-13)
            np.testing.assert_allclose(J[i], Ji, rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------------------------
# Accuracy against the exact stance dynamics (SLIP_EQUATIONS.md, "Numerical checks")
# --------------------------------------------------------------------------------------
def exact_stance(k, z_apex, yd, c=0.0):
    """Exact stance of a symmetric-ish touchdown (theta_td from the Raibert guess)."""
    th_td = -math.asin(min(0.9, yd * math.pi / (2 * math.sqrt(k))))
    zd = -math.sqrt(2 * (z_apex - math.cos(th_td)))
    x_td, *_ = slip.flight_to_stance(np.array([0.0, yd, math.cos(th_td), zd]), th_td)

    def rhs(t, x):
        return slip.stance_dynamics(x, k, c, 1.0)[0]

    def lift(t, x):
        return slip.leg_force(x, k, c, 1.0) if x[3] > 0 else 1.0

    lift.terminal, lift.direction = True, -1
    sol = solve_ivp(rhs, (0, 5), x_td, method="DOP853", rtol=1e-12, atol=1e-13,
                    dense_output=True, events=lift)
    return sol, float(sol.t_events[0][0])


@pytest.mark.parametrize("k", [25.0, 100.0, 200.0])
def test_aam_one_period_error_bounds(k):
    """AAM over one 100 Hz period from anywhere along the stance: theta error <= 0.05 % of
    the stance sweep and rho error <= 0.03 % of the compression; CAM is far worse; at
    1000 Hz every AAM error <= 0.09 %."""
    worst = {"aam": [0.0, 0.0], "cam": [0.0, 0.0], "aam1k": [0.0, 0.0]}
    for z in (1.1, 1.3, 1.5):
        for yd in (1.0, 1.5, 2.0):
            sol, t_lo = exact_stance(k, z, yd)
            ts = np.linspace(0, t_lo, 400)
            xs = sol.sol(ts).T
            sweep = np.ptp(xs[:, 0])
            comp = 1.0 - xs[:, 2].min()
            for name, fn, T in (("aam", slip.aam_predict, 0.0313),
                                ("cam", slip.cam_predict, 0.0313),
                                ("aam1k", slip.aam_predict, 0.00313)):
                t0 = np.linspace(0, t_lo - T, 25)
                x0 = sol.sol(t0).T
                pred, _ = fn(x0, T, k)
                ex = sol.sol(t0 + T).T
                worst[name][0] = max(worst[name][0], np.abs(pred[:, 0] - ex[:, 0]).max() / sweep)
                worst[name][1] = max(worst[name][1], np.abs(pred[:, 2] - ex[:, 2]).max() / comp)
    assert worst["aam"][0] <= 5e-4 and worst["aam"][1] <= 3e-4, worst
    assert max(worst["aam1k"]) <= 9e-4, worst
    assert worst["cam"][1] > 2 * worst["aam"][1], worst  # CAM: 0.1 % (k=25) .. 1.8 % (k=200)


@pytest.mark.parametrize("zeta", [0.05, 0.1, 0.2])
@pytest.mark.parametrize("k", [100.0, 200.0])
def test_damped_aam_whole_stance(k, zeta):
    """Damped AAM from touchdown over the whole stance: <= 0.6 % of the sweep/compression
    in theta and rho, where the undamped AAM on the damped plant is far off."""
    c = 2 * zeta * math.sqrt(k)
    sol, t_lo = exact_stance(k, 1.3, 1.5, c)
    ts = np.linspace(0, t_lo, 200)
    ex = sol.sol(ts).T
    sweep, comp = np.ptp(ex[:, 0]), 1.0 - ex[:, 2].min()
    damped, _ = slip.aam_predict(ex[0], ts, k, c)
    undamped, _ = slip.aam_predict(ex[0], ts, k, 0.0)
    err = lambda p: max(np.abs(p[:, 0] - ex[:, 0]).max() / sweep,  # noqa: E731
                        np.abs(p[:, 2] - ex[:, 2]).max() / comp)
    assert err(damped) <= 6e-3
    assert err(undamped) > 5 * err(damped)


def test_time_of_flight_is_exact_for_ballistic_flight():
    rng = np.random.default_rng(6)
    for _ in range(20):
        z_lo, zd_lo = rng.uniform(0.8, 1.0), rng.uniform(0.8, 1.5)
        th_td = rng.uniform(-0.4, -0.1)
        z_td = math.cos(th_td)
        # flight time from liftoff to z = z_td descending
        tf = zd_lo + math.sqrt(zd_lo**2 + 2 * (z_lo - z_td))
        xf = np.array([0.0, 1.3, z_td, zd_lo - tf])
        x_td, *_ = slip.flight_to_stance(xf, th_td)
        assert abs(slip.time_of_flight(x_td, z_lo)[0] - tf) < 1e-12


@settings(max_examples=200, deadline=None)
@given(
    th=st.floats(-1.0, 1.0), thd=st.floats(-3, 3), r=st.floats(0.3, 1.2),
    rd=st.floats(-3, 3), k=st.floats(1.0, 300.0),
)
def test_undamped_stance_conserves_energy(th, thd, r, rd, k):
    """dE/dt = 0 for E = (rho_dot^2 + rho^2 theta_dot^2)/2 + rho cos(theta) + k (rho-1)^2/2."""
    x = np.array([th, thd, r, rd])
    xd, _ = slip.stance_dynamics(x, k)
    dE = rd * xd[3] + r * thd**2 * rd + r**2 * thd * xd[1] + rd * math.cos(th) \
        - r * math.sin(th) * thd + k * (r - 1) * rd
    assert abs(dE) < 1e-9 * (1 + k) * (1 + abs(thd) + abs(rd)) ** 3


@settings(max_examples=200, deadline=None)
@given(
    th=st.floats(-0.8, 0.8), thd=st.floats(0.0, 3), r=st.floats(0.5, 1.0),
    rd=st.floats(-2, 2), k=st.floats(10.0, 300.0), dt=st.floats(0.0, 0.05),
)
def test_aam_finite_and_identity_at_zero_time(th, thd, r, rd, k, dt):
    x = np.array([th, thd, r, rd])
    v, J = slip.aam_predict(x, dt, k)
    assert np.isfinite(v).all() and np.isfinite(J).all()
    v0, J0 = slip.aam_predict(x, 0.0, k)
    np.testing.assert_allclose(v0, x, atol=1e-12)
    np.testing.assert_allclose(J0, np.eye(4), atol=1e-9)


def test_structured_flight_covariance_equals_dense_product():
    rng = np.random.default_rng(7)
    A = rng.normal(size=(30, 4, 4))
    P = A @ np.swapaxes(A, 1, 2)
    dt = rng.uniform(0, 2, size=30)
    _, F = slip.flight_predict(np.zeros((30, 4)), dt)
    np.testing.assert_allclose(slip.flight_propagate_cov(P, dt), F @ P @ np.swapaxes(F, 1, 2),
                               atol=1e-12)


def test_linear_sensor_models():
    rng = np.random.default_rng(8)
    for x in stance_points(rng):
        for comps in (slip.OSM, slip.RSM, slip.ESM_TOUCHDOWN, (1, 2)):
            z, H = slip.state_measurement(x, comps)
            np.testing.assert_array_equal(z, x[list(comps)])
            Hn = numeric_jacobian(lambda v: slip.state_measurement(v, comps)[0], x)
            np.testing.assert_allclose(H, Hn, atol=1e-9)
    X = rng.normal(size=(5, 4))
    z, H = slip.state_measurement(X, slip.RSM)
    assert z.shape == (5, 2) and H.shape == (5, 2, 4)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", H, X), z)


def test_outside_domain_marks_impossible_states():
    st = np.array([[0.1, 1.0, 0.9, -0.5],  # a plain stance state
                   [1.6, 1.0, 0.9, -0.5],  # leg below the horizontal
                   [0.1, 1.0, -0.1, 0.0],  # negative leg length
                   [0.1, 1.0, 2.5, 0.0],  # longer than twice the rest length
                   [0.1, np.nan, 0.9, 0.0]])
    np.testing.assert_array_equal(slip.outside_domain(st, True, 1.0),
                                  [False, True, True, True, True])
    assert not slip.outside_domain(st[3], True, 1.5)  # relative to the rest length
    fl = np.array([[0.0, 2.0, 1.0, 0.5], [0.0, 2.0, -0.01, -1.0]])
    np.testing.assert_array_equal(slip.outside_domain(fl, False), [False, True])


def test_event_time_of_sample_stamped_events():
    """'exact': the stamp; 'sample': the middle of the period before the stamp (or of the
    time since the previous frame, if shorter), and the sigma of a uniform time there."""
    T = 0.03
    t, s = slip.event_time(1.0, 0.5, T, "exact")
    assert (float(t), float(s)) == (1.0, 0.0)
    t, s = slip.event_time(np.array([1.0, 1.0]), np.array([0.97, 0.99]), T, "sample")
    np.testing.assert_allclose(t, [0.985, 0.995], rtol=0, atol=1e-15)
    np.testing.assert_allclose(s, [T / math.sqrt(12), 0.01 / math.sqrt(12)], rtol=1e-12)
    # the returned sigma is the error's: true times uniform over the period
    rng = np.random.default_rng(0)
    stamp = 2.0
    true = stamp - rng.uniform(0.0, T, 200_000)
    t, s = slip.event_time(stamp, stamp - T, T, "sample")
    err = true - t
    assert abs(err.mean()) < 5 * s / math.sqrt(err.size) and abs(err.std() / s - 1) < 5e-3
    with pytest.raises(slip.InvalidParameterError):
        slip.event_time(1.0, 0.9, T, "late")


@pytest.mark.parametrize("x", [np.array([-0.3, 1.6, 0.97, -0.8]),  # compressing
                               np.array([0.25, 1.4, 0.93, 0.6])])  # extending (rho_lo)
def test_reading_rates_are_the_stance_motion(x):
    k, c, rho_r, rho_lo = 80.0, 1.2, 1.0, 1.03
    h = 1e-5
    mid = slip.rk4_predict(x, h, k, c, rho_r, rho_lo)[0]
    fd = (slip.rk4_predict(x, 2 * h, k, c, rho_r, rho_lo)[0] - x) / (2 * h)
    got = slip.reading_rates(mid, [0, 1, 2, 3], k, c, rho_r, rho_lo)
    np.testing.assert_allclose(got, fd, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(slip.reading_rates(mid, [2, 0], k, c, rho_r, rho_lo),
                               got[[2, 0]], rtol=0, atol=0)


@pytest.mark.parametrize("c", [0.0, 2.0])
def test_event_force_variance_is_the_phases_velocity_gap(c):
    """A touchdown placed e after the true one: the flight's radial velocity there against
    the stance's (exact integration), F0 e + F1 e^2 / 2 to third order; and the variance
    formula is that gap's second moment for e uniform about the estimate."""
    k, rho_r = 120.0, 1.0
    th, thd = -0.35, 1.9
    x0 = np.array([th, thd, rho_r, -0.9])  # at touchdown: the leg at its rest length
    f0 = float(slip.leg_force(x0, k, c, rho_r))
    f1 = float(-k * x0[3] - c * slip.stance_dynamics(x0, k, c, rho_r)[0][3])
    xf0, _ = slip.stance_to_flight(x0)
    for e in (0.002, 0.005, 0.01):
        xs = slip.rk4_predict(x0, e, k, c, rho_r, rho_r, substeps=200)[0]
        xf = slip.flight_predict(xf0, e)[0]
        gap = np.linalg.norm(slip.stance_to_flight(xs)[0][[1, 3]] - xf[[1, 3]])
        assert abs(gap - abs(f0 * e + f1 * e**2 / 2)) < 50 * e**3 * (k + c**2)
    sig = 0.004
    e = np.linspace(-math.sqrt(3) * sig, math.sqrt(3) * sig, 200_001)
    second_moment = np.mean((f0 * e + f1 * e**2 / 2) ** 2)
    got = float(slip.event_force_variance(x0, sig, k, c, rho_r))
    assert abs(got / second_moment - 1) < 1e-3
