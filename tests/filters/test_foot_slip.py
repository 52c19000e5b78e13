"""legfg.filters.foot_slip: seed 003's HMMs fed by legfg's estimate, their slip
probability fed to the slip-mode smoother, on a simulated trot over a slippery patch."""

import dataclasses

import gtsam
import numpy as np
import pytest

import legfg
from legfg.errors import InvalidDataError, InvalidParameterError
from legfg.filters.contact_hmm import ContactHMMConfig, FootStateEstimator, SlipHMMConfig
from legfg.filters.foot_slip import MAX_PROPAGATE_S, SlipAwareEstimator
from legfg.filters.ins import InsConfig, initial_estimate
from legfg.models.rigid import quat_to_rot, so3_exp
from legfg.problems.quadruped import QuadrupedConfig, simulate
from legfg.smoothers.quadruped import StrideSmoother
from legfg.types import Dataset, Frame, FrameTable


def _estimator(ds, cfg, body_P_imu=None, **kw):
    det = FootStateEstimator(4, ContactHMMConfig(sigma_force=1.0, sigma_vz=0.1,
                                                 sigma_height=0.01),
                             SlipHMMConfig(sigma_v=0.05))
    inner = StrideSmoother(InsConfig.from_dataset(ds), contacts=True, contact_sigma=0.01,
                           slip_sigma=0.1, body_P_imu=body_P_imu)
    return SlipAwareEstimator(inner, det, foot_radius=cfg.foot_radius, **kw)


def _up_to_fourth_packet(ds, cfg, **kw):
    """The estimator after every frame before the fourth contact packet, and that frame."""
    est = _estimator(ds, cfg, **kw)
    est.reset(initial_estimate(ds))
    k = int(np.nonzero(ds.frames.present["contact"])[0][3])
    for f in ds.frames[:k]:
        est.step(f)
    return est, ds.frames[k]


@pytest.fixture(scope="module")
def trot():
    cfg = QuadrupedConfig(gait="trot", ground=None, friction=1.0,
                          patches=((0.1, 0.4, 0.1),), duration=10.0)
    return cfg, simulate(cfg, np.random.default_rng(3))


def test_the_loop_detects_slip_against_the_simulator_labels(trot):
    cfg, ds = trot
    res = legfg.run(_estimator(ds, cfg), ds, initial_estimate(ds))
    tr, idx = ds.truth, res.frame_index
    pk = [j for j, i in enumerate(idx) if ds.frames.present["contact"][i]]
    lab = tr["slip"][idx[pk]]
    hmm = np.array([res.estimates[j].modes["slip_hmm"] for j in pk]) > 0.5
    tp, fp, fn = (hmm & lab).sum(), (hmm & ~lab).sum(), (~hmm & lab).sum()
    f1 = 2 * tp / (2 * tp + fp + fn)
    assert 0.2 < lab.mean() < 0.8 and f1 > 0.6  # better than chance by far
    contact = np.array([res.estimates[j].modes["contact_hmm"] for j in pk]) > 0.5
    assert (contact == tr["contact"][idx[pk]]).mean() > 0.8
    # the smoother's own slip posterior is more conservative: few false calls
    sm = np.array([res.estimates[j].modes.get("slip", np.zeros(4)) for j in pk]) > 0.5
    assert (sm & ~lab).sum() < 0.1 * max(1, sm.sum()) + 5
    e = np.linalg.norm(res.means()[:, :2] - tr["pos"][idx, :2], axis=1)
    assert e[-1] < 0.2


