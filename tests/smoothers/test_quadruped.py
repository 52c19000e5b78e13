"""legfg.smoothers.quadruped: the stride-increment smoother against the strapdown INS (its
limit without aiding), with stride aiding against seed 001's EKF on the same run, its
smoothed record, and bad input."""

import numpy as np
import pytest

import legfg
from legfg.errors import InvalidDataError, InvalidParameterError
from legfg.filters.ins import InsConfig, InsEkf, initial_estimate
from legfg.problems.quadruped import QuadrupedConfig, simulate
from legfg.smoothers.quadruped import F, StrideSmoother
from legfg.types import Dataset, Frame, FrameTable
from tests.quadruped_helpers import TrueIncrement, TrueStride, ZeroLateral


@pytest.fixture(scope="module")
def run():
    return simulate(QuadrupedConfig(duration=20.0, ground="foil"), np.random.default_rng(4))


def test_without_aiding_it_is_the_strapdown_ins(run):
    """No alignment, no constraints, no strides: the smoother's only information is the
    prior and the IMU, so its estimate is the mechanization's (gtsam's preintegration vs
    legfg's strapdown step, both exact for a held sample) -- to integration accuracy."""
    ds = run
    cfg = InsConfig.from_dataset(ds, align_s=0.0)
    n = 600
    frames = ds.frames[:n]
    prior = initial_estimate(ds)
    ins, fls = InsEkf(cfg, nhc=False), StrideSmoother(cfg, nhc="none")
    ins.reset(prior)
    fls.reset(prior)
    for f in frames:
        a, b = ins.step(f), fls.step(f)
    np.testing.assert_allclose(b.mean[:6], a.mean[:6], atol=2e-4)
    assert fls.stats["keyframes"] >= 6 * 5 - 1


@pytest.fixture(scope="module")
def crabbing():
    """The turning bound on linoleum: each gait period's displacement points ~4 degrees off
    the body's mean heading (``docs/results/quadruped-odometry.md``)."""
    return simulate(QuadrupedConfig(duration=25.0, ground="linoleum", gait="turn"),
                    np.random.default_rng(2))


def _period_end_error(ds, est):
    res = legfg.run(est, ds, initial_estimate(ds))
    si = ds.truth["stride_index"]
    return np.linalg.norm(res.means()[si, :2] - ds.truth["pos"][si, :2], axis=1).mean(), res


def test_a_zero_sideways_reading_is_seed_001s_stride_update(crabbing):
    """An IncrementOdometer whose sideways odometer reads 0 with the configured sideways
    sigma is the length-only odometer: the EKF's and the smoother's estimates are equal."""
    from legfg.filters.legged_odometer import IncrementOdometer

    cfg = InsConfig.from_dataset(crabbing)
    for make in (lambda o: InsEkf(cfg, odometer=o), lambda o: StrideSmoother(cfg, odometer=o)):
        _, plain = _period_end_error(crabbing, make(TrueStride(crabbing)))
        odo = IncrementOdometer(TrueStride(crabbing), ZeroLateral(cfg.stride_lateral_sigma))
        est = make(odo)
        assert est.lateral_sigma == cfg.stride_lateral_sigma
        _, two = _period_end_error(crabbing, est)
        np.testing.assert_allclose(two.means(), plain.means(), rtol=0, atol=1e-9)
        assert odo.stats["unpaired"] == 0 and est.stats["strides"] == plain.stats["strides"]


def test_the_sideways_reading_corrects_a_crabbing_body(crabbing):
    """With the truth's whole displacement per gait period (its sideways part ~4 mm, 7 % of
    the stride) instead of its length along the heading, both estimators' error at the
    gait-period ends falls to well under half (the smoother's, to a few mm)."""
    cfg = InsConfig.from_dataset(crabbing)
    for make in (lambda o: InsEkf(cfg, odometer=o), lambda o: StrideSmoother(cfg, odometer=o)):
        e_length, _ = _period_end_error(crabbing, make(TrueStride(crabbing)))
        e_2d, res = _period_end_error(crabbing, make(TrueIncrement(crabbing)))
        assert e_2d < 0.4 * e_length, (e_2d, e_length)
        assert res.stats["strides"] == crabbing.truth["stride_index"].size - 1


