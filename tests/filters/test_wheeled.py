"""legfg.filters.wheeled: seed 004's mode models (Jacobians against central differences),
the IMM's limit case, and the estimators on the simulated course."""

import dataclasses

import numpy as np
import pytest

import legfg
from legfg import InvalidParameterError
from legfg.filters.wheeled import (
    NoSlipMode,
    SlipMode,
    WheeledEstimator,
    WheeledFilterConfig,
    WheelOdometry,
    initial_estimate,
)
from legfg.problems.wheeled import WheeledConfig, simulate


def _numeric_F(mode, x, dt, ctx, h=1e-6):
    P = np.eye(8)
    J = np.zeros((8, 8))
    for i in range(8):
        e = np.zeros(8)
        e[i] = h
        J[:, i] = (mode.predict(x + e, P, dt, ctx)[0]
                   - mode.predict(x - e, P, dt, ctx)[0]) / (2 * h)
    return J


@pytest.mark.parametrize("Mode", [NoSlipMode, SlipMode])
def test_prediction_jacobians_match_central_differences(Mode):
    """F P F^T + Q with P = 0 and P = I: F recovered from the covariance change and
    compared with central differences of the mean, at 20 random states incl. v ~ 0."""
    rng = np.random.default_rng(0)
    mode = Mode(WheeledFilterConfig())
    for n in range(20):
        x = rng.normal(size=8) * [1, 1, 3, 0.5, 1, 1, 0.02, 0.1]
        if n < 3:
            x[3] = 1e-9 * n  # standing still
        dt = rng.uniform(0.005, 0.05)
        ctx = {"imu": (rng.normal(), rng.normal())}
        _, Q = mode.predict(x, np.zeros((8, 8)), dt, ctx)
        cfg = mode.cfg  # the biases only random-walk (the IMU's noise is not theirs)
        np.testing.assert_allclose(np.diag(Q)[6:], [cfg.gyro_bias_walk ** 2 * dt,
                                                    cfg.acc_bias_walk ** 2 * dt])
        assert np.allclose(Q[6:, :6], 0) and Q[6, 7] == 0
        num = _numeric_F(mode, x, dt, ctx)
        for i in range(8):  # column i of F: (F e_i e_i^T F^T) = f_i f_i^T
            P = np.zeros((8, 8))
            P[i, i] = 1.0
            FPF = mode.predict(x, P, dt, ctx)[1] - Q
            f = num[:, i]
            np.testing.assert_allclose(FPF, np.outer(f, f), atol=1e-7)


def _run(kind, ds, **kw):
    cfg = WheeledFilterConfig.from_dataset(ds)
    est = WheelOdometry(cfg) if kind == "odometry" else WheeledEstimator(cfg, kind, **kw)
    return legfg.run(est, ds, initial_estimate(ds))


@pytest.fixture(scope="module")
def course_run():
    return simulate(WheeledConfig(laps=1), np.random.default_rng(5))


def test_imm_with_mode_1_certain_is_the_mode_1_ekf(course_run):
    """Limit case: no transitions and mode 1 certain at the start: the IMM is the EKF."""
    ekf = _run("ekf1", course_run)
    imm = _run("imm", course_run, transition=np.eye(2), mu0=(1.0, 0.0))
    np.testing.assert_allclose(imm.means(), ekf.means(), atol=1e-10)
    np.testing.assert_allclose(imm.covs(), ekf.covs(), atol=1e-12)


def test_estimators_on_the_course(course_run):
    ds = course_run
    tr = ds.truth
    out = {}
    for kind in ("odometry", "ekf1", "imm"):
        res = _run(kind, ds)
        m = res.means()
        assert np.isfinite(m).all() and np.isfinite(res.covs()).all()
        t = res.times()
        k = np.searchsorted(tr["t"], t - 1e-9)
        np.testing.assert_allclose(tr["t"][k], t)  # one estimate per encoder sample
        assert k.size >= tr["t"].size - 1  # (the first waits for an IMU sample)
        out[kind] = np.hypot(m[:, 0] - tr["x"][k], m[:, 1] - tr["y"][k])
        p = np.array([e.modes["slip"][0] for e in res.estimates])
        assert ((0 <= p) & (p <= 1)).all()
    # the slip regions make encoder dead reckoning drift by decimetres in one lap
    assert out["odometry"][-1] > 0.05
    # the IMU-aided EKF is no worse than the encoders alone at the end of the lap
    assert out["ekf1"][-1] < 1.5 * out["odometry"][-1]