def test_bad_packets_are_rejected_before_anything_changes(trot):
    cfg, ds = trot
    est, f = _up_to_fourth_packet(ds, cfg, contact_point=True)
    for field, bad in (("foot_pos", np.full(12, np.nan)), ("contact", np.ones(3)),
                       ("pressure", np.array([1.0, np.inf, 0, 0])),
                       ("foot_vel", np.r_[np.zeros(11), np.nan]),
                       ("foot_rate", np.zeros(4)), ("foot_rate", np.full(12, np.inf)),
                       ("foot_rate", None)):
        prev, imu = est._prev, (est._gyro, est._acc)
        with pytest.raises(InvalidDataError) as e:
            data = {k: v for k, v in {**f.data, field: bad}.items() if v is not None}
            est.step(Frame(f.t, f.kind, data, f.index))
        assert e.value.field == field
        assert est._prev is prev  # the next packet's dt still runs from the last good one
        assert est._gyro is imu[0] and est._acc is imu[1]  # nor the refused frame's IMU
    assert est.detector.stats["updates"] == est.stats["packets"]
    assert est.step(f) is not None  # the good frame still goes through
    # the run's stats carry the wrapped smoother's counts as well as the wrapper's
    assert est.stats["contacts"] == est.inner.stats["contacts"] > 0
    with pytest.raises(InvalidParameterError) as e:  # contact points of point feet
        SlipAwareEstimator(est.inner, est.detector, contact_point=True)
    assert e.value.field == "contact_point"

    class Inner:  # a wrapped estimator whose IMU pose is not a 4x4 transform
        body_P_imu = np.eye(3)

    with pytest.raises(InvalidParameterError) as e:
        SlipAwareEstimator(Inner(), est.detector)
    assert e.value.field == "body_P_imu"


@pytest.mark.parametrize("terrain", ["fixed", "contacts"])
def test_a_frame_the_smoother_rejects_leaves_the_detectors_alone(trot, terrain):
    cfg, ds = trot
    est, f = _up_to_fourth_packet(ds, cfg, terrain=terrain)
    before = (est.detector.p_slip.copy(), est.detector.stats["updates"], est.stats["packets"])
    ground = est._ground.copy()
    assert np.isfinite(ground).any() == (terrain == "contacts")
    with pytest.raises(InvalidDataError) as e:  # checked by the smoother, not the wrapper
        est.step(Frame(f.t, f.kind, {**f.data, "acc": np.array([np.nan, 0.0, 9.8])}, f.index))
    assert e.value.field == "acc"
    np.testing.assert_array_equal(est.detector.p_slip, before[0])
    assert (est.detector.stats["updates"], est.stats["packets"]) == before[1:]
    np.testing.assert_array_equal(est._ground, ground)  # the terrain's points as well


def _without(ds, channel):
    fr = ds.frames
    return Dataset(FrameTable(fr.t, fr.kinds(), {k: v for k, v in fr.channels.items()
                                                 if k != channel},
                              {k: v for k, v in fr.present.items() if k != channel}),
                   ds.truth, ds.meta)


def _hmm_f1(res, ds):
    idx = res.frame_index
    pk = [j for j, i in enumerate(idx) if ds.frames.present["contact"][i]]
    lab = ds.truth["slip"][idx[pk]]
    call = np.array([res.estimates[j].modes["slip_hmm"] for j in pk]) > 0.5
    tp, fp, fn = (call & lab).sum(), (call & ~lab).sum(), (~call & lab).sum()
    return 2 * tp / (2 * tp + fp + fn)


def test_measured_foot_velocities_sharpen_the_detector(trot):
    """The packets' ``foot_vel`` (differential kinematics of the joint-velocity sensors)
    replaces finite differences of 50 Hz noisy foot positions: the HMMs' F1 against the
    labels rises on the same run."""
    cfg, ds = trot
    f1 = [_hmm_f1(legfg.run(_estimator(d, cfg), d, initial_estimate(d)), d)
          for d in (_without(ds, "foot_vel"), ds)]
    assert f1[1] > f1[0] + 0.02 and f1[1] > 0.8


