"""legfg.problems.slip_hopper: the ground truth obeys the exact hybrid dynamics."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from legfg.errors import InvalidParameterError
from legfg.models import slip
from legfg.problems.slip_hopper import (
    SlipHopperConfig,
    apex_map,
    simulate,
    simulate_gait,
    table1_scenario,
    table1_scenarios,
)

CFG = SlipHopperConfig(k=60.0, apex_z=1.25, apex_ydot=1.8, freq_hz=200.0, n_steps=3)


@pytest.fixture(scope="module")
def ds():
    return simulate(CFG, np.random.default_rng(0))


def energy(cart, stance, native, k):
    e = 0.5 * (cart[:, 1] ** 2 + cart[:, 3] ** 2) + cart[:, 2]
    return e + np.where(stance, 0.5 * k * (native[:, 2] - 1.0) ** 2, 0.0)


def test_truth_conserves_energy_and_matches_an_independent_integration(ds):
    tr = ds.truth
    E = energy(tr["x_cart"], tr["stance"], tr["x"], CFG.k)
    assert np.ptp(E) < 1e-8
    # re-integrate the first stance with a different integrator from its touchdown state
    t_td = ds.meta["t0"]
    m = tr["stance"] & (tr["t"] < tr["t_liftoff"][0])
    sol = solve_ivp(lambda t, x: slip.stance_dynamics(x, CFG.k)[0], (t_td, tr["t_liftoff"][0]),
                    ds.meta["x0"], method="Radau", rtol=1e-11, atol=1e-12, t_eval=tr["t"][m])
    np.testing.assert_allclose(sol.y.T, tr["x"][m], atol=1e-7)


def test_events_are_the_hybrid_guards(ds):
    tr = ds.truth
    # liftoff at full extension (undamped)
    np.testing.assert_allclose(tr["x_liftoff"][:, 2], 1.0, atol=1e-10)
    # touchdown when the ballistic flight from the previous liftoff reaches z = cos(theta_td)
    lo = slip.stance_to_flight(tr["x_liftoff"][:-1])[0]
    tf = tr["t_touchdown"] - tr["t_liftoff"][:-1]
    z_td = lo[:, 2] + lo[:, 3] * tf - 0.5 * tf**2
    np.testing.assert_allclose(z_td, np.cos(tr["x_touchdown"][:, 0]), atol=1e-9)
    assert np.all(lo[:, 3] - tf < 0)  # descending
    # flight samples are ballistic between liftoff and the next touchdown
    fl = ~tr["stance"]
    i = np.nonzero(fl)[0]
    c = tr["x_cart"]
    same = np.diff(i) == 1
    dt = np.diff(tr["t"][i])[same]
    a, b = i[:-1][same], i[1:][same]
    np.testing.assert_allclose(c[b, 3], c[a, 3] - dt, atol=1e-10)
    np.testing.assert_allclose(c[b, 1], c[a, 1], atol=1e-10)
    # time of flight is what the model predicts from the touchdown state
    tf, _, _ = slip.time_of_flight(tr["x_touchdown"], tr["x_liftoff"][:-1, 2]
                                   * np.cos(tr["x_liftoff"][:-1, 0]))
    np.testing.assert_allclose(tf, tr["t_flight"], atol=1e-9)


@pytest.mark.parametrize("c", [0.0, 1.2])
def test_deadbeat_control_holds_the_target_apex(c):
    cfg = SlipHopperConfig(k=80.0, c=c, apex_z=1.35, apex_ydot=1.4, n_steps=3)
    gait = simulate_gait(cfg, 4)
    for apex in gait.apex_state:
        np.testing.assert_allclose(apex, [1.35, 1.4], atol=1e-7)
    if c > 0:
        assert all(u[1] > 1.0 for u in gait.controls)  # energy injected by a longer leg


def test_apex_map_from_a_perturbed_apex_is_inverted_in_one_step():
    from legfg.problems.slip_hopper import deadbeat_control

    target = np.array([1.3, 1.5])
    apex = np.array([1.36, 1.42])
    u = deadbeat_control(apex, target, 100.0, 0.0)
    np.testing.assert_allclose(apex_map(apex, u, 100.0, 0.0), target, atol=1e-8)


def test_noise_level_is_the_documented_snr(ds):
    fr, tr = ds.frames, ds.truth
    samples = np.nonzero(fr.kind_code == 0)[0]
    st = tr["stance"]
    for j, ch in enumerate(("theta", "theta_dot", "rho", "rho_dot")):
        err = fr.channels[ch][samples][st] - tr["x"][st, j]
        sigma = ds.meta["sigma"][ch]
        assert sigma == pytest.approx(np.sqrt(np.mean(tr["x"][st, j] ** 2)) / 100)
        assert np.std(err) == pytest.approx(sigma, rel=0.25)


def test_reproducible_from_seed():
    a = simulate(CFG, np.random.default_rng(5))
    b = simulate(CFG, np.random.default_rng(5))
    c = simulate(CFG, np.random.default_rng(6))
    np.testing.assert_array_equal(a.frames.channels["theta"], b.frames.channels["theta"])
    assert not np.array_equal(a.frames.channels["theta"], c.frames.channels["theta"])


def test_window_has_one_event_pair_per_stride(ds):
    kinds = [k for k in ds.frames.kinds() if k != "sample"]
    assert kinds[0] == "liftoff" and kinds.count("liftoff") == CFG.n_steps
    assert kinds.count("touchdown") == CFG.n_steps - 1
    assert ds.meta["prior"].phase == "stance" and ds.frames.t[0] > ds.meta["t0"]
    np.testing.assert_allclose(ds.meta["prior"].mean[:3], ds.meta["x0"][:3])


@pytest.mark.parametrize("field,value", [("k", 0.0), ("k", -3.0), ("freq_hz", 0.0),
                                         ("apex_z", 0.9), ("c", 30.0), ("k", float("nan")),
                                         ("k", "100"), ("n_steps", 2.5), ("atol", 0.0),
                                         ("event_timing", "late")])
def test_impossible_parameters_are_typed_errors(field, value):
    with pytest.raises(InvalidParameterError) as e:
        SlipHopperConfig(**{field: value})
    assert e.value.field == field


def test_table1_distribution_covers_the_documented_ranges():
    cfgs = table1_scenarios(400, 0)
    k = np.array([c.k for c in cfgs])
    f = np.array([c.freq_hz for c in cfgs])
    assert 25 <= k.min() < 40 and 185 < k.max() <= 200
    assert 100 <= f.min() < 150 and 950 < f.max() <= 1000
    assert math.isclose(cfgs[0].T, math.sqrt(9.81) / cfgs[0].freq_hz)


def test_table1_run_i_does_not_depend_on_the_sweep_size_or_other_fields():
    """Run i has its own stream: a sweep's first m scenarios are a smaller sweep's, and
    fixing or re-ranging one field leaves the other fields' draws unchanged."""
    assert table1_scenarios(8, 3)[:5] == table1_scenarios(5, 3)
    assert table1_scenario(3, 6) == table1_scenarios(8, 3)[6]
    assert table1_scenarios(5, 3) != table1_scenarios(5, 4)
    base = table1_scenarios(20, 3)
    fixed = table1_scenarios(20, 3, freq_hz=200.0, apex_z=(1.2, 1.3), c=(0.0, 1.0))
    for a, b in zip(base, fixed):
        assert (b.k, b.apex_ydot, b.rhodot_err) == (a.k, a.apex_ydot, a.rhodot_err)
        assert b.freq_hz == 200.0 and 1.2 <= b.apex_z <= 1.3 and 0.0 <= b.c <= 1.0
        # a re-ranged field maps the same uniform variate onto the new range
        assert (b.apex_z - 1.2) / 0.1 == pytest.approx((a.apex_z - 1.1) / 0.4)
    assert len({c.c for c in fixed}) == 20


def test_sample_event_timing_puts_events_on_the_sampling_grid():
    cfg = SlipHopperConfig(k=60.0, freq_hz=100.0, n_steps=3, event_timing="sample",
                           sample_phase=0.3)
    ds = simulate(cfg, np.random.default_rng(1))
    fr = ds.frames
    grid = (fr.t - ds.meta["t0"]) / cfg.T - 0.3
    np.testing.assert_allclose(grid, np.round(grid), atol=1e-9)  # every frame on the grid
    ev = fr.kind_code != 0
    assert np.all(np.diff(np.round(grid)) == 1)  # events replace samples, none duplicated
    # detection lags the true event by less than one period
    lag = np.sort(fr.t[ev]) - np.sort(np.r_[ds.truth["t_touchdown"], ds.truth["t_liftoff"]])
    assert np.all((lag >= 0) & (lag < cfg.T))
    assert ds.truth["t"].size == (~ev).sum()