def test_without_slip_the_mode_1_ekf_tracks_the_truth():
    ds = simulate(dataclasses.replace(WheeledConfig(laps=1), regions=()),
                  np.random.default_rng(6))
    res = _run("ekf1", ds)
    m = res.means()
    k = np.searchsorted(ds.truth["t"], res.times() - 1e-9)
    err = np.hypot(m[:, 0] - ds.truth["x"][k], m[:, 1] - ds.truth["y"][k])
    assert err.max() < 0.05  # m, over an 8 m lap


def test_bad_kinds_and_configs():
    with pytest.raises(InvalidParameterError) as e:
        WheeledEstimator(WheeledFilterConfig(), "ukf")
    assert e.value.field == "kind"
    with pytest.raises(InvalidParameterError) as e:
        WheeledEstimator(WheeledFilterConfig(), "flaimm")
    assert e.value.field == "slip_degree"
    with pytest.raises(InvalidParameterError) as e:
        WheeledFilterConfig(track=0.0)
    assert e.value.field == "track"


def test_flaimm_with_slip_degree_zero_is_the_mode_1_ekf(course_run):
    """Limit case of FLAIMM's mode update: a detector that never sees slip keeps mode 1
    certain, so FLAIMM equals the mode-1 EKF whatever the transition matrix."""
    ekf = _run("ekf1", course_run)
    fl = _run("flaimm", course_run, slip_degree=lambda ctx: 0.0, mu0=(1.0, 0.0))
    np.testing.assert_allclose(fl.means(), ekf.means(), atol=1e-10)
    assert all(e.modes["slip"][0] == 0.0 for e in fl.estimates)


def test_a_trained_fis_detects_slip_and_flaimm_beats_the_encoders():
    from legfg.filters.wheeled import FuzzySlipDetector, SlipFeatures, train_slip_fis
    from legfg.problems.wheeled import scenarios

    cfgs = scenarios(3)
    train = [simulate(c, np.random.default_rng([1, i])) for i, c in enumerate(cfgs[:2])]
    check = [simulate(cfgs[2], np.random.default_rng([2, 0]))]
    fis, info = train_slip_fis(train, check, epochs=6, max_samples=1500)
    ds = simulate(cfgs[0], np.random.default_rng([0, 0]))  # an unseen run
    fc = WheeledFilterConfig.from_dataset(ds)
    res = legfg.run(WheeledEstimator(fc, "flaimm", slip_degree=FuzzySlipDetector(
        fis, SlipFeatures(fc))), ds, initial_estimate(ds))
    odo = _run("odometry", ds)
    tr = ds.truth
    k = np.searchsorted(tr["t"], res.times() - 1e-9)
    p = np.array([e.modes["slip"][0] for e in res.estimates]) > 0.5
    lab = tr["slip"][k]
    assert (p & lab).sum() / max(p.sum(), 1) > 0.7  # precision of the slip calls
    end = [np.hypot(r.means()[-1, 0] - tr["x"][-1], r.means()[-1, 1] - tr["y"][-1])
           for r in (res, odo)]
    assert end[0] < 0.5 * end[1]


def test_a_noise_free_imu_is_refused_by_the_scenario_field_it_came_from():
    """A simulated IMU without noise cannot weight the filters' updates: the config names
    the scenario's field (it named sigma_gyro, which the user never set), unless a sigma
    is given."""
    from types import SimpleNamespace

    base = WheeledConfig(laps=1)
    ds = simulate(base, np.random.default_rng(0))
    for field, name in (("gyro_noise", "gyro"), ("acc_noise", "acc")):
        quiet = SimpleNamespace(meta={**ds.meta, "sigma": {**ds.meta["sigma"], name: 0.0}})
        with pytest.raises(InvalidParameterError) as e:
            WheeledFilterConfig.from_dataset(quiet)
        assert e.value.field == field and f"{field} > 0" in str(e.value)
        cfg = WheeledFilterConfig.from_dataset(quiet, **{f"sigma_{name}": 0.01})
        assert getattr(cfg, f"sigma_{name}") == 0.01
    assert WheeledFilterConfig.from_dataset(ds).sigma_gyro == base.gyro_noise