def test_the_detector_sees_the_estimate_propagated_to_the_packet(trot):
    """The feet's velocities and heights are computed from the last estimate brought to
    the packet's time by one strapdown step with the packet frame's IMU sample
    (bias-corrected), written out here by hand; over a gap longer than
    ``MAX_PROPAGATE_S`` the last estimate is used as it is.  With ``contact_point`` the
    velocities are the rolling feet's contact points'.  With the smoother's ``body_P_imu``
    the packets' body-frame feet are taken into the IMU's (the estimate's) frame.  With
    ``terrain="contacts"`` the heights are measured from the ground the earlier packets
    left (see the next tests)."""
    cfg, ds = trot
    T = np.eye(4)  # an IMU turned 30 degrees about z and 2 cm forward of the body origin
    T[:3, :3], T[:3, 3] = so3_exp(np.array([0.0, 0.0, np.pi / 6])), [0.02, 0.0, 0.01]
    for gap, cp, pose, terrain in ((None, False, None, "fixed"),
                                   (2 * MAX_PROPAGATE_S, False, None, "fixed"),
                                   (None, True, None, "fixed"), (None, True, T, "fixed"),
                                   (None, True, None, "contacts")):
        est, f = _up_to_fourth_packet(ds, cfg, contact_point=cp, body_P_imu=pose,
                                      terrain=terrain)
        ground = est._terrain()  # this packet's ground, from the earlier packets'
        assert (terrain == "fixed") == np.isscalar(ground)
        last = est._last
        if gap is not None:  # the packet arrives late
            f = Frame(last.t + gap, f.kind, f.data, f.index)
        seen = []
        update = est.detector.update
        est.detector.update = lambda dt, force, vel, height: (
            seen.append((np.array(vel), np.array(height))), update(dt, force, vel, height))[1]
        est.step(f)
        b = last.params.mean
        R = quat_to_rot(last.mean[6:10])
        w = np.asarray(f.data["gyro"]) - b[3:6]
        dt = f.t - last.t
        p, v, R1 = last.mean[:3], last.mean[3:6], R
        if gap is None:
            assert 0 < dt < 0.02
            a = R @ (np.asarray(f.data["acc"]) - b[:3]) - [0, 0, 9.81]
            p, v, R1 = p + v * dt + 0.5 * a * dt * dt, v + a * dt, R @ so3_exp(w * dt)
        Ri, ti = np.eye(3), np.zeros(3)  # the body frame in the IMU's
        if pose is not None:
            inv = gtsam.Pose3(pose).inverse()
            Ri, ti = inv.rotation().matrix(), inv.translation()
        feet = np.asarray(f.data["foot_pos"]).reshape(4, 3) @ Ri.T + ti
        fdot = np.asarray(f.data["foot_vel"]).reshape(4, 3) @ Ri.T
        want = v + (np.cross(w, feet) + fdot) @ R1.T
        if cp:  # the rolling foot's contact point
            rate = np.asarray(f.data["foot_rate"]).reshape(4, 3) @ Ri.T
            want += cfg.foot_radius * np.cross([0, 0, 1], (w + rate) @ R1.T)
        np.testing.assert_allclose(seen[0][0], want, atol=1e-12)
        np.testing.assert_allclose(seen[0][1], p[2] + feet @ R1[2] - cfg.foot_radius
                                   - ground, atol=1e-12)


