"""legfg.filters.legged_odometer: seed 001's legged odometer (features by hand on sines,
the online odometer against the batch table, held-out strides, the frequency-only
control, input errors, reproducibility)."""

import copy
import dataclasses

import numpy as np
import pytest

from legfg import Dataset, Frame, FrameTable, InvalidDataError, InvalidParameterError
from legfg.filters.legged_odometer import (
    K_GRID,
    MODALITIES,
    IncrementOdometer,
    LeggedOdometer,
    StrideOdometer,
    feature_names,
    increment_in_heading_frame,
    period_features,
    stride_table,
)
from legfg.problems.quadruped import QuadrupedConfig, load

GROUNDS = ("linoleum", "foil", "cardboard", "rubber")
BASE = QuadrupedConfig(duration=8, static_s=1)


def _runs(freqs, seed):
    return [load(dataclasses.replace(BASE, ground=g, freq=f), seed, i)
            for i, (g, f) in enumerate((g, f) for g in GROUNDS for f in freqs)]


@pytest.fixture(scope="module")
def train():
    return _runs((1.0, 1.5, 2.0), seed=1)


@pytest.fixture(scope="module")
def held_out():
    """Other seeds and frequencies between the training ones."""
    return _runs((1.25, 1.75), seed=2)


@pytest.fixture(scope="module")
def odometer(train):
    return LeggedOdometer("multimodal").fit(train)


# ------------------------------------------------------------------------------------------
# Features
# ------------------------------------------------------------------------------------------
def _sines(N=40, dt=0.025):
    """One period of ``A_c sin(2 pi t / T) + B_c`` per channel, N samples (N % 4 == 0:
    the samples hit the peaks)."""
    rng = np.random.default_rng(0)
    A, B = rng.uniform(0.1, 1.0, 12), rng.uniform(-1.0, 1.0, 12)
    B[np.abs(B) < 0.2] += 0.5  # ratios of means: keep the denominators away from 0
    t = np.arange(N) * dt
    x = A * np.sin(2 * np.pi * t / (N * dt))[:, None] + B
    return x, A, B, dt


def test_features_of_sines_match_a_hand_computation():
    x, A, B, dt = _sines()
    N = x.shape[0]
    v, names = period_features(x[:, :8], x[:, 8:], dt, 1.0)
    assert len(v) == len(names) == len(set(names)) == 543
    f = dict(zip(names, v))
    chans = [f"{j}_{ft}" for j in ("hip", "knee", "p") for ft in ("FL", "FR", "HL", "HR")]
    for c, name in enumerate(chans):
        amp, mean, var, integ = (f[f"{k}({name})"] for k in ("amp", "mean", "var", "int"))
        np.testing.assert_allclose([amp, mean, var], [2 * A[c], B[c], A[c] ** 2 / 2],
                                   rtol=1e-12, atol=1e-14)
        # trapezoid: dt (sum - (first + last) / 2), and the sine sums to 0 over a period
        np.testing.assert_allclose(integ, dt * (N * B[c] - (x[0, c] + x[-1, c]) / 2),
                                   rtol=1e-12)
        exact = B[c] * (N - 1) * dt + A[c] / (2 * np.pi) * (1 - np.cos(2 * np.pi * (N - 1) / N))
        assert abs(integ - exact) < 2e-3 * A[c]  # the trapezoid's O(dt^2) error
        np.testing.assert_allclose([f[f"amp({name})^2"], f[f"var({name})^3"]],
                                   [4 * A[c] ** 2, (A[c] ** 2 / 2) ** 3], rtol=1e-12)
    np.testing.assert_allclose(f["amp(hip_FL)*amp(knee_HR)"], 4 * A[0] * A[7], rtol=1e-12)
    np.testing.assert_allclose(f["mean(knee_FR)+mean(p_HL)"], B[5] + B[10], rtol=1e-12)
    np.testing.assert_allclose(f["mean(hip_FL)/mean(p_FL)"], B[0] / B[8], rtol=1e-4)
    np.testing.assert_allclose([f["freq"], f["freq^2"], f["freq^3"]], [1.0, 1.0, 1.0])
    v2, _ = period_features(x[:, :8], x[:, 8:], dt, 2.0)
    np.testing.assert_allclose(v2[-3:], [2.0, 4.0, 8.0])
    np.testing.assert_array_equal(v2[:-3], v[:-3])