def test_a_sideways_reading_needs_the_increment_factor(crabbing):
    cfg = InsConfig.from_dataset(crabbing)
    for kw in ({"increment": False}, {"odometer_bias": 0.01}):
        with pytest.raises(InvalidParameterError) as e:
            StrideSmoother(cfg, odometer=TrueIncrement(crabbing), **kw)
        assert e.value.field == "odometer"

    class Pairs(TrueStride):  # a 2-D reading from an odometer that does not say so
        def step(self, frame):
            s = super().step(frame)
            return None if s is None else np.array([s, 0.001])

    est = StrideSmoother(cfg, odometer=Pairs(crabbing), increment=False)
    with pytest.raises(InvalidParameterError, match="sideways"):
        legfg.run(est, crabbing, initial_estimate(crabbing))

    class Triples(TrueStride):
        def step(self, frame):
            s = super().step(frame)
            return None if s is None else np.array([s, 0.0, 0.0])

    for est in (InsEkf(cfg, odometer=Triples(crabbing)),
                StrideSmoother(cfg, odometer=Triples(crabbing))):
        with pytest.raises(InvalidDataError) as e:
            legfg.run(est, crabbing, initial_estimate(crabbing))
        assert e.value.field == "odometer" and e.value.index is not None


def test_stride_aiding_on_the_same_run_as_the_ekf(run):
    cfg = InsConfig.from_dataset(run)
    tr = run.truth
    si = tr["stride_index"]
    err = {}
    for name, est in (("ekf", InsEkf(cfg, odometer=TrueStride(run))),
                      ("fls", StrideSmoother(cfg, odometer=TrueStride(run))),
                      ("ins", StrideSmoother(cfg, nhc="none"))):
        res = legfg.run(est, run, initial_estimate(run))
        e = np.linalg.norm(res.means()[:, :2] - tr["pos"][:, :2], axis=1)
        err[name] = e[si].mean()
        if name == "fls":
            assert est.stats["strides"] == si.size - 1 and est.stats["restarts"] == 0
            smoothed = est.finish()
            assert set(si.tolist()) <= set(smoothed)  # every gait-period end is recorded
            for i in si:
                assert np.all(np.isfinite(smoothed[int(i)].cov))
                assert np.all(np.linalg.eigvalsh(smoothed[int(i)].cov) > 0)
            es = np.mean([np.hypot(*(smoothed[int(i)].mean[:2] - tr["pos"][i, :2])) for i in si])
            err["smoothed"] = es
    length = np.sum(np.linalg.norm(np.diff(tr["pos"][si, :2], axis=0), axis=1))
    assert err["fls"] < 0.02 * length and err["smoothed"] < 0.02 * length
    # with exact strides both are at millimetres, and per run either may be the better
    # (fls / ekf 0.6-1.3 over seeds 0-3 and 5-7 of this config, 2.6 on this seed 4: 9.9 mm
    # against 3.8 mm)
    assert err["fls"] < 0.01 * length and err["fls"] < 3 * err["ekf"]
    assert err["ins"] > 5 * err["fls"]


def test_bad_input_and_parameters(run):
    est = StrideSmoother(InsConfig.from_dataset(run))
    est.reset(initial_estimate(run))
    with pytest.raises(InvalidDataError, match="gyro"):
        est.step(Frame(0.01, "sample", {"gyro": np.array([0, np.inf, 0]), "acc": np.zeros(3)},
                       3))
    assert est.stats["keyframes"] == 0
    for kw in ({"lag": 0.0}, {"keyframe_hz": -1.0}, {"nhc": "sideways"},
               {"smoothed_cov": "some"}, {"stride_sigma": 0.0},
               {"odometer_bias": 0.01},  # no odometer
               {"odometer_bias": -0.01, "odometer": TrueStride(run)},
               {"odometer_bias": True, "odometer": TrueStride(run)},
               {"odometer_bias_walk": float("nan")}, {"odometer_bias_walk": None}):
        with pytest.raises(InvalidParameterError):
            StrideSmoother(**kw)


