import gtsam
import numpy as np
import pytest

from legfg.factors.base import analytic_jacobians, linearize_numerically
from legfg.keys import state_key
from legfg.problems.slip_hopper import SlipHopperConfig, simulate


def values_of(*xs):
    v = gtsam.Values()
    for i, x in enumerate(xs):
        v.insert(state_key(i), np.asarray(x, dtype=float))
    return v


def check_jacobians(factor, values, atol=1e-6):
    for Ja, Jn in zip(analytic_jacobians(factor, values), linearize_numerically(factor, values)):
        np.testing.assert_allclose(Ja, Jn, atol=atol, rtol=1e-6)


def stance_points(rng, n=24):
    """Random stance states incl. near-singular ones: theta_dot ~ 0, rho ~ 1, vertical leg."""
    pts = [np.array([rng.uniform(-0.6, 0.6), rng.uniform(0.3, 2.5), rng.uniform(0.6, 1.0),
                     rng.uniform(-1.5, 1.5)]) for _ in range(n - 4)]
    pts += [np.array([0.2, 1e-7, 0.9, -0.5]), np.array([-0.3, 1.4, 1.0 - 1e-9, -1.0]),
            np.array([1e-8, 1.5, 0.85, 1e-8]), np.array([1e-9, 1e-6, 1.0, 1e-7])]
    return pts


def flight_points(rng, n=22):
    pts = [np.array([rng.uniform(-0.5, 0.5), rng.uniform(0.5, 2.5), rng.uniform(0.7, 1.5),
                     rng.uniform(-2, 2)]) for _ in range(n - 2)]
    pts += [np.array([0.0, 1.0, 1.0, 1e-9]), np.array([0.1, 1e-6, 0.95, -0.8])]  # apex, hop
    return pts


@pytest.fixture(scope="session")
def truth_ds():
    return simulate(SlipHopperConfig(k=80.0, apex_z=1.3, apex_ydot=1.6, freq_hz=300.0,
                                     n_steps=3), np.random.default_rng(0))
