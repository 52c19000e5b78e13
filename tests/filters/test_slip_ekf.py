"""legfg.filters.slip_ekf: against filterpy's EKF, batch vs single run, bad input."""

import dataclasses

import numpy as np
import pytest

import legfg
from legfg import Frame, InvalidDataError, InvalidParameterError
from legfg.bench.reference import run_filterpy_ekf
from legfg.filters.slip_ekf import (
    MOTIONS,
    SENSORS,
    SlipEKF,
    SlipEKFConfig,
    calibrate_process_noise,
    run_batch,
)
from legfg.metrics import error_series, es
from legfg.problems.slip_hopper import SlipHopperConfig, simulate


def make(cfg=SlipHopperConfig(freq_hz=150.0, n_steps=3, rhodot_err=0.15), seed=0):
    return simulate(cfg, np.random.default_rng(seed))


def ekf_config(ds, motion, sensor):
    k = ds.meta["config"]["k"]
    return SlipEKFConfig(motion, sensor, k, ds.meta["T"],
                         calibrate_process_noise(ds, motion, k), ds.meta["sigma"])


@pytest.fixture(scope="module")
def ds():
    return make()


@pytest.mark.parametrize("motion", MOTIONS)
@pytest.mark.parametrize("sensor", SENSORS)
def test_equals_filterpy_ekf(ds, motion, sensor):
    cfg = ekf_config(ds, motion, sensor)
    res = legfg.run(SlipEKF(cfg), ds)
    means, covs = run_filterpy_ekf(ds, cfg)
    np.testing.assert_allclose(res.means(), means, atol=1e-9, rtol=0)
    np.testing.assert_allclose(res.covs(), covs, atol=1e-9, rtol=0)


def test_batch_equals_single_runs():
    dss = [make(SlipHopperConfig(k=k, freq_hz=f, n_steps=2, rhodot_err=e), seed=i)
           for i, (k, f, e) in enumerate([(40.0, 120.0, 0.1), (150.0, 300.0, -0.2),
                                          (90.0, 200.0, 0.05)])]
    for motion in MOTIONS:
        for sensor in ("RSM", "ESMt"):
            cfgs = [ekf_config(d, motion, sensor) for d in dss]
            got = {}

            def observer(rows, cols, x, P, stance):
                for r, j, xi, Pi in zip(rows, cols, x, P):
                    got[(int(r), int(j))] = (xi.copy(), Pi.copy())

            run_batch(dss, cfgs, observer=observer)
            for r, (d, c) in enumerate(zip(dss, cfgs)):
                res = legfg.run(SlipEKF(c), d)
                samples = np.nonzero(d.frames.kind_code == 0)[0]
                assert sorted(j for (rr, j) in got if rr == r) == list(samples)
                for j in samples:
                    e = res.estimates[j]
                    np.testing.assert_allclose(got[(r, j)][0], e.mean, atol=1e-9, rtol=0)
                    np.testing.assert_allclose(got[(r, j)][1], e.cov, atol=1e-9, rtol=0)


def run_es(ds, motion, sensor):
    res = legfg.run(SlipEKF(ekf_config(ds, motion, sensor)), ds)
    s = ds.frames.kind_code[res.frame_index] == 0
    X, P = res.means()[s], res.covs()[s]
    st = np.array([e.phase == "stance" for e in res.estimates])[s]
    ct = ds.truth["x_cart"][:, 1:]
    ET, nll = error_series(X, P, st, ct, np.abs(ct).max(0))
    return es(ET), ET


