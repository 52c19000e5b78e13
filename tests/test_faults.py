"""legfg.faults and the lenient path of the validation layer: corrupted copies keep the
ground truth, are seeded and composable, and every estimator survives them through
``legfg.run(..., on_invalid="skip")``, saying what it skipped or recovered."""

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import legfg
from legfg import Dataset, FrameTable, InvalidDataError, InvalidParameterError
from legfg import faults as F
from legfg.bench.slip_table1 import paper_prior, plant_leg
from legfg.filters import SlipEKF, SlipEKFConfig, calibrate_process_noise
from legfg.filters.slip_ekf import calibrate_model_error
from legfg.problems.slip_hopper import SlipHopperConfig, simulate
from legfg.smoothers.slip import slip_smoother


@pytest.fixture(scope="module")
def run():
    ds = simulate(SlipHopperConfig(k=80.0, freq_hz=150.0, n_steps=6), np.random.default_rng(4))
    leg = plant_leg(ds)
    Q = calibrate_process_noise(ds, "AAM", **leg)
    cfg = SlipEKFConfig("AAM", "ESMt", T=ds.meta["T"], Q=Q, sigma=ds.meta["sigma"], **leg)
    return ds, cfg, paper_prior(ds, Q), calibrate_model_error(ds, "AAM", **leg)


def _spoil_next_steps(monkeypatch, ekf, component: int, value: float = np.nan) -> None:
    """Every batch step of ``ekf`` (until ``monkeypatch.undo()``) ends with the state's
    ``component`` set to ``value``: a failed update, for the restart tests."""
    b = ekf._batch
    orig = b.step

    def spoiled(*a, **k):
        orig(*a, **k)
        b.x[0, component] = value

    monkeypatch.setattr(b, "step", spoiled)


def _run_to_first(ekf, prior, frames, kind: str) -> int:
    """Reset ``ekf`` to ``prior`` and step it through ``frames`` up to (not including) the
    first of ``kind``; that frame's index."""
    ekf.reset(prior)
    i = next(i for i, f in enumerate(frames) if f.kind == kind)
    for f in frames[:i]:
        ekf.step(f)
    return i


def _kinds(d):
    return d.frames.kind_code


def test_injection_is_seeded_composable_and_keeps_the_truth(run):
    ds = run[0]
    spec = [F.DropSamples(0.2, 2), F.OutlierBursts(0.1, 8.0), F.MissedEvents("touchdown", 0.5)]
    a, b = F.inject(ds, spec, seed=5), F.inject(ds, spec, seed=5)
    np.testing.assert_array_equal(a.frames.t, b.frames.t)
    for k in a.frames.channels:
        np.testing.assert_array_equal(a.frames.channels[k], b.frames.channels[k])
    assert a.truth is ds.truth and not a.strict
    assert [f["fault"] for f in a.meta["faults"]] == ["drop", "outliers", "missed"]
    # fault k draws from its own stream: the drop is the same with or without the others
    alone = F.inject(ds, spec[:1], seed=5)
    samples = lambda d: d.frames.t[_kinds(d) == 0]  # noqa: E731
    np.testing.assert_array_equal(samples(alone), samples(a))
    n_s = (_kinds(ds) == 0).sum()
    assert (_kinds(alone) == 0).sum() == n_s - alone.meta["faults"][0]["count"]
    assert F.inject(ds, spec, seed=6).frames.t.size != a.frames.t.size or not np.array_equal(
        F.inject(ds, spec, seed=6).frames.t, a.frames.t)