def test_a_gtsam_failure_restarts_from_the_prediction_and_keeps_the_record(run):
    est = StrideSmoother(InsConfig.from_dataset(run), odometer=TrueStride(run))
    est.reset(initial_estimate(run))
    real = est._keyframe
    failed = []

    def flaky(frame, *a):
        if frame.index > 600 and not failed:  # the next keyframe: gtsam fails once
            failed.append(frame.index)
            raise RuntimeError("indeterminant system (injected)")
        return real(frame, *a)

    est._keyframe = flaky
    out = {}
    for f in run.frames[:900]:
        out[f.index] = est.step(f)
    k = failed[0]
    assert est.stats["restarts"] == 1
    pos = run.truth["pos"]
    # the restart starts from the IMU prediction to the failed frame, not from the last
    # keyframe's estimate: it is on the trajectory where the robot has moved on since
    moved = np.linalg.norm(pos[k, :2] - pos[k - 40, :2])
    assert moved > 0.005
    assert out[k].t == run.frames.t[k]
    ref = StrideSmoother(InsConfig.from_dataset(run), odometer=TrueStride(run))
    ref.reset(initial_estimate(run))
    for f in run.frames[:k + 1]:
        e = ref.step(f)  # the same run without the failure
    assert np.linalg.norm(out[k].mean[:2] - e.mean[:2]) < 0.3 * moved
    smoothed = est.finish()
    kept = [i for i in smoothed if 300 < i < k]
    assert len(kept) >= 10  # the old window's keyframes were recorded at the restart
    assert -1 not in smoothed and k in smoothed


def _mid_stance(fr):
    """The first stance of the front-left foot after 5 s: its first packet, the packet
    three packets into it, and the first sample after it."""
    pk = np.nonzero(fr.present["contact"])[0]
    first = next(i for i in pk if fr.t[i] > 5 and fr.channels["contact"][i][0] > 0.5)
    start = end = first + 6
    while fr.channels["contact"][end][0] > 0.5:
        end += 2
    return first, start, end


def _slip_posteriors(ds, start, end, channel, offset, **kw):
    """The slip-mode smoother's mode posterior (frame index -> per foot) on ``ds`` with
    the front-left foot's ``channel`` (x) shifted by ``offset`` on frames [start, end)."""
    est = StrideSmoother(InsConfig.from_dataset(ds), contacts=True, contact_sigma=0.01,
                         slip_sigma=0.1, **kw)
    est.reset(initial_estimate(ds))
    p = {}
    for f in ds.frames:
        if start <= f.index < end and channel in f.data:
            d = dict(f.data)
            d[channel] = np.array(d[channel]) + np.r_[offset, np.zeros(11)]
            f = Frame(f.t, f.kind, d, f.index)
        e = est.step(f)
        if e.modes is not None:
            p[f.index] = e.modes["slip"]
    return p


@pytest.mark.parametrize("kw", [{}, {"contact_every": 2, "contact_between": True}])
def test_slip_modes_flag_a_foot_that_moves_during_stance(kw):
    """A stance foot's reported position jumps 8 cm mid-stance (as if it slid): with slip
    modes its foothold factor switches to the slipping component (posterior ~1) while the
    other feet stay stuck; without the jump nothing is flagged.  The same with the packets
    between keyframes in the graph (the posterior is reported at the keyframes)."""
    ds = simulate(QuadrupedConfig(gait="trot", ground=None, friction=1.0, duration=7.0),
                  np.random.default_rng(3))
    first, start, end = _mid_stance(ds.frames)
    p = _slip_posteriors(ds, start, end, "foot_pos", 0.08, **kw)
    during = np.array([p[i] for i in range(start, end) if i in p])
    before = np.array([p[i] for i in range(first - 100, first) if i in p])
    assert during.shape[0] >= (5 if not kw else 3) and np.all(during[:, 0] > 0.9)
    assert before.max() < 0.1 and np.all(during[:, 1:] < 0.5)


