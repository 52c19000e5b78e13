"""Stance transition between consecutive stance states: ``e = g(x_i, dt) - x_j`` with ``g``
the AAM (seed 000 eqs. (7)-(15), damped extension) or the CAM (eq. (6)), the same
functions the EKF uses.  The rest length is ``rho_r`` while compressing (``rho_dot_i < 0``)
and ``rho_lo`` after, as in :func:`legfg.models.slip.rest_length` (with
``rho_lo != rho_r`` the transition jumps at ``rho_dot_i = 0``, the bottom of the stance)."""

from __future__ import annotations

import gtsam
import numpy as np

from legfg.errors import InvalidParameterError
from legfg.factors.base import custom_factor
from legfg.models import slip

_MINUS_I = -np.eye(4)
MODELS = {"AAM": slip.aam_predict, "CAM": slip.cam_predict, "RK4": slip.rk4_predict}
PARAM_MODELS = ("AAM", "RK4")  # with a parameter Jacobian


def stance_factor(key_i: int, key_j: int, dt: float, k: float,
                  noise: gtsam.noiseModel.Base, model: str = "AAM", c: float = 0.0,
                  rho_r: float = 1.0, rho_lo: float | None = None,
                  key_bias: int | None = None, T: float = 1.0,
                  key_params: int | None = None,
                  bias_affine: bool = False,
                  bias_power: np.ndarray | None = None,
                  bias_tau: float | None = None) -> gtsam.CustomFactor:
    """Stance state ``[theta, theta_dot, rho, rho_dot]`` at ``key_i`` to ``key_j``.

    With ``key_bias``, a 4-vector variable ``b`` of model error per period ``T`` is added to
    the prediction: ``e = g(x_i, dt) + (dt / T) b - x_j`` (the model's error is a smooth
    function of the state, nearly constant over part of a stance; see
    :func:`legfg.filters.slip_ekf.calibrate_model_error`).  With ``bias_affine``, the rate is
    an affine function of the leg's length and radial velocity at ``x_i``: the variable is
    the 12-vector ``[b, s_rho, s_rhodot]`` and ``e = g(x_i, dt) + (dt / T) (b + (rho_i -
    rho_r) s_rho + rho_dot_i s_rhodot) - x_j`` (see :func:`legfg.models.slip.bias_rate`).
    With ``bias_tau`` (the time from the stance's touchdown to ``x_i``), the rate is a trend
    in time, the variable the 8-vector ``[b, s]`` and ``e = g(x_i, dt) + (dt / T) (b +
    bias_tau s) - x_j``: linear in the variable, so no Jacobian in ``x_i``.
    ``bias_power`` (a 4-vector ``p``) scales component ``m`` of the term by ``(dt /
    T)^p_m`` instead of ``dt / T``: a model's one-step error grows as a power of the step
    (the CAM's: 3 in positions, 2 in velocities), which matters at the partial steps next to
    touchdown and liftoff.

    With ``key_params`` (AAM or RK4), the leg's spring and damping constants are a variable
    ``[log k, c]`` (see :func:`leg_parameters`); the argument ``c`` is not used and ``k``
    only as the nominal value (RK4 fixes its sub-step count from it): the factor's keys
    are ``[key_i, key_j, (key_bias), key_params]``."""
    if model not in MODELS:
        raise InvalidParameterError(f"unknown stance model {model!r}", field="model")
    if not (np.isfinite(k) and k > 0):
        raise InvalidParameterError(f"must be > 0, got {k!r}", field="k")
    fn = MODELS[model]
    dt, rho_lo = float(dt), rho_r if rho_lo is None else rho_lo
    if key_bias is None and (bias_affine or bias_power is not None or bias_tau is not None):
        raise InvalidParameterError("bias_affine / bias_power / bias_tau need a model-error "
                                    "variable", field="key_bias")
    if bias_tau is not None and (bias_affine or not np.isfinite(bias_tau)):
        raise InvalidParameterError(f"a finite time, and not with bias_affine, got "
                                    f"{bias_tau!r}", field="bias_tau")
    if key_params is not None:
        if model not in PARAM_MODELS:
            raise InvalidParameterError(f"parameter variables need one of {PARAM_MODELS}",
                                        field="model")
        return _stance_with_params(fn, key_i, key_j, dt, noise, rho_r, rho_lo, key_bias,
                                   float(T), key_params, float(k), bias_affine, bias_power,
                                   bias_tau)

    def residual(xs):
        x = xs[0]
        pred, F = fn(x, dt, k, c, rho_r, rho_lo)
        return pred - xs[1], [F, _MINUS_I]

    if key_bias is None:
        return custom_factor(noise, [key_i, key_j], residual)
    S = _bias_map(dt, float(T), bias_power)

    def residual_b(xs):
        x = xs[0]
        pred, F = fn(x, dt, k, c, rho_r, rho_lo)
        return pred + S @ xs[2] - xs[1], [F, _MINUS_I, S]

    def residual_affine(xs):
        x = xs[0]
        pred, F = fn(x, dt, k, c, rho_r, rho_lo)
        r, Jx, Jb = slip.bias_rate(xs[2], x, rho_r, True)
        return pred + S @ r - xs[1], [F + S @ Jx, _MINUS_I, S @ Jb]

    if bias_affine:
        return custom_factor(noise, [key_i, key_j, key_bias], residual_affine)
    if bias_tau is not None:
        ST = np.hstack([S, float(bias_tau) * S])

        def residual_trend(xs):
            pred, F = fn(xs[0], dt, k, c, rho_r, rho_lo)
            return pred + ST @ xs[2] - xs[1], [F, _MINUS_I, ST]

        return custom_factor(noise, [key_i, key_j, key_bias], residual_trend)

    return custom_factor(noise, [key_i, key_j, key_bias], residual_b)


