"""legfg.smoothers.wheeled: the slip-mode fixed-lag smoother on the simulated course."""

import dataclasses

import numpy as np
import pytest

import legfg
from legfg import InvalidParameterError
from legfg.filters.wheeled import WheeledEstimator, WheeledFilterConfig, initial_estimate
from legfg.problems.wheeled import WheeledConfig, simulate
from legfg.smoothers.wheeled import SlipModeModel, motion, wheeled_smoother


def test_motion_jacobian_matches_central_differences():
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = rng.normal(size=6) * [1, 1, 3, 0.5, 0.02, 0.1]
        imu, dt = (rng.normal(), rng.normal()), rng.uniform(0.005, 0.05)
        _, F = motion(x, imu, dt)
        num = np.column_stack([(motion(x + h, imu, dt)[0] - motion(x - h, imu, dt)[0]) / 2e-6
                               for h in np.eye(6) * 1e-6])
        np.testing.assert_allclose(F, num, atol=1e-8)


def _errors(res, tr):
    m = res.means()
    k = np.searchsorted(tr["t"], res.times() - 1e-9)
    return np.hypot(m[:, 0] - tr["x"][k], m[:, 1] - tr["y"][k]), k


def test_without_slip_the_smoother_tracks_the_truth_and_calls_no_slip():
    ds = simulate(dataclasses.replace(WheeledConfig(laps=1, side=1.5), regions=()),
                  np.random.default_rng(6))
    sm = wheeled_smoother(WheeledFilterConfig.from_dataset(ds), lag=0.5)
    res = legfg.run(sm, ds, initial_estimate(ds))
    err, _ = _errors(res, ds.truth)
    assert err.max() < 0.05
    p = np.array([e.modes["slip"][0] for e in res.estimates])
    assert (p > 0.5).mean() < 0.02
    assert len(sm.finish()) > 0.9 * res.frame_index.size  # the smoothed estimates too


def test_on_slip_it_detects_slip_and_beats_the_no_slip_ekf():
    ds = simulate(WheeledConfig(laps=1, side=1.5), np.random.default_rng(7))
    fc = WheeledFilterConfig.from_dataset(ds)
    res = legfg.run(wheeled_smoother(fc, lag=0.5), ds, initial_estimate(ds))
    ekf = legfg.run(WheeledEstimator(fc, "ekf1"), ds, initial_estimate(ds))
    err, k = _errors(res, ds.truth)
    err_ekf, _ = _errors(ekf, ds.truth)
    assert np.isfinite(res.means()).all() and np.isfinite(res.covs()).all()
    assert err[-1] < 0.5 * err_ekf[-1]
    p = np.array([e.modes["slip"][0] for e in res.estimates]) > 0.5
    lab = ds.truth["slip"][k]
    assert (p & lab).sum() / p.sum() > 0.5 and (p & lab).sum() / lab.sum() > 0.3


def test_bad_settings():
    with pytest.raises(InvalidParameterError) as e:
        SlipModeModel(slip_v=0.0)
    assert e.value.field == "slip_v"
    with pytest.raises(InvalidParameterError):
        wheeled_smoother(WheeledFilterConfig(), lag=0.0)