def test_the_threshold_detector_reads_the_detectors_velocities(trot):
    """``speed_threshold``: ``modes["slip_threshold"]`` is 1 exactly for the feet whose
    packet flags contact and whose tangential velocity, the one the HMMs are given,
    exceeds the threshold; bad thresholds are refused."""
    cfg, ds = trot
    est = _estimator(ds, cfg, speed_threshold=0.05)
    seen = []
    update = est.detector.update
    est.detector.update = lambda dt, force, vel, height: (
        seen.append(np.array(vel)), update(dt, force, vel, height))[1]
    res = legfg.run(est, ds, initial_estimate(ds))
    pk = [j for j, i in enumerate(res.frame_index) if ds.frames.present["contact"][i]]
    assert len(pk) == len(seen)  # one detector update per packet, in order
    got = np.array([res.estimates[j].modes["slip_threshold"] for j in pk])
    on = ds.frames.channels["contact"][res.frame_index[pk]] > 0.5
    speed = np.hypot(np.array(seen)[..., 0], np.array(seen)[..., 1])
    np.testing.assert_array_equal(got, ((speed > 0.05) & on).astype(float))
    assert 0.05 < got[on].mean() < 0.95  # both calls and quiet feet
    for bad in (0.0, -0.1, float("nan"), True, "0.1", [0.1]):
        with pytest.raises(InvalidParameterError) as e:
            SlipAwareEstimator(est.inner, est.detector, speed_threshold=bad)
        assert e.value.field == "speed_threshold"


def _constant_gyro(ds):
    """The dataset with every gyro sample replaced by the run's mean rate."""
    fr = ds.frames
    ch = dict(fr.channels)
    ch["gyro"] = np.broadcast_to(ch["gyro"][fr.present["gyro"]].mean(axis=0),
                                 ch["gyro"].shape).copy()
    return Dataset(FrameTable(fr.t, fr.kinds(), ch, dict(fr.present)), ds.truth, ds.meta)


def _every_packet_smoother(ds, **kw):
    kw = {"contacts": True, "contact_sigma": 0.01, "slip_sigma": 0.1, "velocity_sigma": 0.02,
          "contact_every": 1, "lag": 1.0, **kw}
    return StrideSmoother(InsConfig.from_dataset(ds), **kw)


def test_a_centred_rate_makes_each_packets_keyframe_one_sample_late(trot):
    """``packet_rate="centred"`` holds a packet's keyframe for the next IMU sample.  With
    a constant gyro (the centred rate then equals the sample) the keyframes, smoothed
    estimates and slip posteriors are those of ``"sample"``, each posterior reported one
    frame after its packet and naming it (``slip_index``); the packet's own frame gets the
    IMU prediction.  Without velocities, or with packets skipped, it is refused."""
    _, ds = trot
    ds = _constant_gyro(ds)
    last = int(np.nonzero(ds.frames.present["contact"][:500])[0][-1])
    frames = ds.frames[:last + 1]  # the static phase and 3 s of trot, ending at a packet
    out = {}
    for rate in ("sample", "centred"):
        sm = _every_packet_smoother(ds, packet_rate=rate)
        sm.reset(initial_estimate(ds))
        out[rate] = [sm.step(f) for f in frames], sm.stats.copy(), sm.finish()
    (es, ss, fs), (ec, sc, fc) = out["sample"], out["centred"]
    assert ss["keyframes"] - 1 == sc["keyframes"] > 100  # the last packet still held ...
    assert sm.stats["keyframes"] == ss["keyframes"]  # ... until finish()
    assert sc["rate_uncentred"] == 0 and sm.stats["rate_uncentred"] == 1  # (no next one)
    assert fs.keys() == fc.keys() and frames[-1].index in fc
    for i in fs:
        np.testing.assert_allclose(fc[i].mean, fs[i].mean, atol=1e-9)
    posts = 0
    for j, f in enumerate(frames[:-1]):
        if "slip" in (es[j].modes or {}):  # the sample smoother's at the packet's frame
            assert f.data.get("contact") is not None and "slip" not in (ec[j].modes or {})
            assert ec[j + 1].modes["slip_index"][0] == f.index
            np.testing.assert_allclose(ec[j + 1].modes["slip"], es[j].modes["slip"],
                                       atol=1e-9)
            posts += 1
    assert posts > 100 and posts == sum("slip" in (e.modes or {}) for e in ec[1:])
    for kw in ({"velocity_sigma": None}, {"contact_every": 2},
               {"contact_between": True}, {"packet_rate": "mean"}):
        with pytest.raises(InvalidParameterError) as e:
            _every_packet_smoother(ds, **{"packet_rate": "centred", **kw})
        assert e.value.field == "packet_rate"


