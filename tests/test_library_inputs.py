"""Bad input through the library API (not the bench's command line): every estimator's
prior, the run loop's prior time, smoother settings, frame tables built by hand, wheeled
readings of the wrong shape, the SLIP EKF's configuration, the metrics and calibrations.
Each gives a typed legfg error naming its field, where it used to crash the interpreter
(``relinearize_skip=0``: gtsam divides by it), raise an untyped exception, or return
NaN or a silently wrong answer."""

import math

import numpy as np
import pytest

import legfg
from legfg.errors import InvalidDataError, InvalidParameterError, SimulationError
from legfg.types import Dataset, Frame, FrameTable, GaussianEstimate


@pytest.fixture(scope="module")
def slip_run():
    from legfg.filters import SlipEKFConfig, calibrate_process_noise
    from legfg.problems.slip_hopper import SlipHopperConfig, simulate

    cfg = SlipHopperConfig(n_steps=2)
    ds = simulate(cfg, np.random.default_rng(0))
    Q = calibrate_process_noise(ds, "AAM", cfg.k)
    return ds, cfg, Q, SlipEKFConfig("AAM", "ESMt", cfg.k, cfg.T, Q, ds.meta["sigma"])


@pytest.fixture(scope="module")
def wheeled_run():
    from legfg.problems.wheeled import WheeledConfig, simulate

    return simulate(WheeledConfig(side=0.5, speed=0.5), np.random.default_rng(0))


@pytest.fixture(scope="module")
def quadruped_run():
    from legfg.problems.quadruped import QuadrupedConfig, simulate

    return simulate(QuadrupedConfig(duration=1.0, static_s=0.5), np.random.default_rng(0))


def _raises(exc, field, fn):
    with pytest.raises(exc) as e:
        fn()
    assert e.value.field == field, str(e.value)


def _bad_priors(p: GaussianEstimate, quaternion: slice | None = None):
    """(field, prior) pairs an estimator must refuse."""
    cov_bad = p.cov.copy()
    cov_bad[0, 1] += 1e-3 * max(1.0, abs(cov_bad[0, 0]))  # asymmetric
    out = [("prior.mean", GaussianEstimate(p.t, p.mean * np.nan, p.cov, phase=p.phase)),
           ("prior.cov", GaussianEstimate(p.t, p.mean, -p.cov, phase=p.phase)),
           ("prior.cov", GaussianEstimate(p.t, p.mean, p.cov * np.inf, phase=p.phase)),
           ("prior.cov", GaussianEstimate(p.t, p.mean, cov_bad, phase=p.phase)),
           ("prior.mean", GaussianEstimate(p.t, p.mean[:-1], p.cov, phase=p.phase)),
           ("prior.t", GaussianEstimate(float("nan"), p.mean, p.cov, phase=p.phase))]
    if quaternion is not None:
        m = p.mean.copy()
        m[quaternion] = 0.0
        out.append(("prior.mean", GaussianEstimate(p.t, m, p.cov)))
    return out


def test_relinearize_skip_zero_is_refused_not_a_crash(slip_run, wheeled_run):
    """gtsam's iSAM2 divides by relinearizeSkip: 0 killed the process (SIGFPE)."""
    from legfg.filters.ins import InsConfig
    from legfg.filters.wheeled import WheeledFilterConfig
    from legfg.smoothers.quadruped import StrideSmoother
    from legfg.smoothers.slip import slip_smoother
    from legfg.smoothers.wheeled import wheeled_smoother

    _, _, _, ec = slip_run
    fc = WheeledFilterConfig.from_dataset(wheeled_run)
    for make in (lambda **kw: slip_smoother(ec, 1.0, **kw),
                 lambda **kw: wheeled_smoother(fc, **kw),
                 lambda **kw: StrideSmoother(InsConfig(), **kw)):
        for bad in (0, -1, 2.5, True, "1"):
            _raises(InvalidParameterError, "relinearize_skip",
                    lambda b=bad: make(relinearize_skip=b))
        for bad in (-1.0, float("nan"), "0.1"):
            _raises(InvalidParameterError, "relinearize_threshold",
                    lambda b=bad: make(relinearize_threshold=b))
    _raises(InvalidParameterError, "lag", lambda: slip_smoother(ec, "1"))
    _raises(InvalidParameterError, "lag", lambda: wheeled_smoother(fc, lag="1"))
    _raises(InvalidParameterError, "contact_sigma",
            lambda: StrideSmoother(InsConfig(), contacts=True, contact_sigma="0.1"))


