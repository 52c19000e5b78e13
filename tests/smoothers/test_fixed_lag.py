"""legfg.smoothers.fixed_lag on a linear-Gaussian toy: with a lag covering the whole run the
current estimate equals the Kalman filter and the final window the RTS smoother."""

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter as FPKalmanFilter

import legfg
from legfg import Dataset, FrameTable, GaussianEstimate, InvalidParameterError
from legfg.filters.kalman import KalmanFilter
from legfg.smoothers import FixedLagSmoother, LinearGaussianBuilder


def toy(n=40, seed=0):
    rng = np.random.default_rng(seed)
    d, m = 3, 1
    F = np.array([[1, 0.1, 0.005], [0, 1, 0.1], [0, 0, 1.0]])
    Q = np.diag([1e-4, 1e-3, 1e-2])
    H = np.array([[1.0, 0, 0]])
    R = np.array([[0.05]])
    x, zs = np.zeros(d), []
    for _ in range(n):
        x = F @ x + rng.multivariate_normal(np.zeros(d), Q)
        zs.append(H @ x + rng.multivariate_normal(np.zeros(m), R))
    ds = Dataset(FrameTable(np.arange(1, n + 1) * 0.1, ["sample"] * n, {"z": np.array(zs)}))
    return F, Q, H, R, ds, GaussianEstimate(0.0, np.zeros(d), np.eye(d))


def filterpy_kf(F, Q, H, R, ds, prior):
    kf = FPKalmanFilter(dim_x=3, dim_z=1)
    kf.F, kf.Q, kf.H, kf.R, kf.x, kf.P = F, Q, H, R, prior.mean.copy(), prior.cov.copy()
    xs, Ps = [], []
    for fr in ds.frames:
        kf.predict()
        kf.update(fr.data["z"])
        xs.append(kf.x.copy())
        Ps.append(kf.P.copy())
    return np.array(xs), np.array(Ps), kf


@pytest.mark.parametrize("kind", ["incremental", "batch"])
def test_full_lag_equals_kalman_filter_and_rts(kind):
    F, Q, H, R, ds, prior = toy()
    sm = FixedLagSmoother(LinearGaussianBuilder(F, Q, H, R), lag=100.0, kind=kind)
    res = legfg.run(sm, ds, prior)
    xs, Ps, kf = filterpy_kf(F, Q, H, R, ds, prior)
    np.testing.assert_allclose(res.means(), xs, atol=1e-6)
    np.testing.assert_allclose(res.covs(), Ps, atol=1e-6)
    smoothed = sm.finish()
    xr, Pr, _, _ = kf.rts_smoother(xs, Ps, Fs=[F] * len(xs), Qs=[Q] * len(xs))
    np.testing.assert_allclose(np.array([e.mean for e in smoothed.values()]), xr, atol=1e-6)
    np.testing.assert_allclose(np.array([e.cov for e in smoothed.values()]), Pr, atol=1e-6)


def test_short_lag_smoothed_estimate_between_filter_and_rts():
    F, Q, H, R, ds, prior = toy(n=80, seed=1)
    sm = FixedLagSmoother(LinearGaussianBuilder(F, Q, H, R), lag=0.5)
    res = legfg.run(sm, ds, prior)
    xs, Ps, kf = filterpy_kf(F, Q, H, R, ds, prior)
    np.testing.assert_allclose(res.means(), xs, atol=1e-6)  # the online estimate is the KF's
    window = sm.window_estimates()
    assert 0 < len(window) <= 6 and max(window) == 79  # the last lag's worth of frames
    lagged = sm.finish()
    assert all(np.allclose(window[i].mean, lagged[i].mean) for i in window)
    # a lagged estimate has the variance of a fixed-lag smoother: below the filter's
    for i in range(10, 60):
        assert np.trace(lagged[i].cov) < np.trace(Ps[i]) - 1e-9