def test_modalities_are_channel_subsets_of_the_multimodal_features():
    x, _, _, dt = _sines()
    full = dict(zip(*period_features(x[:, :8], x[:, 8:], dt, 1.5)[::-1]))
    for m in MODALITIES:
        v, names = period_features(x[:, :8], x[:, 8:], dt, 1.5, modality=m)
        assert names == feature_names(m)
        assert len(v) == (543 if m == "multimodal" else 3 if m == "frequency" else 87)
        np.testing.assert_array_equal(v, [full[n] for n in names])
    knees = feature_names("knees")
    assert not any("hip" in n or "p_" in n for n in knees)


def test_frequency_only_modality_uses_only_frequency(train):
    rng = np.random.default_rng(1)
    a = period_features(rng.normal(size=(30, 8)), rng.normal(size=(30, 4)), 0.02, 1.3,
                        "frequency")
    b = period_features(rng.normal(size=(7, 8)), rng.normal(size=(7, 4)), 0.05, 1.3,
                        "frequency")
    assert a[1] == b[1] == ["freq", "freq^2", "freq^3"]
    np.testing.assert_array_equal(a[0], b[0])
    od = LeggedOdometer("frequency").fit(train)
    assert set(od.selected_features_) <= {"freq", "freq^2", "freq^3"}
    X, _, groups = stride_table(train, "frequency")
    p = od.predict(X)
    for g in np.unique(groups):  # one commanded frequency per run: one prediction
        np.testing.assert_allclose(p[groups == g], p[groups == g][0], rtol=1e-12)
    assert np.unique(np.round(p, 9)).size == 3  # three frequencies


# ------------------------------------------------------------------------------------------
# Table and fit
# ------------------------------------------------------------------------------------------
def test_stride_table_has_every_complete_period_and_its_stride_length(train):
    counts = {}
    X, y, groups = stride_table(train[:2], counts=counts)
    for g, ds in enumerate(train[:2]):
        b = ds.truth["stride_index"]
        assert np.array_equal(b, np.nonzero(np.array(ds.frames.kinds()) == "stride")[0])
        want = np.linalg.norm(np.diff(ds.truth["pos"][b, :2], axis=0), axis=1)
        np.testing.assert_allclose(y[groups == g], want, rtol=1e-12)
    assert counts == {"periods": len(y), "no_joint_samples": 0, "non_finite": 0}
    assert X.shape == (len(y), 543) and np.isfinite(X).all()
    ds = train[0]  # a period's features from its own samples, by hand
    b = ds.truth["stride_index"]
    r = np.arange(b[2], b[3])
    r = r[ds.frames.present["joints"][r]]
    want, _ = period_features(ds.frames.channels["joints"][r],
                              ds.frames.channels["pressure"][r], 0.02, 1.0)
    np.testing.assert_array_equal(X[2], want)