def test_each_fault_does_what_it_says(run):
    ds = run[0]
    n, td = len(ds.frames), (_kinds(ds) == 1).sum()
    missed = F.inject(ds, [F.MissedEvents("touchdown", 1.0)])
    assert (_kinds(missed) == 1).sum() == 0 and len(missed.frames) == n - td
    assert any(p.field == "kind" for p in missed.problems)  # liftoff after liftoff
    false = F.inject(ds, [F.FalseEvents("liftoff", 1.0)], seed=1)
    assert (_kinds(false) == 2).sum() > (_kinds(ds) == 2).sum()
    T = ds.meta["T"]
    late = F.inject(ds, [F.LateEvents("touchdown", 2.5 * T)])
    np.testing.assert_allclose(np.sort(late.frames.t[_kinds(late) == 1]),
                               ds.frames.t[_kinds(ds) == 1] + 2.5 * T)
    assert np.all(np.diff(late.frames.t) > 0)
    bias = F.inject(ds, [F.BiasStep("theta", 2.0, 0.5)])
    d = bias.frames.channels["theta"] - ds.frames.channels["theta"]
    assert np.allclose(d[d != 0], 2.0 * ds.meta["sigma"]["theta"]) and 0 < (d != 0).mean() < 1
    dup = F.inject(ds, [F.DuplicateFrames(0.1)], seed=2)
    assert len(dup.frames) == n + dup.meta["faults"][0]["count"]
    # a repeated event is also out of order (touchdown after touchdown)
    assert all("duplicated" in p.message if p.field == "t" else p.field == "kind"
               for p in dup.problems)
    nan = F.inject(ds, [F.NaNSamples(0.1, ("theta",))], seed=3)
    assert sum(p.field == "theta" for p in nan.problems) == nan.meta["faults"][0]["count"]
    jit = F.inject(ds, [F.TimestampJitter(2.0)], seed=3)
    assert any(p.field == "t" for p in jit.problems)


def test_late_events_keep_what_earlier_faults_did(run):
    """Only the delayed rows move: jitter applied before is not sorted away."""
    ds = run[0]
    jit = F.inject(ds, [F.TimestampJitter(1.0)], seed=3)
    both = F.inject(ds, [F.TimestampJitter(1.0), F.LateEvents("touchdown", 0.5 * ds.meta["T"])],
                    seed=3)
    assert sum(p.field == "t" for p in jit.problems) > 0
    assert sum(p.field == "t" for p in both.problems) >= 0.8 * sum(
        p.field == "t" for p in jit.problems)
    np.testing.assert_array_equal(both.frames.t[_kinds(both) == 0], jit.frames.t[_kinds(jit) == 0])


def test_bad_fault_specs_are_parameter_errors():
    with pytest.raises(InvalidParameterError) as e:
        F.DropSamples(rate=1.5)
    assert e.value.field == "rate"
    with pytest.raises(InvalidParameterError):
        F.MissedEvents("stride")
    with pytest.raises(InvalidParameterError):
        F.DropSamples(0.1, burst=2.5)
    with pytest.raises(InvalidParameterError):
        F.parse_fault("gremlins:rate=0.1")
    assert F.parse_fault("outliers:rate=0.2,magnitude=5,duration=3") == F.OutlierBursts(
        0.2, 5.0, 3)


def test_strict_run_raises_on_a_corrupted_copy_and_skip_records(run):
    ds, cfg, prior, _ = run
    bad = F.inject(ds, [F.NaNSamples(0.05)], seed=1)
    first = bad.problems[0]
    with pytest.raises(InvalidDataError) as e:
        legfg.run(SlipEKF(cfg), bad, prior)
    assert (e.value.index, e.value.field) == (first.index, first.field)
    # out-of-order events too: a strict run refuses a copy with a missed touchdown
    with pytest.raises(InvalidDataError) as e:
        legfg.run(SlipEKF(cfg), F.inject(ds, [F.MissedEvents("touchdown", 1.0)]), prior)
    assert e.value.field == "kind"
    res = legfg.run(SlipEKF(cfg), bad, prior, on_invalid="skip")
    skipped = {i for i, _, _ in res.stats["skipped"]}
    assert skipped == {p.index for p in bad.problems}
    assert res.stats["n_skipped"] == len(skipped)
    assert res.frame_index.size == len(bad.frames) - len(skipped)
    with pytest.raises(InvalidParameterError):
        legfg.run(SlipEKF(cfg), ds, prior, on_invalid="ignore")


