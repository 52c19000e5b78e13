"""legfg.problems.slip_params: the closed-loop plant, its controller and the closed loop."""

import dataclasses

import numpy as np
import pytest

from legfg import GaussianEstimate, InvalidParameterError, ParameterEstimate, SimulationError
from legfg.errors import ClippedEstimateWarning
from legfg.problems.slip_hopper import apex_map, deadbeat_control
from legfg.problems.slip_params import (
    ClosedLoopHopper,
    DeadbeatController,
    SlipParamsConfig,
    scenarios,
)
from legfg.runner import run_closed_loop
from legfg.types import FrameTable
from legfg.validation import event_order_problems


def oracle(plant):
    """A controller that knows the true apex and the true leg."""
    def control(est, n):
        return deadbeat_control(plant.apex, plant.cfg.goal(n), *plant.cfg.true_params(n))
    return control


class Passive:
    def reset(self, prior):
        pass

    def step(self, frame):
        return None


@pytest.mark.parametrize("zeta", [0.0, 0.2])
def test_exact_deadbeat_on_the_true_leg_reaches_every_goal(zeta):
    """With the true apex and leg, the plant's strides land on the apex goals (constant and
    sinusoidal), and each stride equals the exact return map of the hopper simulator."""
    cfg = SlipParamsConfig(k=60.0, zeta=zeta, goal_amp_z=0.05, goal_amp_ydot=0.1,
                           goal_period=4.0, n_strides=5, freq_hz=150.0)
    plant = ClosedLoopHopper(cfg, np.random.default_rng(1))
    res = run_closed_loop(Passive(), plant, oracle(plant), plant.prior(), 5)
    assert res.fell is None and len(plant.strides) == 5
    apex0 = np.array([cfg.apex_z, cfg.apex_ydot])
    for n, s in enumerate(plant.strides):
        np.testing.assert_allclose(s.apex, cfg.goal(n), atol=1e-7)
        prev = apex0 if n == 0 else plant.strides[n - 1].apex
        np.testing.assert_allclose(s.apex, apex_map(prev, s.u, s.k, s.c), atol=1e-9)
    assert plant.strides[0].u[1] > 1.0 if zeta > 0 else True  # damping: energy injected


def test_frames_are_ordered_valid_and_carry_the_control():
    cfg = SlipParamsConfig(k=120.0, zeta=0.1, n_strides=3, freq_hz=200.0)
    plant = ClosedLoopHopper(cfg, np.random.default_rng(2))
    frames = []
    ctl = oracle(plant)
    for n in range(3):
        frames += plant.stride(ctl(None, n))
    t = np.array([f.t for f in frames])
    assert (np.diff(t) > 0).all() and [f.index for f in frames] == list(range(len(frames)))
    kinds = [f.kind for f in frames]
    table = FrameTable(t, kinds, {ch: np.array([f.data.get(ch, 0.0) for f in frames])
                                  for ch in ("theta", "theta_dot", "rho", "rho_dot")},
                       {ch: np.array([ch in f.data for f in frames])
                        for ch in ("theta", "theta_dot", "rho", "rho_dot")})
    assert not event_order_problems(table.kind_code, "flight")
    tds = [f for f in frames if f.kind == "touchdown"]
    assert len(tds) == 3
    for f, s in zip(tds, plant.strides):
        assert f.data["u_theta_td"] == s.u[0] and f.data["u_rho_lo"] == s.u[1]
        assert abs(f.data["theta"] - s.u[0]) < 6 * plant.sigma["theta"]
    # samples on one clock, period T
    ts = t[np.array(kinds) == "sample"]
    np.testing.assert_allclose(np.diff(ts), cfg.T, rtol=1e-9)


def test_event_stamp_errors_keep_the_stream_ordered():
    """With ``event_time_sigma`` the touchdown and liftoff stamps differ from the true event
    times by errors of about that size, and the stream stays strictly ordered; without it
    they are exact.  The readings are those of the run without stamp errors (paired)."""
    base = SlipParamsConfig(k=120.0, zeta=0.1, n_strides=12, freq_hz=150.0)
    data = {}
    for sigma in (0.0, 0.004, 1.0):  # 1.0: far beyond the sample gap, so always clipped
        cfg = dataclasses.replace(base, event_time_sigma=sigma)
        plant = ClosedLoopHopper(cfg, np.random.default_rng([5, 1]))
        ctl = oracle(plant)
        frames = []
        for n in range(cfg.n_strides):
            frames += plant.stride(ctl(None, n))
        data[sigma] = [f.data for f in frames]
        t = np.array([f.t for f in frames])
        assert (np.diff(t) > 0).all()
        err = np.array([[f.t for f in frames if f.kind == kind][n] - getattr(s, attr)
                        for n, s in enumerate(plant.strides)
                        for kind, attr in (("touchdown", "t_touchdown"),
                                           ("liftoff", "t_liftoff"))])
        if sigma == 0:
            assert not err.any()
        elif sigma < cfg.T:
            assert 0.5 * sigma < np.sqrt(np.mean(err**2)) < 1.6 * sigma
        else:
            assert 0 < np.abs(err).max() < cfg.T
    assert data[0.004] == data[0.0] == data[1.0]
    with pytest.raises(InvalidParameterError):
        SlipParamsConfig(event_time_sigma=-1e-3)