def test_forward_and_lateral_targets_split_the_stride_in_the_mean_heading_frame(train):
    """The two components make up the length, the rows are the length table's, and one
    period's components by hand from the truth's positions and quaternions."""
    X, y, g = stride_table(train[:2])
    Xf, yf, gf = stride_table(train[:2], target="forward")
    Xl, yl, gl = stride_table(train[:2], target="lateral")
    np.testing.assert_array_equal(Xf, X)
    np.testing.assert_array_equal(Xl, X)
    np.testing.assert_array_equal(gl, g)
    np.testing.assert_allclose(np.hypot(yf, yl), y, rtol=1e-12)
    assert (yf > 0).all()
    ds = train[1]
    b = ds.truth["stride_index"]
    from legfg.models.rigid import quat_to_rot

    # headings from the body's x axis in the world (not the implementation's formula)
    psi = [np.arctan2(*quat_to_rot(ds.truth["quat"][k])[[1, 0], 0]) for k in (b[2], b[3])]
    phi = psi[0] + 0.5 * np.angle(np.exp(1j * (psi[1] - psi[0])))
    d = ds.truth["pos"][b[3], :2] - ds.truth["pos"][b[2], :2]
    want = [d @ [np.cos(phi), np.sin(phi)], d @ [-np.sin(phi), np.cos(phi)]]
    k = len(y[g == 0]) + 2
    np.testing.assert_allclose([yf[k], yl[k]], want, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(increment_in_heading_frame(d, *psi), want, rtol=1e-12)
    truth = dict(ds.truth)
    del truth["quat"]
    with pytest.raises(InvalidDataError) as e:
        stride_table([Dataset(ds.frames, truth, ds.meta)], target="lateral")
    assert e.value.field == "quat"
    stride_table([Dataset(ds.frames, truth, ds.meta)])  # the length needs no attitude
    with pytest.raises(InvalidParameterError, match="target"):
        stride_table(train[:1], target="sideways")
    with pytest.raises(InvalidParameterError, match="target"):
        LeggedOdometer(target="sideways")


def test_boundary_headings_interpolate_on_the_circle():
    """Between truth samples the heading is interpolated the short way round (across
    +-pi, not through 0), and a bad truth sample spoils its neighbours only."""
    from types import SimpleNamespace

    from legfg.filters.legged_odometer import _boundary_heading

    yaw = np.array([3.0, 3.1, -3.1, -3.0, 0.5, np.nan, 0.7, 0.8])
    quat = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], axis=1)
    ds = SimpleNamespace(truth={"t": np.arange(8.0), "quat": quat},
                         frames=SimpleNamespace(t=np.array([1.5, 7.0, 0.0, 4.0])))
    got = _boundary_heading(ds, np.arange(4))
    np.testing.assert_allclose(np.abs(got[0]), np.pi, atol=1e-9)  # midway 3.1 -> -3.1
    np.testing.assert_allclose(got[1:], [0.8, 3.0, 0.5], atol=1e-12)


def test_increment_odometer_reads_both_odometers_at_the_same_frames(train, held_out,
                                                                     odometer):
    fwd = LeggedOdometer("knees", target="forward").fit(train)
    lat = LeggedOdometer("knees", target="lateral").fit(train)
    ds = held_out[1]
    inc = IncrementOdometer.from_models(fwd, lat)
    assert (inc.sigma, inc.lateral_sigma) == (fwd.validation_rmse_, lat.validation_rmse_)
    got = _online(inc, ds)
    want_f, want_l = _online(StrideOdometer(fwd), ds), _online(StrideOdometer(lat), ds)
    for a, f, s in zip(got, want_f, want_l):
        assert (a is None) == (f is None) == (s is None)
        if a is not None:
            np.testing.assert_array_equal(a, [f, s])
    assert inc.stats["strides"] == len(ds.truth["stride_index"]) - 1
    assert inc.stats["unpaired"] == 0
    for forward, lateral in ((lat, fwd), (odometer, lat), (fwd, odometer)):
        with pytest.raises(InvalidParameterError, match="target"):
            IncrementOdometer.from_models(forward, lateral)
    with pytest.raises(InvalidParameterError) as e:
        IncrementOdometer(StrideOdometer(fwd), object())
    assert e.value.field == "lateral"
    old = LeggedOdometer("knees").fit(train)
    del old.__dict__["target"]  # pickled before targets: a length odometer
    assert old.target == "length"
    with pytest.raises(InvalidParameterError, match="target='length'"):
        IncrementOdometer(StrideOdometer(fwd), StrideOdometer(old))

    class Spoiled(StrideOdometer):  # a sideways reading the odometer could not make
        def step(self, frame):
            out = super().step(frame)
            return None if out is None else float("nan")

    inc = IncrementOdometer(StrideOdometer(fwd), Spoiled(lat))
    assert all(r is None for r in _online(inc, ds))
    assert inc.stats["unpaired"] == len(ds.truth["stride_index"]) - 1