def test_every_slip_estimator_refuses_a_bad_prior(slip_run):
    from legfg.filters import SlipEKF
    from legfg.filters.slip_params import AugmentedSlipEKF
    from legfg.smoothers.slip import LegParamsModel, slip_smoother

    ds, cfg, _, ec = slip_run
    p = ds.meta["prior"]
    lp = LegParamsModel(k=cfg.k, c=0.0)
    for make in (lambda: SlipEKF(ec), lambda: slip_smoother(ec, 1.0),
                 lambda: AugmentedSlipEKF(ec, lp)):
        for field, bad in _bad_priors(p):
            _raises(InvalidDataError, field, lambda b=bad, m=make: legfg.run(m(), ds, b))
        _raises(InvalidDataError, "prior.phase", lambda m=make: legfg.run(
            m(), ds, GaussianEstimate(p.t, p.mean, p.cov, phase=None)))


def test_prior_time_is_finite_and_not_after_a_strict_datasets_first_frame(slip_run,
                                                                         quadruped_run):
    """A prior after the first frame used to give a silently wrong run (StrideSmoother:
    final position off by 0.7 m) or an IndexError, and a NaN time NaN estimates."""
    from legfg.filters import SlipEKF
    from legfg.filters.ins import InsConfig, InsEkf, initial_estimate
    from legfg.smoothers.quadruped import StrideSmoother

    ds, _, _, ec = slip_run
    p = ds.meta["prior"]
    late = GaussianEstimate(float(ds.frames.t[:2].mean()), p.mean, p.cov, phase=p.phase)
    _raises(InvalidDataError, "prior.t", lambda: legfg.run(SlipEKF(ec), ds, late))
    for t in (-math.inf, "0"):  # the estimators predict from the prior's time
        _raises(InvalidDataError, "prior.t", lambda t=t: legfg.run(
            SlipEKF(ec), ds, GaussianEstimate(t, p.mean, p.cov, phase=p.phase)))
    q0 = initial_estimate(quadruped_run)
    for est in (InsEkf(InsConfig.from_dataset(quadruped_run)),
                StrideSmoother(InsConfig.from_dataset(quadruped_run))):
        _raises(InvalidDataError, "prior.t", lambda e=est: legfg.run(
            e, quadruped_run, GaussianEstimate(q0.t + 1.0, q0.mean, q0.cov)))


def test_quadruped_and_wheeled_estimators_refuse_a_bad_prior(quadruped_run, wheeled_run):
    from legfg.filters.ins import InsConfig, InsEkf
    from legfg.filters.ins import initial_estimate as q_prior
    from legfg.filters.wheeled import (
        WheeledEstimator,
        WheeledFilterConfig,
        WheelOdometry,
    )
    from legfg.filters.wheeled import initial_estimate as w_prior
    from legfg.smoothers.quadruped import StrideSmoother
    from legfg.smoothers.wheeled import wheeled_smoother

    ic = InsConfig.from_dataset(quadruped_run)
    for make in (lambda: InsEkf(ic), lambda: StrideSmoother(ic)):
        for field, bad in _bad_priors(q_prior(quadruped_run), quaternion=slice(6, 10)):
            _raises(InvalidDataError, field,
                    lambda b=bad, m=make: legfg.run(m(), quadruped_run, b))
    fc = WheeledFilterConfig.from_dataset(wheeled_run)
    for make in (lambda: WheeledEstimator(fc, "imm"), lambda: WheeledEstimator(fc, "ekf1"),
                 lambda: WheelOdometry(fc), lambda: wheeled_smoother(fc)):
        for field, bad in _bad_priors(w_prior(wheeled_run)):
            _raises(InvalidDataError, field,
                    lambda b=bad, m=make: legfg.run(m(), wheeled_run, b))


