"""legfg.smoothers.slip: the SLIP fixed-lag smoother on the EKF's data and models."""

import dataclasses

import gtsam
import numpy as np
import pytest

import legfg
from legfg import InvalidDataError, InvalidParameterError
from legfg.bench.slip_table1 import paper_prior, plant_leg
from legfg.filters import SlipEKF, SlipEKFConfig, calibrate_process_noise
from legfg.metrics import error_series, es
from legfg.problems.slip_hopper import SlipHopperConfig, simulate
from legfg.smoothers.slip import slip_smoother


def _slip_run(motion: str, freq_hz: float, rhodot_err: float, seed: int):
    """A 4-stride ESMt set-up (k 100): dataset, leg, EKF config with the calibrated Q,
    the paper's prior."""
    ds = simulate(SlipHopperConfig(k=100.0, freq_hz=freq_hz, n_steps=4, rhodot_err=rhodot_err),
                  np.random.default_rng(seed))
    leg = plant_leg(ds)
    Q = calibrate_process_noise(ds, motion, **leg)
    cfg = SlipEKFConfig(motion, "ESMt", T=ds.meta["T"], Q=Q, sigma=ds.meta["sigma"], **leg)
    return ds, leg, cfg, paper_prior(ds, Q)


@pytest.fixture(scope="module")
def setup():
    ds, _, cfg, prior = _slip_run("AAM", 100.0, 0.2, 0)
    return ds, cfg, prior


def score(ds, estimates, index):
    s = ds.frames.kind_code[index] == 0
    X = np.array([e.mean for e in estimates])[s]
    P = np.array([e.cov for e in estimates])[s]
    st = np.array([e.phase == "stance" for e in estimates])[s]
    ct = ds.truth["x_cart"][:, 1:]
    assert s.sum() == ct.shape[0]
    return es(error_series(X, P, st, ct, np.abs(ct).max(0))[0])


def test_online_matches_the_ekf_and_the_lagged_estimate_is_better(setup):
    ds, cfg, prior = setup
    ekf = legfg.run(SlipEKF(cfg), ds, prior)
    sm = slip_smoother(cfg, lag=ds.meta["stride_period"])
    res = legfg.run(sm, ds, prior)
    assert res.frame_index.size == len(ds.frames)
    es_ekf = score(ds, ekf.estimates, ekf.frame_index)
    es_on = score(ds, res.estimates, res.frame_index)
    smoothed = sm.finish()
    es_sm = score(ds, list(smoothed.values()), np.array(list(smoothed)))
    assert abs(es_on - es_ekf) < 0.1 * es_ekf  # with an accurate AAM, little to relinearize
    assert es_sm < 0.6 * es_on  # the lag pays


def test_bad_frames_are_typed_errors(setup):
    ds, cfg, prior = setup
    frames = list(ds.frames)
    frames[4] = dataclasses.replace(frames[4], data={**frames[4].data, "theta_dot": np.inf})
    sm = slip_smoother(cfg, lag=1.0)
    sm.reset(prior)
    with pytest.raises(InvalidDataError) as e:
        for fr in frames:
            sm.step(fr)
    assert (e.value.index, e.value.field) == (4, "theta_dot")


def _nees_mean(ds, estimates, index):
    from legfg.metrics import nees

    s = ds.frames.kind_code[index] == 0
    X = np.array([e.mean for e in estimates])[s]
    P = np.array([e.cov for e in estimates])[s]
    return float(np.mean(nees(X, P, ds.truth["x"])))


def test_model_error_variables_limit_and_gain(setup):
    """With a vanishing model-error prior the smoother with model-error variables is the
    plain smoother; with the calibrated one it is consistent where the plain smoother (and
    the EKF, with the same white Q) is overconfident, and more accurate online."""
    from legfg.filters.slip_ekf import ModelErrorNoise, calibrate_model_error

    ds, cfg, prior = setup
    lag = ds.meta["stride_period"]
    plain = legfg.run(slip_smoother(cfg, lag=lag), ds, prior)
    tiny = np.stack([np.eye(4) * 1e-20] * 2)
    limit = legfg.run(slip_smoother(cfg, lag=lag,
                                    model_error=ModelErrorNoise(tiny, tiny, cfg.Q)), ds, prior)
    # equal up to iSAM2's partial relinearisation (which variables pass the threshold
    # differs with the extra variables): 4e-6 on states of order 1
    for a, b in zip(plain.estimates, limit.estimates):
        np.testing.assert_allclose(a.mean, b.mean, atol=2e-5)
    me = calibrate_model_error(ds, "AAM", **plant_leg(ds))
    sm = slip_smoother(cfg, lag=lag, model_error=me)
    res = legfg.run(sm, ds, prior)
    assert res.frame_index.size == len(ds.frames)
    n_plain = _nees_mean(ds, plain.estimates, plain.frame_index)
    n_me = _nees_mean(ds, res.estimates, res.frame_index)
    assert n_plain > 8 and 2 < n_me < 6  # 4-dim state: a consistent estimator averages 4
    assert score(ds, res.estimates, res.frame_index) < score(ds, plain.estimates,
                                                             plain.frame_index)
    smoothed = sm.finish()
    assert len(smoothed) == int((ds.frames.kind_code == 0).sum())



def _cam_esmt_run():
    """The CAM-ESMt set-up of the model-error form tests (300 Hz), with its lag."""
    ds, leg, cfg, prior = _slip_run("CAM", 300.0, 0.1, 3)
    return ds, leg, cfg, prior, ds.meta["stride_period"]


def _slopes_pinned(M4s, d):
    """Per half, the constant variable's 4x4 block in a d-vector variable whose other
    components (the slopes) are ~fixed at zero."""
    out = np.stack([np.eye(d) * 1e-20] * len(M4s))
    out[:, :4, :4] = M4s
    return out