def _joint_sample(ds, k):
    """The first frame at or after ``k`` carrying joints."""
    return k + int(np.argmax(ds.frames.present["joints"][k:]))


def _damaged(ds):
    """A non-strict copy with NaN joints in period 1 and no joint samples in period 3."""
    ft, b = ds.frames, ds.truth["stride_index"]
    joints = np.array(ft.channels["joints"])
    present = {k: np.array(v) for k, v in ft.present.items()}
    joints[_joint_sample(ds, b[1] + 3), 2] = np.nan
    for k in ("joints", "pressure", "contact", "foot_pos"):
        present[k][b[3]:b[4]] = False
    table = FrameTable(ft.t, ft.kind_code, {**ft.channels, "joints": joints}, present,
                       strict=False)
    return Dataset(table, ds.truth, ds.meta, strict=False)


def test_stride_table_skips_and_counts_bad_periods(train):
    ds = train[0]
    counts = {}
    X, y, _ = stride_table([_damaged(ds)], counts=counts)
    X0, y0, _ = stride_table([ds])
    assert counts == {"periods": len(y0) - 2, "no_joint_samples": 1, "non_finite": 1}
    keep = np.setdiff1d(np.arange(len(y0)), [1, 3])
    np.testing.assert_array_equal(X, X0[keep])
    np.testing.assert_array_equal(y, y0[keep])


def test_multimodal_odometer_beats_the_mean_stride_on_held_out_runs(odometer, train,
                                                                   held_out):
    """Held out: other frequencies (and seeds) on the training grounds; the stride length
    differs by ground at one frequency, so the command alone cannot predict it."""
    od = odometer
    X, y, _ = stride_table(held_out)
    rmse = float(np.sqrt(np.mean((od.predict(X) - y) ** 2)))
    const = float(np.sqrt(np.mean((od.mean_stride_ - y) ** 2)))
    assert rmse < 0.85 * const, (rmse, const)
    freq = LeggedOdometer("frequency").fit(train)
    Xf, yf, _ = stride_table(held_out, "frequency")
    np.testing.assert_array_equal(yf, y)
    assert rmse < 0.85 * float(np.sqrt(np.mean((freq.predict(Xf) - y) ** 2)))
    # the grouped cross-validation's sigma is the held-out error's order of magnitude
    assert 0.4 < od.validation_rmse_ / rmse < 2.5, (od.validation_rmse_, rmse)
    assert od.n_runs_ == 12 and od.dt_ == 0.02
    assert len(od.selected_features_) == od.k_ and od.k_ in K_GRID
    assert od.counts_["non_finite"] == 0


# ------------------------------------------------------------------------------------------
# Online
# ------------------------------------------------------------------------------------------
def _online(so, ds):
    out = []
    for fr in ds.frames:
        p = so.step(fr)
        assert p is None or fr.kind == "stride"
        out.append(p)
    return out


def test_online_odometer_gives_the_batch_predictions(odometer, held_out):
    ds = held_out[3]
    so = StrideOdometer(odometer)
    out = _online(so, ds)
    b = ds.truth["stride_index"]
    assert out[b[0]] is None
    got = np.array([out[k] for k in b[1:]])
    X, _, _ = stride_table([ds])
    np.testing.assert_allclose(got, odometer.predict(X), rtol=1e-12, atol=1e-15)
    assert so.stats["strides"] == len(b) - 1 and so.sigma == odometer.validation_rmse_
    so.reset()
    assert _online(so, ds) == out