def test_run_batch_refuses_corrupted_or_no_datasets(slip_run):
    from legfg.filters import run_batch

    ds, _, _, ec = slip_run
    fr = ds.frames
    ch = {k: v.copy() for k, v in fr.channels.items()}
    ch["theta"][5] = np.nan
    bad = Dataset(FrameTable(fr.t, fr.kinds(), ch, fr.present, strict=False), ds.truth,
                  ds.meta, strict=False)
    with pytest.raises(InvalidDataError) as e:
        run_batch([bad], [ec])
    assert (e.value.index, e.value.field) == (5, "theta")
    _raises(InvalidParameterError, "datasets", lambda: run_batch([], []))
    p = ds.meta["prior"]
    _raises(InvalidDataError, "prior.t", lambda: run_batch(
        [ds], [ec], [GaussianEstimate(float("nan"), p.mean, p.cov, phase=p.phase)]))


def test_frame_tables_built_by_hand():
    t = FrameTable([], [], {"a": np.zeros((0, 3))})  # an empty log with channels
    assert len(t) == 0 and t.problems == []
    for frames, field in (([Frame(0.0, "sample", {"theta": "abc"})], "theta"),
                          ([Frame(0.0, "sample", {"theta": [1, 2, [3]]})], "theta"),
                          ([Frame(0.0, "sample", None)], "data")):
        with pytest.raises(InvalidDataError) as e:
            FrameTable.from_frames(frames)
        assert (e.value.index, e.value.field) == (0, field)
    ok = FrameTable.from_frames([Frame(0.0, "sample", {"z": [1.0, 2.0]}),
                                 Frame(0.1, "sample", {})])
    np.testing.assert_array_equal(ok.channels["z"][0], [1.0, 2.0])
    assert ok.present["z"].tolist() == [True, False]
    _raises(InvalidDataError, "frames", lambda: Dataset(None))
    _raises(InvalidParameterError, "strict", lambda: Dataset(ok, strict="no"))
    _raises(InvalidParameterError, "strict", lambda: FrameTable([0.0], ["sample"], {},
                                                               strict="no"))
    _raises(InvalidDataError, "initial_phase",
            lambda: Dataset(ok, meta={"initial_phase": ["stance"]}))


def test_wheeled_readings_of_the_wrong_shape_are_refused(wheeled_run):
    """A 3-axis gyro used to be read as its roll rate (a wrong trajectory, no error), and a
    4-wheel encoder as its first two wheels."""
    from legfg.filters.wheeled import (
        WheeledEstimator,
        WheeledFilterConfig,
        WheelOdometry,
        initial_estimate,
    )
    from legfg.smoothers.wheeled import wheeled_smoother

    ds = wheeled_run
    fr = ds.frames
    fc = WheeledFilterConfig.from_dataset(ds)
    n = len(fr)
    variants = {
        "gyro": np.column_stack([np.full(n, 0.3), np.zeros(n), fr.channels["gyro"]]),
        "enc": np.column_stack([fr.channels["enc"], fr.channels["enc"]]),
    }
    for name, arr in variants.items():
        ch = dict(fr.channels)
        ch[name] = arr
        bad = Dataset(FrameTable(fr.t, fr.kinds(), ch, fr.present), ds.truth, ds.meta)
        first = int(np.flatnonzero(fr.present[name])[0])
        makers = [lambda: WheeledEstimator(fc, "ekf1"), lambda: wheeled_smoother(fc)]
        if name == "enc":
            makers.append(lambda: WheelOdometry(fc))
        for make in makers:
            with pytest.raises(InvalidDataError) as e:
                legfg.run(make(), bad, initial_estimate(ds))
            assert (e.value.field, e.value.index) == (name, first)