def test_affine_model_error_limit_and_gain():
    """The affine model-error variable [b, s_rho, s_rhodot] with vanishing slope prior and
    walk is the constant-rate smoother; calibrated, it is more accurate with the CAM, whose
    one-step error changes most over a stance half (Table I: Es about halved), and its
    estimates keep the 4-dim state's covariance positive definite."""
    from legfg.filters.slip_ekf import ModelErrorNoise, calibrate_model_error

    ds, leg, cfg, prior, lag = _cam_esmt_run()
    const = calibrate_model_error(ds, "CAM", **leg)
    aff = calibrate_model_error(ds, "CAM", **leg, affine=True)

    limit = ModelErrorNoise(_slopes_pinned(const.prior, 12), _slopes_pinned(const.walk, 12),
                            const.Q, affine=True)
    a = legfg.run(slip_smoother(cfg, lag=lag, model_error=const), ds, prior)
    b = legfg.run(slip_smoother(cfg, lag=lag, model_error=limit), ds, prior)
    for ea, eb in zip(a.estimates, b.estimates):
        np.testing.assert_allclose(ea.mean, eb.mean, atol=2e-5)
    sm = slip_smoother(cfg, lag=lag, model_error=aff)
    c = legfg.run(sm, ds, prior)
    assert c.frame_index.size == len(ds.frames)
    assert score(ds, c.estimates, c.frame_index) < 0.8 * score(ds, a.estimates, a.frame_index)
    assert all(np.linalg.eigvalsh(e.cov).min() > 0 for e in c.estimates)
    smoothed = sm.finish()
    assert len(smoothed) == int((ds.frames.kind_code == 0).sum())

def test_trend_model_error_limit_and_gain():
    """The trend variable [b, s] with vanishing slope prior and walk is the constant-rate
    smoother; calibrated, it is more accurate with the CAM, whose one-step error changes
    nearly linearly in time over a stance half, and its covariances stay positive
    definite."""
    from legfg.filters.slip_ekf import ModelErrorNoise, calibrate_model_error

    ds, leg, cfg, prior, lag = _cam_esmt_run()
    const = calibrate_model_error(ds, "CAM", **leg)
    tr = calibrate_model_error(ds, "CAM", **leg, trend=True)
    assert tr.trend and np.all(tr.tau_center > 0)

    limit = ModelErrorNoise(_slopes_pinned(const.prior, 8), _slopes_pinned(const.walk, 8),
                            const.Q, trend=True, tau_center=tr.tau_center)
    a = legfg.run(slip_smoother(cfg, lag=lag, model_error=const), ds, prior)
    b = legfg.run(slip_smoother(cfg, lag=lag, model_error=limit), ds, prior)
    for ea, eb in zip(a.estimates, b.estimates):
        np.testing.assert_allclose(ea.mean, eb.mean, atol=2e-5)
    sm = slip_smoother(cfg, lag=lag, model_error=tr, relinearize_skip=1)
    c = legfg.run(sm, ds, prior)
    assert c.frame_index.size == len(ds.frames)
    assert score(ds, c.estimates, c.frame_index) < 0.8 * score(ds, a.estimates, a.frame_index)
    assert all(np.linalg.eigvalsh(e.cov).min() > 0 for e in c.estimates)
    assert len(sm.finish()) == int((ds.frames.kind_code == 0).sum())
    with pytest.raises(InvalidParameterError):
        ModelErrorNoise(tr.prior, tr.walk, tr.Q, affine=True, trend=True)


def test_trend_origin_is_the_touchdown_and_survives_a_restart():
    """The trend's time origin: a first stance prior's time, kept by a re-initialisation
    in stance (a gtsam-failure restart is not a new stance), cleared by a flight prior."""
    from legfg.filters.slip_ekf import ModelErrorNoise
    from legfg.smoothers.slip import SlipGraphBuilder

    cfg = SlipEKFConfig("AAM", "RSM", T=0.01, Q=np.eye(4) * 1e-6,
                        sigma={"theta": 1e-2, "theta_dot": 1e-2, "rho": 1e-2,
                               "rho_dot": 1e-2, "t_flight": 1e-2}, k=100.0)
    M = np.stack([np.eye(8) * 1e-6] * 2)
    b = SlipGraphBuilder(cfg, ModelErrorNoise(M, M, cfg.Q, trend=True,
                                              tau_center=np.array([0.05, 0.15])))
    x = np.array([0.1, -1.0, 0.98, -0.3])
    stance = legfg.GaussianEstimate(1.0, x, np.eye(4) * 1e-4, phase="stance")
    b.reset(stance)
    assert b.t_td == 1.0 and b._tau(1.2, 1) == pytest.approx(0.2 - 0.15)
    b.reset(dataclasses.replace(stance, t=1.1), restart=True)
    assert b.t_td == 1.0 and b._tau(1.2, 0) == pytest.approx(0.2 - 0.05)
    b.reset(dataclasses.replace(stance, t=1.1))  # a new run
    assert b.t_td == 1.1
    b.reset(legfg.GaussianEstimate(2.0, np.array([0.0, 1.0, 1.2, 0.0]), np.eye(4) * 1e-4,
                                   phase="flight"))
    assert b.t_td is None and b._tau(2.1, 0) == 0.0


def test_model_error_variables_with_a_lag_shorter_than_a_stance():
    """Both halves' variables stay in the window through their stance (the stance
    refreshes their time stamps): no gtsam failure at a tenth of a stride (a soft leg:
    long stances)."""
    from legfg.filters.slip_ekf import calibrate_model_error

    ds = simulate(SlipHopperConfig(k=30.0, freq_hz=200.0, n_steps=4), np.random.default_rng(1))
    leg = plant_leg(ds)
    Q = calibrate_process_noise(ds, "AAM", **leg)
    cfg = SlipEKFConfig("AAM", "ESMt", T=ds.meta["T"], Q=Q, sigma=ds.meta["sigma"], **leg)
    sm = slip_smoother(cfg, lag=0.1 * ds.meta["stride_period"],
                       model_error=calibrate_model_error(ds, "AAM", **leg))
    res = legfg.run(sm, ds, paper_prior(ds, Q))
    assert res.frame_index.size == len(ds.frames) and sm.stats["recoveries"] == 0