def test_event_sensors_correct_the_radial_velocity_error():
    """AAM + ESMt removes a 20 % initial radial-velocity error within the first strides,
    OSM is the most accurate, and CAM is worse than AAM at 100 Hz."""
    ds = make(SlipHopperConfig(k=120.0, freq_hz=100.0, n_steps=4, rhodot_err=0.2), seed=3)
    es_aam, ET = run_es(ds, "AAM", "ESMt")
    n = ET.size
    assert ET[-n // 4 :].mean() < 0.5 * ET[: n // 20].mean()
    assert run_es(ds, "AAM", "OSM")[0] < es_aam
    assert run_es(ds, "CAM", "ESMt")[0] > es_aam


def frame_stream(ds):
    return list(ds.frames)


def test_bad_frames_raise_typed_errors(ds):
    cfg = ekf_config(ds, "AAM", "ESMt")
    frames = frame_stream(ds)
    f = SlipEKF(cfg)

    def first_error(stream):
        f.reset(ds.meta["prior"])
        with pytest.raises(InvalidDataError) as e:
            for fr in stream:
                f.step(fr)
        return e.value

    bad = list(frames)
    bad[5] = dataclasses.replace(bad[5], data={**bad[5].data, "theta": np.nan})
    e = first_error(bad)
    assert (e.index, e.field) == (5, "theta")

    bad = list(frames)
    bad[7] = dataclasses.replace(bad[7], t=bad[3].t)
    e = first_error(bad)
    assert (e.index, e.field) == (7, "t")

    td = next(i for i, fr in enumerate(frames) if fr.kind == "touchdown")
    lo = next(i for i, fr in enumerate(frames) if fr.kind == "liftoff")
    bad = list(frames)
    bad[lo] = Frame(bad[lo].t, "touchdown", bad[td].data, lo)  # touchdown while in stance
    e = first_error(bad)
    assert e.index == lo and "preceding liftoff" in str(e)

    bad = list(frames)
    bad[td] = dataclasses.replace(bad[td], data={k: v for k, v in bad[td].data.items()
                                                 if k != "t_flight"})
    e = first_error(bad)
    assert (e.index, e.field) == (td, "t_flight")

    bad = list(frames)
    bad[2] = dataclasses.replace(bad[2], kind="jump")
    assert first_error(bad).field == "kind"


@pytest.mark.parametrize("field,value", [("k", 0.0), ("k", -1.0), ("T", 0.0),
                                         ("motion", "XYZ"), ("sensor", "GPS")])
def test_bad_config(ds, field, value):
    cfg = ekf_config(ds, "AAM", "RSM")
    with pytest.raises(InvalidParameterError) as e:
        dataclasses.replace(cfg, **{field: value})
    assert e.value.field == field


def flight_start(ds):
    """The dataset from its first liftoff on, with a flight prior at the liftoff."""
    from legfg import Dataset, FrameTable
    from legfg.models import slip as m

    fr = ds.frames
    lo = int(np.nonzero(fr.kind_code == 2)[0][0])
    keep = np.arange(lo + 1, len(fr))
    table = FrameTable(fr.t[keep], fr.kind_code[keep].astype(int),
                       {k: v[keep] for k, v in fr.channels.items()},
                       {k: v[keep] for k, v in fr.present.items()})
    x_lo, _ = m.stance_to_flight(ds.truth["x_liftoff"][0])
    prior = legfg.GaussianEstimate(float(fr.t[lo]), x_lo + np.array([0, 0.02, 0, -0.03]),
                                   np.diag([1e-4, 4e-4, 1e-4, 1e-3]), phase="flight")
    meta = {**ds.meta, "initial_phase": "flight", "prior": prior}
    return Dataset(table, {}, meta)


def test_flight_prior_first_touchdown_without_liftoff_height(ds):
    """Started in flight, the first touchdown has no liftoff height: the time of flight is
    skipped there (not NaN), in both paths and in the filterpy reference."""
    fl = flight_start(ds)
    cfg = ekf_config(ds, "AAM", "ESMt")
    res = legfg.run(SlipEKF(cfg), fl)
    assert np.isfinite(res.means()).all()
    means, covs = run_filterpy_ekf(fl, cfg)
    np.testing.assert_allclose(res.means(), means, atol=1e-9, rtol=0)
    got = {}
    run_batch([fl], [cfg], observer=lambda r, j, x, P, s: got.update(zip(j.tolist(), x)))
    for j, x in got.items():
        np.testing.assert_allclose(x, res.estimates[j].mean, atol=1e-9, rtol=0)


def test_batch_names_the_offending_frame(ds):
    from legfg import Dataset, FrameTable

    fr = ds.frames
    cfg = ekf_config(ds, "AAM", "ESMt")
    stance_samples = np.nonzero((fr.kind_code == 0) & fr.present["rho"])[0]
    bad_i = int(stance_samples[7])
    present = {k: v.copy() for k, v in fr.present.items()}
    present["theta_dot"][bad_i] = False
    tds = np.nonzero(fr.kind_code == 1)[0]
    present["t_flight"][tds[-1]] = False
    bad = Dataset(FrameTable(fr.t, fr.kind_code.astype(int), fr.channels, present), ds.truth,
                  ds.meta)
    for runner in (lambda: run_batch([bad], [cfg]), lambda: legfg.run(SlipEKF(cfg), bad)):
        with pytest.raises(InvalidDataError) as e:
            runner()
        assert (e.value.index, e.value.field) == (bad_i, "theta_dot")
    present["theta_dot"][bad_i] = True
    bad = Dataset(FrameTable(fr.t, fr.kind_code.astype(int), fr.channels, present), ds.truth,
                  ds.meta)
    with pytest.raises(InvalidDataError) as e:
        run_batch([bad], [cfg])
    assert (e.value.index, e.value.field) == (int(tds[-1]), "t_flight")
    # a stance prior followed by a touchdown
    wrong = flight_start(ds)
    with pytest.raises(InvalidDataError) as e:
        run_batch([wrong], [cfg], [ds.meta["prior"].__class__(
            wrong.meta["prior"].t, ds.meta["x0"], np.eye(4) * 1e-4, phase="stance")])
    assert e.value.field == "kind" and "preceding liftoff" in str(e.value)


def test_bad_prior_is_a_typed_error(ds):
    cfg = ekf_config(ds, "AAM", "RSM")
    p = ds.meta["prior"]
    for cov in (-np.eye(4), np.triu(np.ones((4, 4)))):
        with pytest.raises(InvalidDataError) as e:
            legfg.run(SlipEKF(cfg), ds, dataclasses.replace(p, cov=cov))
        assert e.value.field == "prior.cov"


def test_non_numeric_config_is_a_typed_error(ds):
    cfg = ekf_config(ds, "AAM", "RSM")
    for field, value in (("k", "100"), ("T", None), ("rho_lo", 5.0)):
        with pytest.raises(InvalidParameterError) as e:
            dataclasses.replace(cfg, **{field: value})
        assert e.value.field == field


def test_damped_leg_with_its_rest_length_switch():
    """On a damped plant the EKF with the damped AAM and the controller's liftoff rest length
    tracks the state; ignoring the rest-length switch is clearly worse."""
    from legfg.bench.slip_table1 import plant_leg

    ds = make(SlipHopperConfig(k=100.0, c=2.0, freq_hz=200.0, n_steps=4, rhodot_err=0.1), 2)
    leg = plant_leg(ds)
    assert leg["rho_lo"] > 1.0  # energy injected by a longer leg after compression

    def es_of(leg):
        Q = calibrate_process_noise(ds, "AAM", **leg)
        cfg = SlipEKFConfig("AAM", "ESM", T=ds.meta["T"], Q=Q, sigma=ds.meta["sigma"], **leg)
        res = legfg.run(SlipEKF(cfg), ds)
        s = ds.frames.kind_code[res.frame_index] == 0
        st = np.array([e.phase == "stance" for e in res.estimates])[s]
        ct = ds.truth["x_cart"][:, 1:]
        return es(error_series(res.means()[s], res.covs()[s], st, ct, np.abs(ct).max(0))[0])

    good = es_of(leg)
    assert good < 5.0
    assert es_of({**leg, "rho_lo": None}) > 2 * good


@pytest.mark.parametrize("stamps", ["exact", "sample"])
def test_sample_instant_events_batch_equals_single(stamps):
    ds = make(SlipHopperConfig(k=70.0, freq_hz=120.0, n_steps=3, event_timing="sample"), 4)
    cfg = dataclasses.replace(ekf_config(ds, "AAM", "ESMt"), event_stamps=stamps)
    res = legfg.run(SlipEKF(cfg), ds)
    assert np.isfinite(res.means()).all()
    got = {}
    run_batch([ds], [cfg], observer=lambda r, j, x, P, s: got.update(zip(j.tolist(), x)))
    assert len(got) == (ds.frames.kind_code == 0).sum()
    for j, x in got.items():
        np.testing.assert_allclose(x, res.estimates[j].mean, atol=1e-9, rtol=0)
    # every estimate is labelled with its frame's time (an event's state, with sample
    # stamps, is the one at its mid-period time: test_an_event_made_from_a_sample_is_at_the_sample)
    assert [e.t for e in res.estimates] == ds.frames.t.tolist()


def test_sample_stamped_events_make_the_ekf_consistent_again():
    """Events stamped at the next sample (up to a period late, the leg readings latched at
    the event): placed mid-period, their readings with the time's variance, the EKF's
    NEES falls several times and its error too (three runs, AAM-ESMt)."""
    from legfg.bench.slip_table1 import paper_prior, plant_leg, sample_metrics

    nees, err = {}, {}
    for seed, (k, f) in enumerate([(70.0, 120.0), (150.0, 180.0), (40.0, 150.0)]):
        ds = make(SlipHopperConfig(k=k, freq_hz=f, n_steps=4, event_timing="sample"), seed)
        leg = plant_leg(ds)
        Q = calibrate_process_noise(ds, "AAM", **leg)
        for stamps in ("exact", "sample"):
            cfg = SlipEKFConfig("AAM", "ESMt", T=ds.meta["T"], Q=Q, sigma=ds.meta["sigma"],
                                event_stamps=stamps, **leg)
            res = legfg.run(SlipEKF(cfg), ds, paper_prior(ds, Q))
            et, _, ne = sample_metrics(ds, dict(zip(res.frame_index.tolist(), res.estimates)))
            nees.setdefault(stamps, []).append(np.nanmean(ne))
            err.setdefault(stamps, []).append(es(et))
    assert np.mean(nees["sample"]) < np.mean(nees["exact"]) / 3
    assert np.mean(err["sample"]) < np.mean(err["exact"])
    with pytest.raises(InvalidParameterError, match="event_stamps"):
        dataclasses.replace(cfg, event_stamps="late")


def _chain(x0, n, dt, k, step_noise):
    """States of one stance driven by the AAM plus ``step_noise(i)`` each step."""
    from legfg.models import slip

    xs = [np.asarray(x0, dtype=float)]
    for i in range(n - 1):
        p, _ = slip.aam_predict(xs[-1], dt, k, 0.0, 1.0)
        xs.append(p + step_noise(i))
    return np.array(xs)


@pytest.mark.parametrize("horizon", [1, 5])
def test_process_noise_calibration_horizons(horizon):
    """On a model-driven 'truth' the calibration recovers the noise that drove it: white
    step noise gives the same Q at every horizon; a constant (coherent) step error e gives
    ``horizon * e e^T``, the white intensity that accumulates to the same error."""
    from types import SimpleNamespace

    dt, k, n = 0.001, 60.0, 400  # F ~ I over a few steps
    x0 = [0.2, -1.0, 0.98, -0.3]
    sig = np.array([1e-4, 2e-4, 1e-4, 3e-4])
    rng = np.random.default_rng(0)
    t = np.arange(n) * dt

    def data(x):
        return SimpleNamespace(truth={"t": t, "stance": np.ones(n, dtype=bool), "x": x,
                                      "t_touchdown": np.array([-1.0])})

    white = data(_chain(x0, n, dt, k, lambda i: rng.normal(size=4) * sig))
    Q = calibrate_process_noise(white, "AAM", k, horizon=horizon)
    np.testing.assert_allclose(np.sqrt(np.diag(Q)), sig, rtol=0.25)
    e = np.array([2e-5, -1e-4, 3e-5, 1e-4])
    coherent = data(_chain(x0, n, dt, k, lambda i: e))
    Qc = calibrate_process_noise(coherent, "AAM", k, horizon=horizon)
    np.testing.assert_allclose(np.diag(Qc), horizon * e**2, rtol=0.1)
    with pytest.raises(InvalidParameterError):
        calibrate_process_noise(white, "AAM", k, horizon=0)


def _synthetic_stances(n_stances, rate, sig, rng, k=60.0, dt=0.001, n=300, rho_r=1.0,
                       timed=False):
    """A dataset of ``n_stances`` identical stances (one per second, ``n`` samples of
    ``dt``, touchdown 0.5 before the first): the AAM plus ``rate(x)`` (``timed``:
    ``rate(x, time since touchdown)``) per step plus white noise of ``sig``."""
    from types import SimpleNamespace

    from legfg.models import slip

    xs, ts = [], []
    for s in range(n_stances):
        x = np.array([0.25, -1.0, 0.98, -0.3])
        for m in range(n):
            xs.append(x)
            ts.append(s * 1.0 + m * dt)
            p, _ = slip.aam_predict(x, dt, k, 0.0, rho_r)
            x = p + (rate(x, 0.5 + m * dt) if timed else rate(x)) + rng.normal(size=4) * sig
    return SimpleNamespace(truth={"t": np.array(ts), "stance": np.ones(n_stances * n, dtype=bool),
                                  "x": np.array(xs),
                                  "t_touchdown": np.arange(n_stances) - 0.5},
                           meta={"T": dt})


def test_model_error_calibration_recovers_a_per_half_bias_and_the_white_rest():
    """Truth driven by the AAM plus a constant error per stance half (per period T) plus
    white noise, over two identical stances: the calibration returns the half's bias as
    its prior second moment, ~no stride-to-stride walk, and the white part as the one-step
    Q (the long-run covariance of a white series about its segment mean is biased low)."""
    from legfg.filters.slip_ekf import calibrate_model_error

    k = 60.0
    bias = {0: np.array([1e-5, -2e-4, 2e-5, 1e-4]), 1: np.array([-1e-5, 3e-4, 1e-5, -2e-4])}
    sig = np.array([1e-6, 2e-6, 1e-6, 3e-6])
    ds = _synthetic_stances(2, lambda x: bias[int(x[3] >= 0)], sig, np.random.default_rng(4),
                            k)
    x = ds.truth["x"]
    assert (x[:, 3] < 0).sum() > 50 and (x[:, 3] >= 0).sum() > 50  # both halves present
    me = calibrate_model_error(ds, "AAM", k)
    for h in (0, 1):
        np.testing.assert_allclose(np.sqrt(np.diag(me.prior[h])), np.abs(bias[h]), rtol=0.05)
        assert np.all(np.sqrt(np.diag(me.walk[h])) < 0.05 * np.abs(bias[h]) + 2e-6)
    one = calibrate_model_error(ds, "AAM", k, bandwidth=0)
    np.testing.assert_allclose(np.sqrt(np.diag(one.Q)), sig, rtol=0.1)
    # the long-run covariance of white noise about each segment's mean: biased low
    assert np.all(np.diag(me.Q) < np.diag(one.Q)) and np.all(np.diag(me.Q) > 0.1 * np.diag(one.Q))


@pytest.mark.parametrize("affine", [False, True])
def test_model_error_moments_from_one_row_are_diagonal(affine):
    """One stance gives one mean per half (the prior), two give one change (the walk): from
    a single row no correlation can be estimated, and its outer product (rank one) would
    pin the variable to a line, so the moment is its diagonal."""
    from legfg.filters.slip_ekf import calibrate_model_error

    k = 60.0
    bias = {0: np.array([1e-5, -2e-4, 2e-5, 1e-4]), 1: np.array([-1e-5, 3e-4, 1e-5, -2e-4])}
    for n_stances, name in ((1, "prior"), (2, "walk")):
        ds = _synthetic_stances(n_stances, lambda x: bias[int(x[3] >= 0)] * (1 + x[0]),
                                np.array([1e-6, 2e-6, 1e-6, 3e-6]),
                                np.random.default_rng(5), k)
        M = getattr(calibrate_model_error(ds, "AAM", k, affine=affine), name)
        for h in (0, 1):
            off = M[h] - np.diag(np.diag(M[h]))
            assert np.all(off == 0) and np.all(np.diag(M[h]) > 0)
        if name == "prior" and not affine:  # the half's mean rate, squared
            np.testing.assert_allclose(np.sqrt(np.diag(M[0])), np.abs(bias[0]), rtol=0.3)


def test_affine_model_error_calibration_recovers_the_coefficients():
    """Truth driven by the AAM plus, per stance half, an error rate affine in (rho - rho_r,
    rho_dot) plus white noise, over three identical stances: ``affine=True`` returns the
    coefficients as the prior's second moment (each stance the same: no walk) and the white
    part as Q; the constant-rate calibration leaves the affine part in a larger Q."""
    from legfg.filters.slip_ekf import _period, calibrate_model_error, noise_floor
    from legfg.models import slip

    k, rho_r = 60.0, 1.0
    rng = np.random.default_rng(7)
    coef = {h: rng.normal(size=12) * np.r_[np.full(4, 1e-3), np.full(8, 1e-2)] for h in (0, 1)}
    sig = np.array([1e-6, 2e-6, 1e-6, 3e-6])
    ds = _synthetic_stances(
        3, lambda x: slip.bias_rate(coef[int(x[3] >= 0)], x, rho_r, True)[0], sig, rng, k,
        rho_r=rho_r)
    me = calibrate_model_error(ds, "AAM", k, affine=True)
    assert me.affine and me.dim == 12 and me.prior.shape == (2, 12, 12)
    for h in (0, 1):
        np.testing.assert_allclose(np.sqrt(np.diag(me.prior[h])), np.abs(coef[h]), rtol=0.05,
                                   atol=2e-6)
        # (+ the size of the white part's estimation noise: one coefficient is ~1e-6)
        assert np.all(np.sqrt(np.diag(me.walk[h])) < 0.1 * np.abs(coef[h]) + 2e-6)
    # the white part: its one-step covariance (the long-run one of a white series is
    # biased low by the fitted coefficients)
    one = calibrate_model_error(ds, "AAM", k, affine=True, bandwidth=0)
    np.testing.assert_allclose(np.diag(one.Q) - noise_floor(_period(ds)), sig**2, rtol=0.2)
    const = calibrate_model_error(ds, "AAM", k, bandwidth=0)
    assert const.dim == 4 and np.all(np.diag(const.Q) > 4 * np.diag(one.Q))
    with pytest.raises(InvalidParameterError):
        calibrate_model_error(ds, "AAM", k, affine="yes")


def test_trend_model_error_calibration_recovers_the_line():
    """Truth driven by the AAM plus, per stance half, an error rate that is a straight line
    in the time since touchdown, plus white noise, over three identical stances:
    ``trend=True`` returns the half's mean time since touchdown as ``tau_center`` and the
    line's intercept there and slope as the prior's second moment (no walk), the white
    part as the one-step Q; the constant-rate calibration leaves the line in a larger Q."""
    from legfg.filters.slip_ekf import _period, calibrate_model_error, noise_floor

    k, dt = 60.0, 0.001
    rng = np.random.default_rng(9)
    coef = {h: rng.normal(size=8) * np.r_[np.full(4, 1e-5), np.full(4, 5e-4)] for h in (0, 1)}
    sig = np.array([1e-6, 2e-6, 1e-6, 3e-6])
    ds = _synthetic_stances(
        3, lambda x, tau: coef[int(x[3] >= 0)][:4] + tau * coef[int(x[3] >= 0)][4:], sig, rng,
        k, dt=dt, timed=True)
    me = calibrate_model_error(ds, "AAM", k, trend=True)
    assert me.trend and me.dim == 8 and me.prior.shape == (2, 8, 8)
    x = ds.truth["x"]
    tau = 0.5 + np.tile(np.arange(300) * dt, 3)
    half = (x[:, 3] >= 0).astype(int)
    for h in (0, 1):  # the steps' start times (the calibration's steps), per half
        sel = (half == h) & (np.tile(np.arange(300), 3) < 299)
        center = tau[sel].mean()
        assert me.tau_center[h] == pytest.approx(center, rel=1e-9)
        line = np.r_[coef[h][:4] + center * coef[h][4:], coef[h][4:]]
        # (+ the white part's slope estimation noise, ~sig / (sqrt(n) sd(tau)) ~ 4e-6)
        err = np.abs(np.sqrt(np.diag(me.prior[h])) - np.abs(line))
        assert np.all(err <= 0.05 * np.abs(line) + np.r_[np.full(4, 2e-6), np.full(4, 1e-5)])
        assert np.all(np.sqrt(np.diag(me.walk[h])) < 0.1 * np.abs(line) + 1e-5)
    one = calibrate_model_error(ds, "AAM", k, trend=True, bandwidth=0)
    np.testing.assert_allclose(np.diag(one.Q) - noise_floor(_period(ds)), sig**2, rtol=0.2)
    const = calibrate_model_error(ds, "AAM", k, bandwidth=0)
    assert const.dim == 4 and const.tau_center is None
    assert np.all(np.diag(const.Q) > 4 * np.diag(one.Q))
    # a run that starts in stance (the problem's truth lists the touchdowns after its
    # start): the first stance is timed from the run's start, as the smoother's prior is
    from types import SimpleNamespace
    tr = {**ds.truth, "t_touchdown": ds.truth["t_touchdown"][1:]}
    started = calibrate_model_error(
        SimpleNamespace(truth=tr, meta={**ds.meta, "t0": -0.5, "initial_phase": "stance"}),
        "AAM", k, trend=True)
    np.testing.assert_allclose(started.tau_center, me.tau_center, rtol=1e-12)
    np.testing.assert_allclose(started.prior, me.prior, rtol=1e-9, atol=1e-30)
    for kw in ({"trend": "yes"}, {"trend": True, "affine": True}):
        with pytest.raises(InvalidParameterError):
            calibrate_model_error(ds, "AAM", k, **kw)
    with pytest.raises(InvalidDataError):  # no touchdown times: no origin for the trend
        calibrate_model_error(SimpleNamespace(truth={kk: v for kk, v in ds.truth.items()
                                                     if kk != "t_touchdown"}, meta=ds.meta),
                              "AAM", k, trend=True)


def test_step_power_is_the_models_local_error_order(ds):
    """``step_power``: the CAM (constant acceleration over the step) errs as dt^3 in the
    positions and dt^2 in the velocities, so the measured powers are ~[3, 2, 3, 2]; the
    partial steps next to touchdown and liftoff then take (dt/T)^p of the rate, not dt/T.
    Checked against the powers of the error over T/4 vs T/2 on the same states (an
    independent pair of steps)."""
    from legfg.filters.slip_ekf import _stance_ids, calibrate_model_error, motion_model
    from legfg.models import slip

    leg = {"k": ds.meta["config"]["k"]}
    me = calibrate_model_error(ds, "CAM", **leg, step_power=True)
    np.testing.assert_allclose(me.dt_power, [3, 2, 3, 2], atol=0.35)
    assert calibrate_model_error(ds, "CAM", **leg).dt_power is None
    tr = ds.truth
    i = np.nonzero((_stance_ids(tr) >= 0) & tr["stance"])[0][::7]
    T = ds.meta["T"]
    rms = []
    for dt in (0.5 * T, 0.25 * T):
        ex = np.array([slip.rk4_predict(x, dt, leg["k"], substeps=400)[0] for x in tr["x"][i]])
        rms.append(np.sqrt(np.mean((ex - motion_model("CAM")(tr["x"][i], dt, leg["k"])[0]) ** 2,
                                   axis=0)))
    np.testing.assert_allclose(np.log2(rms[0] / rms[1]), me.dt_power, atol=0.35)
    # the AAM's error is not one power of the step (it is fitted, not Taylor): any measured
    # power stays within the clip
    p_aam = calibrate_model_error(ds, "AAM", **leg, step_power=True).dt_power
    assert np.all((p_aam >= 1.0) & (p_aam <= 4.0))
    with pytest.raises(InvalidParameterError):
        calibrate_model_error(ds, "CAM", **leg, step_power=1)


def test_shrunk_moment_of_the_affine_coefficients():
    """Fewer stances than coefficients: the plain second moment is singular; the shrunk
    one keeps its diagonal, is positive definite, and with many rows tends to the plain
    moment (Ledoit-Wolf's shrinkage vanishes)."""
    from legfg.filters.slip_ekf import _shrunk_moment

    rng = np.random.default_rng(9)
    A = rng.normal(size=(12, 12)) * np.r_[np.full(4, 1e-4), np.full(8, 1e-2)][:, None]
    few = rng.normal(size=(9, 12)) @ A.T
    plain = few.T @ few / 9
    assert np.linalg.matrix_rank(plain, tol=1e-14 * np.abs(plain).max()) <= 9
    S = _shrunk_moment(few)
    np.testing.assert_allclose(np.diag(S), np.diag(plain), rtol=1e-10)
    assert np.linalg.eigvalsh(S).min() > 0
    many = rng.normal(size=(20000, 12)) @ A.T
    np.testing.assert_allclose(_shrunk_moment(many), many.T @ many / 20000, rtol=0.05,
                               atol=0.05 * np.abs(A @ A.T).max())


def test_long_run_covariance_of_the_whole_segment_is_the_partial_sums_mean_square():
    """For a zero-sum remainder, the whole-segment Bartlett estimate is 2/n^2 sum_t S_t S_t^T
    (S_t its partial sums), so it is a definition in time: a smooth remainder sampled at
    any rate gets white noise whose random walk covers the same share of its accumulated
    error, where a fixed number of lags covers less and less of it as the rate grows."""
    from legfg.filters.slip_ekf import long_run_covariance

    rng = np.random.default_rng(3)
    for n in (2, 7, 40):
        r = rng.standard_normal((n, 3))
        r -= r.mean(axis=0)
        S = np.cumsum(r, axis=0)
        np.testing.assert_allclose(long_run_covariance(r), 2 * S.T @ S / n**2, atol=1e-12)
        np.testing.assert_allclose(long_run_covariance(r, 0), r.T @ r / n)
        np.testing.assert_allclose(long_run_covariance(r, 10**6), long_run_covariance(r))
    share = {}
    for bw in ("segment", "nw94"):
        for n in (10, 100, 1000):  # one smooth remainder (a trend in time), three rates
            u = (np.arange(n) + 0.5) / n
            r = ((u - 0.5) / n)[:, None]  # one-step error of a rate linear in time
            walk = np.sqrt(0.5 * n * long_run_covariance(r, bw)[0, 0])  # rms over the half
            share[bw, n] = walk / np.abs(np.cumsum(r)).max()
    assert share["segment", 10] == pytest.approx(share["segment", 1000], rel=1e-3)
    assert share["nw94", 1000] < 0.5 * share["nw94", 10]
    with pytest.raises(InvalidDataError):
        long_run_covariance(np.zeros((0, 4)))
    for bad in (-1, True, 2.7, "NW94"):
        with pytest.raises(InvalidParameterError):
            long_run_covariance(r, bad)


def test_an_event_made_from_a_sample_is_at_the_sample():
    """With sample stamps, a touchdown the detector missed (made from the stance sample
    that reveals it) is applied at that sample's time, not mid-period before it."""
    from legfg import faults as F
    from legfg.bench.slip_table1 import paper_prior, plant_leg

    ds = make(SlipHopperConfig(k=70.0, freq_hz=120.0, n_steps=4, event_timing="sample"), 2)
    bad = F.inject(ds, [F.MissedEvents("touchdown", 1.0)], seed=0)
    leg = plant_leg(ds)
    Q = calibrate_process_noise(ds, "AAM", **leg)
    ekf = SlipEKF(SlipEKFConfig("AAM", "RSM", T=ds.meta["T"], Q=Q, sigma=ds.meta["sigma"],
                                event_stamps="sample", **leg))
    ekf.reset(paper_prior(ds, Q))
    made = 0
    for frame in bad.frames:
        n = ekf.stats.get("synthetic_events", 0)
        ekf.step(frame)
        if ekf.stats["synthetic_events"] > n:
            made += 1
            assert ekf._batch.t[0] == frame.t
        elif frame.kind != "sample":
            assert ekf._batch.t[0] < frame.t  # a stamped event: mid-period before it
    assert made >= 2


def test_the_augmented_ekf_reads_sample_stamps():
    """The EKF augmented with the leg's parameters (seed 002) models sample stamps as the
    SLIP EKF does: its NEES on sample-timed runs falls by about half (three runs)."""
    from legfg.bench.slip_table1 import paper_prior, plant_leg, sample_metrics
    from legfg.filters.slip_params import AugmentedSlipEKF
    from legfg.smoothers.slip import LegParamsModel

    nees = {"exact": [], "sample": []}
    for seed in range(3):
        ds = make(SlipHopperConfig(k=70.0, freq_hz=120.0, n_steps=4, event_timing="sample"),
                  seed)
        leg = plant_leg(ds)
        Q = calibrate_process_noise(ds, "AAM", **leg)
        for stamps in nees:
            cfg = SlipEKFConfig("AAM", "ESMt", T=ds.meta["T"], Q=Q, sigma=ds.meta["sigma"],
                                event_stamps=stamps, **leg)
            est = AugmentedSlipEKF(cfg, LegParamsModel(leg["k"], leg["c"]))
            res = legfg.run(est, ds, paper_prior(ds, Q))
            _, _, ne = sample_metrics(ds, dict(zip(res.frame_index.tolist(), res.estimates)))
            nees[stamps].append(float(np.nanmean(ne)))
    assert np.mean(nees["sample"]) < np.mean(nees["exact"]) / 1.5


def test_event_force_adds_the_leg_forces_variance_at_sample_stamped_events():
    """``event_force`` (opt-in): with sample stamps each event's rho_dot variance grows by
    ``event_force_variance``; with exact stamps (no time error) nothing changes."""
    from legfg.bench.slip_table1 import paper_prior, plant_leg
    from legfg.models import slip

    ds = make(SlipHopperConfig(k=90.0, c=1.5, freq_hz=120.0, n_steps=3,
                               event_timing="sample"), 1)
    leg = plant_leg(ds)
    Q = calibrate_process_noise(ds, "AAM", **leg)
    base = SlipEKFConfig("AAM", "RSM", T=ds.meta["T"], Q=Q, sigma=ds.meta["sigma"],
                         event_stamps="sample", **leg)
    frames = list(ds.frames)
    td = next(i for i, f in enumerate(frames) if f.kind == "touchdown")
    P = {}
    for force in (False, True):
        ekf = SlipEKF(dataclasses.replace(base, event_force=force))
        ekf.reset(paper_prior(ds, Q))
        for f in frames[: td + 1]:
            est = ekf.step(f)
        P[force] = est.cov
    # (added before the touchdown's readings update the state: larger after them too)
    sig_t = base.T / np.sqrt(12.0)
    extra = slip.event_force_variance(est.mean, sig_t, leg["k"], leg["c"], leg["rho_r"])
    assert ekf._batch.stance[0] and extra > 1e-6
    assert P[True][3, 3] > P[False][3, 3] + 0.1 * extra
    exact = dataclasses.replace(base, event_stamps="exact")
    r1 = legfg.run(SlipEKF(exact), ds, paper_prior(ds, Q))
    r2 = legfg.run(SlipEKF(dataclasses.replace(exact, event_force=True)), ds,
                   paper_prior(ds, Q))
    np.testing.assert_array_equal(r1.means(), r2.means())
    with pytest.raises(InvalidParameterError, match="event_force"):
        dataclasses.replace(base, event_force=1)


def test_time_of_flight_no_flight_could_give_is_left_out(ds):
    """A liftoff height above the apex of every flight to the next touchdown state (a bad
    leg-length reading at liftoff; with 10 dB sensors it happens in most runs) made the
    time of flight's prediction NaN (a square root of a negative number), and the whole
    run NaN.  That reading is left out of the touchdown's update and counted, in both
    paths and, by the same rule, in the filterpy reference."""
    from legfg import Dataset, FrameTable

    lo = np.nonzero(ds.frames.kind_code == 2)[0]
    frames = list(ds.frames)
    j = int(lo[0])
    frames[j] = Frame(frames[j].t, "liftoff", {**frames[j].data, "rho": 5.0}, j)
    bad = Dataset(FrameTable.from_frames(frames), ds.truth, ds.meta)
    cfg = ekf_config(ds, "AAM", "ESMt")
    ekf = SlipEKF(cfg)
    res = legfg.run(ekf, bad)
    assert np.isfinite(res.means()).all() and np.isfinite(res.covs()).all()
    assert ekf.stats["tof_undefined"] == 1
    means, covs = run_filterpy_ekf(bad, cfg)
    np.testing.assert_allclose(res.means(), means, atol=1e-9, rtol=0)
    np.testing.assert_allclose(res.covs(), covs, atol=1e-9, rtol=0)
    got = {}
    run_batch([bad], [cfg], observer=lambda r, j, x, P, s: got.update(zip(j.tolist(), x)))
    for i, x in got.items():
        np.testing.assert_allclose(x, res.estimates[i].mean, atol=1e-9, rtol=0)


def test_an_undefined_time_of_flight_is_as_if_absent_behind_a_gate(ds, monkeypatch):
    """Left out means as if the frame had none: with an innovation gate the touchdown's
    update has the degrees of freedom of the readings used (a zero row kept as a third one
    moved the gate's quantile and the NIS per degree of freedom)."""
    from legfg import Dataset, FrameTable

    kind = ds.frames.kind_code
    j = int(np.nonzero(kind == 2)[0][0])  # the first liftoff: its height is spoiled
    td = int(np.nonzero((kind == 1) & (np.arange(kind.size) > j))[0][0])
    cfg = dataclasses.replace(ekf_config(ds, "AAM", "ESMt"), gate=0.99)
    gated = set()
    for d_rho in (0.0, 0.01, 0.02, 0.025, 0.03, 0.05):
        frames = list(ds.frames)
        frames[j] = Frame(frames[j].t, "liftoff", {**frames[j].data, "rho": 5.0}, j)
        f = frames[td]
        frames[td] = Frame(f.t, "touchdown", {**f.data, "rho": f.data["rho"] + d_rho}, td)
        # up to that touchdown (later ones would have a liftoff height in one run only)
        bad = Dataset(FrameTable.from_frames(frames[:td + 1]), ds.truth, ds.meta)
        ekf = SlipEKF(cfg)
        undefined = legfg.run(ekf, bad).estimates[td]
        assert ekf.stats["tof_undefined"] == 1
        with monkeypatch.context() as m:  # the same frames with no liftoff height at all
            import legfg.filters.slip_ekf as se

            m.setattr(se, "liftoff_height", lambda z, sig: (np.full(len(z), np.nan),
                                                            np.full(len(z), np.nan)))
            ref = SlipEKF(cfg)
            absent = legfg.run(ref, bad).estimates[td]
        np.testing.assert_array_equal(undefined.mean, absent.mean)
        np.testing.assert_array_equal(undefined.cov, absent.cov)
        assert ekf.stats["gated"] == ref.stats["gated"]
        gated.add(ekf.stats["gated"] > 0)
    assert gated == {False, True}  # the readings' offsets straddle the gate


def test_a_liftoff_after_the_filters_own_failed_touchdown_is_absorbed_not_raised():
    """At 10-20 Hz (run 0 of seed 0, the CAM) the EKF's touchdown leaves the model's
    domain and so does the touchdown it makes from the next stance sample: it stays in
    flight, and the stance's genuine liftoff used to raise "liftoff without a preceding
    touchdown", aborting a slip-lag sweep.  The filter is in flight already: the liftoff
    is counted, gives the flight estimate and (ESMt) its readings are the next time of
    flight's liftoff height, as at an applied liftoff.  Right after it, a repeated
    liftoff (one the filter did not cause) still raises."""
    from legfg.bench.slip_table1 import event_stamps, load_dataset, paper_prior, plant_leg
    from legfg.bench.slip_table1 import scenarios as table1
    from legfg.filters.slip_ekf import CHANNELS, liftoff_height

    cfg = table1(1, 0, {"freq_hz": (10.0, 20.0)})[0]
    d = load_dataset(cfg, 0, 0)
    leg = plant_leg(d)
    Q = calibrate_process_noise(d, "CAM", **leg)
    c = SlipEKFConfig("CAM", "ESMt", T=d.meta["T"], Q=Q, sigma=d.meta["sigma"],
                      event_stamps=event_stamps(d), **leg)
    res = legfg.run(SlipEKF(c), d, paper_prior(d, Q))
    assert res.stats["absorbed_liftoffs"] >= 1 and res.stats["recoveries"] >= 1
    lo = [f.index for f in d.frames if f.kind == "liftoff"]
    est = dict(zip(res.frame_index.tolist(), res.estimates))
    assert all(i in est for i in lo) and all(est[i].phase == "flight" for i in lo)
    # step by step to the first absorbed liftoff
    frames = list(d.frames)
    ekf = SlipEKF(c)
    ekf.reset(paper_prior(d, Q))
    j = -1
    while not ekf.stats["absorbed_liftoffs"]:
        j += 1
        ekf.step(frames[j])
    assert frames[j].kind == "liftoff" and not ekf._batch.stance[0]
    z = np.array([[frames[j].data.get(ch, 0.0) for ch in CHANNELS]])
    h, var = liftoff_height(z, ekf._batch.sig[:1])
    assert ekf._batch.z_lo[0] == pytest.approx(h[0]) and ekf._batch.var_z_lo[0] == var[0]
    nxt = frames[j + 1]
    with pytest.raises(InvalidDataError, match="liftoff without a preceding touchdown"):
        ekf.step(Frame(nxt.t, "liftoff", dict(frames[j].data), nxt.index))


def test_a_false_liftoff_after_a_failed_touchdown_made_from_a_flight_sample_still_raises(ds):
    """A flight sample that carries stance channels (a fault) becomes a touchdown; if that
    touchdown fails, the filter is in flight by its own doing only on a faulty stream, so
    a false liftoff after it is still refused, not absorbed."""
    cfg = ekf_config(ds, "AAM", "ESMt")
    frames = list(ds.frames)
    ekf = SlipEKF(cfg)
    ekf.reset(ds.meta["prior"])
    j = next(i for i, f in enumerate(frames)
             if f.kind == "liftoff") + 2  # a flight sample after the first liftoff
    for f in frames[:j]:
        ekf.step(f)
    assert not ekf._batch.stance[0] and frames[j].kind == "sample"
    bad = Frame(frames[j].t, "sample", {**frames[j].data, "theta": 2.0, "theta_dot": 0.0,
                                        "rho": 1.0, "rho_dot": 0.0}, frames[j].index)
    ekf.step(bad)  # the touchdown made from it leaves the domain: still in flight
    assert not ekf._batch.stance[0] and ekf.stats["recoveries"] >= 1
    lo = next(f for f in frames if f.kind == "liftoff")
    with pytest.raises(InvalidDataError, match="liftoff without a preceding touchdown"):
        ekf.step(Frame(frames[j + 1].t, "liftoff", dict(lo.data), frames[j + 1].index))
    assert ekf.stats["absorbed_liftoffs"] == 0