def test_slip_ekf_config_refuses_what_it_cannot_use(slip_run):
    from legfg.filters import SlipEKFConfig

    ds, cfg, Q, _ = slip_run
    sigma = ds.meta["sigma"]

    def C(**kw):
        return SlipEKFConfig(**{**dict(motion="AAM", sensor="ESMt", k=cfg.k, T=cfg.T, Q=Q,
                                       sigma=sigma), **kw})

    Qa = Q.copy()
    Qa[0, 1] += 1e-3
    Qa[1, 0] -= 1e-3
    for kw, field in ((dict(sigma=None), "sigma"), (dict(sigma=[1, 2, 3, 4]), "sigma"),
                      (dict(sigma={**sigma, "theta": "a"}), "sigma.theta"),
                      (dict(sigma={**sigma, "theta": 0.0}), "sigma.theta"),
                      (dict(recovery_inflation="4"), "recovery_inflation"),
                      (dict(divergence_nis="4"), "divergence_nis"),
                      (dict(Q=[[1, 2], [3]]), "Q"), (dict(Q=Qa), "Q"),
                      (dict(motion=["AAM"]), "motion"), (dict(recover_events="no"),
                                                         "recover_events")):
        _raises(InvalidParameterError, field, lambda k=kw: C(**k))
    # a channel the suite does not read may have a zero sigma, and so may the time of
    # flight (a run with no flight between two stances has none)
    C(sensor="RSM", sigma={**sigma, "rho_dot": 0.0, "t_flight": 0.0})
    C(sigma={**sigma, "t_flight": 0.0})
    # positive semi-definite to the eigen-solver's rounding (a rank-two calibration plus
    # the noise floor came out at -1.5e-19 on a 14 Hz run), not beyond it
    V = np.linalg.qr(np.random.default_rng(0).normal(size=(4, 4)))[0]
    for lam_min, ok in ((-1.5e-19, True), (0.0, True), (-1e-6, False)):
        Qr = V @ np.diag([1.8, 0.4, 1e-17, lam_min]) @ V.T
        Qr = 0.5 * (Qr + Qr.T)
        if ok:
            C(Q=Qr)
        else:
            _raises(InvalidParameterError, "Q", lambda q=Qr: C(Q=q))


def test_metrics_refuse_mismatched_shapes():
    from legfg.metrics.slip import convergence, es, nees, nees_band, nll_gaussian
    from legfg.metrics.trajectory import ape_rpe

    # a 3-error against a 4x4 covariance used to be read through its top-left block
    _raises(InvalidDataError, "P", lambda: nees(np.zeros(3), np.eye(4), [1, 2, 3]))
    _raises(InvalidDataError, "P", lambda: nll_gaussian(np.ones(3), np.eye(4)))
    _raises(InvalidDataError, "P", lambda: nees(np.zeros((5, 3)),
                                                np.tile(np.eye(3), (4, 1, 1)), np.ones((5, 3))))
    assert nees(np.zeros(3), 2 * np.eye(3), np.ones(3)) == pytest.approx(1.5)
    _raises(InvalidDataError, "E_T", lambda: es([np.nan, 1.0]))
    assert es([np.inf, 1.0]) == math.inf and es([3.0, 4.0]) == pytest.approx(math.sqrt(12.5))
    _raises(InvalidParameterError, "dim", lambda: nees_band("3", 3))
    _raises(InvalidDataError, "E_T", lambda: convergence(np.array([]), 0.01, 1.0))
    _raises(InvalidParameterError, "T", lambda: convergence(np.ones(50), 0.0, 1.0))
    _raises(InvalidParameterError, "stride_period",
            lambda: convergence(np.ones(50), 0.01, 0.0))
    # a perfect run (E_T = 0) is at steady state: clause (2) alone, without 0/0
    with np.errstate(all="raise"):
        assert convergence(np.zeros(50), 0.01, 0.2, abs_tol=0.0).converged
    q = [[1.0, 0.0, 0.0, 0.0]] * 2
    _raises(InvalidDataError, "p_est",
            lambda: ape_rpe([0, 1], [[0, 0], [1, 1]], q, [[0, 0, 0], [1, 1, 0]], q,
                            planar=True))
    out = ape_rpe([0, 1], [[0, 0, 0], [1, 1, 5]], q, [[0, 0, 0], [1, 0, 0]], q, planar=True)
    assert out["ape_max_m"] == pytest.approx(1.0)


