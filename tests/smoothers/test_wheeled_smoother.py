"""legfg.smoothers.wheeled: the slip-mode fixed-lag smoother on the simulated course."""

import dataclasses

import numpy as np
import pytest

import legfg
from legfg import InvalidDataError, InvalidParameterError
from legfg.filters.wheeled import (
    CoveringImu,
    HeldImu,
    WheeledEstimator,
    WheeledFilterConfig,
    initial_estimate,
)
from legfg.problems.wheeled import WheeledConfig, simulate
from legfg.smoothers.wheeled import (
    SlipModeModel,
    encoder_residual,
    motion,
    motion_pieces,
    split_transition,
    wheeled_smoother,
)


def test_motion_jacobian_matches_central_differences():
    rng = np.random.default_rng(0)
    for _ in range(20):
        x = rng.normal(size=6) * [1, 1, 3, 0.5, 0.02, 0.1]
        imu, dt = (rng.normal(), rng.normal()), rng.uniform(0.005, 0.05)
        _, F = motion(x, imu, dt)
        num = np.column_stack([(motion(x + h, imu, dt)[0] - motion(x - h, imu, dt)[0]) / 2e-6
                               for h in np.eye(6) * 1e-6])
        np.testing.assert_allclose(F, num, atol=1e-8)


def test_pieced_motion_jacobian_and_composition():
    rng = np.random.default_rng(1)
    for _ in range(20):
        x = rng.normal(size=6) * [1, 1, 3, 0.5, 0.02, 0.1]
        pieces = [((rng.normal(), rng.normal()), rng.uniform(0.001, 0.01)) for _ in range(3)]
        xn, F = motion_pieces(x, pieces)
        step = x
        for imu, dt in pieces:
            step, _ = motion(step, imu, dt)
        np.testing.assert_allclose(xn, step, atol=1e-12)
        num = np.column_stack([(motion_pieces(x + h, pieces)[0]
                                - motion_pieces(x - h, pieces)[0]) / 2e-6
                               for h in np.eye(6) * 1e-6])
        np.testing.assert_allclose(F, num, atol=1e-8)


def test_each_imu_sample_holds_for_exactly_its_own_period():
    """60 Hz IMU, 100 Hz encoder cycles (one frame when both fall together): over the
    cycles, every sample acts from its time stamp to the next one's."""
    held = HeldImu()
    t_imu = np.arange(1, 61) / 60.0
    t_enc = np.arange(1, 101) / 100.0
    times = np.union1d(np.round(t_imu, 9), np.round(t_enc, 9))
    use: dict = {}
    t_prev = 0.0
    for t in times:
        is_imu, is_enc = np.isclose(t, t_imu).any(), np.isclose(t, t_enc).any()
        if is_imu:
            held.add(t, (float(t), 0.0), is_enc)  # a sample named by its time stamp
        if is_enc and held.latest is None:  # (the filters skip a cycle before any sample)
            t_prev = t
        elif is_enc:
            for (name, _), dt in held.pieces(t_prev, t):
                use[name] = use.get(name, 0.0) + dt
            t_prev = t
    durations = np.array([use[k] for k in sorted(use)])
    # the first sample also holds from the cycle before it; the last one's period is cut
    np.testing.assert_allclose(durations[1:-1], 1 / 60.0, atol=1e-9)
    assert sum(durations) == pytest.approx(1.0 - 0.01)