@pytest.mark.parametrize("kind", ["incremental", "batch"])
def test_a_lag_shorter_than_a_flight_keeps_the_stride_to_stride_chains(kind):
    """At a touchdown the previous stance's model-error variables and the stride's leg
    variable are still in the window whatever the lag (a flight adds no update, and gtsam
    marginalises after adding an update's factors), so the next stance's are tied to them
    by the walk, and the touchdown's update then marginalises them.  Before, a lag shorter
    than the flight re-started them from a prior at their last mean, which let a wrong mean
    feed on itself stride after stride (CAM-ESMt at half a stride: the model-error mean grew
    2-3x per stride, NEES in the thousands).  With the sustained-inconsistency check on,
    the time of flight's reading, whose liftoff variable that update marginalises, is not
    taken for a failure."""
    from legfg.filters.slip_ekf import calibrate_model_error
    from legfg.keys import model_error_key, param_key
    from legfg.smoothers.fixed_lag import NotInWindow
    from legfg.smoothers.slip import LegParamsModel

    ds = simulate(SlipHopperConfig(k=100.0, freq_hz=150.0, n_steps=4),
                  np.random.default_rng(3))
    leg = plant_leg(ds)
    Q = calibrate_process_noise(ds, "AAM", **leg)
    cfg = SlipEKFConfig("AAM", "ESMt", T=ds.meta["T"], Q=Q, sigma=ds.meta["sigma"], **leg)
    t_td, t_lo = ds.truth["t_touchdown"], ds.truth["t_liftoff"]
    nxt = np.searchsorted(t_td, t_lo)  # each liftoff's next touchdown
    flight = np.min(t_td[nxt[nxt < t_td.size]] - t_lo[nxt < t_td.size])
    stance = np.min(t_lo[1:] - t_td[: t_lo.size - 1])
    assert flight > 2 * stance  # the lag below is shorter than the flight, not the stance
    sm = slip_smoother(cfg, lag=0.5 * flight, kind=kind,
                       model_error=calibrate_model_error(ds, "AAM", **leg),
                       leg_params=LegParamsModel(leg["k"], leg["c"] + 0.1),
                       divergence_chi2=1e6)
    touchdowns, gone = [], []
    add = sm.builder.add

    def spy(frame, mean_of):
        for key in gone:  # the last touchdown's update has marginalised them
            with pytest.raises(NotInWindow, match=gtsam.DefaultKeyFormatter(key)):
                mean_of(key)
        gone.clear()
        b = sm.builder
        old = [] if frame.kind != "touchdown" or b.bias is None else [*b.bias, b.param]
        upd = add(frame, mean_of)
        if frame.kind == "touchdown":
            touchdowns.append(upd)
            gone.extend(old)
        return upd

    sm.builder.add = spy
    res = legfg.run(sm, ds, paper_prior(ds, Q))
    assert sm.stats["recoveries"] == 0 and not sm.stats.get("nis_resets")
    assert len(touchdowns) >= 3 and not gone  # (the last touchdown's checked too)
    chained = {model_error_key(j) for j in range(2, 2 * len(touchdowns) + 2)}
    chained |= {param_key(j) for j in range(1, len(touchdowns) + 1)}
    seen = set()
    for upd in touchdowns:
        for f in upd.factors:
            keys = set(f.keys())
            if keys & chained:
                assert isinstance(f, gtsam.BetweenFactorVector), keys
                seen |= keys & chained
    assert seen == chained
    assert np.all(np.isfinite(res.means()))


def _batch_and_incremental(model_error: bool):
    from legfg.filters.slip_ekf import calibrate_model_error

    ds = simulate(SlipHopperConfig(k=80.0, freq_hz=60.0, n_steps=3), np.random.default_rng(3))
    leg = plant_leg(ds)
    Q = calibrate_process_noise(ds, "AAM", **leg)
    cfg = SlipEKFConfig("AAM", "ESMt", T=ds.meta["T"], Q=Q, sigma=ds.meta["sigma"], **leg)
    me = calibrate_model_error(ds, "AAM", **leg) if model_error else None
    out = {}
    for kind in ("incremental", "batch"):
        sm = slip_smoother(cfg, lag=ds.meta["stride_period"], kind=kind, model_error=me)
        out[kind] = legfg.run(sm, ds, paper_prior(ds, Q))
    return ds, out["incremental"], out["batch"]


@pytest.mark.parametrize("model_error", [False, True])
def test_batch_smoother_agrees_with_the_incremental_one_over_the_first_stance(model_error):
    """gtsam's BatchFixedLagSmoother (Levenberg-Marquardt over the window, multifrontal QR,
    marginals by a dense QR) and the default iSAM2 smoother solve the same window: over
    the first stance (before any event) they agree to iSAM2's relinearisation accuracy."""
    ds, ri, rb = _batch_and_incremental(model_error)
    scale = np.abs(ds.truth["x"]).max(0)
    first_lo = int(np.nonzero(ds.frames.kind_code == 2)[0][0])
    for a, b in list(zip(ri.estimates, rb.estimates))[:first_lo]:
        np.testing.assert_allclose(a.mean / scale, b.mean / scale, atol=1e-3)
        np.testing.assert_allclose(np.sqrt(np.diag(a.cov)), np.sqrt(np.diag(b.cov)),
                                   rtol=0.05, atol=1e-9)


@pytest.mark.parametrize("model_error", [False, True])
def test_batch_smoother_agrees_with_the_incremental_one_over_a_whole_run(model_error):
    """Through every liftoff and touchdown (the chart changes are hard constraints, which
    Levenberg-Marquardt handles; a 1e-7-sigma Gaussian made it reject its steps and
    drift): both smoothers' current estimates and marginal sigmas agree, and track the
    truth.  Not the sigmas at a touchdown frame itself: there iSAM2's marginal is that of
    the new variables' linearisation at their initial guess (it relinearises later), the
    batch smoother's that at the converged estimate."""
    ds, ri, rb = _batch_and_incremental(model_error)
    scale = np.abs(ds.truth["x"]).max(0)
    assert ri.frame_index.size == rb.frame_index.size == len(ds.frames)
    for j, a, b in zip(ri.frame_index, ri.estimates, rb.estimates):
        np.testing.assert_allclose(a.mean / scale, b.mean / scale, atol=2e-3)
        if ds.frames.kind_code[j] != 1:
            np.testing.assert_allclose(np.sqrt(np.diag(a.cov)), np.sqrt(np.diag(b.cov)),
                                       rtol=0.05, atol=1e-9)
    for r in (ri, rb):
        assert score(ds, r.estimates, r.frame_index) < 10.0