@pytest.mark.parametrize("block", [None, 0.2, 0.35])
def test_lagged_estimate_is_a_prefix_smoother_with_at_least_the_lag(block):
    """Each lagged estimate is the RTS estimate over the data up to some later frame j: with
    ``marginalize_every=h`` the data behind it span between lag and lag + 2h (without
    blocks, the lag less one sample: the record is taken before the update that would
    marginalise it), and the online estimate is still the Kalman filter's."""
    F, Q, H, R, ds, prior = toy(n=60, seed=2)
    lag, dt = 0.5, 0.1
    sm = FixedLagSmoother(LinearGaussianBuilder(F, Q, H, R), lag=lag, marginalize_every=block)
    res = legfg.run(sm, ds, prior)
    xs, Ps, kf = filterpy_kf(F, Q, H, R, ds, prior)
    np.testing.assert_allclose(res.means(), xs, atol=1e-6)
    np.testing.assert_allclose(res.covs(), Ps, atol=1e-6)
    lagged = sm.finish()
    prefix = {}  # j -> RTS means over frames 0..j
    for j in range(len(xs)):
        xr, Pr, _, _ = kf.rts_smoother(xs[: j + 1], Ps[: j + 1], Fs=[F] * (j + 1),
                                       Qs=[Q] * (j + 1))
        prefix[j] = (xr, Pr)
    h = 0.0 if block is None else block
    spans = []
    for i in range(len(xs) - 12):  # frames that left the window before the end
        js = [j for j in range(i, len(xs)) if np.allclose(prefix[j][0][i], lagged[i].mean,
                                                          atol=1e-8)
              and np.allclose(prefix[j][1][i], lagged[i].cov, atol=1e-8)]
        assert js, f"frame {i}: the lagged estimate is no prefix smoother's"
        spans.append((js[0] - i) * dt)
    spans = np.array(spans)
    assert spans.min() >= lag - dt - 1e-9 and spans.max() <= lag + 2 * h + 1e-9
    if block is not None:  # blocks: several frames leave together, so the span varies
        assert np.ptp(spans) > dt / 2


def test_bad_marginalize_every():
    F, Q, H, R, *_ = toy(n=2)
    with pytest.raises(InvalidParameterError) as e:
        FixedLagSmoother(LinearGaussianBuilder(F, Q, H, R), lag=1.0, marginalize_every=0.0)
    assert e.value.field == "marginalize_every"


def test_bad_lag():
    F, Q, H, R, *_ = toy(n=2)
    with pytest.raises(InvalidParameterError):
        FixedLagSmoother(LinearGaussianBuilder(F, Q, H, R), lag=0.0)


class FailingOnce(LinearGaussianBuilder):
    """Adds an unconstrained variable at frame 5 (or at each frame of ``fail_at``) on the
    first ``times`` attempts: gtsam cannot solve."""

    def __init__(self, *a, fail_at=5, times=1):
        super().__init__(*a)
        self.fail_at = {fail_at} if isinstance(fail_at, int) else set(fail_at)
        self.times = times

    def add(self, frame, mean_of=None):
        upd = super().add(frame, mean_of)
        if frame.index in self.fail_at and self.times > 0:
            self.times -= 1
            import gtsam

            from legfg.factors.base import custom_factor
            from legfg.keys import param_key

            p = param_key(0)  # a variable that no factor informs (zero Jacobian)
            upd.factors.append(custom_factor(gtsam.noiseModel.Unit.Create(1), [p],
                                             lambda xs: (np.zeros(1), [np.zeros((1, 1))])))
            upd.values[p] = np.zeros(1)
            upd.timestamps[p] = frame.t
        return upd


def test_gtsam_failure_is_recovered_and_reported():
    F, Q, H, R, ds, prior = toy(n=20)
    sm = FixedLagSmoother(FailingOnce(F, Q, H, R), lag=100.0, qr=False)  # Cholesky raises
    res = legfg.run(sm, ds, prior)
    assert sm.stats["recoveries"] == 1 and sm.stats["failures"][0][0] == 5
    assert res.frame_index.size == 20 and np.isfinite(res.means()).all()
    assert res.stats["recoveries"] == 1  # reported in the run result


