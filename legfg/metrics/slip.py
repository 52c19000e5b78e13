"""Seed 000 metrics: percentage errors (17)-(19), NLL (20) and the convergence criterion.

The evaluated quantities are ``c = [y_dot, z, z_dot]`` (Cartesian velocity and height, the
same in stance and flight).  Estimates in either chart are mapped to ``c`` with
:func:`legfg.models.slip.cartesian_velocity_height` and their covariance by its Jacobian.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.signal import butter, sosfilt, sosfilt_zi

from legfg.errors import InvalidDataError, InvalidParameterError
from legfg.linalg import cholesky_small
from legfg.models.slip import cartesian_velocity_height


def _whitened(e: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(e^T P^-1 e, log det P)`` for batches, through an element-wise Cholesky
    factorisation (fast for the small dimensions used here); NaN where ``P`` is not
    positive definite."""
    e = np.asarray(e, dtype=float)
    P = np.asarray(P, dtype=float)
    d = e.shape[-1] if e.ndim else 0
    if d < 1 or P.shape[-2:] != (d, d):
        raise InvalidDataError(f"an error of shape {e.shape} needs covariances of shape "
                               f"(..., {d}, {d}), got {P.shape}", field="P")
    try:
        np.broadcast_shapes(e.shape[:-1], P.shape[:-2])
    except ValueError:
        raise InvalidDataError(f"batch shapes differ: errors {e.shape[:-1]}, covariances "
                               f"{P.shape[:-2]}", field="P") from None
    L = cholesky_small(P)
    y = [None] * d
    logdet = np.zeros(e.shape[:-1])
    with np.errstate(invalid="ignore", divide="ignore"):
        for i in range(d):
            y[i] = (e[..., i] - sum((L[i][m] * y[m] for m in range(i)), 0.0)) / L[i][i]
            logdet = logdet + 2.0 * np.log(L[i][i])
        return sum(yi**2 for yi in y), logdet