def _bias_map(dt: float, T: float, power) -> np.ndarray:
    """The diagonal map of a model-error rate into a step of ``dt``
    (:func:`legfg.models.slip.bias_step_scale` on the diagonal)."""
    s = slip.bias_step_scale(dt, T, power)
    return s * np.eye(4) if np.ndim(s) == 0 else np.diag(s)


def leg_parameters(v: np.ndarray) -> tuple[float, float]:
    """``(k, c)`` from a parameter variable ``[log k, c]``: the log keeps the spring
    constant positive and makes a Gaussian on it a relative error (a 20 % miscalibration is
    a sigma of ~0.18 on log k, whatever k)."""
    return float(np.exp(v[0])), float(v[1])


def _stance_with_params(fn, key_i, key_j, dt, noise, rho_r, rho_lo, key_bias, T, key_params,
                        k_nom, bias_affine=False, bias_power=None, bias_tau=None):
    S = _bias_map(dt, T, bias_power)

    # RK4: the sub-step count fixed from the nominal k, so that the map is smooth in the
    # estimated k (and equal to the fixed-parameter factor's at the nominal)
    kw = {} if fn is not slip.rk4_predict else {"substeps": slip.rk4_substeps(dt, k_nom)}

    def predict(xs):
        x, par = xs[0], xs[-1]
        k, c = leg_parameters(par)
        # (an over-damped leg estimate raises FloatingPointError: a divergence the
        # smoother recovers from)
        pred, F, Jp = fn(x, dt, k, c, rho_r, rho_lo, params=True, **kw)
        # d/d log k = k d/dk
        return pred, F, np.column_stack([k * Jp[:, 0], Jp[:, 1]])

    if key_bias is None:
        def residual(xs):
            pred, F, Jq = predict(xs)
            return pred - xs[1], [F, _MINUS_I, Jq]

        return custom_factor(noise, [key_i, key_j, key_params], residual)

    def residual_b(xs):
        pred, F, Jq = predict(xs)
        r, Jx, Jb = slip.bias_rate(xs[2], xs[0], rho_r, bias_affine, bias_tau)
        return pred + S @ r - xs[1], [F + S @ Jx, _MINUS_I, S @ Jb, Jq]

    return custom_factor(noise, [key_i, key_j, key_bias, key_params], residual_b)
