"""legfg.filters.slip_params: the augmented EKF and seed 002's adaptive law, and the apex
return map they and the controller rest on."""

import dataclasses

import numpy as np
import pytest

import legfg
from legfg import InvalidParameterError
from legfg.bench.slip_table1 import plant_leg
from legfg.filters import SlipEKF, SlipEKFConfig, calibrate_process_noise
from legfg.filters.slip_params import AdaptiveLawEKF, AugmentedSlipEKF
from legfg.models import slip
from legfg.problems.slip_hopper import SlipHopperConfig, apex_map, deadbeat_control, simulate
from legfg.problems.slip_params import ClosedLoopHopper, DeadbeatController, SlipParamsConfig
from legfg.runner import run_closed_loop
from legfg.smoothers.slip import LegParamsModel


@pytest.fixture(scope="module")
def damped():
    ds = simulate(SlipHopperConfig(k=90.0, c=2.0, freq_hz=150.0, n_steps=4),
                  np.random.default_rng(11))
    leg = plant_leg(ds)
    return ds, leg


def _cfg(ds, leg, motion="RK4", sensor="OSM", **kw):
    Q = calibrate_process_noise(ds, motion, **leg)
    return SlipEKFConfig(motion, sensor, T=ds.meta["T"], Q=Q, sigma=ds.meta["sigma"],
                         **{**leg, **kw})


@pytest.mark.parametrize("motion", ["AAM", "RK4"])
def test_augmented_ekf_with_known_parameters_is_the_plain_ekf(damped, motion):
    """Limit case: parameters known (prior and walk sigmas ~0), the augmented EKF equals
    the SLIP EKF with those parameters on every frame."""
    ds, leg = damped
    cfg = _cfg(ds, leg, motion, "ESMt")
    known = LegParamsModel(leg["k"], leg["c"], sigma_log_k=1e-9, sigma_c=1e-9,
                           walk_log_k=1e-12, walk_c=1e-12)
    a = legfg.run(AugmentedSlipEKF(cfg, known), ds)
    b = legfg.run(SlipEKF(cfg), ds)
    np.testing.assert_array_equal(a.frame_index, b.frame_index)
    np.testing.assert_allclose(a.means(), b.means(), atol=1e-7)
    np.testing.assert_allclose(a.covs(), b.covs(), atol=1e-9, rtol=1e-5)
    p = a.estimates[-1].params
    assert p.names == ("k", "c") and p["k"] == pytest.approx(leg["k"])


def test_augmented_ekf_identifies_a_miscalibrated_leg(damped):
    ds, leg = damped
    cfg = _cfg(ds, leg, "RK4", "OSM", k=leg["k"] * 1.2, c=leg["c"] * 0.8)
    lp = LegParamsModel(leg["k"] * 1.2, leg["c"] * 0.8)
    res = legfg.run(AugmentedSlipEKF(cfg, lp), ds)
    p = res.estimates[-1].params
    for name, true in (("k", leg["k"]), ("c", leg["c"])):
        assert abs(p[name] - true) < 3 * p.std(name) + 1e-9, name
        assert abs(p[name] / true - 1) < 0.05, name  # from 20 % off
    assert p.std("k") / p["k"] < 0.05


def test_augmented_ekf_refuses_a_model_without_a_parameter_jacobian(damped):
    ds, leg = damped
    with pytest.raises(InvalidParameterError):
        AugmentedSlipEKF(_cfg(ds, leg, "CAM"), LegParamsModel(leg["k"], leg["c"]))