def test_slip_modes_survive_certain_priors_and_a_restart():
    ds = simulate(QuadrupedConfig(gait="trot", ground=None, friction=1.0, duration=4.0),
                  np.random.default_rng(5))
    est = StrideSmoother(InsConfig.from_dataset(ds), contacts=True, contact_sigma=0.01,
                         slip_sigma=0.1, contact_every=2)
    est.reset(initial_estimate(ds))
    real = est._keyframe
    failed = []

    def flaky(frame, *a):
        if frame.index > 300 and "contact" in frame.data and not failed:
            failed.append(frame.index)
            # gtsam fails inside the update, after the packet's slip-mode factors were built
            est._mode_feet.append((0, F(10 ** 6), np.zeros(3), 0.5, None))
            raise RuntimeError("indeterminant system (injected)")
        return real(frame, *a)

    est._keyframe = flaky
    for f in ds.frames:
        if "contact" in f.data:  # a detector certain either way: 0 and 1 exactly
            f = Frame(f.t, f.kind, {**f.data, "p_slip": np.array([0.0, 1.0, 0.0, 1.0])},
                      f.index)
        e = est.step(f)
    assert failed and est.stats["restarts"] == 1
    assert e is not None and np.all(np.isfinite(e.mean))


def test_packets_between_keyframes_give_every_packets_contacts_at_sparse_keyframes():
    """``contact_between``: every contact packet's footholds (as many contact factors as a
    keyframe at every packet) at every 5th packet's keyframes, about as accurate as the
    dense graph; a restart forgets the factors waiting for the next keyframe."""
    ds = simulate(QuadrupedConfig(gait="trot", ground=None, friction=1.0, duration=8.0),
                  np.random.default_rng(6))
    cfg = InsConfig.from_dataset(ds)
    out = {}
    for name, kw in (("dense", {"contact_every": 1}), ("sparse", {"contact_every": 5}),
                     ("between", {"contact_every": 5, "contact_between": True})):
        est = StrideSmoother(cfg, contacts=True, contact_sigma=0.01, **kw)
        res = legfg.run(est, ds, initial_estimate(ds))
        # the velocity error over the run: what the packets between keyframes observe
        v = res.means()[:, 3:6] - ds.truth["vel"][res.frame_index]
        out[name] = (est.stats, float(np.sqrt(np.mean(v ** 2))))
    dense, sparse, between = out["dense"], out["sparse"], out["between"]
    assert between[0]["contacts"] == dense[0]["contacts"] > 4 * sparse[0]["contacts"]
    assert between[0]["keyframes"] == sparse[0]["keyframes"] < dense[0]["keyframes"] / 3
    assert between[1] < 0.9 * sparse[1] and between[1] < 1.3 * dense[1]

    est = StrideSmoother(cfg, contacts=True, contact_sigma=0.01, contact_every=5,
                         contact_between=True)
    est.reset(initial_estimate(ds))
    real, failed = est._keyframe, []

    def flaky(frame, *a):
        if frame.index > 300 and est._pending[0].size() and not failed:
            failed.append(frame.index)
            raise RuntimeError("indeterminant system (injected)")
        return real(frame, *a)

    est._keyframe = flaky
    for f in ds.frames:
        e = est.step(f)
    assert failed and est.stats["restarts"] == 1
    assert np.all(np.isfinite(e.mean))
    with pytest.raises(InvalidParameterError, match="contact_between"):
        StrideSmoother(cfg, contacts=True, contact_between=True, contact_model="pairwise")


