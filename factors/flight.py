"""Ballistic flight transition, seed 000 eq. (5): ``e = flight(x_i, dt) - x_j`` (exact)."""

from __future__ import annotations

import gtsam
import numpy as np

from legfg.factors.base import custom_factor
from legfg.models import slip

_MINUS_I = -np.eye(4)


def flight_factor(key_i: int, key_j: int, dt: float,
                  noise: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """Flight state ``[y, y_dot, z, z_dot]`` at ``key_i`` propagated over ``dt`` to ``key_j``.

    One factor may bridge a whole flight (liftoff to touchdown) where no measurement falls
    inside it: the model is exact over any ``dt``."""
    dt = float(dt)

    def residual(xs):
        pred, F = slip.flight_predict(xs[0], dt)
        return pred - xs[1], [F, _MINUS_I]

    return custom_factor(noise, [key_i, key_j], residual)