def test_covering_pieces_give_each_sample_its_own_period_once_it_has_come():
    """A cycle waits for the first IMU sample at or after its end; then each part of it
    is covered by the sample whose period it lies in."""
    imu = CoveringImu()
    t_imu = np.arange(1, 61) / 60.0
    t_enc = np.arange(1, 101) / 100.0
    times = np.union1d(np.round(t_imu, 9), np.round(t_enc, 9))
    use: dict = {}
    waiting, t_prev = [], 0.0
    for t in times:
        if np.isclose(t, t_imu).any():
            imu.add(t, (float(t), 0.0))
        if np.isclose(t, t_enc).any():
            waiting.append(t)
        assert not imu.covers(t + 1e-6)
        while waiting and imu.covers(waiting[0]):
            t1 = waiting.pop(0)
            a = t_prev
            for (name, _), dt in imu.pieces(t_prev, t1):
                # the part (a, a + dt] lies in the covering sample's period
                assert name - 1 / 60.0 - 1e-9 <= a and a + dt <= name + 1e-9
                use[name] = use.get(name, 0.0) + dt
                a += dt
            assert a == pytest.approx(t1)
            t_prev = t1
    assert not waiting
    np.testing.assert_allclose([use[k] for k in sorted(use)], 1 / 60.0, atol=1e-9)
    # nothing covers the end of a stream: the newest sample holds
    assert imu.pieces(1.0, 1.005) == [((1.0, 0.0), pytest.approx(0.005))]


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
    # the smoothed estimates too, of every frame (the last readings, still waiting for
    # their IMU samples when the stream ends, are flushed by finish())
    assert sorted(sm.finish()) == res.frame_index.tolist()


def test_on_slip_it_detects_slip_and_beats_the_no_slip_ekf():
    ds = simulate(WheeledConfig(laps=1, side=1.5), np.random.default_rng(7))
    fc = WheeledFilterConfig.from_dataset(ds)
    res = legfg.run(wheeled_smoother(fc, lag=0.5), ds, initial_estimate(ds))
    ekf = legfg.run(WheeledEstimator(fc, "ekf1"), ds, initial_estimate(ds))
    err, k = _errors(res, ds.truth)
    err_ekf, _ = _errors(ekf, ds.truth)
    assert np.isfinite(res.means()).all() and np.isfinite(res.covs()).all()
    assert err[-1] < 0.1 * err_ekf[-1]  # (0.0034 m against 0.72 m)
    p = np.array([e.modes["slip"][0] for e in res.estimates]) > 0.5
    lab = ds.truth["slip"][k]
    # precision 0.93, recall 0.99 here: a rug is slip over its whole crossing (with a slip
    # component narrower than the over-report, or a speed walk larger than the
    # accelerometer's noise, its middle passed for no slip: recall 0.3-0.6)
    assert (p & lab).sum() / p.sum() > 0.8 and (p & lab).sum() / lab.sum() > 0.95


def test_encoder_residual_is_the_cycle_mean_along_the_motion():
    rng = np.random.default_rng(4)
    for _ in range(20):
        xi, xj = (rng.normal(size=6) * [1, 1, 3, 0.5, 0.02, 0.1] for _ in range(2))
        z, g = rng.normal(size=2) * [0.3, 0.5], rng.normal() * 0.5
        r, (Ji, Jj) = encoder_residual(z, g, xi, xj)
        d = np.sign(z[0]) or 1.0
        np.testing.assert_allclose(r, [d * (z[0] - 0.5 * (xi[3] + xj[3])),
                                       z[1] - g + 0.5 * (xi[4] + xj[4])])
        for x, J, which in ((xi, Ji, 0), (xj, Jj, 1)):
            def f(y, which=which):
                return encoder_residual(z, g, *((y, xj) if which == 0 else (xi, y)))[0]
            num = np.column_stack([(f(x + h) - f(x - h)) / 2e-6 for h in np.eye(6) * 1e-6])
            np.testing.assert_allclose(J, num, atol=1e-8)
    # an over-report is positive whichever way the robot drives
    x = np.zeros(6)
    x[3] = -0.2
    assert encoder_residual(np.array([-0.3, 0.0]), 0.0, x, x)[0][0] == pytest.approx(0.1)
    x[3] = 0.2
    assert encoder_residual(np.array([0.3, 0.0]), 0.0, x, x)[0][0] == pytest.approx(0.1)


