import numpy as np
import pytest

import legfg
from legfg.errors import InvalidDataError, InvalidParameterError
from legfg.filters.ins import (
    InsConfig,
    InsEkf,
    calibrate_nhc,
    error_transition,
    initial_estimate,
    strapdown_step,
)
from legfg.models.rigid import so3_exp, so3_log
from legfg.problems.quadruped import QuadrupedConfig, simulate
from legfg.types import Frame, GaussianEstimate
from tests.quadruped_helpers import TrueStride


def _flow(x, dt, g=9.81):
    """The strapdown step as a function of the 15-vector (dp, dv, dtheta, db_a, db_g) added
    to a fixed nominal state, returning the same error coordinates of the result."""
    p0, v0, R0 = np.array([0.1, -0.2, 0.3]), np.array([0.5, 0.1, -0.2]), so3_exp([0.3, -0.2, 1])
    gyro, acc = np.array([0.4, -0.3, 0.8]), np.array([1.0, -0.5, 9.5])
    p, v, R = p0 + x[:3], v0 + x[3:6], so3_exp(x[6:9]) @ R0
    return strapdown_step(p, v, R, gyro - x[12:15], acc - x[9:12], dt, g), (p0, v0, R0, gyro, acc)


def test_error_transition_against_central_differences():
    dt = 1e-3
    (p, v, R, f_w), (p0, v0, R0, gyro, acc) = _flow(np.zeros(15), dt)
    F = error_transition(R0, R0 @ acc, dt)
    eps = 1e-6
    J = np.zeros((9, 15))
    for k in range(15):
        outs = []
        for s in (eps, -eps):
            x = np.zeros(15)
            x[k] = s
            (pp, vv, RR, _), _ = _flow(x, dt)
            outs.append(np.concatenate([pp - p, vv - v, so3_log(RR @ R.T)]))
        J[:, k] = (outs[0] - outs[1]) / (2 * eps)
    # first-order discretisation: exact up to O(dt^2) terms (|f| ~ 10 m/s^2); the blocks
    # are O(dt), so a dropped or sign-flipped block fails by far
    np.testing.assert_allclose(J, F[:9], atol=2e-5)
    assert np.abs(F[3:6, 9:12]).max() > 5e-4 and np.abs(F[6:9, 12:15]).max() > 5e-4


def test_strapdown_is_exact_for_a_constant_turn():
    """Noise-free readings of a body turning at a constant yaw rate on a circle at
    constant speed: mechanization follows the circle to O(dt^2)."""
    w, speed, g, dt = 0.5, 0.3, 9.81, 0.001
    p, v, R = np.zeros(3), np.array([speed, 0.0, 0.0]), np.eye(3)
    gyro = np.array([0.0, 0.0, w])
    acc = np.array([0.0, speed * w, g])  # centripetal in body y, plus gravity
    n = int(2 * np.pi / w / dt)
    for _ in range(n):
        p, v, R, _ = strapdown_step(p, v, R, gyro, acc, dt, g)
    assert np.linalg.norm(p) < 5e-3  # back at the start after one full circle
    np.testing.assert_allclose(v, [speed, 0, 0], atol=5e-3)


@pytest.fixture(scope="module")
def run():
    return simulate(QuadrupedConfig(duration=25.0, ground="linoleum"), np.random.default_rng(2))


def _horizontal_error(ds, est):
    res = legfg.run(est, ds, initial_estimate(ds))
    return np.linalg.norm(res.means()[:, :2] - ds.truth["pos"][:, :2], axis=1), res


def test_aiding_bounds_the_drift(run):
    cfg = InsConfig.from_dataset(run)
    e_ins, _ = _horizontal_error(run, InsEkf(cfg, nhc=False))
    e_nhc, _ = _horizontal_error(run, InsEkf(cfg))
    e_lo, res = _horizontal_error(run, InsEkf(cfg, odometer=TrueStride(run)))
    assert e_ins[-1] > 1.0  # the INS alone drifts by metres
    assert e_lo[-1] < 0.5 * e_nhc[-1] and e_lo[-1] < 0.3
    assert res.estimates[-1].params is not None
    n_periods = run.truth["stride_index"].size
    assert res.stats["strides"] == n_periods - 1


def _reference_run(vb, quat, static_s=1.0, t0=0.0):
    from types import SimpleNamespace

    from legfg.models.rigid import quat_to_rot

    t = t0 + np.linspace(0.0, 10.0, len(vb))
    v = np.array([quat_to_rot(q) @ x for q, x in zip(quat, vb)])  # world velocity
    return SimpleNamespace(truth={"t": t, "quat": quat, "vel": v},
                           meta={"config": {"static_s": static_s}})