def test_a_period_without_ground_contact_is_skipped_and_counted(odometer, held_out):
    ds = held_out[3]
    b = ds.truth["stride_index"]
    so = StrideOdometer(odometer)
    out = []
    for fr in ds.frames:
        data = dict(fr.data)
        if b[2] <= fr.index < b[3] and "pressure" in data:  # period 2: lifted off the floor
            data["pressure"] = np.zeros(4)
        out.append(so.step(Frame(fr.t, fr.kind, data, fr.index)))
    assert out[b[3]] is None and so.stats["no_contact_periods"] == 1
    assert out[b[2]] is not None and out[b[4]] is not None
    assert so.stats["strides"] == len(b) - 2


def _relabel(ds, f):
    """The same run with another commanded frequency on its stride frames."""
    return [Frame(fr.t, fr.kind, {**fr.data, "freq": f} if "freq" in fr.data else fr.data,
                  fr.index) for fr in ds.frames]


def test_a_frequency_outside_the_training_range_is_not_read_by_default(odometer, train,
                                                                       held_out):
    assert odometer.freq_range_ == (1.0, 2.0)  # the training runs' 1, 1.5 and 2 Hz
    inside = held_out[3]  # 1.75 Hz, between training frequencies: read as usual
    b = inside.truth["stride_index"]
    so = StrideOdometer(odometer)
    assert _online(so, inside)[b[-1]] is not None
    assert so.stats["out_of_range_periods"] == so.stats["extrapolated_periods"] == 0
    for f in (0.5, 0.99, 2.01, 2.5):
        so = StrideOdometer(odometer)
        with pytest.warns(UserWarning, match="outside the training runs") as rec:
            out = [so.step(fr) for fr in _relabel(inside, f)]
        assert len(rec) == 1  # once, not per period
        assert all(v is None for v in out)
        assert so.stats["out_of_range_periods"] == len(b) - 1 and so.stats["strides"] == 0
        use = StrideOdometer(odometer, outside="use")
        got = [use.step(fr) for fr in _relabel(inside, f)]
        assert use.stats["extrapolated_periods"] == use.stats["strides"] == len(b) - 1
        assert all(np.isfinite(got[k]) for k in b[1:])
    for f in (1.0, 2.0):  # the range's ends are inside it
        so = StrideOdometer(odometer)
        [so.step(fr) for fr in _relabel(inside, f)]
        assert so.stats["strides"] == len(b) - 1 and so.stats["out_of_range_periods"] == 0
    with pytest.raises(InvalidParameterError, match="outside"):
        StrideOdometer(odometer, outside="clip")
    legacy = copy.copy(odometer)  # fitted before the range was recorded: read everywhere
    del legacy.freq_range_
    so = StrideOdometer(legacy)
    [so.step(fr) for fr in _relabel(inside, 0.5)]
    assert so.stats["strides"] == len(b) - 1
    # the increment odometer's two odometers drop the same periods, or read them with "use"
    fwd = LeggedOdometer("knees", target="forward").fit(train)
    lat = LeggedOdometer("knees", target="lateral").fit(train)
    inc = IncrementOdometer.from_models(fwd, lat)
    with pytest.warns(UserWarning):
        assert all(v is None for v in _online(inc, _relabel_ds(inside, 2.5)))
    assert inc.stats["out_of_range_periods"] == len(b) - 1 and inc.stats["unpaired"] == 0
    inc = IncrementOdometer.from_models(fwd, lat, outside="use")
    got = _online(inc, _relabel_ds(inside, 2.5))
    assert all(got[k] is not None for k in b[1:])


def _relabel_ds(ds, f):
    return dataclasses.replace(ds, frames=_relabel(ds, f))