def test_true_parameters_drift_and_step():
    cfg = SlipParamsConfig(k=100.0, zeta=0.1, drift_k=0.01, step_stride=5, step_k=-0.2,
                           step_c=0.5)
    k0, c0 = cfg.true_params(0)
    assert c0 == pytest.approx(2.0)
    assert cfg.true_params(4)[0] == pytest.approx(104.0)
    assert cfg.true_params(5) == pytest.approx((105.0 * 0.8, 3.0))
    assert cfg.nominal == pytest.approx((120.0, 1.6))
    # past the run's strides the leg may leave its domain; within them, refused up front
    short = dataclasses.replace(cfg, drift_k=-0.2, n_strides=5)
    assert short.true_params(4)[0] == pytest.approx(20.0)  # before the step
    with pytest.raises(SimulationError):
        short.true_params(6)
    for kw, field in ((dict(drift_k=-0.2), "drift_k"), (dict(drift_c=0.3, zeta=0.19),
                                                        "drift_c")):
        with pytest.raises(InvalidParameterError, match="leaves its domain") as e:
            dataclasses.replace(cfg, step_stride=None, step_c=0.0, **kw)
        assert e.value.field == field
    # mixed: a step that over-damps the leg through its spring is the spring's doing
    with pytest.raises(InvalidParameterError, match="change step_k or n_strides") as e:
        SlipParamsConfig(zeta=0.19, step_stride=5, step_k=-0.97, step_c=0.01)
    assert e.value.field == "step_k"


@pytest.mark.parametrize("field,value", [("k", 0.0), ("zeta", 1.0), ("miscal_k", -1.0),
                                         ("apex_z", 0.9), ("n_strides", 0),
                                         ("goal_amp_z", 0.5), ("sample_phase", 1.0)])
def test_impossible_configs_are_typed_errors(field, value):
    with pytest.raises(InvalidParameterError) as e:
        SlipParamsConfig(**{field: value})
    assert e.value.field == field


def test_scenarios_are_seeded_and_in_range():
    a = scenarios(20, np.random.default_rng(3))
    b = scenarios(20, np.random.default_rng(3))
    assert a == b
    assert all(25 <= c.k <= 200 and 0 <= c.zeta <= 0.2 and abs(c.miscal_k) == 0.2 for c in a)
    fixed = scenarios(3, np.random.default_rng(3), k=50.0, zeta=(0.05, 0.06))
    assert all(c.k == 50.0 and 0.05 <= c.zeta <= 0.06 for c in fixed)


def test_controller_keeps_non_physical_parameters_away_from_the_inversion():
    cfg = SlipParamsConfig(k=100.0, zeta=0.1)
    ctl = DeadbeatController(cfg)
    flight = np.array([0.0, cfg.apex_ydot, cfg.apex_z, 0.0])

    def est(k, c):
        return GaussianEstimate(0.0, flight, np.eye(4), phase="flight",
                                params=ParameterEstimate(("k", "c"), np.array([k, c]),
                                                         np.eye(2)))

    assert ctl.parameters(est(90.0, 1.0), 0) == (90.0, 1.0)
    with pytest.warns(ClippedEstimateWarning, match="stride 1"):
        assert ctl.parameters(est(-5.0, 1.0), 1) == (90.0, 1.0)  # the last accepted k
    with pytest.warns(ClippedEstimateWarning):
        assert ctl.parameters(est(90.0, -0.5), 2) == (90.0, 0.0)
    with pytest.warns(ClippedEstimateWarning):
        k, c = ctl.parameters(est(90.0, 50.0), 3)
    assert c == pytest.approx(0.95 * 2 * np.sqrt(90.0))
    assert ctl.stats["clipped"] == 3 and ctl.stats["clipped_strides"] == [1, 2, 3]
    u = ctl(est(90.0, 1.0), 4)
    assert u.shape == (2,) and np.isfinite(u).all()
    # a stance estimate (a recovery at the liftoff): the previous control is kept, counted
    stance = GaussianEstimate(0.0, np.array([0.1, 2.0, 0.9, 0.5]), np.eye(4), phase="stance")
    np.testing.assert_array_equal(ctl(stance, 5), u)
    assert ctl.stats["stale_estimates"] == 1
    first = DeadbeatController(cfg)(stance, 0)  # none yet: the goal with the nominal leg
    assert np.isfinite(first).all()


def test_a_falling_hopper_ends_the_run_and_says_so():
    cfg = SlipParamsConfig(k=100.0, zeta=0.0, n_strides=3)
    plant = ClosedLoopHopper(cfg, np.random.default_rng(4))
    res = run_closed_loop(Passive(), plant, lambda est, n: np.array([-1.55, 1.0]),
                          plant.prior(), 3)
    assert res.fell == 0 and "stride 0" in res.fall_reason and not res.controls
    assert not res.decisions and res.failed is None


class Failing(Passive):
    def step(self, frame):
        if frame.kind == "liftoff":
            from legfg import EstimatorFailure
            raise EstimatorFailure("gave up", index=frame.index)
        return None


def test_an_estimator_failure_ends_the_run_keeping_what_was_done():
    cfg = SlipParamsConfig(k=100.0, zeta=0.0, n_strides=3)
    plant = ClosedLoopHopper(cfg, np.random.default_rng(5))
    res = run_closed_loop(Failing(), plant, oracle(plant), plant.prior(), 3)
    assert res.failed == 0 and "gave up" in res.failure and res.fell is None
    assert len(res.controls) == 1 == len(res.decisions)