def test_a_strict_dataset_cannot_hold_a_lenient_table():
    ft = FrameTable([0.1, 0.1], ["sample"] * 2, {}, strict=False)
    assert len(ft.problems) == 1
    with pytest.raises(InvalidDataError):
        Dataset(ft)
    assert len(Dataset(ft, strict=False).problems) == 1


def _es(ds, res):
    from legfg.bench.faults import score

    return score(ds, ds, res.frame_index, res.estimates)[0]


@pytest.mark.parametrize("event", ["touchdown", "liftoff"])
def test_missed_events_are_recovered_from_the_samples(run, event):
    """Every touchdown (or liftoff) missed: the estimators make the event from the first
    sample of the new phase, so they stay in the right chart and close to the truth."""
    ds, cfg, prior, me = run
    bad = F.inject(ds, [F.MissedEvents(event, 1.0)])
    n_missed = int((_kinds(ds) == (1 if event == "touchdown" else 2)).sum())
    ekf = legfg.run(SlipEKF(cfg), bad, prior, on_invalid="skip")
    clean = legfg.run(SlipEKF(cfg), ds, prior)
    sm = slip_smoother(cfg, lag=ds.meta["stride_period"], model_error=me)
    fls = legfg.run(sm, bad, prior, on_invalid="skip")
    for res in (ekf, fls):
        assert res.stats["synthetic_events"] == n_missed and res.stats["n_skipped"] == 0
        assert np.isfinite(res.means()).all()
        assert {s for _, s in res.stats["synthetic"]} == {event}
    assert _es(bad, ekf) < 1.5 * _es(ds, clean)
    assert _es(bad, fls) < 1.5 * _es(ds, clean)
    smoothed = sm.finish()
    assert set(smoothed) >= set(np.nonzero(_kinds(bad) == 0)[0].tolist())
    # without recovery the EKF rejects the frames that reveal the inconsistency
    strict_cfg = dataclasses.replace(cfg, recover_events=False)
    res = legfg.run(SlipEKF(strict_cfg), bad, prior, on_invalid="skip")
    assert res.stats["n_skipped"] > 0


def test_gate_rejects_outliers_and_counts_them(run):
    ds, cfg, prior, _ = run
    bad = F.inject(ds, [F.OutlierBursts(0.1, 15.0)], seed=2)
    plain = legfg.run(SlipEKF(cfg), bad, prior)
    gated = legfg.run(SlipEKF(dataclasses.replace(cfg, gate=0.999)), bad, prior)
    clean = legfg.run(SlipEKF(dataclasses.replace(cfg, gate=0.999)), ds, prior)
    # outliers that reach an update: stance samples (theta_dot is read in stance only)
    n_out = int((bad.frames.channels["theta_dot"] != ds.frames.channels["theta_dot"]).sum())
    assert n_out > 5
    assert 0.5 * n_out <= gated.stats["gated"] <= 1.5 * n_out + 3
    assert clean.stats["gated"] <= 0.02 * (_kinds(ds) == 0).sum() + 2
    assert _es(bad, gated) < _es(bad, plain)


def test_robust_smoother_downweights_outliers(run):
    ds, cfg, prior, me = run
    bad = F.inject(ds, [F.OutlierBursts(0.1, 15.0)], seed=2)
    lag = ds.meta["stride_period"]
    plain = legfg.run(slip_smoother(cfg, lag=lag, model_error=me), bad, prior)
    huber = legfg.run(slip_smoother(cfg, lag=lag, model_error=me, robust=("huber", 1.345)),
                      bad, prior)
    assert _es(bad, huber) < _es(bad, plain)
    with pytest.raises(InvalidParameterError):
        slip_smoother(cfg, lag=lag, robust=("tukey", 1.0))


