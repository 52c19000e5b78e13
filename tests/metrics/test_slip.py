"""legfg.metrics.slip: eqs. (17)-(20) and the convergence criterion."""

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from legfg.errors import InvalidParameterError
from legfg.metrics import convergence, error_series, es, nees, nees_band, nll_gaussian
from legfg.models import slip


def test_nll_equals_scipy():
    rng = np.random.default_rng(0)
    for _ in range(10):
        A = rng.normal(size=(3, 3))
        P = A @ A.T + 0.1 * np.eye(3)
        e = rng.normal(size=3)
        assert nll_gaussian(e, P) == pytest.approx(-multivariate_normal(np.zeros(3), P).logpdf(e))


def test_nees_is_the_mahalanobis_distance_and_chi_square_on_gaussian_errors():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(4, 4))
    P = A @ A.T + 0.1 * np.eye(4)
    x = rng.normal(size=4)
    xt = rng.normal(size=4)
    assert nees(x, P, xt) == pytest.approx((xt - x) @ np.linalg.solve(P, xt - x))
    # errors drawn from P: the mean over 400 runs lies in the band about 95 % of the time
    L = np.linalg.cholesky(P)
    lo, hi = nees_band(4, 400)
    inside = [lo <= nees(np.zeros(4), np.broadcast_to(P, (400, 4, 4)),
                         rng.normal(size=(400, 4)) @ L.T).mean() <= hi for _ in range(200)]
    assert 0.88 <= np.mean(inside) <= 0.99
    assert lo < 4 < hi
    assert nees(x, -P, xt) == np.inf
    with pytest.raises(InvalidParameterError):
        nees_band(0, 10)


def test_error_series_by_hand():
    x = np.array([0.1, 1.2, 0.95, -0.3])
    c, _ = slip.cartesian_velocity_height(x, True)
    scale = np.array([2.0, 1.5, 1.0])
    ET, _ = error_series(x, np.eye(4) * 1e-4, True, c, scale)
    assert ET == pytest.approx(0.0, abs=1e-12)
    ET, nll = error_series(x, np.eye(4) * 1e-4, True, c + np.array([0.02, 0.0, -0.01]), scale)
    assert ET == pytest.approx(np.hypot(100 * 0.02 / 2.0, 100 * 0.01 / 1.0))
    assert np.isfinite(nll)


def test_es_is_rms():
    assert es(np.array([3.0, 4.0])) == pytest.approx(np.sqrt(12.5))


def test_convergence_readings():
    T, stride = 0.01, 2.0
    n = 2000
    assert convergence(np.full(n, 3.0), T, stride).converged_final_only
    steady_bad = convergence(np.full(n, 50.0), T, stride)
    assert steady_bad.converged and steady_bad.converged_per_stride
    assert not steady_bad.converged_final_only
    growing = convergence(np.linspace(1, 90, n), T, stride)
    assert not growing.converged_per_stride and not growing.converged_final_only
    step = convergence(np.r_[np.full(n // 2, 20.0), np.full(n // 2, 90.0)], T, stride)
    assert step.converged and step.converged_per_stride  # steady again at the end
    # the filtered error is the low-passed E_T: a blip mid-run is smoothed away
    blip = convergence(np.r_[np.full(n // 2, 2.0), np.full(5, 40.0), np.full(n // 2, 2.0)],
                       T, stride)
    assert abs(blip.final_ef - 2.0) < 0.05 and blip.converged_final_only
    huge = convergence(np.full(n, 500.0), T, stride)
    assert not huge.converged and not huge.converged_per_stride
    assert not convergence(np.r_[np.ones(10), np.nan], T, stride).converged


def test_a_low_pass_that_rings_below_the_last_stride_is_not_read_as_converged():
    from legfg.metrics.slip import zero_phase_lowpass

    # a short run at a low rate whose error jumps by orders of magnitude (5 samples a
    # stride): the zero-phase low-pass rings below zero at the end, where every error of
    # the last stride is 140 %
    T, stride = 1.0, 5.0
    et = np.repeat([300, 300, 1100, 50, 130, 3500, 45, 140], 5).astype(float)
    ef = zero_phase_lowpass(et, (0.25 / stride) / (0.5 / T), 15)
    assert ef[-1] < 0 < et.min()
    r = convergence(et, T, stride)
    assert not (r.converged or r.converged_final_only or r.converged_per_stride)
    assert r.final_ef == pytest.approx(140.0)  # the last stride's mean
    # a filtered error inside the last stride's range is read as it is
    ok = np.r_[np.full(40, 30.0), 3.0 + 0.5 * np.sin(np.arange(40))]
    f = convergence(ok, T, stride).final_ef
    assert f == pytest.approx(zero_phase_lowpass(ok, (0.25 / stride) / (0.5 / T), 15)[-1])
    assert abs(f - ok[-5:].mean()) > 1e-3
    # a decaying error whose low-pass ends a little under the last stride's errors (a
    # percent or less: the filter's end, not ringing) is read as it is
    for tau in (5, 10, 20, 40):
        decay = 5 + 100 * np.exp(-np.arange(80) / tau)
        ef = zero_phase_lowpass(decay, (0.25 / stride) / (0.5 / T), 15)
        assert ef[-1] < decay[-5:].min()
        assert convergence(decay, T, stride).final_ef == ef[-1]


def test_zero_phase_lowpass_equals_scipy_sosfiltfilt():
    from scipy.signal import butter, sosfiltfilt

    from legfg.metrics.slip import zero_phase_lowpass

    rng = np.random.default_rng(3)
    for wn, n, pad in ((0.01, 800, 300), (0.003, 5000, 1000), (0.2, 100, 27)):
        x = np.cumsum(rng.normal(size=n)) + 5
        ref = sosfiltfilt(butter(4, wn, output="sos"), x, padlen=pad)
        np.testing.assert_allclose(zero_phase_lowpass(x, wn, pad), ref, rtol=1e-10, atol=1e-10)