def test_slip_smoother_needs_qr():
    ds = simulate(SlipHopperConfig(n_steps=1), np.random.default_rng(0))
    cfg = SlipEKFConfig("AAM", "ESMt", T=ds.meta["T"], Q=np.eye(4) * 1e-6,
                        sigma=ds.meta["sigma"], **plant_leg(ds))
    with pytest.raises(legfg.InvalidParameterError) as e:
        slip_smoother(cfg, lag=1.0, qr=False)
    assert e.value.field == "qr"


def test_leg_parameter_variables_known_limit_and_identification():
    """Leg-parameter variables [log k, c]: with the parameters known (sigmas ~0) the
    smoother equals the one without them; from a 20 % miscalibration it identifies the
    leg within its own 3 sigma and 5 %, and every estimate carries the marginal."""
    import legfg
    from legfg.bench.slip_table1 import plant_leg
    from legfg.filters import SlipEKFConfig, calibrate_process_noise
    from legfg.problems.slip_hopper import SlipHopperConfig, simulate
    from legfg.smoothers.slip import LegParamsModel, slip_smoother

    ds = simulate(SlipHopperConfig(k=90.0, c=2.0, freq_hz=120.0, n_steps=3),
                  np.random.default_rng(21))
    leg = plant_leg(ds)
    Q = calibrate_process_noise(ds, "RK4", **leg)
    cfg = SlipEKFConfig("RK4", "OSM", T=ds.meta["T"], Q=Q, sigma=ds.meta["sigma"], **leg)
    lag = ds.meta["stride_period"]
    known = LegParamsModel(leg["k"], leg["c"], sigma_log_k=1e-9, sigma_c=1e-9,
                           walk_log_k=1e-12, walk_c=1e-12)
    a = legfg.run(slip_smoother(cfg, lag=lag, leg_params=known), ds)
    b = legfg.run(slip_smoother(cfg, lag=lag), ds)
    np.testing.assert_allclose(a.means(), b.means(), atol=1e-5)  # (iSAM2's relinearisation)
    assert all(e.params is not None for e in a.estimates) and b.estimates[-1].params is None
    wrong = dataclasses.replace(cfg, k=leg["k"] * 1.2, c=leg["c"] * 0.8)
    res = legfg.run(slip_smoother(wrong, lag=lag,
                                  leg_params=LegParamsModel(leg["k"] * 1.2, leg["c"] * 0.8)),
                    ds)
    p = res.estimates[-1].params
    for name, true in (("k", leg["k"]), ("c", leg["c"])):
        assert abs(p[name] - true) < 3 * p.std(name), name
        assert abs(p[name] / true - 1) < 0.05, name
    with pytest.raises(InvalidParameterError):
        slip_smoother(dataclasses.replace(cfg, motion="CAM"), lag=lag,
                      leg_params=LegParamsModel(90.0, 2.0))
    with pytest.raises(InvalidParameterError):
        LegParamsModel(-1.0, 0.0)


def test_an_over_damped_leg_estimate_inside_the_builder_is_a_divergence():
    """The builder's initial guess evaluates the AAM at the current leg estimate too: an
    over-damped one raises an ArithmeticError there (the smoother's failure path), never a
    ValueError."""
    from legfg.models import slip

    with pytest.raises(ArithmeticError):
        slip.aam_predict(np.array([0.1, 1.5, 0.9, -0.5]), 0.01, 80.0, 100.0)
    v, _ = slip.aam_predict(np.array([[0.1, 1.5, 0.9, -0.5]]), 0.01, 80.0, 100.0)
    assert np.isnan(v).all()  # the batched path: NaN, caught as a non-finite estimate


@pytest.mark.parametrize("sensor", ["RSM", "ESM", "OSM"])
def test_a_restart_at_a_rejected_touchdown_is_the_stance_state_the_readings_imply(setup,
                                                                                sensor):
    """The flight estimate reaching the touchdown is far too low (as after a bad liftoff
    estimate): the restart's stance estimate takes the measured leg angle, a leg at rest
    length (or the measured length), the flight's horizontal speed and the theta_dot reading,
    and is consistent with the true touchdown state."""
    from scipy.stats import chi2

    from legfg.metrics import nees
    from legfg.models import slip
    from legfg.smoothers.slip import SlipGraphBuilder

    ds, cfg, _ = setup
    b = SlipGraphBuilder(dataclasses.replace(cfg, sensor=sensor))
    tr, frames = ds.truth, list(ds.frames)
    td = next(f for f in frames if f.kind == "touchdown")
    x_lo, _ = slip.stance_to_flight(tr["x_liftoff"][0])  # exact, as a liftoff in the data
    x_lo[2] -= 1.0  # the body a metre too low: it meets the ground far before the touchdown
    x_lo[3] -= 0.3  # and falling too fast (the vertical speed is off by as much at touchdown)
    P_lo = np.diag([1e-4, 1e-4, 1e-4, 0.3**2])  # the restart point is an inflated estimate
    last = legfg.GaussianEstimate(tr["t_liftoff"][0], x_lo, P_lo, phase="flight")
    est = b.event_restart(td, last)
    assert est.phase == "stance" and est.t == td.t
    assert abs(est.mean[0] - td.data["theta"]) < 3 * cfg.sigma["theta"]
    x_true = tr["x_touchdown"][0]
    assert nees(est.mean[None], est.cov[None], x_true[None])[0] < chi2.ppf(0.999, 4)
    assert (np.abs(est.mean - x_true) < 3 * np.sqrt(np.diag(est.cov))).all()
    if sensor != "RSM":  # with the leg length read, the theta_dot reading and the
        # horizontal speed fix the vertical one, and so rho_dot (off by 0.29 in the flight)
        assert abs(est.mean[3] - x_true[3]) < 0.05 * abs(x_true[3])
    if sensor == "RSM":  # the leg length is the rest length, whatever the flight said
        assert est.mean[2] == cfg.rho_r and np.sqrt(est.cov[2, 2]) == 0.05 * cfg.rho_r
    # a liftoff rejected in stance: the last stance estimate lifts off where it is
    lo = next(f for f in frames if f.kind == "liftoff")
    j = int(np.nonzero(tr["stance"] & (tr["t"] < lo.t))[0][-1])
    est = b.event_restart(lo, legfg.GaussianEstimate(tr["t"][j], tr["x"][j], 1e-6 * np.eye(4),
                                                     phase="stance"))
    x_f, _ = slip.stance_to_flight(tr["x_liftoff"][0])
    assert est.phase == "flight" and np.abs(est.mean - x_f).max() < 0.02
    # a frame that changes no phase: no restart point
    sample = next(f for f in frames if f.kind == "sample" and f.t > td.t)
    assert b.event_restart(sample, legfg.GaussianEstimate(td.t, x_true, np.eye(4),
                                                          phase="stance")) is None



