"""problems.wheeled: the differential-drive robot's kinematics against exact dead
reckoning, the slip model's effect on the encoders, the IMU, and the config checks."""

import dataclasses
import math

import numpy as np
import pytest

from legfg import InvalidParameterError
from legfg.problems.wheeled import SlipRegion, WheeledConfig, course, scenarios, simulate

QUIET = dict(enc_noise=0.0, gyro_noise=0.0, gyro_bias=0.0, gyro_bias_walk=0.0, acc_noise=0.0,
             acc_bias=0.0, acc_bias_walk=0.0, ticks_per_rev=10**7, laps=1)


def _odometry(ds):
    """Dead reckoning from the encoder rates (exact arcs between encoder samples)."""
    cfg = ds.meta["config"]
    f = ds.frames
    m = f.present["enc"]
    t, enc = f.t[m], f.channels["enc"][m]
    x, y, psi = ds.meta["pose0"]
    out, t_prev = [], 0.0
    for ti, (wl, wr) in zip(t, enc):
        v = 0.5 * cfg.wheel_radius * (wl + wr)
        w = cfg.wheel_radius * (wr - wl) / cfg.track
        dt = ti - t_prev
        x += v * dt * math.cos(psi + 0.5 * w * dt)
        y += v * dt * math.sin(psi + 0.5 * w * dt)
        psi += w * dt
        out.append((x, y, psi))
        t_prev = ti
    return np.array(out)


@pytest.mark.parametrize("clockwise", [False, True])
def test_without_slip_encoder_odometry_follows_the_true_path(clockwise):
    cfg = dataclasses.replace(WheeledConfig(clockwise=clockwise, **QUIET), regions=())
    ds = simulate(cfg, np.random.default_rng(0))
    odo = _odometry(ds)
    tr = ds.truth
    err = np.hypot(odo[:, 0] - tr["x"], odo[:, 1] - tr["y"])
    assert err.max() < 0.01  # 1 cm over an 8 m lap: only the rate averaging differs
    assert not tr["slip"].any()
    # the robot drove the square: its path reaches every corner
    for cx, cy in [(0, 0), (2, 0), (2, 2), (0, 2)]:
        assert np.hypot(tr["x"] - cx, tr["y"] - cy).min() < 0.05


def test_encoders_over_report_motion_inside_slip_regions():
    cfg = WheeledConfig(**QUIET)
    ds = simulate(cfg, np.random.default_rng(1))
    tr = ds.truth
    r = cfg.wheel_radius
    wheel_speed = 0.5 * r * np.abs(tr["wheel_rates"].sum(axis=1))
    slip = tr["slip"]
    assert 0.02 < slip.mean() < 0.5
    moving = wheel_speed > 0.05
    # outside slip: the body moves as the wheels turn; inside: slower
    ratio = np.abs(tr["v"][moving]) / wheel_speed[moving]
    np.testing.assert_allclose(ratio[~slip[moving]], 1.0, atol=1e-9)
    assert np.median(ratio[slip[moving]]) < 0.9
    odo = _odometry(ds)
    dist_odo = np.hypot(*np.diff(odo[:, :2], axis=0).T).sum()
    dist_true = np.hypot(np.diff(tr["x"]), np.diff(tr["y"])).sum()
    assert dist_odo > 1.03 * dist_true


def test_gyro_integrates_to_the_true_heading():
    cfg = WheeledConfig(**QUIET)
    ds = simulate(cfg, np.random.default_rng(2))
    f = ds.frames
    m = f.present["gyro"]
    t, g = f.t[m], f.channels["gyro"][m]
    psi = ds.meta["pose0"][2] + np.concatenate([[0], np.cumsum(g[1:] * np.diff(t))])
    true = np.interp(t, ds.truth["t"], np.unwrap(ds.truth["psi"]))
    assert np.abs(psi - true).max() < 0.05  # rad, over a lap with four 90-degree turns


def test_accelerometer_samples_integrate_to_the_true_speed_change_through_impulses():
    """Each IMU sample is the mean over its own period, so the samples sum to the speed's
    change exactly even where it jumps (a wheel meeting a doorsill: the old causal average
    of 17 simulation steps per 16.7-step period counted such a jump 15 % twice)."""
    cfg = WheeledConfig(**QUIET)
    ds = simulate(cfg, np.random.default_rng(3))
    tr, f = ds.truth, ds.frames
    acc = f.channels["acc"][f.present["acc"], 0]
    h = 1.0 / cfg.imu_hz
    v = np.interp(tr["t_imu"], tr["t"], tr["v"])
    jumps = np.abs(np.diff(tr["v"])) > 0.05  # slip-region edges within one encoder period
    assert jumps.sum() >= 4
    for t0 in tr["t"][1:][jumps]:
        # over the IMU periods around the jump, from a sample time to a sample time
        j0, j1 = np.searchsorted(tr["t_imu"], [t0 - 0.1, t0 + 0.1])
        dv_imu = acc[j0 + 1:j1 + 1].sum() * h
        # (the truth is at the encoder times: its interpolation is exact where v is
        # constant and within 1e-4 m/s in a motor transient)
        np.testing.assert_allclose(dv_imu, v[j1] - v[j0], atol=2e-4)


def test_sensor_rates_reproducibility_and_reference_points():
    cfg = WheeledConfig(laps=1)
    a = simulate(cfg, np.random.default_rng(3))
    b = simulate(cfg, np.random.default_rng(3))
    np.testing.assert_array_equal(a.frames.channels["enc"], b.frames.channels["enc"])
    np.testing.assert_array_equal(a.frames.channels["acc"], b.frames.channels["acc"])
    f = a.frames
    dur = a.meta["duration"]
    assert f.present["enc"].sum() == pytest.approx(dur * cfg.enc_hz, abs=1)
    assert f.present["gyro"].sum() == pytest.approx(dur * cfg.imu_hz, abs=1)
    assert np.all(np.diff(f.t) > 0)
    assert a.truth["ref_index"].size == cfg.n_ref


def test_scenarios_alternate_direction_and_layouts_differ():
    cfgs = scenarios(10, layout="B")
    assert [c.clockwise for c in cfgs] == [False, True] * 5
    assert course("A") != course("B")


@pytest.mark.parametrize("field,value", [("wheel_radius", 0.0), ("track", -1.0),
                                         ("laps", 0), ("laps", 1.5), ("imu_hz", float("nan")),
                                         ("sim_hz", 100.0), ("slip_spread", 1.0),
                                         ("layout", "C")])
def test_non_physical_configs_are_refused(field, value):
    with pytest.raises(InvalidParameterError) as e:
        WheeledConfig(**{field: value})
    assert e.value.field == field


def test_bad_regions_are_refused():
    with pytest.raises(InvalidParameterError) as e:
        SlipRegion("ice", 0, 0, 1, 1, 0.5)
    assert e.value.field == "kind"
    with pytest.raises(InvalidParameterError) as e:
        SlipRegion("rug", 0, 0, 1, 1, 1.0)
    assert e.value.field == "slip"
    with pytest.raises(InvalidParameterError) as e:
        SlipRegion("rug", 1, 0, 0, 1, 0.5)
    assert e.value.field == "x1"