def test_a_frame_failing_again_after_the_restart_is_rejected_and_counted():
    F, Q, H, R, ds, prior = toy(n=20)
    sm = FixedLagSmoother(FailingOnce(F, Q, H, R, times=2), lag=100.0, qr=False)
    res = legfg.run(sm, ds, prior)
    assert [i for i, _ in sm.stats["rejected_frames"]] == [5]
    assert res.frame_index.size == 20 and np.isfinite(res.means()).all()
    # the next frame starts from the last good estimate (frame 4), less confident: its
    # estimate equals a Kalman filter's that skips frame 5 from an inflated frame-4 state
    kf = KalmanFilter(F, Q, H, R)
    kf.reset(prior)
    for f in list(ds.frames)[:5]:
        e4 = kf.step(f)
    # the rejected frame's own estimate is that restart point, at its time (as an EKF's)
    held = res.estimates[list(res.frame_index).index(5)]
    assert held.t == ds.frames[5].t
    np.testing.assert_allclose(held.mean, e4.mean, atol=1e-6)
    np.testing.assert_allclose(held.cov, sm._inflation * e4.cov, atol=1e-6)
    assert sm.finish()[5] is held  # it never entered the graph: nothing to smooth
    kf.reset(GaussianEstimate(e4.t, e4.mean, sm._inflation * e4.cov))
    ref = kf.step(ds.frames[6])
    got = res.estimates[list(res.frame_index).index(6)]
    np.testing.assert_allclose(got.mean, ref.mean, atol=1e-6)
    np.testing.assert_allclose(got.cov, ref.cov, atol=1e-6)


def _kf_from(F, Q, H, R, ds, prior, last: int, cov_of, frame: int):
    """A Kalman filter's estimate at ``frame`` after stepping frames 0..``last`` and
    restarting there with covariance ``cov_of(estimate)`` (skipping what lies between)."""
    kf = KalmanFilter(F, Q, H, R)
    kf.reset(prior)
    for f in list(ds.frames)[: last + 1]:
        e = kf.step(f)
    kf.reset(GaussianEstimate(e.t, e.mean, cov_of(e)))
    return kf.step(ds.frames[frame])


class PhaseLost(FailingOnce):
    """Frame 5 (an event) fails twice and is rejected; frame 6 then contradicts the phase
    the smoother is left in, as a liftoff in flight does after a rejected touchdown."""

    def add(self, frame, mean_of=None):
        from legfg.errors import InvalidDataError

        if frame.index in self.bad:
            raise InvalidDataError("liftoff without a preceding touchdown", index=frame.index,
                                   field="kind")
        return super().add(frame, mean_of)


def test_an_event_contradicting_the_phase_after_a_rejection_is_rejected_not_raised():
    F, Q, H, R, ds, prior = toy(n=20)
    b = PhaseLost(F, Q, H, R, times=2)
    b.bad = {6}
    sm = FixedLagSmoother(b, lag=100.0, qr=False)
    res = legfg.run(sm, ds, prior)
    assert [i for i, _ in sm.stats["rejected_frames"]] == [5, 6]
    assert "without a preceding" in sm.stats["rejected_frames"][1][1]
    # frames 5 and 6, not applied, are held at the restart point
    assert res.frame_index.size == 20 and np.isfinite(res.means()).all()
    e5, e6 = (res.estimates[list(res.frame_index).index(i)] for i in (5, 6))
    np.testing.assert_array_equal(e5.mean, e6.mean)
    np.testing.assert_array_equal(e5.cov, e6.cov)
    # the same error with no rejection before it is the data's: it is raised
    b = PhaseLost(F, Q, H, R, times=0)
    b.bad = {6}
    with pytest.raises(legfg.InvalidDataError, match="frame 6"):
        legfg.run(FixedLagSmoother(b, lag=100.0, qr=False), ds, prior)