def test_a_liftoff_restart_with_model_error_variables(setup):
    """A rejected liftoff restarts in flight from the last stance estimate predicted by the
    stance model plus the model-error variable at its last mean, and that variable's prior
    over the prediction: written out here for the constant rate (the default); the affine
    variable with zero slopes and no prior on them is that; with a step power the
    prediction's variable map is the sum of the steps' (dt_k/T)^p."""
    from legfg.filters.slip_ekf import ModelErrorNoise
    from legfg.models import slip
    from legfg.smoothers.slip import SlipGraphBuilder

    ds, cfg, _ = setup
    tr, frames = ds.truth, list(ds.frames)
    lo = next(f for f in frames if f.kind == "liftoff")
    j = int(np.nonzero(tr["stance"] & (tr["t"] < lo.t))[0][-4])  # ~3.x periods before
    last = legfg.GaussianEstimate(tr["t"][j], tr["x"][j], 1e-6 * np.eye(4), phase="stance")
    rng = np.random.default_rng(8)
    A = rng.normal(size=(2, 4, 4)) * 1e-3
    prior4 = np.einsum("hij,hkj->hik", A, A) + 1e-9 * np.eye(4)
    b4 = [rng.normal(size=4) * 1e-3, rng.normal(size=4) * 1e-3]
    const = ModelErrorNoise(prior4, prior4, cfg.Q)
    T, dt = cfg.T, lo.t - tr["t"][j]
    n = int(np.ceil(dt / T - 1e-9))
    x, P = tr["x"][j].copy(), last.cov.copy()
    for _ in range(n):
        h = int(x[3] >= 0)
        x, F = slip.aam_predict(x, dt / n, cfg.k, cfg.c, cfg.rho_r)
        P = F @ P @ F.T + cfg.Q / n * dt / T
        x = x + dt / n / T * b4[h]
    P = P + (dt / T) ** 2 * prior4[int(x[3] >= 0)]
    xf, J = slip.stance_to_flight(x)

    def restart(me, means):
        b = SlipGraphBuilder(cfg, me)
        b.bias_mean = [np.asarray(m, dtype=float) for m in means]
        return b.event_restart(lo, last)

    e = restart(const, b4)
    np.testing.assert_allclose(e.mean, xf, rtol=0, atol=1e-12)
    np.testing.assert_allclose(e.cov, J @ P @ J.T, rtol=1e-10, atol=1e-18)

    def embed(M4):
        M = np.zeros((12, 12))
        M[:4, :4] = M4
        return M

    aff = ModelErrorNoise(np.array([embed(m) for m in prior4]),
                          np.array([embed(m) for m in prior4]), cfg.Q, affine=True)
    e2 = restart(aff, [np.r_[m, np.zeros(8)] for m in b4])
    np.testing.assert_allclose(e2.mean, e.mean, rtol=0, atol=1e-12)
    np.testing.assert_allclose(e2.cov, e.cov, rtol=1e-9, atol=1e-18)
    p = np.array([3.0, 2.0, 3.0, 2.0])
    e3 = restart(ModelErrorNoise(prior4, prior4, cfg.Q, dt_power=p), b4)
    x, P, Js = tr["x"][j].copy(), last.cov.copy(), np.zeros((4, 4))
    for _ in range(n):
        h = int(x[3] >= 0)
        x, F = slip.aam_predict(x, dt / n, cfg.k, cfg.c, cfg.rho_r)
        P = F @ P @ F.T + cfg.Q / n * dt / T
        x = x + (dt / n / T) ** p * b4[h]
        Js += np.diag((dt / n / T) ** p)
    P = P + Js @ prior4[int(x[3] >= 0)] @ Js.T
    xf3, J3 = slip.stance_to_flight(x)
    np.testing.assert_allclose(e3.mean, xf3, rtol=0, atol=1e-12)
    np.testing.assert_allclose(e3.cov, J3 @ P @ J3.T, rtol=1e-10, atol=1e-18)
    assert n > 1 and not np.allclose(e3.cov, e.cov)
    # the trend: per step the rate b + tau s at the step's start, tau from the touchdown
    # less the half's centre; its prior through the summed map [I, tau I] (dt / n / T)
    s4 = [rng.normal(size=4) * 1e-2, rng.normal(size=4) * 1e-2]
    prior8 = np.stack([np.kron(np.diag([1.0, 4.0]), m) for m in prior4])
    center, t_td = np.array([0.05, 0.15]), tr["t"][j] - 0.1
    b = SlipGraphBuilder(cfg, ModelErrorNoise(prior8, prior8, cfg.Q, trend=True,
                                              tau_center=center))
    b.bias_mean = [np.r_[b4[h], s4[h]] for h in (0, 1)]
    b.t_td = t_td
    e4 = b.event_restart(lo, last)
    x, P, Js = tr["x"][j].copy(), last.cov.copy(), np.zeros((4, 8))
    for m in range(n):
        h = int(x[3] >= 0)
        tau = tr["t"][j] + m * dt / n - t_td - center[h]
        x, F = slip.aam_predict(x, dt / n, cfg.k, cfg.c, cfg.rho_r)
        P = F @ P @ F.T + cfg.Q / n * dt / T
        x = x + dt / n / T * (b4[h] + tau * s4[h])
        Js += dt / n / T * np.hstack([np.eye(4), tau * np.eye(4)])
    P = P + Js @ prior8[int(x[3] >= 0)] @ Js.T
    xf4, J4 = slip.stance_to_flight(x)
    np.testing.assert_allclose(e4.mean, xf4, rtol=0, atol=1e-12)
    np.testing.assert_allclose(e4.cov, J4 @ P @ J4.T, rtol=1e-10, atol=1e-18)