def test_ekf_restarts_from_its_last_good_estimate_on_a_non_finite_state(run, monkeypatch):
    ds, cfg, prior, _ = run
    ekf = SlipEKF(cfg)
    ekf.reset(prior)
    frames = list(ds.frames)
    for f in frames[:5]:
        good = ekf.step(f)
    _spoil_next_steps(monkeypatch, ekf, 1)
    est = ekf.step(frames[5])
    assert ekf.stats["recoveries"] == 1 and ekf.stats["failures"][0][0] == 5
    np.testing.assert_allclose(est.mean, good.mean)
    np.testing.assert_allclose(est.cov, cfg.recovery_inflation * good.cov)


def test_ekf_restarts_when_its_state_leaves_the_models_domain(run, monkeypatch):
    ds, cfg, prior, _ = run
    ekf = SlipEKF(cfg)
    ekf.reset(prior)
    frames = list(ds.frames)
    k = next(i for i, f in enumerate(frames) if f.kind == "sample" and i > 3
             and frames[i - 1].kind == "sample" and ekf.step(f).phase == "stance")
    good = ekf.step(frames[k + 1])
    _spoil_next_steps(monkeypatch, ekf, 2, 3.0 * cfg.rho_r)  # a finite, impossible leg
    est = ekf.step(frames[k + 2])
    assert ekf.stats["failures"] == [(k + 2, "state outside the model's domain")]
    np.testing.assert_allclose(est.mean, good.mean)
    np.testing.assert_allclose(est.cov, cfg.recovery_inflation * good.cov)


def test_gate_patience_inflates_the_covariance_and_follows_a_lasting_offset(run):
    """A theta bias step of 40 sigma that lasts: the gate rejects the first readings as
    outliers, and once its patience is out it inflates the covariance just enough for the
    reading to pass and applies it, so the filter follows the (biased) readings instead of
    rejecting them for ever."""
    ds, cfg, prior, _ = run
    bad = F.inject(ds, [F.BiasStep("theta", 40.0, 0.5)])
    gcfg = dataclasses.replace(cfg, gate=0.999, gate_patience=3)
    res = legfg.run(SlipEKF(gcfg), bad, prior)
    assert res.stats["gate_inflations"] >= 1
    # each inflation ends a run of `patience` rejections: the offset is taken at once (an
    # update forced with the too-small covariance leaves it gated again, cycle after cycle)
    assert res.stats["gated"] <= gcfg.gate_patience * res.stats["gate_inflations"] + 3
    fr = bad.frames
    last = max(i for i in range(len(fr)) if fr.kind_code[i] == 0
               and res.estimates[i].phase == "stance")
    resid = res.estimates[last].mean[0] - fr.channels["theta"][last]
    assert abs(resid) < 5 * cfg.sigma["theta"]
    clean = legfg.run(SlipEKF(gcfg), ds, prior)
    assert clean.stats["gate_inflations"] <= 1


def test_ekf_sustained_nis_inflates_the_covariance(run):
    ds, cfg, prior, _ = run
    bad = F.inject(ds, [F.BiasStep("theta_dot", 30.0, 0.3)])
    res = legfg.run(SlipEKF(dataclasses.replace(cfg, divergence_nis=5.0)), bad, prior)
    assert res.stats["nis_resets"] >= 1
    res = legfg.run(SlipEKF(dataclasses.replace(cfg, divergence_nis=5.0)), ds, prior)
    assert res.stats["nis_resets"] == 0