def test_nhc_sigmas_are_the_rms_of_the_true_body_velocity(run):
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    n = 2001
    xyzw = Rotation.random(n, random_state=4).as_quat()
    quat = np.c_[xyzw[:, 3:], xyzw[:, :3]] * rng.choice([-1, 1], (n, 1))  # sign-free
    vb = np.c_[rng.normal(0.2, 0.05, n), rng.normal(0, 0.03, n), rng.normal(0.01, 0.04, n)]
    # two runs of unequal length (pooled, not averaged per run), the second starting at
    # t = 50 s; each one's static phase (here 1 s) is left out, whatever it holds
    a = _reference_run(vb[:1500], quat[:1500])
    b = _reference_run(vb[1500:], quat[1500:], t0=50.0)
    moving = np.r_[a.truth["t"] > 1.0, b.truth["t"] > 51.0]
    vb_static = vb.copy()
    vb_static[~moving] = 5.0
    a = _reference_run(vb_static[:1500], quat[:1500])
    b = _reference_run(vb_static[1500:], quat[1500:], t0=50.0)
    got = calibrate_nhc([a, b])
    rms = np.sqrt(np.mean(vb[moving] ** 2, axis=0))
    assert got == pytest.approx({"nhc_sigma": rms[1], "nhc_vertical_sigma": rms[2]},
                                rel=1e-9)
    # on the simulated robot: a bounding body moves forward, sideways and vertically less
    sig = calibrate_nhc([run])
    assert 0.005 < sig["nhc_sigma"] < 0.05 and 0.01 < sig["nhc_vertical_sigma"] < 0.1
    InsConfig.from_dataset(run, **sig)  # valid fields
    still = _reference_run(np.zeros((3, 3)), np.tile([1.0, 0, 0, 0], (3, 1)))
    assert calibrate_nhc([still]) == {"nhc_sigma": 1e-3, "nhc_vertical_sigma": 1e-3}
    assert calibrate_nhc([still], floor=0.02) == {"nhc_sigma": 0.02,
                                                  "nhc_vertical_sigma": 0.02}
    nan_v = _reference_run(vb[:5], quat[:5])
    nan_v.truth["vel"][-1, 1] = np.nan
    zero_q = _reference_run(vb[:5], quat[:5])
    zero_q.truth["quat"][-1] = 0.0
    short_q = _reference_run(vb[:5], quat[:5])
    short_q.truth["quat"] = short_q.truth["quat"][:4]
    for bad in (_reference_run(vb[:5], quat[:5], static_s=20.0), nan_v, zero_q, short_q,
                type(run)(run.frames, {}, run.meta), type(run)(run.frames, run.truth, {})):
        with pytest.raises(InvalidDataError) as e:
            calibrate_nhc([a, bad])
        assert e.value.field == "truth" and "run 1" in str(e.value)
    with pytest.raises(InvalidDataError):
        calibrate_nhc([])
    with pytest.raises(InvalidParameterError):
        calibrate_nhc([a], floor=0.0)


def test_static_alignment_recovers_tilt_and_gyro_bias(run):
    cfg = InsConfig.from_dataset(run)
    est = InsEkf(cfg, nhc=False)
    prior = initial_estimate(run)
    tilted = GaussianEstimate(prior.t, np.r_[prior.mean[:6], [np.cos(0.1), np.sin(0.1), 0, 0]],
                              prior.cov)
    est.reset(tilted)
    k = 0
    while est.stats["aligned_at"] is None:
        est.step(run.frames[k])
        k += 1
    from legfg.models.rigid import quat_to_rot

    R_true = quat_to_rot(run.truth["quat"][k - 1])
    assert np.linalg.norm(so3_log(est.R.T @ R_true)) < 0.02  # the 0.2 rad roll is gone
    np.testing.assert_allclose(est.b_g, run.truth["gyro_bias"][k - 1], atol=2e-3)


def test_bad_input():
    est = InsEkf()
    prior = GaussianEstimate(0.0, np.r_[np.zeros(6), 1, 0, 0, 0], np.eye(9) * 1e-4)
    est.reset(prior)
    with pytest.raises(InvalidDataError, match="gyro"):
        est.step(Frame(0.01, "sample", {"gyro": np.array([np.nan, 0, 0]),
                                        "acc": np.zeros(3)}, 7))
    with pytest.raises(InvalidDataError, match="acc"):
        est.step(Frame(0.01, "sample", {"gyro": np.zeros(3)}, 8))
    est.step(Frame(0.01, "sample", {"joints": np.zeros(8)}, 9))  # a frame without IMU
    assert est.stats["no_imu"] == 1  # held over, counted
    with pytest.raises(InvalidDataError, match="prior"):
        est.reset(GaussianEstimate(0.0, np.zeros(9), np.eye(9)))
    with pytest.raises(InvalidParameterError, match="nhc_sigma"):
        InsConfig(nhc_sigma=0.0)


def test_a_centred_rate_is_the_rate_at_the_packet():
    """Each IMU sample is the mean rate over the period ending at its time: for a rate
    linear in time the mean of a packet's sample and the next is the rate at the packet
    exactly, while the packet's own sample lags it by half a period; a missing or late
    next sample (more than ``CENTRE_GAP`` periods) leaves the packet's own, and a packet
    frame without a sample takes the next if it is close, else the last before it."""
    from legfg.filters.ins import CENTRE_GAP, centred_rate

    a, b, T, t = np.array([0.1, -0.2, 0.3]), np.array([2.0, 1.0, -4.0]), 0.01, 0.37

    def sample(t_end):  # the mean of a + b s over [t_end - T, t_end]
        return a + b * (t_end - T / 2)

    w, centred = centred_rate(sample(t), t, sample(t + T), t + T, T)
    assert centred
    np.testing.assert_allclose(w, a + b * t, atol=1e-12)
    np.testing.assert_allclose(sample(t) - (a + b * t), -b * T / 2, atol=1e-12)
    late = t + CENTRE_GAP * T + 1e-6  # after a dropped sample
    for nxt, t_next in ((None, t + T), (sample(late), late), (sample(t + T), t)):
        w, centred = centred_rate(sample(t), t, nxt, t_next, T)
        assert not centred and np.array_equal(w, sample(t))
    before = sample(t - T)
    for nxt, t_next, want in ((sample(t + T), t + T, sample(t + T)),
                              (sample(late), late, before), (None, t, before)):
        w, centred = centred_rate(None, t, nxt, t_next, T, before)
        assert not centred and np.array_equal(w, want)