def test_touchdown_gate():
    from legfg.smoothers.slip import TOUCHDOWN_REST_SIGMA, SlipGraphBuilder

    cfg = SlipEKFConfig("AAM", "RSM", T=0.05, Q=np.eye(4) * 1e-6,
                        sigma={"theta": 1e-3, "theta_dot": 1e-2, "rho": 1e-2,
                               "rho_dot": 1e-2, "t_flight": 1e-2}, k=100.0)
    b = SlipGraphBuilder(cfg)
    x, P = np.array([-0.2, 1.3, 1.0, -1.1]), 1e-4 * np.eye(4)
    P = 1e-12 * np.eye(4)  # a confident estimate: the rest-length sigma alone
    assert b.touchdown_check(x, P) is None
    # the gate is at chi-square 15.137 (1 dof, probability 1e-4): 3.89 sigmas
    assert b.touchdown_check(x + [0, 0, -3.8 * TOUCHDOWN_REST_SIGMA, 0], P) is None
    assert "rest length" in b.touchdown_check(x + [0, 0, -4.0 * TOUCHDOWN_REST_SIGMA, 0], P)
    assert "rest length" in b.touchdown_check(x + [0, 0, 4.0 * TOUCHDOWN_REST_SIGMA, 0], P)
    assert b.touchdown_check(x + [0, 0, -0.5, 0], 1.0 * np.eye(4)) is None  # uncertain: passes


def _short_cam_rsm_run():
    """A 50.8 Hz CAM-RSM run whose first liftoff estimate is bad enough that the flight
    meets the ground at a leg length of about 0.5 (run 0 of the 50-100 Hz Table I sweep,
    shortened)."""
    from legfg.filters.slip_ekf import calibrate_model_error

    ds = simulate(SlipHopperConfig(k=136.5, apex_z=1.208, apex_ydot=1.061, freq_hz=50.8,
                                   n_steps=3, rhodot_err=0.125), np.random.default_rng([0, 1, 0]))
    leg = plant_leg(ds)
    Q = calibrate_process_noise(ds, "CAM", **leg)
    cfg = SlipEKFConfig("CAM", "RSM", T=ds.meta["T"], Q=Q, sigma=ds.meta["sigma"], **leg)
    return ds, cfg, paper_prior(ds, Q), calibrate_model_error(ds, "CAM", **leg)


def test_an_inconsistent_touchdown_is_repaired_by_the_rest_length_and_keeps_the_window(
        monkeypatch):
    import legfg.smoothers.slip as S

    ds, cfg, prior, me = _short_cam_rsm_run()

    def run():
        sm = slip_smoother(cfg, lag=ds.meta["stride_period"], model_error=me)
        with np.errstate(all="ignore"):
            res = legfg.run(sm, ds, prior)
        smoothed = sm.finish()
        assert res.frame_index.size == len(ds.frames) and len(smoothed) == ds.truth["t"].size
        return (sm.stats, score(ds, res.estimates, res.frame_index),
                score(ds, list(smoothed.values()), np.array(list(smoothed))))

    stats, es_on, es_sm = run()
    assert stats["repairs"] >= 1 and not stats["rejected_frames"]
    # without the repair the touchdown is rejected and the smoother restarts in stance at
    # it (every sample still estimated), but the window's smoothing is lost
    orig = S.SlipGraphBuilder.add

    def no_repair(self, frame, mean_of):
        upd = orig(self, frame, mean_of)
        upd.repair = []
        return upd

    monkeypatch.setattr(S.SlipGraphBuilder, "add", no_repair)
    stats2, es_on2, es_sm2 = run()
    assert stats2["event_restarts"] >= 1 and stats2["lost_smoothed"] > 0
    assert es_sm < 0.7 * es_sm2 and es_on < es_on2


def _stance_step_errors(ds, motion):
    """The motion model's one-step errors per period ``T`` on the truth's stance steps
    (computed here, independently of the calibration), with each step's stance index and
    whether it is in the extending half."""
    from legfg.filters.slip_ekf import _stance_ids, motion_model

    leg = plant_leg(ds)
    tr = ds.truth
    sid = _stance_ids(tr)
    i = np.nonzero((sid[1:] == sid[:-1]) & tr["stance"][:-1])[0]
    dt = np.diff(tr["t"])[i]
    pred, _ = motion_model(motion)(tr["x"][i], dt, leg["k"], leg["c"], leg["rho_r"],
                                   leg["rho_lo"])
    e = (tr["x"][i + 1] - pred) * (ds.meta["T"] / dt)[:, None]
    return e, sid[i], tr["x"][i, 3] >= 0


@pytest.mark.parametrize("motion", ["AAM", "CAM"])
def test_model_error_prior_is_not_pinned_to_the_steady_gait(setup, motion):
    """The half-stance mean rates of a steady gait are nearly proportional from stance to
    stance, so their plain second moment is close to rank one (smallest correlation
    eigenvalue ~1e-11 here): a model-error variable with that prior is pinned to a line,
    and a run whose early estimate is off that line is confidently wrong (CAM at 142 Hz,
    NEES in the hundreds).  The calibration shrinks it (Ledoit-Wolf): the variances are
    kept, the correlation's spectrum is lifted well clear of zero."""
    from legfg.filters.slip_ekf import calibrate_model_error

    ds, _, _ = setup
    leg = plant_leg(ds)
    e, sid, ext = _stance_step_errors(ds, motion)
    me = calibrate_model_error(ds, motion, **leg)

    def corr(S):
        return S / np.sqrt(np.outer(np.diag(S), np.diag(S)))

    for h in (0, 1):
        sel = [(sid == u) & (ext == h) for u in np.unique(sid)]
        M = np.array([e[s].mean(axis=0) for s in sel if s.any()])
        plain = M.T @ M / len(M)
        assert len(M) >= 3 and np.linalg.eigvalsh(corr(plain)).min() < 1e-9
        np.testing.assert_allclose(np.diag(me.prior[h]), np.diag(plain), rtol=1e-6)
        assert np.linalg.eigvalsh(corr(me.prior[h])).min() > 1e-3