_FAULTS = st.one_of(
    st.builds(F.DropSamples, st.floats(0, 0.5), st.integers(1, 4)),
    st.builds(F.OutlierBursts, st.floats(0, 0.3), st.floats(0, 50), st.integers(1, 5)),
    st.builds(F.MissedEvents, st.sampled_from(["touchdown", "liftoff", "both"]),
              st.floats(0, 1)),
    st.builds(F.FalseEvents, st.sampled_from(["touchdown", "liftoff"]), st.floats(0, 1)),
    st.builds(F.LateEvents, st.sampled_from(["touchdown", "liftoff"]), st.floats(0, 0.05)),
    st.builds(F.BiasStep, st.sampled_from(["theta", "theta_dot", "rho"]),
              st.floats(-20, 20), st.floats(0, 1)),
    st.builds(F.TimestampJitter, st.floats(0, 3)),
    st.builds(F.DuplicateFrames, st.floats(0, 0.3)),
    st.builds(F.NaNSamples, st.floats(0, 0.3)),
)


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(faults=st.lists(_FAULTS, min_size=1, max_size=3), seed=st.integers(0, 2**16))
def test_random_corruptions_give_typed_errors_or_a_finite_run(run, faults, seed):
    """Strict: the first problem is an InvalidDataError naming frame and field, never any
    other exception.  Skip: the EKF completes with finite estimates."""
    ds, cfg, prior, _ = run
    bad = F.inject(ds, faults, seed=seed)
    try:
        legfg.run(SlipEKF(cfg), bad, prior)
    except InvalidDataError as e:
        assert e.index is not None and e.field is not None
        if bad.problems:  # the dataset's first problem, before any frame is processed
            assert (e.index, e.field) == (bad.problems[0].index, bad.problems[0].field)
    res = legfg.run(SlipEKF(cfg), bad, prior, on_invalid="skip")
    assert np.isfinite(res.means()).all() and np.isfinite(res.covs()).all()


def test_smoother_sustained_residuals_restart_it(run):
    """A large bias step in theta_dot: the readings' residuals stay far above 1 per degree
    of freedom, so the smoother restarts from its last good estimate, less confident; on
    clean data the check never fires."""
    ds, cfg, prior, me = run
    lag = ds.meta["stride_period"]
    bad = F.inject(ds, [F.BiasStep("theta_dot", 30.0, 0.3)])
    sm = slip_smoother(cfg, lag=lag, model_error=me, divergence_chi2=10.0)
    res = legfg.run(sm, bad, prior)
    assert res.stats["nis_resets"] >= 1 and np.isfinite(res.means()).all()
    clean = legfg.run(slip_smoother(cfg, lag=lag, model_error=me, divergence_chi2=10.0), ds,
                      prior)
    assert clean.stats.get("nis_resets", 0) == 0
    with pytest.raises(InvalidParameterError):
        slip_smoother(cfg, lag=lag, divergence_chi2=0.5)


def test_ekf_restart_at_a_liftoff_still_lifts_off(run, monkeypatch):
    """A liftoff whose update diverges is not applied, but the leg did leave the ground:
    the restored stance state lifts off where it is, and the run goes on in flight (before,
    every later flight sample retried the liftoff from the old stance state, and failed)."""
    ds, cfg, prior, _ = run
    ekf = SlipEKF(cfg)
    frames = list(ds.frames)
    lo = _run_to_first(ekf, prior, frames, "liftoff")
    _spoil_next_steps(monkeypatch, ekf, 2)
    est = ekf.step(frames[lo])
    monkeypatch.undo()
    assert est.phase == "flight" and ekf.stats["failures"] == [(lo, "non-finite or "
                                                                 "indefinite estimate")]
    for f in frames[lo + 1:]:
        e = ekf.step(f)
        assert np.isfinite(e.mean).all()
    assert ekf.stats["recoveries"] == 1 and ekf.stats["synthetic_events"] == 0


