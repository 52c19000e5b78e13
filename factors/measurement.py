"""Sensor factors of seed 000: state components (OSM: all four; RSM: theta, theta_dot; ESM:
the leg length at touchdown) and the time of flight (ESMt)."""

from __future__ import annotations

from collections.abc import Sequence

import gtsam
import numpy as np

from legfg.factors.base import custom_factor
from legfg.models import slip


def state_factor(key: int, components: Sequence[int], z: np.ndarray,
                 noise: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """``e = H x - z`` for the stance-state ``components`` (``slip.OSM``, ``slip.RSM``, ...)."""
    comps = tuple(int(c) for c in components)
    z = np.asarray(z, dtype=float).reshape(len(comps))

    def residual(xs):
        h, H = slip.state_measurement(xs[0], comps)
        return h - z, [H]

    return custom_factor(noise, [key], residual)


def time_of_flight_factor(key_liftoff_flight: int, key_touchdown_stance: int, t_flight: float,
                          noise: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """Time of flight between the flight state at liftoff (whose height is ``z_lo``) and the
    stance state at the following touchdown: ``e = t_f(x_td, z_lo) - t_flight``; where
    no ballistic flight from ``z_lo`` reaches ``x_td`` the prediction is continued
    (``slip.time_of_flight(..., extend=True)``: the square root as an odd function), so
    that the error stays finite and pulls the states towards a flight that does."""
    t_flight = float(t_flight)

    def residual(xs):
        x_lo, x_td = xs
        tf, J_td, J_zlo = slip.time_of_flight(x_td, x_lo[2], extend=True)
        J_lo = np.zeros((1, 4))
        J_lo[0, 2] = J_zlo
        return np.array([tf - t_flight]), [J_lo, J_td[None, :]]

    return custom_factor(noise, [key_liftoff_flight, key_touchdown_stance], residual)