def _recording(sm, rec):
    """Record, at every slip-mode velocity factor ``sm`` makes, ``(packet frame index,
    omega, the gyro bias estimate, the slip prior)``."""
    import legfg.smoothers.quadruped as q

    frame = [None]
    keyframe, factor = sm._keyframe, q.slip_mode_foothold_velocity_factor

    def keyframe_at(f, *a):
        frame[0] = f
        return keyframe(f, *a)

    def factor_of(*a, **k):
        rec.append((frame[0].index, np.array(a[5]), sm._bias.gyroscope(), a[10]))
        return factor(*a, **k)

    sm._keyframe = keyframe_at
    return factor_of


def test_the_centred_smoother_reads_the_mean_of_the_packets_sample_and_the_next(
        trot, monkeypatch):
    """On the simulated gyro: every velocity factor's ``omega`` is the mean of its
    packet's IMU sample and the next, less the bias estimate."""
    import legfg.smoothers.quadruped as q

    _, ds = trot
    sm = _every_packet_smoother(ds, packet_rate="centred")
    rec = []
    monkeypatch.setattr(q, "slip_mode_foothold_velocity_factor", _recording(sm, rec))
    sm.reset(initial_estimate(ds))
    for f in ds.frames[:400]:
        sm.step(f)
    g = ds.frames.channels["gyro"]
    assert len(rec) > 100
    for i, omega, bias, _ in rec:
        np.testing.assert_allclose(omega + bias, 0.5 * (g[i] + g[i + 1]), atol=1e-12)
    assert np.abs(g[[r[0] for r in rec]] - g[[r[0] + 1 for r in rec]]).max() > 1e-3


def test_the_centred_rate_reads_the_contact_points_speed_closer(trot):
    """The premise of ``packet_rate="centred"``: with the true body velocity and
    attitude, each stance foot's contact-point velocity from the packet's kinematics is
    closer to the simulator's with the centred rate than with the packet's own sample
    (which lags the joint velocities by half an IMU period)."""
    from legfg.filters.ins import centred_rate

    cfg, ds = trot
    fr, tr = ds.frames, ds.truth
    gyro = fr.channels["gyro"]
    err = {False: [], True: []}
    for n in np.nonzero(fr.present["foot_vel"])[0][:-1]:
        if tr["t"][n] < cfg.static_s + 1.0:
            continue
        R = quat_to_rot(tr["quat"][n])
        f, fv, fw = (fr.channels[c][n].reshape(4, 3) for c in ("foot_pos", "foot_vel",
                                                               "foot_rate"))
        stuck = tr["contact"][n] & (fr.channels["contact"][n] > 0.5)
        for centre in (False, True):
            w = (centred_rate(gyro[n], fr.t[n], gyro[n + 1], fr.t[n + 1], 0.01)[0] if centre
                 else gyro[n]) - tr["gyro_bias"][n]
            v = (tr["vel"][n] + (np.cross(w, f) + fv) @ R.T
                 + cfg.foot_radius * np.cross([0.0, 0.0, 1.0], (w + fw) @ R.T))
            err[centre] += list(np.hypot(v[stuck, 0], v[stuck, 1]) - tr["foot_slip"][n, stuck])
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in err.items()}
    assert rms[True] < 0.8 * rms[False], rms