def test_the_split_mode_chain_lumps_back_to_the_seeds():
    """Lumping the two slip modes gives seed 004's chain from every state, so any
    distribution over the three modes evolves, lumped, as the two-mode chain does."""
    from legfg.filters.wheeled import SEED_TRANSITION

    for M in (np.asarray(SEED_TRANSITION), np.array([[0.7, 0.3], [0.2, 0.8]])):
        T = split_transition(M)
        np.testing.assert_allclose(T.sum(axis=1), 1.0)
        lump = np.array([[1, 0], [0, 1], [0, 1]])
        np.testing.assert_allclose(T @ lump, lump @ M, atol=1e-15)
        p = np.array([0.6, 0.3, 0.1])
        for _ in range(5):
            q = p @ lump
            p = p @ T
            np.testing.assert_allclose(p @ lump, q @ M, atol=1e-12)


def test_a_restart_keeps_every_reading_and_record(monkeypatch):
    """A gtsam failure in an update that adds waiting readings: the smoother restarts from
    its last good estimate, the readings wait again (none is lost, none is added twice:
    the frame is retried) and every frame still has a smoothed estimate."""
    from legfg.smoothers import fixed_lag

    ds = simulate(dataclasses.replace(WheeledConfig(laps=1, side=1.5), regions=()),
                  np.random.default_rng(6))
    f = ds.frames
    imu_only = np.flatnonzero(f.present["gyro"] & ~f.present["enc"])
    target = int(imu_only[100])
    sm = wheeled_smoother(WheeledFilterConfig.from_dataset(ds), lag=0.5)
    push, state = fixed_lag.FixedLagSmoother._push, {"fired": False}

    def failing_push(self, upd):
        if getattr(self, "_frame", None) == target and not state["fired"] and len(upd.factors) >= 2:
            state["fired"] = True
            raise RuntimeError("injected: indeterminant linear system")
        return push(self, upd)

    step = fixed_lag.FixedLagSmoother.step

    def step_noting_the_frame(self, frame):
        self._frame = frame.index
        return step(self, frame)

    monkeypatch.setattr(fixed_lag.FixedLagSmoother, "_push", failing_push)
    monkeypatch.setattr(fixed_lag.FixedLagSmoother, "step", step_noting_the_frame)
    res = legfg.run(sm, ds, initial_estimate(ds))
    assert state["fired"] and sm.stats["recoveries"] == 1 and not sm.stats["rejected_frames"]
    assert sorted(sm.finish()) == res.frame_index.tolist()
    err, _ = _errors(res, ds.truth)
    assert err.max() < 0.05


def test_invalid_imu_frames_raise_before_changing_anything():
    from legfg.types import Frame

    ds = simulate(dataclasses.replace(WheeledConfig(laps=1, side=1.5), regions=()),
                  np.random.default_rng(6))
    sm = wheeled_smoother(WheeledFilterConfig.from_dataset(ds), lag=0.5)
    sm.reset(initial_estimate(ds))
    frames = list(ds.frames)[:40]
    for fr in frames:
        sm.step(fr)
    b = sm.builder
    n_samples, n_waiting = len(b.periods.samples), len(b.waiting)
    last = frames[-1]
    for t, data, field in ((float("nan"), {"gyro": 0.0, "acc": [0.0, 0.0]}, "t"),
                           (last.t - 0.05, {"gyro": 0.0, "acc": [0.0, 0.0]}, "t"),
                           (last.t + 0.01, {"gyro": 0.0, "acc": [0.0, 0.0],
                                            "enc": [np.nan, 1.0]}, "enc"),
                           (last.t + 0.01, {"gyro": np.nan, "acc": [0.0, 0.0]}, "gyro")):
        with pytest.raises(InvalidDataError) as e:
            b.add(Frame(t, "sample", data, 999))
        assert e.value.field == field and e.value.index == 999
        assert len(b.periods.samples) == n_samples and len(b.waiting) == n_waiting


def test_bad_settings():
    with pytest.raises(InvalidParameterError) as e:
        SlipModeModel(slip_v=0.0)
    assert e.value.field == "slip_v"
    with pytest.raises(InvalidParameterError):
        wheeled_smoother(WheeledFilterConfig(), lag=0.0)
    for bad in (((0.9, 0.2), (0.1, 0.9)), ((0.99, 0.01), (0.6, 0.4)), ((1.0,), (0.0,))):
        with pytest.raises(InvalidParameterError) as e:
            SlipModeModel(transition=bad)
        assert e.value.field == "transition"
