"""legfg.filters.gtsam_legged and legfg.problems.legged_staircase: GTSAM's legged
estimators behind legfg's interface reproduce GTSAM's own example replay exactly on the
recorded staircase, run on the simulated quadruped, and reject bad frames with typed
errors before changing their state."""

import gtsam
import numpy as np
import pytest

import legfg
from legfg.errors import InvalidDataError, InvalidParameterError
from legfg.filters.gtsam_legged import (
    KINDS,
    GtsamLeggedEstimator,
    copy_params,
    make_params,
)
from legfg.models.rigid import quat_to_rot, rot_to_quat, so3_exp
from legfg.problems.legged_staircase import load_staircase
from legfg.types import Frame, GaussianEstimate

example = pytest.importorskip("gtsam.examples.LeggedEstimatorExample")

# legfg kind -> the variant name of GTSAM's example
VARIANT = {"invariant-ekf": "invariant_ekf", "invariant-iekf": "invariant_graph",
           "fixed-lag": "fixed_lag_single_bias", "combined-fixed-lag": "fixed_lag_combined_bias"}
PARAM_FIELDS = ("footholdProcessSigma", "footholdInitSigma", "heightPriorSigma",
                "useRobustContactNoise", "robustContactHuberK", "biasAccRandomWalkSigma",
                "biasOmegaRandomWalkSigma", "useFullContactInitialization",
                "marginalizeLeavingFoot")


@pytest.fixture(scope="module")
def staircase():
    return load_staircase()


@pytest.fixture(scope="module")
def quadruped():
    pytest.importorskip("mujoco")
    from legfg.problems.quadruped import QuadrupedConfig, simulate

    ds = simulate(QuadrupedConfig(duration=5, static_s=1), np.random.default_rng(0))
    tr = ds.truth
    prior = GaussianEstimate(0.0, np.concatenate([tr["pos"][0], tr["vel"][0], tr["quat"][0]]),
                             np.diag([1e-6] * 6 + [1e-4] * 3))
    return ds, prior


# -- the recorded staircase -------------------------------------------------------------------
def test_staircase_dataset_structure(staircase):
    ds = staircase
    fr = ds.frames
    raw = example.load_legged_csv_dataset()
    imu, events = raw["imu_samples"], raw["contact_events"]
    assert ds.truth == {} and ds.meta["feet"] == tuple(raw["foot_names"])
    assert np.all(np.diff(fr.t) > 0)
    has_imu, has_pk = fr.present["gyro"], fr.present["contact"]
    assert has_imu.sum() == len(imu) == ds.meta["n_imu"]
    assert has_pk.sum() == len(events) == ds.meta["n_packets"]
    assert (has_imu & has_pk).sum() == ds.meta["n_merged"] == 1
    assert len(fr) == len(imu) + len(events) - 1
    assert fr.kinds() == ["contact" if p else "sample" for p in has_pk]
    # bit-identical to what the example feeds GTSAM
    np.testing.assert_array_equal(fr.t[has_imu], [s.timestamp_s for s in imu])
    np.testing.assert_array_equal(fr.channels["gyro"][has_imu], [s.omega for s in imu])
    np.testing.assert_array_equal(fr.channels["acc"][has_imu], [s.specific_force for s in imu])
    np.testing.assert_array_equal(fr.t[has_pk], [e.timestamp_s for e in events])
    on, pos = fr.channels["contact"][has_pk], fr.channels["foot_pos"][has_pk]
    td = fr.channels["touchdown"][has_pk]
    for i, e in enumerate(events):
        feet = [c.foot for c in e.active_contacts]
        assert sorted(np.nonzero(on[i])[0].tolist()) == sorted(feet)
        for c in e.active_contacts:
            np.testing.assert_array_equal(pos[i, 3 * c.foot:3 * c.foot + 3], c.bodyPoint)
            assert td[i, c.foot] == float(c.touchdown)
    # packets list only the feet in contact; touchdown = rising edge except the first
    assert on.sum(axis=1).min() >= 2
    rising = (on > 0) & np.vstack([np.zeros((1, 4), bool), on[:-1] == 0])
    np.testing.assert_array_equal(td[1:] > 0, rising[1:])
    assert td[0].sum() == 0 and ds.meta["first_full_contact_t"] == pytest.approx(0.624875545502)
    assert 95 < ds.meta["rates"]["imu_hz"] < 105