def test_calibrations_and_the_simulator_refuse_what_they_cannot_use(slip_run):
    from legfg.filters import calibrate_process_noise
    from legfg.filters.slip_ekf import calibrate_model_error
    from legfg.problems.slip_hopper import SlipHopperConfig, simulate

    ds, cfg, _, _ = slip_run
    for kw, field in ((dict(motion="XYZ"), "motion"), (dict(horizon=2.5), "horizon"),
                      (dict(k=0.0), "k"), (dict(k=float("nan")), "k"),
                      (dict(c=-1.0), "c"), (dict(rho_r=3.0), "rho_r")):
        args = {"motion": "AAM", "k": cfg.k, **kw}
        _raises(InvalidParameterError, field,
                lambda a=args: calibrate_process_noise(ds, **a))
    recorded = Dataset(ds.frames, {}, ds.meta)
    for fn in (calibrate_process_noise, calibrate_model_error):
        _raises(InvalidDataError, "truth", lambda f=fn: f(recorded, "AAM", cfg.k))
    with pytest.raises(SimulationError, match="freq_hz"):  # no stance sample at 3 Hz
        simulate(SlipHopperConfig(freq_hz=3.0, n_steps=2), np.random.default_rng(0))
    for kw, field in ((dict(sample_phase="0.5"), "sample_phase"),
                      (dict(sample_phase=1.0), "sample_phase"),
                      (dict(event_timing=["exact"]), "event_timing")):
        _raises(InvalidParameterError, field, lambda k=kw: SlipHopperConfig(**k))


def test_deadbeat_control_refuses_a_diverged_estimate_as_a_fall():
    """A controller acting on a non-finite estimate has no control: a SimulationError,
    which :func:`legfg.run_closed_loop` records as the stride the hopper fell (it used to
    be scipy's ValueError or a FloatingPointError, which aborted the run)."""
    from legfg.problems.slip_hopper import apex_map, deadbeat_control

    with pytest.raises(SimulationError, match="non-finite"):
        deadbeat_control([math.inf, 1.5], [1.0, 1.5], 20.0, 0.0)
    _raises(InvalidParameterError, "k", lambda: deadbeat_control([1, 1.5], [1, 1.5],
                                                                 float("nan"), 0.0))
    _raises(InvalidParameterError, "apex", lambda: deadbeat_control([1.0], [1, 1.5], 20.0,
                                                                    0.0))
    u = deadbeat_control([1.0, 1.5], [1.0, 1.5], 20.0, 0.0)
    np.testing.assert_allclose(apex_map(np.array([1.0, 1.5]), u, 20.0, 0.0), [1.0, 1.5],
                               atol=1e-7)


def test_estimates_and_known_components_are_valid_priors(quadruped_run, wheeled_run):
    """An estimate restarts a run (its covariance is symmetric only to rounding, also in
    entries that should be zero); a Kalman filter may start with a component known
    exactly (positive semi-definite), a factor graph's prior may not."""
    from legfg.filters.ins import InsConfig, InsEkf
    from legfg.filters.ins import initial_estimate as q_prior
    from legfg.filters.kalman import KalmanFilter
    from legfg.filters.wheeled import WheeledEstimator, WheeledFilterConfig
    from legfg.filters.wheeled import initial_estimate as w_prior
    from legfg.smoothers.quadruped import StrideSmoother
    from legfg.smoothers.wheeled import wheeled_smoother
    from legfg.validation import check_prior

    ic = InsConfig.from_dataset(quadruped_run)
    for make in (lambda: InsEkf(ic), lambda: StrideSmoother(ic)):
        res = legfg.run(make(), quadruped_run, q_prior(quadruped_run))
        asym = max(np.abs(e.cov - e.cov.T).max() for e in res.estimates)
        for e in res.estimates:
            _, cov = check_prior(e, 10, 9, quaternion=slice(6, 10))
            np.testing.assert_array_equal(cov, cov.T)
        if asym > 0:  # (what the check's tolerance is for)
            assert asym < 1e-12
    fc = WheeledFilterConfig.from_dataset(wheeled_run)
    exact = w_prior(wheeled_run, sigma_pose=0.0)
    assert np.linalg.eigvalsh(exact.cov).min() == 0.0
    legfg.run(WheeledEstimator(fc, "imm"), wheeled_run, exact)
    _raises(InvalidDataError, "prior.cov",
            lambda: legfg.run(wheeled_smoother(fc), wheeled_run, exact))
    kf = KalmanFilter(np.eye(2), np.eye(2) * 0.1, np.eye(2), np.eye(2))
    kf.reset(GaussianEstimate(np.array(0.0), np.zeros(2), np.diag([1.0, 0.0])))  # 0-d time
    _raises(InvalidDataError, "prior.mean",
            lambda: kf.reset(GaussianEstimate(0.0, np.zeros(3), np.eye(2))))