def test_apex_return_map_exact_and_approximate():
    """The exact map equals the hopper simulator's (independent integrator); the
    approximate analytic map is within a few percent at stiff legs."""
    rng = np.random.default_rng(12)
    for _ in range(5):
        k, zeta = rng.uniform(60, 200), rng.uniform(0, 0.2)
        c = 2 * zeta * np.sqrt(k)
        apex = np.array([rng.uniform(1.15, 1.4), rng.uniform(1.0, 1.8)])
        u = deadbeat_control(apex, apex, k, c)
        ref = apex_map(apex, u, k, c)
        np.testing.assert_allclose(slip.apex_return_map(apex, u, k, c), ref, atol=1e-8)
        rel = np.abs(slip.apex_return_map(apex, u, k, c, "aam") / ref - 1)
        assert rel[0] < 0.02 and rel[1] < 0.06, rel
    with pytest.raises(ValueError):
        slip.apex_return_map(np.array([0.9, 1.0]), np.array([0.0, 1.0]), 80.0)


def test_adaptive_law_moves_toward_the_true_leg_in_closed_loop():
    cfg = SlipParamsConfig(k=100.0, zeta=0.1, n_strides=6, freq_hz=150.0, miscal_k=0.2,
                           miscal_c=-0.2)
    plant = ClosedLoopHopper(cfg, np.random.default_rng(13))
    kn, cn = cfg.nominal
    design = simulate(SlipHopperConfig(k=kn, c=cn, freq_hz=cfg.freq_hz, n_steps=2),
                      np.random.default_rng(1))
    Q = calibrate_process_noise(design, "RK4", **plant_leg(design))
    ecfg = SlipEKFConfig("RK4", "OSM", k=kn, c=cn, T=cfg.T, Q=Q, sigma=plant.sigma)
    law = AdaptiveLawEKF(ecfg, "exact", gain=0.5)
    res = run_closed_loop(law, plant, DeadbeatController(cfg), plant.prior(), 6)
    assert res.fell is None and law.stats["updates"] == 6
    k_hat = res.result.estimates[-1].params["k"]
    assert abs(k_hat / cfg.k - 1) < 0.1  # from 20 %, halving the error per stride or so
    with pytest.raises(InvalidParameterError):
        AdaptiveLawEKF(ecfg, "euler")
    with pytest.raises(InvalidParameterError):
        AdaptiveLawEKF(ecfg, gain=1.5)
    assert dataclasses.is_dataclass(cfg)


def test_closed_loop_data_and_unsupported_options_are_refused(damped):
    """run_batch cannot apply per-stride commands (SlipEKF does); the augmented EKF does not
    take SlipEKF's NIS check rather than ignoring it."""
    from legfg import Dataset, FrameTable
    from legfg.filters.slip_ekf import run_batch

    cfg = SlipParamsConfig(k=100.0, zeta=0.1, n_strides=2)
    plant = ClosedLoopHopper(cfg, np.random.default_rng(14))
    ctl = DeadbeatController(cfg)
    frames = []
    est = plant.prior()
    for n in range(2):
        frames += plant.stride(ctl(est, n))
    ds = Dataset(FrameTable.from_frames(frames), {}, {"initial_phase": "flight"})
    ds_, leg = damped
    ecfg = _cfg(ds_, leg, "RK4", "ESMt")
    with pytest.raises(InvalidParameterError) as e:
        run_batch([ds], [ecfg], [plant.prior()])
    assert "SlipEKF" in str(e.value)
    with pytest.raises(InvalidParameterError):
        AugmentedSlipEKF(dataclasses.replace(ecfg, divergence_nis=5.0),
                         LegParamsModel(90.0, 2.0))