def test_a_touchdown_reported_between_keyframes_starts_a_new_foothold():
    """The ``touchdown`` channel at a packet between keyframes: that foot gets a new
    foothold variable there (its stance restarts), as at a keyframe's packet."""
    ds = simulate(QuadrupedConfig(gait="trot", ground=None, friction=1.0, duration=4.0),
                  np.random.default_rng(7))
    fr = ds.frames
    pk = np.nonzero(fr.present["contact"])[0]
    # a packet between keyframes (not every 5th) with foot 0 in stance at it and before it
    j = next(j for j in range(10, len(pk)) if j % 5 == 2 and fr.t[pk[j]] > 2.5
             and fr.channels["contact"][pk[j]][0] > 0.5
             and fr.channels["contact"][pk[j - 1]][0] > 0.5)

    def footholds(mark):
        est = StrideSmoother(InsConfig.from_dataset(ds), contacts=True, contact_sigma=0.01,
                             contact_every=5, contact_between=True)
        est.reset(initial_estimate(ds))
        for f in fr:
            td = np.zeros(4)
            if mark and f.index == pk[j]:
                td[0] = 1.0
            if "contact" in f.data:
                f = Frame(f.t, f.kind, {**f.data, "touchdown": td}, f.index)
            est.step(f)
        return est._n_footholds

    assert footholds(True) == footholds(False) + 1


@pytest.fixture(scope="module")
def trot():
    return simulate(QuadrupedConfig(gait="trot", ground=None, friction=1.0, duration=8.0),
                    np.random.default_rng(6))


def _vel_rms(ds, **kw):
    est = StrideSmoother(InsConfig.from_dataset(ds), contacts=True, contact_sigma=0.01,
                         contact_every=5, **kw)
    res = legfg.run(est, ds, initial_estimate(ds))
    v = res.means()[:, 3:6] - ds.truth["vel"][res.frame_index]
    return float(np.sqrt(np.mean(v ** 2))), res, est.stats


def test_foot_velocities_sharpen_the_velocity_estimate(trot):
    """Leg odometry's velocity (``velocity_sigma``) at the keyframes' packets: the
    body-velocity error over the run falls (0.0147 m/s without) -- with slip modes (one
    mode with the foothold, every packet), plain (not at a stance's first packet) and
    plain with a Huber kernel.  Without slip modes, a velocity sigma of 1 km/s carries no
    information: the estimates are those without the factors."""
    base, _, _ = _vel_rms(trot, slip_sigma=0.1)
    with_vel, _, stats = _vel_rms(trot, slip_sigma=0.1, velocity_sigma=0.02)
    assert stats["velocities"] > 0 and stats["velocities"] == stats["contacts"]
    assert with_vel < 0.8 * base
    plain, _, stats = _vel_rms(trot, velocity_sigma=0.02)
    assert 0 < stats["velocities"] < stats["contacts"]  # not at the touchdowns
    huber, _, _ = _vel_rms(trot, velocity_sigma=0.02, contact_huber=1.345)
    assert plain < 0.8 * base and huber < 0.6 * base
    _, res0, _ = _vel_rms(trot)
    _, res1, stats = _vel_rms(trot, velocity_sigma=1e3, slip_velocity_sigma=2e3)
    assert stats["velocities"] > 0
    np.testing.assert_allclose(res1.means()[:, :6], res0.means()[:, :6], atol=2e-4)


def _rolling_without_sliding(ds):
    """``ds`` with every packet's ``foot_vel`` replaced by what the true body motion and
    the feet's rates give for sphere feet whose contact points stay put (so the centres
    roll): ``-omega x f - R^T v - R^T (r e_z x R (omega + foot_rate))``."""
    from legfg.models.rigid import quat_to_rot

    fr, tr, r = ds.frames, ds.truth, ds.meta["config"]["foot_radius"]
    fv = fr.channels["foot_vel"].copy()
    for i in np.nonzero(fr.present["foot_vel"])[0]:
        R, w = quat_to_rot(tr["quat"][i]), tr["omega"][i]
        f, rate = fr.channels["foot_pos"][i].reshape(4, 3), fr.channels["foot_rate"][i]
        roll = r * np.cross([0.0, 0.0, 1.0], (w + rate.reshape(4, 3)) @ R.T)
        fv[i] = (-np.cross(w, f) - (tr["vel"][i] + roll) @ R).ravel()
    return Dataset(FrameTable(fr.t, fr.kinds(), {**fr.channels, "foot_vel": fv}, fr.present),
                   tr, ds.meta)