def test_the_loop_with_a_centred_rate_reads_each_packet_at_the_next_sample(
        trot, monkeypatch):
    """``SlipAwareEstimator(packet_rate="centred")``: a packet waits for the next IMU
    sample; the HMMs then read it with the mean of its sample and that one (less the
    gyro bias) and the estimate at the packet's time, the modes name the packet, and
    its slip probabilities are the prior of the smoother's held keyframe (also for a
    packet still held at the end).  A frame rejected meanwhile leaves the packet held
    and the detectors as they were.  The wrapped estimator must hold its packets too."""
    import legfg.smoothers.quadruped as q

    cfg, ds = trot
    det = _estimator(ds, cfg).detector
    with pytest.raises(InvalidParameterError) as e:  # a smoother that does not hold them
        SlipAwareEstimator(_every_packet_smoother(ds), det, packet_rate="centred")
    assert e.value.field == "packet_rate"
    with pytest.raises(InvalidParameterError):
        SlipAwareEstimator(_every_packet_smoother(ds), det, packet_rate="mean")
    est = SlipAwareEstimator(_every_packet_smoother(ds, packet_rate="centred"), det,
                             packet_rate="centred")
    rec = []
    monkeypatch.setattr(q, "slip_mode_foothold_velocity_factor", _recording(est.inner, rec))
    est.reset(initial_estimate(ds))
    frames = ds.frames
    k = int(np.nonzero(frames.present["contact"])[0][3])
    for f in frames[:k + 1]:
        out = est.step(f)
    f, nxt = frames[k], frames[k + 1]
    assert "contact" not in nxt.data and est._held is not None
    last, updates = est._last, est.detector.stats["updates"]
    assert last.t == f.t and out.modes["packet_index"][0] < f.index
    bad = {**nxt.data, "contact": f.data["contact"], "foot_pos": np.full(12, np.nan)}
    with pytest.raises(InvalidDataError):  # after the held packet's release: undone
        est.step(Frame(nxt.t, nxt.kind, bad, nxt.index))
    assert est._held is not None and est.detector.stats["updates"] == updates
    seen = []
    update = est.detector.update
    est.detector.update = lambda dt, force, vel, height: (
        seen.append(np.array(vel)), update(dt, force, vel, height))[1]
    out = est.step(nxt)
    assert est._held is None and len(seen) == 1 and out.modes["packet_index"][0] == f.index
    b = last.params.mean
    w = 0.5 * (np.asarray(f.data["gyro"]) + np.asarray(nxt.data["gyro"])) - b[3:6]
    R = quat_to_rot(last.mean[6:10])
    feet = np.asarray(f.data["foot_pos"]).reshape(4, 3)
    fdot = np.asarray(f.data["foot_vel"]).reshape(4, 3)
    np.testing.assert_allclose(seen[0], last.mean[3:6] + (np.cross(w, feet) + fdot) @ R.T,
                               atol=1e-12)
    np.testing.assert_array_equal(out.modes["slip_hmm"], est.detector.p_slip)
    assert est.stats["detector_rate_uncentred"] == est.stats["rate_uncentred"] == 0
    mine = [r for r in rec if r[0] == f.index]  # the held keyframe's factors: its prior
    on = np.nonzero(np.asarray(f.data["contact"]) > 0.5)[0]
    np.testing.assert_array_equal([r[3] for r in mine], out.modes["slip_hmm"][on])
    # a packet still held at the end: read by finish(), its prior the loop's
    n = est.stats["packets"]
    nxt2 = frames[k + 2]
    assert "contact" in nxt2.data
    est.step(nxt2)
    assert est._held is not None
    est.finish()
    assert est.stats["packets"] == n + 1 and est._held is None
    last = [r[3] for r in rec if r[0] == nxt2.index]
    on = np.nonzero(np.asarray(nxt2.data["contact"]) > 0.5)[0]
    np.testing.assert_array_equal(last, est.detector.p_slip[on])


def test_the_smoother_builds_tangential_slip_modes_when_asked(trot, monkeypatch):
    """``StrideSmoother(slip_tangential=True)`` hands ``tangential=True`` to every
    slip-mode velocity factor (off by default)."""
    import legfg.smoothers.quadruped as q

    _, ds = trot
    factor = q.slip_mode_foothold_velocity_factor
    for flag in (False, True):
        seen = []
        monkeypatch.setattr(q, "slip_mode_foothold_velocity_factor", lambda *a, **k: (
            seen.append(k.get("tangential")), factor(*a, **k))[1])
        sm = _every_packet_smoother(ds, **({"slip_tangential": True} if flag else {}))
        sm.reset(initial_estimate(ds))
        for f in ds.frames[:300]:
            sm.step(f)
        assert len(seen) > 50 and set(seen) == {flag}


