"""Touchdown and liftoff: the change of chart between flight and stance at the event time.

Touchdown (flight ``x_f`` -> stance ``x_s``): the stance state's own leg angle fixes the new
foot point, so the error has three components,
``e = flight_to_stance(x_f, theta_s)[1:] - x_s[1:]`` (theta_dot, rho, rho_dot); the leg
angle itself is measured by a :func:`legfg.factors.measurement.state_factor`.
Liftoff (stance ``x_s`` -> flight ``x_f``, ``y`` relative to the foot):
``e = stance_to_flight(x_s) - x_f``.

The event *conditions* at the event's time (their sigmas:
:func:`legfg.models.slip.event_condition_sigma`): at touchdown
the leg is at its rest length (``rho = rho_r``, a
:func:`legfg.factors.measurement.state_factor` on the stance state), and at liftoff the leg's
axial force vanishes, :func:`liftoff_force_factor`.  Both hold exactly in the SLIP model
(the simulator's event functions), so with a known event time they are information about
the state, and at liftoff about the leg's spring and damping constants, that no sensor
reading carries.
"""

from __future__ import annotations

import gtsam
import numpy as np

from legfg.errors import InvalidParameterError
from legfg.factors.base import custom_factor
from legfg.factors.stance import leg_parameters
from legfg.models import slip

_SEL = np.eye(4)[1:]


def touchdown_factor(key_flight: int, key_stance: int,
                     noise: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """Flight state at touchdown and the stance state that follows (3-dim error)."""

    def residual(xs):
        xf, xs_ = xs
        out, Jx, Jth = slip.flight_to_stance(xf, xs_[0])
        Js = -_SEL.copy()
        Js[:, 0] += Jth[1:]
        return out[1:] - xs_[1:], [Jx[1:], Js]

    return custom_factor(noise, [key_flight, key_stance], residual)


def liftoff_factor(key_stance: int, key_flight: int,
                   noise: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """Stance state at liftoff and the flight state that follows (4-dim error)."""

    def residual(xs):
        out, J = slip.stance_to_flight(xs[0])
        return out - xs[1], [J, -np.eye(4)]

    return custom_factor(noise, [key_stance, key_flight], residual)


def liftoff_force_factor(key_stance: int, noise: gtsam.noiseModel.Base, rho_lo: float,
                         k: float | None = None, c: float = 0.0,
                         key_params: int | None = None) -> gtsam.CustomFactor:
    """The leg's axial force at the liftoff stance state is zero:
    ``e = leg_force(x_s, k, c, rho_lo) = k (rho_lo - rho) - c rho_dot`` (1-dim,
    :func:`legfg.models.slip.liftoff_condition`), the condition at which the SLIP stance
    ends (per unit weight; ``rho_lo`` the extending half's rest length).  With
    ``key_params`` the leg is the variable ``[log k, c]`` (see
    :func:`legfg.factors.stance.leg_parameters`) and ``k``, ``c`` are not used; otherwise
    ``k`` and ``c`` are fixed."""
    rho_lo = float(rho_lo)
    if key_params is None:
        if k is None or not k > 0:
            raise InvalidParameterError(f"must be > 0 without key_params, got {k!r}",
                                        field="k")
        k0, c0 = float(k), float(c)

        def residual(xs):
            e, Jx, _, _ = slip.liftoff_condition(xs[0], k0, c0, rho_lo)
            return np.array([e]), [Jx[None, :]]

        return custom_factor(noise, [key_stance], residual)

    def residual_params(xs):
        x, p = xs
        kk, cc = leg_parameters(p)
        e, Jx, Jp, _ = slip.liftoff_condition(x, kk, cc, rho_lo, log_k=True)
        return np.array([e]), [Jx[None, :], Jp[None, :]]

    return custom_factor(noise, [key_stance, key_params], residual_params)