def test_estimators_fed_by_hand_keep_their_frames_in_order(slip_run, quadruped_run,
                                                          wheeled_run):
    """Outside ``legfg.run`` nothing validated the stream: a repeated or earlier timestamp
    was read as a zero or negative time step (the stride smoother returned an estimate),
    and ``step()`` after ``finish()`` went on from the flushed window.  Each is a typed
    error now, checked before the estimator changes: the run goes on as if the bad frame
    had not been given, and after ``finish()`` a ``reset()`` starts the next run afresh."""
    from legfg.errors import EstimatorStateError
    from legfg.filters.ins import InsConfig, InsEkf
    from legfg.filters.ins import initial_estimate as q_prior
    from legfg.filters.kalman import KalmanFilter
    from legfg.filters.wheeled import WheeledEstimator, WheeledFilterConfig, WheelOdometry
    from legfg.filters.wheeled import initial_estimate as w_prior
    from legfg.smoothers.quadruped import StrideSmoother
    from legfg.smoothers.slip import slip_smoother
    from legfg.smoothers.wheeled import wheeled_smoother

    ds, _, _, ec = slip_run
    rng = np.random.default_rng(1)
    kf_data = Dataset(FrameTable.from_frames([Frame(0.1 * i, "sample",
                                                    {"z": rng.normal(size=2)}, i)
                                              for i in range(50)]), {}, {})
    kf_prior = GaussianEstimate(-0.1, np.zeros(2), np.eye(2))
    ic = InsConfig.from_dataset(quadruped_run)
    fc = WheeledFilterConfig.from_dataset(wheeled_run)
    cases = [(lambda: slip_smoother(ec, 1.0), ds, ds.meta["prior"]),
             (lambda: InsEkf(ic), quadruped_run, q_prior(quadruped_run)),
             (lambda: StrideSmoother(ic), quadruped_run, q_prior(quadruped_run)),
             (lambda: WheeledEstimator(fc, "imm"), wheeled_run, w_prior(wheeled_run)),
             (lambda: wheeled_smoother(fc), wheeled_run, w_prior(wheeled_run)),
             (lambda: WheelOdometry(fc), wheeled_run, w_prior(wheeled_run)),
             (lambda: KalmanFilter(np.eye(2), np.eye(2) * 0.1, np.eye(2), np.eye(2)),
              kf_data, kf_prior)]
    n = 40
    for make, data, prior in cases:
        frames = list(data.frames)[:n + 1]
        with pytest.raises(EstimatorStateError, match="before reset"):
            make().step(frames[0])
        ref = make()
        ref.reset(prior)
        want = [ref.step(f) for f in frames[:n]]
        est = make()
        est.reset(prior)
        got = []
        for i, f in enumerate(frames[:n]):
            got.append(est.step(f))
            if i in (5, 20):  # the same frame again, then an earlier one: refused
                _raises(InvalidDataError, "t", lambda f=f: est.step(f))
                _raises(InvalidDataError, "t", lambda i=i: est.step(frames[i - 3]))
        for a, b in zip(want, got):  # untouched by the refused frames
            assert (a is None) == (b is None)
            if a is not None:
                np.testing.assert_array_equal(a.mean, b.mean)
                np.testing.assert_array_equal(a.cov, b.cov)
        if hasattr(est, "finish"):
            est.finish()
            with pytest.raises(EstimatorStateError, match="after finish"):
                est.step(frames[n])
            est.reset(prior)  # a new run, as from a fresh estimator
            again = [est.step(f) for f in frames[:3]]
            for a, b in zip(want, again):
                if a is not None:
                    np.testing.assert_array_equal(a.mean, b.mean)