def test_restart_inflation_is_capped():
    """Seven rejections in a row: the restart before frame 12 inflates frame 4's covariance
    by MAX_RESTART_INFLATION, not by 4**7."""
    from legfg.smoothers.fixed_lag import MAX_RESTART_INFLATION

    F, Q, H, R, ds, prior = toy(n=20)
    sm = FixedLagSmoother(FailingOnce(F, Q, H, R, fail_at=range(5, 12), times=100),
                          lag=100.0, qr=False)
    res = legfg.run(sm, ds, prior)
    assert [i for i, _ in sm.stats["rejected_frames"]] == list(range(5, 12))
    assert 4.0 ** 7 > MAX_RESTART_INFLATION and "cold_restarts" not in sm.stats
    ref = _kf_from(F, Q, H, R, ds, prior, 4, lambda e: MAX_RESTART_INFLATION * e.cov, 12)
    got = res.estimates[list(res.frame_index).index(12)]
    np.testing.assert_allclose(got.mean, ref.mean, atol=1e-6)
    np.testing.assert_allclose(got.cov, ref.cov, rtol=1e-5, atol=1e-6)


def test_a_lost_smoother_restarts_cold_from_the_prior_covariance():
    """More than max_consecutive_rejections in a row: the smoother starts afresh from the
    last good mean with the run's prior covariance added to the last good one."""
    F, Q, H, R, ds, prior = toy(n=20)
    sm = FixedLagSmoother(FailingOnce(F, Q, H, R, fail_at=range(5, 8), times=100),
                          lag=100.0, qr=False, max_consecutive_rejections=2)
    res = legfg.run(sm, ds, prior)
    assert [i for i, _ in sm.stats["rejected_frames"]] == [5, 6, 7]
    assert sm.stats["cold_restarts"] == 1 and res.frame_index.size == 20
    ref = _kf_from(F, Q, H, R, ds, prior, 4, lambda e: e.cov + prior.cov, 8)
    cold = res.estimates[list(res.frame_index).index(7)]  # held at the cold restart point
    e4 = res.estimates[list(res.frame_index).index(4)]
    np.testing.assert_allclose(cold.cov, e4.cov + prior.cov, rtol=1e-9)
    got = res.estimates[list(res.frame_index).index(8)]
    np.testing.assert_allclose(got.mean, ref.mean, atol=1e-6)
    np.testing.assert_allclose(got.cov, ref.cov, rtol=1e-5, atol=1e-6)


def test_after_a_cold_restart_the_cold_estimate_is_the_restart_point():
    """Frames 5-7 are rejected (cold restart at 7); frame 8 fails once more and is retried
    from the cold estimate, not from the pre-cold last good one."""
    F, Q, H, R, ds, prior = toy(n=20)
    sm = FixedLagSmoother(FailingOnce(F, Q, H, R, fail_at=range(5, 9), times=7),
                          lag=100.0, qr=False, max_consecutive_rejections=2)
    res = legfg.run(sm, ds, prior)
    assert [i for i, _ in sm.stats["rejected_frames"]] == [5, 6, 7]
    assert sm.stats["cold_restarts"] == 1
    ref = _kf_from(F, Q, H, R, ds, prior, 4, lambda e: e.cov + prior.cov, 8)
    got = res.estimates[list(res.frame_index).index(8)]
    np.testing.assert_allclose(got.mean, ref.mean, atol=1e-6)
    np.testing.assert_allclose(got.cov, ref.cov, rtol=1e-5, atol=1e-6)


def test_too_many_consecutive_rejections_are_a_typed_error():
    """...and rejections continuing after the cold restart raise EstimatorFailure."""
    from legfg import EstimatorFailure

    F, Q, H, R, ds, prior = toy(n=20)
    sm = FixedLagSmoother(FailingOnce(F, Q, H, R, fail_at=range(5, 20), times=100),
                          lag=100.0, qr=False, max_consecutive_rejections=0)
    with pytest.raises(EstimatorFailure) as e:
        legfg.run(sm, ds, prior)
    assert e.value.index == 6 and sm.stats["cold_restarts"] == 1  # frame 5: the cold restart
    with pytest.raises(InvalidParameterError):
        FixedLagSmoother(FailingOnce(F, Q, H, R), lag=1.0, max_consecutive_rejections=-1)


