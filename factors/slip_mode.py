"""Slip-mode switch factors: a reading whose noise model depends on a discrete mode
(no slip / slip), as a max-mixture (Olson & Agarwal 2013) inside an ordinary continuous
factor graph.

The reading's residual ``r(x)`` is distributed, per mode ``c``, as ``N(mu_c, Sigma_c)``
with prior weight ``w_c``.  The factor's negative log-likelihood is that of the most
likely component at the current estimate,

    min_c  0.5 |L_c^-1 (r - mu_c)|^2 + kappa_c,   kappa_c = -log w_c + 0.5 log det Sigma_c,

so each linearisation picks a mode, and a fixed-lag smoother re-picks it as the estimate
moves (no discrete variables, no mode combinatorics: the per-update cost is a continuous
smoother's).  The error vector is ``[L_c^-1 (r - mu_c), sqrt(2 (kappa_c - kappa_min))]``
on a unit noise model: its squared norm is twice the NLL above up to a constant, and the
last entry carries the component's normalisation (``HybridNonlinearFactor`` adds the same
constants; here they must be explicit).  :func:`responsibilities` gives the mode posterior
of one reading; :class:`ModeFilter` runs the Markov prior over successive readings.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import gtsam
import numpy as np

from legfg.errors import InvalidParameterError
from legfg.factors.base import custom_factor


@dataclass(frozen=True)
class Component:
    """One mode's residual distribution ``N(mean, cov)``."""

    mean: np.ndarray
    cov: np.ndarray

    def __post_init__(self) -> None:
        cov = np.atleast_2d(np.asarray(self.cov, dtype=float))
        mean = np.atleast_1d(np.asarray(self.mean, dtype=float))
        if cov.shape != (mean.size, mean.size) or not np.isfinite(cov).all():
            raise InvalidParameterError("a component needs a finite (d, d) covariance for "
                                        "its (d,) mean", field="cov")
        try:
            L = np.linalg.cholesky(cov)
        except np.linalg.LinAlgError:
            raise InvalidParameterError("must be positive definite", field="cov") from None
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "cov", cov)
        object.__setattr__(self, "_Linv", np.linalg.inv(L))
        object.__setattr__(self, "_half_logdet", float(np.log(np.diag(L)).sum()))

    def whiten(self, r: np.ndarray) -> np.ndarray:
        return self._Linv @ (r - self.mean)

    def whiten_jacobian(self, r: np.ndarray, J: np.ndarray) -> np.ndarray:
        """The whitened error's Jacobian, from the residual's ``J`` at ``r``."""
        return self._Linv @ J

    def nll(self, r: np.ndarray) -> float:
        """``-log N(r; mean, cov)`` without the ``(d/2) log 2 pi``."""
        e = self.whiten(r)
        return 0.5 * float(e @ e) + self._half_logdet


class OneSidedComponent(Component):
    """A component whose coordinate ``axis`` is a split normal: spread ``sqrt(cov[axis,
    axis])`` above ``mean[axis]`` and ``sigma_below`` below it (a reading that can only
    err one way, as slipping wheels' encoders over-report: with a narrow ``sigma_below``
    the component cannot explain an error the other way).  ``cov`` must be diagonal.
    The density stays normalised: that coordinate's ``log sigma`` becomes ``log((sigma +
    sigma_below) / 2)``."""

    def __init__(self, mean, cov, axis: int, sigma_below: float):
        super().__init__(mean, cov)
        c = self.cov
        if not np.allclose(c, np.diag(np.diag(c))):
            raise InvalidParameterError("a one-sided component needs a diagonal covariance",
                                        field="cov")
        if not (0 <= axis < self.mean.size) or not (np.isfinite(sigma_below)
                                                     and sigma_below > 0):
            raise InvalidParameterError(f"need 0 <= axis < {self.mean.size} and "
                                        f"sigma_below > 0", field="sigma_below")
        above = float(np.sqrt(c[axis, axis]))
        inv_above = 1.0 / np.sqrt(np.diag(c))  # the whitening scales above and below
        inv_below = inv_above.copy()
        inv_below[axis] = 1.0 / sigma_below
        for name, v in (("axis", int(axis)), ("sigma_below", float(sigma_below)),
                        ("_inv_above", inv_above), ("_inv_below", inv_below),
                        ("_half_logdet", self._half_logdet + np.log(
                            0.5 * (above + float(sigma_below))) - np.log(above))):
            object.__setattr__(self, name, v)  # (a frozen dataclass)

    def _scale(self, r: np.ndarray) -> np.ndarray:
        return self._inv_below if r[self.axis] < self.mean[self.axis] else self._inv_above

    def whiten(self, r: np.ndarray) -> np.ndarray:
        return self._scale(r) * (r - self.mean)

    def whiten_jacobian(self, r: np.ndarray, J: np.ndarray) -> np.ndarray:
        return self._scale(r)[:, None] * J


