"""Touchdown and liftoff: the change of chart between flight and stance at the event time.

Touchdown (flight ``x_f`` -> stance ``x_s``): the stance state's own leg angle fixes the new
foot point, so the error has three components,
``e = flight_to_stance(x_f, theta_s)[1:] - x_s[1:]`` (theta_dot, rho, rho_dot); the leg
angle itself is measured by a :func:`legfg.factors.measurement.state_factor`.
Liftoff (stance ``x_s`` -> flight ``x_f``, ``y`` relative to the foot):
``e = stance_to_flight(x_s) - x_f``.
"""

from __future__ import annotations

import gtsam
import numpy as np

from legfg.factors.base import custom_factor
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