def test_rolling_feet_contact_points_in_the_velocity_factors(trot):
    """Sphere feet that roll without sliding (their kinematic velocities made so from the
    true motion): with ``foot_radius`` the velocity factors hold the contact point still
    and the body-velocity error falls below that of the same smoother holding the rolling
    centre still, with and without slip modes (by 8-11 % on seeds 1 and 6: the other
    errors, the footholds' and the IMU's, dominate); a packet without ``foot_rate`` is
    refused when the radius needs it."""
    ds, r = _rolling_without_sliding(trot), trot.meta["config"]["foot_radius"]
    for kw in ({"slip_sigma": 0.1}, {}):
        centre, _, _ = _vel_rms(ds, velocity_sigma=0.02, **kw)
        contact, _, stats = _vel_rms(ds, velocity_sigma=0.02, foot_radius=r, **kw)
        assert stats["velocities"] > 0 and contact < 0.95 * centre
    est = StrideSmoother(InsConfig.from_dataset(trot), contacts=True, velocity_sigma=0.02,
                         foot_radius=r)
    est.reset(initial_estimate(trot))
    f = next(f for f in trot.frames if "foot_vel" in f.data)
    with pytest.raises(InvalidDataError) as e:
        est.step(Frame(f.t, f.kind, {k: v for k, v in f.data.items() if k != "foot_rate"},
                       f.index))
    assert e.value.field == "foot_rate"
    with pytest.raises(InvalidDataError) as e:
        est.step(Frame(f.t, f.kind, {**f.data, "foot_rate": np.full(12, np.nan)}, f.index))
    assert e.value.field == "foot_rate"
    for kw in ({"foot_radius": -0.01, "velocity_sigma": 0.02}, {"foot_radius": r}):
        with pytest.raises(InvalidParameterError) as e:  # negative; no velocity factors
            StrideSmoother(InsConfig.from_dataset(trot), contacts=True, **kw)
        assert e.value.field == "foot_radius"


def test_slip_modes_see_a_slide_in_the_velocity_before_the_foothold_moves(trot):
    """A stance foot's kinematic velocity reads 0.3 m/s forward mid-stance while its
    position does not move: with the velocity in the slip-mode factor the foot is flagged
    (the other feet are not); with footholds alone nothing shows."""
    _, start, end = _mid_stance(trot.frames)
    out = {}
    for vel in (None, 0.02):
        p = _slip_posteriors(trot, start, end, "foot_vel", 0.3, velocity_sigma=vel)
        out[vel] = np.array([p[i] for i in range(start, end) if i in p])
    assert out[0.02].shape[0] >= 3 and np.all(out[0.02][:, 0] > 0.9)
    assert np.all(out[None][:, 0] < 0.5)
    # the other feet: flagged no more often than this robot's own slides make them
    assert (out[0.02][:, 1:] > 0.5).mean() <= (out[None][:, 1:] > 0.5).mean() + 0.1


def test_foot_velocity_input_checks(trot):
    cfg = InsConfig.from_dataset(trot)
    est = StrideSmoother(cfg, contacts=True, velocity_sigma=0.02)
    est.reset(initial_estimate(trot))
    f = next(f for f in trot.frames if "foot_vel" in f.data)
    with pytest.raises(InvalidDataError) as e:
        est.step(Frame(f.t, f.kind, {**f.data, "foot_vel": np.full(12, np.nan)}, f.index))
    assert e.value.field == "foot_vel"
    est.step(Frame(f.t, f.kind, {k: v for k, v in f.data.items() if k != "foot_vel"},
                   f.index))
    assert est.stats["velocity_skipped"] == 1
    for kw, field in (({"velocity_sigma": -1.0}, "velocity_sigma"),
                      ({"velocity_sigma": 0.1, "slip_velocity_sigma": 0.05},
                       "slip_velocity_sigma"),
                      ({"velocity_sigma": 0.1, "contacts": False}, "velocity_sigma")):
        with pytest.raises(InvalidParameterError) as e:
            StrideSmoother(cfg, **{"contacts": True, **kw})
        assert e.value.field == field