def test_make_params_reproduces_the_example(staircase):
    ours = make_params(**staircase.meta["gtsam_params"])
    ref = example.make_legged_estimator_params()
    for name in PARAM_FIELDS:
        assert getattr(ours, name) == getattr(ref, name), name
    np.testing.assert_array_equal(ours.contactCovariance, ref.contactCovariance)
    assert ours.body_P_imu.equals(ref.body_P_imu, 0.0)
    assert ours.imuBias.equals(ref.imuBias, 0.0)
    a, b = ours.preintegrationParams, ref.preintegrationParams
    for get in ("getGyroscopeCovariance", "getAccelerometerCovariance",
                "getIntegrationCovariance"):
        np.testing.assert_array_equal(getattr(a, get)(), getattr(b, get)())
    np.testing.assert_array_equal(a.n_gravity, b.n_gravity)
    assert make_params().body_P_imu.equals(gtsam.Pose3(), 0.0)
    assert make_params(robust=True).useRobustContactNoise


@pytest.mark.parametrize("kind", ["invariant-ekf", "fixed-lag"])
def test_wrapper_reproduces_gtsam_example_replay(staircase, kind):
    """The adapter, not GTSAM: legfg.run on the converted data gives the final state of
    GTSAM's own example replay (same hold convention, height-prior schedule, prior)."""
    raw = example.load_legged_csv_dataset()
    raw_est = example.make_legged_estimator(VARIANT[kind], raw["foot_names"])
    ref = example.replay_legged_estimator(raw_est, raw)["final"]
    est = GtsamLeggedEstimator(kind, params=make_params(**staircase.meta["gtsam_params"]),
                               **staircase.meta["gtsam_estimator"])
    res = legfg.run(est, staircase)
    last = res.estimates[-1]
    np.testing.assert_allclose(last.mean[:3], [ref["x"], ref["y"], ref["z"]], rtol=0,
                               atol=1e-9)
    np.testing.assert_allclose(last.mean[3:6], [ref["vx"], ref["vy"], ref["vz"]], rtol=0,
                               atol=1e-9)
    R = quat_to_rot(last.mean[6:])
    rpy = [np.arctan2(R[2, 1], R[2, 2]), -np.arcsin(R[2, 0]), np.arctan2(R[1, 0], R[0, 0])]
    np.testing.assert_allclose(rpy, [ref["roll"], ref["pitch"], ref["yaw"]], atol=1e-9)
    assert last.t == staircase.frames.t[-1]
    s = res.stats
    assert s["packets"] == 269 and s["contacts"] == 574 and s["imu_samples"] == 2399
    # nothing before the first all-feet packet, an estimate at every frame after it
    t0 = s["initialized_at"]
    assert t0 == staircase.meta["first_full_contact_t"]
    assert res.times()[0] == t0 and len(res.estimates) == len(staircase.frames) - \
        s["frames_before_init"]
    assert np.all(np.isfinite(last.cov)) == (kind == "invariant-ekf")


# -- the simulated quadruped ------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
def test_every_kind_tracks_the_simulated_quadruped(quadruped, kind):
    from legfg.problems.quadruped import FEET

    ds, prior = quadruped
    est = GtsamLeggedEstimator(kind, feet=FEET, lag=0.5)
    res = legfg.run(est, ds, prior)
    assert len(res.estimates) == len(ds.frames)  # all feet down at t = 0: starts at once
    assert res.stats["initialized_at"] == 0.0
    err = np.linalg.norm(res.means()[-1, :3] - ds.truth["pos"][-1])
    assert np.isfinite(err) and err < 0.5
    q = res.means()[-1, 6:]
    assert abs(np.linalg.norm(q) - 1) < 1e-9 and q[0] >= 0
    cov = res.estimates[-1].cov
    if kind.startswith("invariant"):
        assert np.all(np.isfinite(cov)) and np.all(np.linalg.eigvalsh(cov) > 0)
    else:
        assert np.all(np.isnan(cov))


def test_covariance_chart_round_trip_and_propagation():
    """legfg's (dp, dv, dtheta) chart (world-frame attitude error) to GTSAM's body-frame
    tangent and back: the prior comes back unchanged, and one prediction at a tilted
    attitude gives legfg's world-frame error propagation ``dp' = dp + dv dt - [f_w]x
    dtheta dt^2 / 2``, ``dv' = dv - [f_w]x dtheta dt`` -- gravity couples a tilt into
    the velocity in world axes, which a wrong chart would get wrong."""
    from legfg.models.rigid import skew

    rng = np.random.default_rng(1)
    R = so3_exp(np.array([0.3, -0.2, 1.4]))
    A = rng.normal(size=(9, 9))
    cov = A @ A.T * 1e-3 + np.eye(9) * 1e-4
    prior = GaussianEstimate(0.0, np.concatenate([[1.0, 2.0, 0.5], [0.1, 0.0, 0.0],
                                                  rot_to_quat(R)]), cov)
    tiny = make_params(1e-9, 1e-9, integration_sigma=1e-9, foothold_process_sigma=1e-9,
                       full_contact_init=False)
    est = GtsamLeggedEstimator("invariant-ekf", params=tiny)
    est.reset(prior)
    e0 = est.estimate()
    np.testing.assert_allclose(e0.mean, prior.mean, atol=1e-12)
    np.testing.assert_allclose(e0.cov, cov, atol=1e-12)

    dt = 0.1
    f_w = np.array([0.0, 0.0, 9.81])  # at rest: the specific force cancels gravity
    imu = {"gyro": np.zeros(3), "acc": R.T @ f_w}
    est.step(Frame(0.0, "sample", imu, 0))
    e1 = est.step(Frame(dt, "sample", imu, 1))
    F = np.eye(9)
    F[0:3, 3:6] = np.eye(3) * dt
    F[0:3, 6:9] = -0.5 * skew(f_w) * dt ** 2
    F[3:6, 6:9] = -skew(f_w) * dt
    np.testing.assert_allclose(e1.cov, F @ cov @ F.T, atol=1e-10)
    np.testing.assert_allclose(e1.mean[:6], [1.01, 2.0, 0.5, 0.1, 0.0, 0.0], atol=1e-9)