def test_model_error_bandwidth(setup):
    """The white remainder's lags, against an independent Bartlett long-run covariance of
    the errors about each half-stance mean: 0 is the one-step covariance, "nw94" Newey and
    West's rule of thumb floor(4 (n/100)^(2/9)), the default every lag of the segment;
    anything else is refused."""
    from legfg.filters.slip_ekf import calibrate_model_error

    ds, _, _ = setup
    leg = plant_leg(ds)
    e, sid, ext = _stance_step_errors(ds, "AAM")
    segments = [e[(sid == u) & (ext == h)] for u in np.unique(sid) for h in (0, 1)]
    segments = [r - r.mean(axis=0) for r in segments if len(r)]

    def bartlett(lags_of):
        S, n = np.zeros((4, 4)), 0
        for r in segments:
            L = min(lags_of(len(r)), len(r) - 1)
            C = sum(((1 - j / (L + 1)) * (r[j:].T @ r[:-j] + r[:-j].T @ r[j:])
                     for j in range(1, L + 1)), r.T @ r)
            S, n = S + C, n + len(r)
        return S / n + np.eye(4) * 1e-16 * ds.meta["T"]  # the documented noise floor

    for bw, lags_of in ((0, lambda n: 0), (3, lambda n: 3),
                        ("nw94", lambda n: int(4 * (n / 100) ** (2 / 9))),
                        ("segment", lambda n: n - 1)):
        got = calibrate_model_error(ds, "AAM", **leg, bandwidth=bw).Q
        np.testing.assert_allclose(got, bartlett(lags_of), rtol=1e-9, atol=1e-15)
    np.testing.assert_array_equal(calibrate_model_error(ds, "AAM", **leg).Q,
                                  calibrate_model_error(ds, "AAM", **leg,
                                                        bandwidth="segment").Q)
    for bad in (-1, 1.5, "all", True):
        with pytest.raises(InvalidParameterError):
            calibrate_model_error(ds, "AAM", **leg, bandwidth=bad)


def test_event_conditions_sharpen_the_leg_identification():
    """The touchdown and liftoff conditions as factors (exact stamps): from a 20 %
    miscalibration the leg is identified within the smoother's own 3 sigma with and without
    them, and with them k's sigma is 40 % smaller at least and the estimate within 1 %."""
    import legfg
    from legfg.bench.slip_table1 import plant_leg
    from legfg.filters import SlipEKFConfig, calibrate_process_noise
    from legfg.problems.slip_hopper import SlipHopperConfig, simulate
    from legfg.smoothers.slip import LegParamsModel, slip_smoother

    ds = simulate(SlipHopperConfig(k=90.0, c=2.0, freq_hz=120.0, n_steps=3),
                  np.random.default_rng(21))
    leg = plant_leg(ds)
    Q = calibrate_process_noise(ds, "RK4", **leg)
    cfg = SlipEKFConfig("RK4", "OSM", T=ds.meta["T"], Q=Q, sigma=ds.meta["sigma"],
                        **{**leg, "k": leg["k"] * 1.2, "c": leg["c"] * 0.8})
    lag = ds.meta["stride_period"]
    out = {}
    for ev in (None, 0.0, 0.002):  # off, exact stamps, stamps to 0.002 (~T / 4)
        res = legfg.run(slip_smoother(cfg, lag=lag, event_time_sigma=ev,
                                      leg_params=LegParamsModel(cfg.k, cfg.c)), ds)
        out[ev] = res
        p = res.estimates[-1].params
        for name, true in (("k", leg["k"]), ("c", leg["c"])):
            assert abs(p[name] - true) < 3 * p.std(name), (ev, name)
    p, q = out[0.0].estimates[-1].params, out[None].estimates[-1].params
    assert p.std("k") < 0.6 * q.std("k")
    assert abs(p["k"] / leg["k"] - 1) < 0.01
    # stamps known less well: the conditions' sigmas grow with the rates, so k's sigma
    # lies between the two
    r = out[0.002].estimates[-1].params
    assert p.std("k") < r.std("k") < q.std("k")
    with pytest.raises(InvalidParameterError):
        slip_smoother(cfg, lag=lag, event_time_sigma=-1.0)
    with pytest.raises(InvalidParameterError):  # not held by Levenberg-Marquardt
        slip_smoother(cfg, lag=lag, kind="batch", event_time_sigma=0.0)


def test_a_huber_walk_follows_a_step_of_the_leg_faster_and_a_constant_leg_alike():
    """The leg variables' Huber walk (the default) against the Gaussian one, in closed loop
    with the event conditions: after a step of the true leg (+15 % k, +30 % c) the estimates
    one and two strides later are several times closer; on a constant leg the two agree."""
    from legfg.bench.slip_params import design_noise
    from legfg.filters import SlipEKFConfig
    from legfg.problems.slip_params import ClosedLoopHopper, DeadbeatController, SlipParamsConfig
    from legfg.runner import run_closed_loop
    from legfg.smoothers.slip import LegParamsModel, slip_smoother

    def k_errors(cfg, huber):
        kn, cn = cfg.nominal
        plant = ClosedLoopHopper(cfg, np.random.default_rng(4))
        ecfg = SlipEKFConfig("RK4", "OSM", k=kn, c=cn, T=cfg.T, sigma=plant.sigma,
                             Q=design_noise(cfg, "RK4", 4))
        # the suite's lag, 1.5 strides: the walk factor's weight is frozen once the older
        # variable leaves the window, so the robust walk acts while both are in it
        lag = 1.5 * (2 * np.sqrt(2 * (cfg.apex_z - 0.95)) + np.pi / np.sqrt(kn))
        sm = slip_smoother(ecfg, lag=lag, event_time_sigma=0.0,
                           leg_params=LegParamsModel(kn, cn, walk_huber=huber))
        res = run_closed_loop(sm, plant, DeadbeatController(cfg), plant.prior(), cfg.n_strides)
        return np.array([abs(d.params["k"] / s.k - 1) if d.params is not None else np.nan
                         for d, s in zip(res.decisions, plant.strides)])

    step = SlipParamsConfig(k=100.0, zeta=0.1, n_strides=7, freq_hz=150.0, step_stride=4,
                            step_k=0.15, step_c=0.3)
    rob, gau = k_errors(step, 1.345), k_errors(step, None)
    assert rob[5] < 0.5 * gau[5] and rob[6] < 0.25 * gau[6] and rob[6] < 0.002
    const = dataclasses.replace(step, step_stride=None)
    rob, gau = k_errors(const, 1.345), k_errors(const, None)
    np.testing.assert_allclose(rob[2:], gau[2:], atol=1e-3)