@pytest.mark.parametrize("stamps", ["exact", "sample"])
def test_ekf_restart_at_a_touchdown_still_touches_down(run, monkeypatch, stamps):
    """The touchdown twin, without synthetic events (``recover_events=False``): a
    touchdown whose update diverges is not applied, but the leg did touch down, so the
    restored (inflated) flight state takes the touchdown's prediction -- at the event's
    own time, with the measured angle's variance, latched off that time with sample
    stamps -- and the run goes on in stance.  Before, the filter stayed in flight and
    refused the next liftoff of valid data as out of order.  With synthetic events (the
    default) it stays in flight and touches down at the next stance sample, as before."""
    from legfg.filters.slip_ekf import flight_from_anchor
    from legfg.models import slip

    ds, cfg, prior, _ = run
    if stamps == "sample":
        ds = simulate(SlipHopperConfig(k=80.0, freq_hz=150.0, n_steps=6,
                                       event_timing="sample"), np.random.default_rng(4))
        cfg = dataclasses.replace(cfg, event_stamps="sample", sigma=ds.meta["sigma"])
        prior = paper_prior(ds, cfg.Q)
    cfg = dataclasses.replace(cfg, recover_events=False)
    ekf = SlipEKF(cfg)
    frames = list(ds.frames)
    td = _run_to_first(ekf, prior, frames, "touchdown")
    b = ekf._batch
    t_anchor, x_a, P_a = float(b.t[0]), b.x[0].copy(), b.P[0].copy()
    _spoil_next_steps(monkeypatch, ekf, 2)
    est = ekf.step(frames[td])
    monkeypatch.undo()
    assert est.phase == "stance" and ekf.stats["failures"] == [(td, "non-finite or "
                                                                 "indefinite estimate")]
    t_ev, s_t = slip.event_time(frames[td].t, t_anchor, cfg.T, stamps)
    assert (s_t > 0) == (stamps == "sample") and b.t[0] == pytest.approx(float(t_ev))
    x_f, P_f = flight_from_anchor(x_a, P_a * cfg.recovery_inflation, float(t_ev) - t_anchor)
    xs, Jx, Jth = slip.flight_to_stance(x_f, frames[td].data["theta"])
    var_th = cfg.sigma["theta"] ** 2 + (xs[1] * s_t) ** 2
    np.testing.assert_allclose(est.mean, xs, rtol=1e-12)
    np.testing.assert_allclose(est.cov, Jx @ P_f @ Jx.T + var_th * np.outer(Jth, Jth),
                               rtol=1e-9, atol=1e-15)
    for f in frames[td + 1:]:
        e = ekf.step(f)
        assert np.isfinite(e.mean).all()
    assert ekf.stats["recoveries"] == 1 and ekf.stats["synthetic_events"] == 0
    # with synthetic events: in flight after the failure, a touchdown at the next sample
    ekf = SlipEKF(dataclasses.replace(cfg, recover_events=True))
    ekf.reset(prior)
    for f in frames[:td]:
        ekf.step(f)
    _spoil_next_steps(monkeypatch, ekf, 2)
    assert ekf.step(frames[td]).phase == "flight"
    monkeypatch.undo()
    for f in frames[td + 1:]:
        assert np.isfinite(ekf.step(f).mean).all()
    assert ekf.stats["recoveries"] == 1 and ekf.stats["synthetic"][0][1] == "touchdown"


def test_augmented_ekf_restart_at_a_touchdown_still_touches_down(run, monkeypatch):
    """The augmented (leg-parameter) EKF as SlipEKF: a touchdown whose update fails is
    not applied, but its prediction is, and the run goes on in stance (before, with
    ``recover_events=False``, the next liftoff was refused as out of order)."""
    from legfg.filters.slip_params import AugmentedSlipEKF
    from legfg.models import slip
    from legfg.smoothers.slip import LegParamsModel

    ds, cfg, prior, _ = run
    cfg = dataclasses.replace(cfg, recover_events=False)
    ekf = AugmentedSlipEKF(cfg, LegParamsModel(k=cfg.k, c=cfg.c))
    frames = list(ds.frames)
    td = _run_to_first(ekf, prior, frames, "touchdown")
    x_a, t_a = ekf.x.copy(), ekf.t

    def poisoned(*a, **k):
        ekf.x[2] = np.nan

    monkeypatch.setattr(ekf, "_update", poisoned)
    est = ekf.step(frames[td])
    monkeypatch.undo()
    assert est.phase == "stance" and ekf.stats["recoveries"] == 1
    x_f, _ = slip.flight_predict(x_a[:4], frames[td].t - t_a)
    np.testing.assert_allclose(est.mean, slip.flight_to_stance(x_f, frames[td].data["theta"])[0],
                               rtol=1e-12)
    for f in frames[td + 1:]:
        e = ekf.step(f)
        assert np.isfinite(e.mean).all()
    assert ekf.stats["recoveries"] == 1