def test_the_terrain_from_contacts_is_the_other_feets_latest_contact_points(trot):
    """``terrain="contacts"``: each foot's height is measured from the mean height of
    the other feet's latest contact points (their lowest points, at their latest packets
    flagged in contact), written out here from the heights the HMMs are given (the
    lowest points themselves are checked against the estimate in the test of the
    propagated estimate above); ``terrain_height`` until another foot has one.  Unknown
    terrains are refused."""
    cfg, ds = trot
    est = _estimator(ds, cfg, terrain="contacts", terrain_height=0.3)
    seen, grounds = [], []
    update, terrain = est.detector.update, est._terrain
    est.detector.update = lambda dt, force, vel, height: (
        seen.append(np.array(height)), update(dt, force, vel, height))[1]
    est._terrain = lambda: (grounds.append(np.broadcast_to(terrain(), (4,)).copy()),
                            grounds[-1])[1]
    est.reset(initial_estimate(ds))
    k = np.nonzero(ds.frames.present["contact"])[0]
    for f in ds.frames[:k[60] + 1]:
        est.step(f)
    flags = ds.frames.channels["contact"][k[:61]] > 0.5
    low = np.array(seen) + np.array(grounds)  # the feet's lowest points in the estimate
    latest = np.full(4, np.nan)
    for n in range(61):
        for j in range(4):
            others = [latest[i] for i in range(4) if i != j and np.isfinite(latest[i])]
            want = np.mean(others) if others else 0.3
            assert grounds[n][j] == pytest.approx(want, abs=1e-12)
        latest = np.where(flags[n], low[n], latest)
    assert np.isfinite(latest).all() and (flags.sum(axis=1) > 0).all()
    with pytest.raises(InvalidParameterError) as e:
        SlipAwareEstimator(est.inner, est.detector, terrain="plane")
    assert e.value.field == "terrain"


def test_the_terrain_from_contacts_cancels_the_estimates_height_error(trot):
    """With the estimate started 5 cm high (nothing in the smoother anchors the absolute
    height on these runs), the level terrain reads the stance feet 5 cm up and the
    contact HMM calls fewer of them grounded; the terrain from the contact points
    measures them near the ground, and the contact HMM agrees with the labels more."""
    cfg, ds = trot
    prior = initial_estimate(ds)
    high = prior.mean.copy()
    high[2] += 0.05
    prior = dataclasses.replace(prior, mean=high)
    n = int(np.nonzero(ds.frames.present["contact"])[0][250]) + 1
    part = Dataset(FrameTable.from_frames(ds.frames[:n]),
                   {k: v[:n] for k, v in ds.truth.items()}, ds.meta)
    out = {}
    for terrain in ("fixed", "contacts"):
        est = _estimator(part, cfg, terrain=terrain)
        heights = []
        update = est.detector.update
        est.detector.update = lambda dt, force, vel, height, h=heights: (
            h.append(np.array(height)), update(dt, force, vel, height))[1]
        res = legfg.run(est, part, prior)
        idx = res.frame_index
        pk = [j for j, i in enumerate(idx) if part.frames.present["contact"][i]]
        stance = part.truth["contact"][idx[pk]].astype(bool)
        pc = np.array([res.estimates[j].modes["contact_hmm"] for j in pk]) > 0.5
        out[terrain] = (np.median(np.array(heights)[50:][stance[50:]]),
                        (pc == stance).mean())
    assert out["fixed"][0] > 0.03 and abs(out["contacts"][0]) < 0.015
    assert out["contacts"][1] > max(0.9, out["fixed"][1] + 0.1)