class LeavingTheDomainOnce(LinearGaussianBuilder):
    """Declares the estimate of frame 7 outside the model's domain, once."""

    def __init__(self, *a):
        super().__init__(*a)
        self.flagged = False
        self.frame = None

    def add(self, frame, mean_of=None):
        self.frame = frame.index
        return super().add(frame, mean_of)

    def outside_domain(self, mean, upd):
        if self.frame == 7 and not self.flagged:
            self.flagged = True
            return True
        return False


def test_a_state_outside_the_domain_restarts_from_the_last_good_estimate():
    F, Q, H, R, ds, prior = toy(n=20)
    sm = FixedLagSmoother(LeavingTheDomainOnce(F, Q, H, R), lag=100.0)
    res = legfg.run(sm, ds, prior)
    assert sm.stats["recoveries"] == 1 and sm.stats["failures"][0] == (
        7, "state outside the model's domain")
    assert res.frame_index.size == 20 and not sm.stats["rejected_frames"]


def test_non_finite_estimate_restarts_from_the_last_good_one(monkeypatch):
    F, Q, H, R, ds, prior = toy(n=20)
    sm = FixedLagSmoother(LinearGaussianBuilder(F, Q, H, R), lag=100.0)
    calls = {"n": 0}
    orig = FixedLagSmoother._estimate

    def poisoned(self, key):
        calls["n"] += 1
        mean, cov = orig(self, key)
        return (mean * np.nan, cov) if calls["n"] == 8 else (mean, cov)

    monkeypatch.setattr(FixedLagSmoother, "_estimate", poisoned)
    res = legfg.run(sm, ds, prior)
    assert sm.stats["recoveries"] == 1 and "non-finite" in sm.stats["failures"][0][1]
    assert np.isfinite(res.means()).all() and res.frame_index.size == 20
    smoothed = sm.finish()  # records the diverged smoother could not smooth: counted, and
    # their online estimates stand in
    assert all(np.isfinite(e.mean).all() for e in smoothed.values())
    assert len(smoothed) == 20 and sm.stats["lost_smoothed"] >= 1


class OverflowingOnce(LinearGaussianBuilder):
    """A model that overflows (math.exp of a diverged state) once, at frame 5."""

    def __init__(self, *a):
        super().__init__(*a)
        self.raised = False

    def add(self, frame, mean_of=None):
        if frame.index == 5 and not self.raised:
            self.raised = True
            raise OverflowError(34, "Numerical result out of range")
        return super().add(frame, mean_of)


def test_a_model_overflow_is_recovered_like_a_gtsam_failure():
    F, Q, H, R, ds, prior = toy(n=20)
    sm = FixedLagSmoother(OverflowingOnce(F, Q, H, R), lag=100.0)
    res = legfg.run(sm, ds, prior)
    assert sm.stats["recoveries"] == 1 and sm.stats["failures"][0][0] == 5
    assert res.frame_index.size == 20 and np.isfinite(res.means()).all()


class AlwaysOutside(LinearGaussianBuilder):
    """Frame 7's estimate is outside the domain however often it is retried."""

    def add(self, frame, mean_of=None):
        self.frame = frame.index
        return super().add(frame, mean_of)

    def outside_domain(self, mean, upd):
        return self.frame == 7


def test_a_rejected_frame_leaves_no_smoothed_estimate_from_the_failed_smoother():
    """The failed smoother already holds the rejected frame: its pending lagged records
    lose their smoothing (counted) and take their online estimates, never one read from
    it; the rejected frame's is its held estimate."""
    F, Q, H, R, ds, prior = toy(n=20)
    sm = FixedLagSmoother(AlwaysOutside(F, Q, H, R), lag=0.35)
    res = legfg.run(sm, ds, prior)
    assert [i for i, _ in sm.stats["rejected_frames"]] == [7]
    online = dict(zip(res.frame_index.tolist(), res.estimates))
    smoothed = sm.finish()
    assert sorted(smoothed) == list(range(20)) and smoothed[7] is online[7]
    lost = [i for i in range(7) if smoothed[i] is online[i]]
    # the two restarts (the failure, then the rejection) each cut a window short
    assert len(lost) == sm.stats["lost_smoothed"] > 0
    assert all(np.isfinite(e.mean).all() for e in smoothed.values())