def nll_gaussian(e: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Eq. (20): ``-log N(e; 0, P) = 1/2 e^T P^-1 e + 1/2 log det(2 pi P)`` (batched);
    ``inf`` where ``P`` is not positive definite."""
    m2, logdet = _whitened(e, P)
    d = np.shape(e)[-1]
    with np.errstate(invalid="ignore"):
        out = 0.5 * m2 + 0.5 * (logdet + d * np.log(2 * np.pi))
    return np.where(np.isfinite(out), out, np.inf)


def nees(x_hat: np.ndarray, P_hat: np.ndarray, x_true: np.ndarray) -> np.ndarray:
    """Normalised estimation error squared ``(x - x_hat)^T P^-1 (x - x_hat)`` (batched);
    ``inf`` where ``P`` is not positive definite.  For a consistent estimator it is
    chi-square distributed with ``dim x`` degrees of freedom."""
    m2, _ = _whitened(np.asarray(x_true, dtype=float) - x_hat, P_hat)
    return np.where(np.isfinite(m2), m2, np.inf)


def nees_band(dim: int, runs: int, p: float = 0.95) -> tuple[float, float]:
    """Two-sided ``p`` acceptance interval of the NEES averaged over ``runs`` independent
    runs: ``runs * mean`` is chi-square with ``dim * runs`` degrees of freedom."""
    from scipy.stats import chi2

    from legfg.validation import check_number

    check_number(dim, "dim", integer=True)
    check_number(runs, "runs", integer=True)
    check_number(p, "p")
    if dim < 1 or runs < 1 or not 0 < p < 1:
        raise InvalidParameterError(f"need dim, runs >= 1 and 0 < p < 1, got {dim}, {runs}, "
                                    f"{p}", field="nees_band")
    a = (1 - p) / 2
    return (float(chi2.ppf(a, dim * runs) / runs), float(chi2.ppf(1 - a, dim * runs) / runs))


def error_series(x_hat: np.ndarray, P_hat: np.ndarray, stance: np.ndarray, c_true: np.ndarray,
                 c_scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample total error E_T (eqs. (17)-(18), in %) and NLL (eq. (20)) of estimates.

    ``x_hat (..., 4)``, ``P_hat (..., 4, 4)`` in the chart given by ``stance``; ``c_true
    (..., 3)`` the true ``[y_dot, z, z_dot]``; ``c_scale (..., 3)`` the per-run ``max |c|``.
    """
    c, J = cartesian_velocity_height(x_hat, stance)
    if np.any(stance):
        Pc = J @ P_hat @ np.swapaxes(J, -1, -2)
    else:  # flight states are Cartesian: J selects [y_dot, z, z_dot]
        Pc = np.asarray(P_hat)[..., 1:, 1:]
    e = c_true - c
    ET = np.sqrt(np.sum((100.0 * e / c_scale) ** 2, axis=-1))
    return ET, nll_gaussian(e, Pc)


def es(ET: np.ndarray) -> float:
    """Eq. (19): RMS of E_T over the evaluated samples (``inf`` if one is infinite: a run
    whose estimate diverged)."""
    ET = np.asarray(ET, dtype=float)
    if ET.size == 0:
        raise InvalidDataError("no samples to evaluate", field="E_T")
    if np.isnan(ET).any():
        raise InvalidDataError(f"NaN error at sample {int(np.flatnonzero(np.isnan(ET))[0])}",
                               field="E_T")
    return float(np.sqrt(np.mean(ET**2)))


@lru_cache(maxsize=4096)
def _butter_sos(wn: float) -> tuple[np.ndarray, np.ndarray]:
    sos = butter(4, wn, output="sos")
    return sos, sosfilt_zi(sos)


def zero_phase_lowpass(x: np.ndarray, wn: float, padlen: int) -> np.ndarray:
    """4th-order Butterworth forward-backward filter with odd padding: what
    ``scipy.signal.sosfiltfilt(butter(4, wn, output='sos'), x, padlen=padlen)`` computes,
    with the filter design and its initial state cached per cutoff (a sweep evaluates the
    same run under eight estimators)."""
    sos, zi = _butter_sos(float(wn))
    ext = np.concatenate([2 * x[0] - x[padlen:0:-1], x, 2 * x[-1] - x[-2 : -padlen - 2 : -1]])
    y = sosfilt(sos, ext, zi=zi * ext[0])[0]
    y = sosfilt(sos, y[::-1], zi=zi * y[-1])[0]
    return y[::-1][padlen : ext.size - padlen]


@dataclass(frozen=True)
class ConvergenceResult:
    """The three readings of seed 000's convergence criterion (see :func:`convergence`)."""

    final_ef: float
    converged: bool  # primary, the criterion as printed: clause (1) or clause (2) per sample
    converged_final_only: bool  # clause (1) alone: E_F[n_f] < 5
    converged_per_stride: bool  # clause (2) over the last stride instead of one sample


def convergence(ET: np.ndarray, T: float, stride_period: float, abs_tol: float = 5.0,
                rel_tol: float = 0.05, cap: float = 100.0) -> ConvergenceResult:
    """Seed 000's convergence test on the low-passed error ``E_F``.

    ``E_F`` is ``E_T`` through a 4th-order zero-phase Butterworth low-pass (``sosfiltfilt``)
    with cutoff a quarter of the stride frequency (odd padding over three strides at the
    ends).  A run converged if (1) ``E_F[n_f] < 5``, or (2) ``E_F[n_f] < 100`` and
    ``|E_F[n_f-1] - E_F[n_f-2]| / E_F[n_f] < 0.05`` ("the filtered error reached steady
    state").  The primary reading is that formula as printed; since consecutive samples of a
    low-passed signal barely differ at high rates, two stricter readings are reported too:
    clause (1) alone, and clause (2) comparing ``E_F[n_f]`` with its value one stride earlier.
    Non-converged runs are left out of the average errors, as in seed 000.

    A low-pass of a run whose error fell by orders of magnitude can ring at the run's end
    (below zero, even, on a run that ends at 140 %).  Where ``E_F[n_f]`` is below every
    ``E_T`` of the last stride by more than ``rel_tol`` of the smallest, it is not a
    reading of the error there, and the test reads the error's mean over a stride instead
    (the causal running mean, at every sample; both clauses).  A low-pass above the last
    stride's errors is read as it is."""
    from legfg.validation import check_number

    check_number(T, "T", lambda v: v > 0, "must be > 0")
    check_number(stride_period, "stride_period", lambda v: v > 0, "must be > 0")
    ET = np.asarray(ET, dtype=float)
    if ET.ndim != 1 or ET.size == 0:
        raise InvalidDataError(f"need a 1-D series of at least one sample, got shape "
                               f"{ET.shape}", field="E_T")
    if not np.isfinite(ET).all():
        return ConvergenceResult(float("inf"), False, False, False)
    n_stride = max(1, int(round(stride_period / T)))
    wn = (0.25 / stride_period) / (0.5 / T)
    if ET.size > 3 * 12 and 0 < wn < 1:
        # pad with an odd extension of three strides: the default pad (27 samples) is far
        # shorter than the filter's response and bends E_F at the end of the run
        EF = zero_phase_lowpass(ET, wn, min(ET.size - 1, 3 * n_stride))
    else:
        EF = ET
    floor = float(ET[-n_stride:].min())
    if EF[-1] < floor - rel_tol * abs(floor):  # rung below the last stride (not rounding)
        c = np.cumsum(np.r_[0.0, ET])
        end = np.arange(1, ET.size + 1)
        start = np.maximum(end - n_stride, 0)
        EF = (c[end] - c[start]) / (end - start)
    f = float(EF[-1])
    c1 = f < abs_tol
    def steady(a: float, b: float) -> bool:  # |a - b| / |f| < rel_tol (f = 0: a == b)
        return abs(a - b) < rel_tol * abs(f) if f else a == b

    stride_ok = EF.size > n_stride and steady(f, float(EF[-1 - n_stride]))
    sample_ok = EF.size > 2 and steady(float(EF[-2]), float(EF[-3]))
    return ConvergenceResult(
        f,
        bool(c1 or (f < cap and sample_ok)),
        bool(c1),
        bool(c1 or (f < cap and stride_ok)),
    )