class _BiasedStride(TrueStride):
    """The true stride lengths, read ``delta`` (m) long: a learned odometer's bias on
    ground or at a speed it was not trained on."""

    def __init__(self, ds, delta):
        super().__init__(ds)
        self.delta = delta

    def step(self, frame):
        s = super().step(frame)
        return None if s is None else s + self.delta


def test_the_odometer_bias_is_estimated_from_leg_odometry():
    """A stride odometer 1 cm long per gait period on a dry trot: with ``odometer_bias`` and
    the feet's velocities, the smoother estimates the bias (to 3 mm) and its position
    error at the gait-period ends falls to less than half that of the same smoother
    taking the readings at face value (seed 4: 0.69 % against 4.10 % of the path)."""
    ds = simulate(QuadrupedConfig(gait="trot", ground=None, friction=1.0, duration=20.0),
                  np.random.default_rng(4))
    tr, si = ds.truth, ds.truth["stride_index"]
    err, bias = {}, None
    for ob in (None, 0.01):
        est = StrideSmoother(InsConfig.from_dataset(ds), odometer=_BiasedStride(ds, 0.01),
                             contacts=True, contact_sigma=0.01, contact_every=5,
                             slip_sigma=0.1, velocity_sigma=0.02, odometer_bias=ob)
        res = legfg.run(est, ds, initial_estimate(ds))
        at = np.isin(res.frame_index, si)
        err[ob] = np.linalg.norm(res.means()[at, :2] - tr["pos"][res.frame_index[at], :2],
                                 axis=1).mean()
        assert est.stats["strides"] > 10 and est.stats["restarts"] == 0
        bias = est.stats.get("odometer_bias")
    assert abs(bias - 0.01) < 0.003
    assert err[0.01] < 0.5 * err[None]


def test_constraints_between_keyframes_match_keyframes_at_their_rate():
    """``nhc_between``: the turning gait at 1.5 Hz crabs and sways, and the lateral
    constraint helps only at the EKF's 20 Hz, not at 5 Hz keyframes (``docs/results/
    quadruped-odometry.md``).  The constraints between 5 Hz keyframes, through the
    preintegrated IMU, do as well as 20 Hz keyframes with the same keyframes as without
    them; with the truth's stride lengths, so that only the constraints differ."""
    ds = simulate(QuadrupedConfig(duration=12.0, ground="cardboard", gait="turn", freq=1.5),
                  np.random.default_rng(2))
    cfg = InsConfig.from_dataset(ds)
    out = {}
    for name, kw in (("vertical", {}), ("full", {"nhc": "full"}),
                     ("between", {"nhc": "full", "nhc_between": True}),
                     ("20 Hz", {"nhc": "full", "keyframe_hz": 20.0})):
        est = StrideSmoother(cfg, odometer=TrueStride(ds), **kw)
        out[name] = (_period_end_error(ds, est)[0], est.stats)
    err = {k: v[0] for k, v in out.items()}
    assert err["between"] < 0.6 * min(err["vertical"], err["full"])
    assert 0.7 < err["between"] / err["20 Hz"] < 1.4
    stats = out["between"][1]
    assert stats["keyframes"] == out["full"][1]["keyframes"] < out["20 Hz"][1]["keyframes"] / 3
    moving = ds.frames.t[-1] - cfg.align_s
    assert 0.5 * 20 * moving < stats["nhc_between"] < 20 * moving
    assert out["full"][1]["nhc_between"] == 0
    with pytest.raises(InvalidParameterError, match="nhc"):
        StrideSmoother(cfg, nhc="none", nhc_between=True)