class WithReadings(LinearGaussianBuilder):
    def add(self, frame, mean_of=None):
        upd = super().add(frame, mean_of)
        upd.readings = upd.factors[1:]
        return upd


def test_sustained_inconsistency_right_after_a_restart_never_escapes():
    """Gross outliers with a one-reading residual window: the residual check fires on the
    retried frame too; that is a divergence handled like any other, not an escape."""
    F, Q, H, R, ds, prior = toy(n=20)
    z = ds.frames.channels["z"].copy()
    z[8:12] += 50.0
    bad = Dataset(FrameTable(ds.frames.t, ["sample"] * 20, {"z": z}))
    sm = FixedLagSmoother(WithReadings(F, Q, H, R), lag=100.0, divergence_chi2=2.0,
                          divergence_window=1)
    res = legfg.run(sm, bad, prior)
    assert np.isfinite(res.means()).all()
    assert sm.stats.get("nis_resets", 0) >= 1


class EventRestarting(FailingOnce):
    """Frames in ``fail_at`` always fail; those in ``events`` are phase changes whose
    ``event_restart`` gives an estimate (the last good one, its mean shifted by 1)."""

    def __init__(self, *a, events=(), **kw):
        super().__init__(*a, **kw)
        self.events, self.calls = set(events), []

    def event_restart(self, frame, last):
        self.calls.append(frame.index)
        if frame.index not in self.events:
            return None
        return GaussianEstimate(frame.t, last.mean + 1.0, last.cov, phase="other")


def test_an_event_restart_starts_the_new_phase_but_stays_a_rejection():
    from legfg import EstimatorFailure

    F, Q, H, R, ds, prior = toy(n=20)
    b = EventRestarting(F, Q, H, R, fail_at=[5], times=100, events=[5])
    sm = FixedLagSmoother(b, lag=100.0, qr=False)
    res = legfg.run(sm, ds, prior)
    assert b.calls == [5] and sm.stats["event_restarts"] == 1
    assert [i for i, _ in sm.stats["rejected_frames"]] == [5]
    assert sm.stats["frames"] == 19  # applied frames only
    e4, e5 = (res.estimates[list(res.frame_index).index(i)] for i in (4, 5))
    # the restart point is the hook's estimate (from the inflated last good one) ...
    assert e5.phase == "other" and e5.t == ds.frames[5].t
    np.testing.assert_allclose(e5.mean, e4.mean + 1.0, atol=1e-6)
    np.testing.assert_allclose(e5.cov, sm._inflation * e4.cov, rtol=1e-6)
    # ... and frame 6 is applied from it, like a Kalman filter restarted there
    kf = KalmanFilter(F, Q, H, R)
    kf.reset(GaussianEstimate(e5.t, e5.mean, e5.cov))
    ref = kf.step(ds.frames[6])
    got = res.estimates[list(res.frame_index).index(6)]
    np.testing.assert_allclose(got.mean, ref.mean, atol=1e-6)
    # event restarts do not end a run of rejections: with every frame failing, the limit
    # on consecutive rejections still leads to a cold restart and then to the typed error
    b = EventRestarting(F, Q, H, R, fail_at=range(5, 20), times=1000, events=range(5, 20))
    sm = FixedLagSmoother(b, lag=100.0, qr=False, max_consecutive_rejections=2)
    with pytest.raises(EstimatorFailure):
        legfg.run(sm, ds, prior)
    assert sm.stats["cold_restarts"] == 1 and sm.stats["event_restarts"] == 4


def test_a_held_estimate_keeps_the_discrete_modes():
    F, Q, H, R, ds, prior = toy(n=20)

    class WithModes(FailingOnce):
        def modes_of(self, mean_of):
            return {"slip": np.array([0.25, 0.75])}

    sm = FixedLagSmoother(WithModes(F, Q, H, R, times=2), lag=100.0, qr=False)
    res = legfg.run(sm, ds, prior)
    assert [i for i, _ in sm.stats["rejected_frames"]] == [5]
    held = res.estimates[list(res.frame_index).index(5)]
    np.testing.assert_array_equal(held.modes["slip"], [0.25, 0.75])