def test_sample_stamped_events_keep_the_smoother_consistent():
    """Events stamped at the next sample: with ``event_stamps="sample"`` (the events
    mid-period, the latched readings and the leg force with the time's variance) the
    smoother's NEES is back near the state dimension, online and smoothed; without, its
    estimate is confidently wrong (NEES in the hundreds on these runs)."""
    from legfg.bench.slip_table1 import sample_metrics
    from legfg.filters.slip_ekf import calibrate_model_error

    for seed, (k, f) in enumerate([(70.0, 120.0), (150.0, 180.0)]):
        ds = simulate(SlipHopperConfig(k=k, freq_hz=f, n_steps=4, event_timing="sample"),
                      np.random.default_rng(seed))
        leg = plant_leg(ds)
        Q = calibrate_process_noise(ds, "AAM", **leg)
        me = calibrate_model_error(ds, "AAM", **leg)
        got = {}
        for stamps in ("exact", "sample"):
            cfg = SlipEKFConfig("AAM", "ESMt", T=ds.meta["T"], Q=Q, sigma=ds.meta["sigma"],
                                event_stamps=stamps, **leg)
            sm = slip_smoother(cfg, lag=ds.meta["stride_period"], model_error=me,
                               relinearize_threshold=1e-2, relinearize_skip=10)
            res = legfg.run(sm, ds, paper_prior(ds, Q))
            on = sample_metrics(ds, dict(zip(res.frame_index.tolist(), res.estimates)))
            lagged = sample_metrics(ds, sm.finish())
            got[stamps] = [(es(m[0]), float(np.nanmean(m[2]))) for m in (on, lagged)]
        for (es_x, ne_x), (es_s, ne_s) in zip(got["exact"], got["sample"]):
            assert ne_x > 50 and 2.0 < ne_s < 6.0
            assert es_s < es_x


def test_a_restart_at_a_sample_stamped_event_keeps_its_time():
    """A gtsam failure on the first sample after a touchdown restarts from the touchdown's
    estimate, labelled with the frame's stamp: the builder puts the restarted state at the
    event's own (mid-period) time, with its pending leg-force variance, not at the stamp."""
    ds = simulate(SlipHopperConfig(k=70.0, freq_hz=120.0, n_steps=3, event_timing="sample"),
                  np.random.default_rng(0))
    leg = plant_leg(ds)
    Q = calibrate_process_noise(ds, "AAM", **leg)
    cfg = SlipEKFConfig("AAM", "ESMt", T=ds.meta["T"], Q=Q, sigma=ds.meta["sigma"],
                        event_stamps="sample", **leg)
    sm = slip_smoother(cfg, lag=ds.meta["stride_period"])
    from legfg.validation import FRAME_KINDS

    kinds = [FRAME_KINDS[c] for c in ds.frames.kind_code]
    td = kinds.index("touchdown", kinds.index("liftoff"))
    stamp = float(ds.frames.t[td])
    failed, resets = [], []
    attempt, reset = sm._attempt, sm.builder.reset

    def flaky(frame):
        if frame.index == td + 1 and not failed:
            failed.append(frame.index)
            raise RuntimeError("Indeterminant linear system (injected)")
        return attempt(frame)

    def spy(prior, restart=False):
        upd = reset(prior, restart)
        resets.append((float(prior.t), restart, sm.builder.t, sm.builder.event_var))
        return upd

    sm._attempt, sm.builder.reset = flaky, spy
    res = legfg.run(sm, ds, paper_prior(ds, Q))
    assert failed and res.stats["recoveries"] == 1
    (t_prior, restart, t_builder, pending), = [r for r in resets if r[1]]
    assert t_prior == stamp
    assert 0.0 < stamp - t_builder <= 0.5 * ds.meta["T"] + 1e-12 and pending > 0


def test_an_event_restart_with_sample_stamps_is_at_the_events_time(setup):
    """A rejected touchdown's restart with sample stamps: the state at the mid-period time
    (the reset after it finds that time by the frame's stamp), the latched angle's
    variance larger by the time's sigma; exact stamps leave it at the frame."""
    from legfg.models import slip
    from legfg.smoothers.slip import SlipGraphBuilder

    ds, cfg, _ = setup
    tr, frames = ds.truth, list(ds.frames)
    td = next(f for f in frames if f.kind == "touchdown")
    x_lo, _ = slip.stance_to_flight(tr["x_liftoff"][0])
    last = legfg.GaussianEstimate(tr["t_liftoff"][0], x_lo, np.diag([1e-4] * 3 + [0.01]),
                                  phase="flight")
    got = {}
    for stamps in ("exact", "sample"):
        b = SlipGraphBuilder(dataclasses.replace(cfg, event_stamps=stamps))
        est = b.event_restart(td, last)
        assert est.t == td.t and est.phase == "stance"
        b.reset(est, restart=True)
        got[stamps] = (b.t, est.cov[0, 0])
    assert got["exact"][0] == td.t
    assert 0.0 < td.t - got["sample"][0] <= 0.5 * cfg.T + 1e-12
    assert got["sample"][1] > got["exact"][1]