@pytest.mark.parametrize("field", ["joints", "pressure", "freq"])
def test_online_rejects_non_finite_input_before_changing_state(odometer, held_out, field):
    ds = held_out[0]
    b = ds.truth["stride_index"]
    clean = _online(StrideOdometer(odometer), ds)
    so = StrideOdometer(odometer)
    k = b[2] if field == "freq" else _joint_sample(ds, b[2] + 1)  # inside period 2
    for fr in ds.frames[:k]:
        so.step(fr)
    fr = ds.frames[k]
    assert field in fr.data
    bad = dict(fr.data)
    bad[field] = np.full(np.shape(bad[field]), np.nan)
    with pytest.raises(InvalidDataError) as e:
        so.step(Frame(fr.t, fr.kind, bad, fr.index))
    assert e.value.index == k and e.value.field == field
    if field == "freq":  # a stride frame without its frequency
        del bad["freq"]
        with pytest.raises(InvalidDataError, match="freq"):
            so.step(Frame(fr.t, fr.kind, bad, fr.index))
    rest = [so.step(f) for f in ds.frames[k:]]
    assert rest == clean[k:]


# ------------------------------------------------------------------------------------------
# Errors and reproducibility
# ------------------------------------------------------------------------------------------
def test_bad_input_raises(train, odometer):
    x = np.zeros((10, 12))
    with pytest.raises(InvalidParameterError, match="modality"):
        LeggedOdometer("eyes")
    with pytest.raises(InvalidParameterError, match="modality"):
        period_features(x[:, :8], x[:, 8:], 0.02, 1.0, modality="eyes")
    with pytest.raises(InvalidParameterError, match="modality"):
        stride_table(train[:1], "eyes")
    with pytest.raises(InvalidParameterError, match="n_features"):
        LeggedOdometer(n_features=0)
    with pytest.raises(InvalidDataError, match="joints"):
        period_features(x[:, :7], x[:, 8:], 0.02, 1.0)
    with pytest.raises(InvalidDataError, match="pressure"):
        period_features(x[:, :8], x[:5, 8:], 0.02, 1.0)
    with pytest.raises(InvalidDataError, match="joints"):
        period_features(x[:0, :8], x[:0, 8:], 0.02, 1.0)
    with pytest.raises(InvalidParameterError, match="dt"):
        period_features(x[:, :8], x[:, 8:], 0.0, 1.0)
    with pytest.raises(InvalidDataError, match="freq"):
        period_features(x[:, :8], x[:, 8:], 0.02, np.nan)
    with pytest.raises(InvalidDataError, match="two runs"):  # one run: no grouped CV
        LeggedOdometer(min_strides=2).fit(train[:1])
    with pytest.raises(InvalidDataError, match="at least 100"):
        LeggedOdometer(min_strides=100).fit(train[:3])
    with pytest.raises(InvalidDataError, match="at least"):
        LeggedOdometer().fit([])
    with pytest.raises(InvalidParameterError, match="not fitted"):
        StrideOdometer(LeggedOdometer())
    with pytest.raises(InvalidDataError):
        odometer.predict(np.zeros((2, 87)))
    with pytest.raises(InvalidDataError, match="non-finite"):
        odometer.predict(np.full((1, 543), np.nan))


def test_seeded_runs_and_fits_are_reproducible(train):
    cfg = dataclasses.replace(BASE, ground="foil", freq=1.5)
    a = load(cfg, 7, 0, use_cache=False)
    b = load(cfg, 7, 0, use_cache=False)
    Xa, ya, _ = stride_table([a])
    Xb, yb, _ = stride_table([b])
    np.testing.assert_array_equal(Xa, Xb)
    np.testing.assert_array_equal(ya, yb)
    Xc, yc, _ = stride_table([load(cfg, 8, 0, use_cache=False)])
    assert not np.array_equal(Xa, Xc)  # other sensor noise
    assert not np.allclose(ya, yc, rtol=1e-6)  # and another motion (friction, servo jitter)
    o1 = LeggedOdometer("knees").fit(train[:6])
    o2 = LeggedOdometer("knees").fit(train[:6])
    assert o1.validation_rmse_ == o2.validation_rmse_
    assert o1.selected_features_ == o2.selected_features_
    Xk, _, _ = stride_table([a], "knees")
    np.testing.assert_array_equal(o1.predict(Xk), o2.predict(Xk))