def test_gated_augmented_ekf_with_known_parameters_is_the_gated_ekf(damped):
    """The gate (one copy, legfg.filters.kalman.gated_update) acts as in SlipEKF: with the
    parameters known, the gated augmented EKF equals the gated SLIP EKF frame by frame on
    readings with outliers, and both count the same rejections and inflations."""
    from legfg import faults as F

    ds, leg = damped
    bad = F.inject(ds, [F.OutlierBursts(0.1, 10.0)], seed=3)
    cfg = _cfg(ds, leg, "AAM", "ESMt", gate=0.999, gate_patience=2)
    known = LegParamsModel(leg["k"], leg["c"], sigma_log_k=1e-9, sigma_c=1e-9,
                           walk_log_k=1e-12, walk_c=1e-12)
    aug, ekf = AugmentedSlipEKF(cfg, known), SlipEKF(cfg)
    a, b = legfg.run(aug, bad, on_invalid="skip"), legfg.run(ekf, bad, on_invalid="skip")
    np.testing.assert_allclose(a.means(), b.means(), atol=1e-6)
    assert aug.stats["gated"] == ekf.stats["gated"] > 0
    assert aug.stats["gate_inflations"] == ekf.stats["gate_inflations"]


@pytest.mark.parametrize("which", ["ekf", "aug"])
def test_restarts_over_consecutive_bad_frames_are_capped(damped, which):
    """Ten stance samples in a row whose leg length drives the estimate outside the
    model's domain: every one is a restart, and the covariance grows by at most
    MAX_RESTART_INFLATION over them (4**10 without the cap; it used to overflow)."""
    from legfg import Dataset, FrameTable
    from legfg.filters.kalman import MAX_RESTART_INFLATION

    ds, leg = damped
    f = ds.frames
    ch = {k: v.copy() for k, v in f.channels.items()}
    stance = np.nonzero(f.present["rho_dot"] & (f.kind_code == 0))[0]
    runs = np.split(stance, np.nonzero(np.diff(stance) > 1)[0] + 1)
    bad = next(r for r in runs[1:] if r.size >= 12)[1:11]  # one stance's samples
    ch["rho"][bad] = 50.0
    corrupt = Dataset(FrameTable(f.t, f.kind_code, ch, dict(f.present)), ds.truth, ds.meta)
    cfg = _cfg(ds, leg, "AAM", "OSM")
    est = SlipEKF(cfg) if which == "ekf" else AugmentedSlipEKF(
        cfg, LegParamsModel(leg["k"], leg["c"]))
    res = legfg.run(est, corrupt)
    assert est.stats["recoveries"] >= len(bad)
    covs = res.covs()
    assert np.isfinite(covs).all()
    before = np.trace(covs[list(res.frame_index).index(bad[0] - 1)])
    worst = max(np.trace(covs[list(res.frame_index).index(j)]) for j in bad)
    assert worst <= 1.0001 * MAX_RESTART_INFLATION * before * 2  # (plus one prediction)


def test_augmented_ekf_event_conditions(damped):
    """With the events' conditions (exact stamps) every touchdown estimate has the leg at
    its rest length (a linear update: to the floor's sigma), the leg is identified within
    3 sigma, and k's sigma is smaller than without them; a negative stamp sigma is a typed
    error."""
    ds, leg = damped
    cfg = _cfg(ds, leg, "RK4", "OSM", k=leg["k"] * 1.2, c=leg["c"] * 0.8)
    lp = LegParamsModel(leg["k"] * 1.2, leg["c"] * 0.8)
    a = legfg.run(AugmentedSlipEKF(cfg, lp, event_time_sigma=0.0), ds)
    b = legfg.run(AugmentedSlipEKF(cfg, lp), ds)
    td = [j for j, i in enumerate(a.frame_index) if ds.frames[int(i)].kind == "touchdown"]
    assert td
    for j in td:
        e = a.estimates[j]
        assert abs(e.mean[2] - leg["rho_r"]) < 1e-6 and np.sqrt(e.cov[2, 2]) < 1e-6
    p, q = a.estimates[-1].params, b.estimates[-1].params
    for name, true in (("k", leg["k"]), ("c", leg["c"])):
        assert abs(p[name] - true) < 3 * p.std(name), name
    assert p.std("k") < 0.6 * q.std("k")
    with pytest.raises(InvalidParameterError):
        AugmentedSlipEKF(cfg, lp, event_time_sigma=-1.0)