def _check_weights(weights, n: int) -> np.ndarray:
    w = np.asarray(weights, dtype=float)
    if w.shape != (n,) or not np.isfinite(w).all() or (w <= 0).any():
        raise InvalidParameterError(f"need {n} positive mode weights, got {weights!r}",
                                    field="weights")
    return w / w.sum()


def component_nll(r: np.ndarray, components: Sequence[Component], weights) -> np.ndarray:
    """Each mode's ``-log (w_c N(r; mu_c, Sigma_c))`` (up to a shared constant)."""
    w = _check_weights(weights, len(components))
    return np.array([c.nll(r) - np.log(wc) for c, wc in zip(components, w)])


def responsibilities(r: np.ndarray, components: Sequence[Component], weights) -> np.ndarray:
    """The mode posterior of one reading: ``P(c | r)``."""
    nll = component_nll(r, components, weights)
    p = np.exp(-(nll - nll.min()))
    return p / p.sum()


def max_mixture_factor(keys: Sequence[int],
                       residual: Callable[[list], tuple[np.ndarray, list]],
                       components: Sequence[Component], weights,
                       kinds: Sequence[str] | None = None) -> gtsam.CustomFactor:
    """A gtsam factor over ``keys`` whose reading ``residual(xs) -> (r, [dr/dx_i])``
    follows the max-mixture of ``components`` with prior ``weights`` (see the module
    docstring).  ``kinds``: the variables' kinds (:func:`legfg.factors.base.custom_factor`;
    e.g. a pose and a foothold, ``["pose3", "vector"]``)."""
    comps = list(components)
    w = _check_weights(weights, len(comps))
    d = comps[0].mean.size
    if any(c.mean.size != d for c in comps):
        raise InvalidParameterError("all components need the same dimension",
                                    field="components")
    kappa = np.array([c._half_logdet - np.log(wc) for c, wc in zip(comps, w)])
    kmin = kappa.min()

    def error(xs):
        r, J = residual(xs)
        nll = [c.nll(r) - np.log(wc) for c, wc in zip(comps, w)]
        j = int(np.argmin(nll))
        c = comps[j]
        e = np.append(c.whiten(r), np.sqrt(2.0 * (kappa[j] - kmin)))
        return e, [np.vstack([c.whiten_jacobian(r, Ji), np.zeros((1, Ji.shape[1]))])
                   for Ji in J]

    return custom_factor(gtsam.noiseModel.Unit.Create(d + 1), keys, error, kinds)


class ModeFilter:
    """Forward filtering of the mode over successive readings: a Markov prior
    (``transition[i, j] = P(mode j | mode i)``) times each reading's component
    likelihoods.  ``prior()`` is the predicted mode distribution for the next reading
    (what a new max-mixture factor's weights should be), ``update(r, components)`` the
    filtered posterior after it."""

    def __init__(self, transition, p0):
        self.M = np.asarray(transition, dtype=float)
        self.p = np.asarray(p0, dtype=float)

    def prior(self) -> np.ndarray:
        return self.p @ self.M

    def update(self, r: np.ndarray, components: Sequence[Component]) -> np.ndarray:
        prior = np.maximum(self.prior(), 1e-12)
        self.p = responsibilities(r, components, prior)
        return self.p