# -- errors -----------------------------------------------------------------------------------
def _started(kind="invariant-ekf"):
    est = GtsamLeggedEstimator(kind, params=make_params(full_contact_init=False))
    est.reset(GaussianEstimate(0.0, np.array([0, 0, 0.1, 0, 0, 0, 1.0, 0, 0, 0]),
                               np.eye(9) * 1e-4))
    good = {"gyro": np.zeros(3), "acc": np.array([0, 0, 9.81]), "contact": np.ones(4),
            "foot_pos": np.tile([0.0, 0.0, -0.1], 4)}
    est.step(Frame(0.0, "sample", good, 0))
    return est, good


@pytest.mark.parametrize("field,value", [
    ("gyro", np.array([0.0, np.nan, 0.0])),
    ("acc", np.array([0.0, 0.0, np.inf])),
    ("gyro", np.zeros(2)),
    ("foot_pos", np.zeros(9)),
    ("foot_pos", np.array([0.0, np.nan] + [0.0] * 10)),
    ("touchdown", np.zeros(3)),
])
def test_bad_frames_raise_typed_errors_before_any_change(field, value):
    est, good = _started()
    before = est.estimate()
    stats = dict(est.stats)
    with pytest.raises(InvalidDataError) as e:
        est.step(Frame(0.01, "sample", {**good, field: value}, 7))
    assert e.value.index == 7 and e.value.field == field
    after = est.estimate()
    np.testing.assert_array_equal(after.mean, before.mean)
    np.testing.assert_array_equal(after.cov, before.cov)
    assert est.stats == stats
    est.step(Frame(0.01, "sample", good, 8))  # the same time is still free


def test_other_rejections():
    est, good = _started()
    with pytest.raises(InvalidParameterError) as e:
        est.step(Frame(0.01, "sample", {**good, "contact": np.ones(3),
                                        "foot_pos": np.zeros(9)}, 3))
    assert e.value.field == "feet"
    with pytest.raises(InvalidDataError) as e:
        est.step(Frame(0.0, "sample", good, 4))
    assert e.value.field == "t"
    with pytest.raises(InvalidDataError) as e:
        est.step(Frame(0.02, "sample", {"gyro": np.zeros(3)}, 5))
    assert e.value.field == "acc"
    with pytest.raises(InvalidDataError) as e:
        est.step(Frame(0.02, "sample", {"foot_pos": good["foot_pos"]}, 6))
    assert e.value.field == "contact"
    with pytest.raises(InvalidDataError) as e:
        est.step(Frame(0.02, "contact", {"contact": np.ones(4)}, 6))
    assert e.value.field == "foot_pos"
    with pytest.raises(InvalidDataError):
        est.reset(GaussianEstimate(0.0, np.zeros(9), np.eye(9)))
    with pytest.raises(InvalidParameterError):
        GtsamLeggedEstimator("ekf")
    with pytest.raises(InvalidParameterError):
        GtsamLeggedEstimator("invariant-ekf", feet=2)  # full-contact init needs >= 3 feet
    with pytest.raises(InvalidParameterError):
        make_params(contact_sigma=(0.1, -1.0, 0.1))
    with pytest.raises(InvalidParameterError):
        GtsamLeggedEstimator("fixed-lag", lag=0.0)


def test_robust_override_copies_params():
    p = make_params()
    est = GtsamLeggedEstimator("fixed-lag", params=p, robust=True)
    assert est.params.useRobustContactNoise and not p.useRobustContactNoise
    assert isinstance(est, legfg.types.Estimator)
    q = copy_params(p)
    assert q is not p and q.footholdInitSigma == p.footholdInitSigma
