"""legfg.factors.measurement"""

import gtsam
import numpy as np
import pytest

from legfg.factors.measurement import state_factor, time_of_flight_factor
from legfg.keys import state_key
from legfg.models import slip
from tests.factors.conftest import check_jacobians, flight_points, stance_points, values_of


@pytest.mark.parametrize("comps", [slip.OSM, slip.RSM, (2,)])
def test_state_factor(comps, truth_ds):
    rng = np.random.default_rng(3)
    noise = gtsam.noiseModel.Isotropic.Sigma(len(comps), 0.01)
    for x in stance_points(rng):
        f = state_factor(state_key(0), comps, x[list(comps)] + 0.01, noise)
        check_jacobians(f, values_of(x))
        assert f.error(values_of(x)) == pytest.approx(0.5 * len(comps))
    x = truth_ds.truth["x_touchdown"][0]
    f = state_factor(state_key(0), comps, x[list(comps)], noise)
    assert f.error(values_of(x)) == 0.0


def test_time_of_flight_factor(truth_ds):
    rng = np.random.default_rng(4)
    noise = gtsam.noiseModel.Isotropic.Sigma(1, 0.01)
    for xs, xf in zip(stance_points(rng, 22), flight_points(rng)):
        xf = xf.copy()
        xf[2] = xs[2] * np.cos(xs[0]) - rng.uniform(0.0, 0.1)  # a reachable liftoff height
        check_jacobians(time_of_flight_factor(state_key(0), state_key(1), 1.0, noise),
                        values_of(xf, xs))
    for xs, xf in zip(stance_points(rng, 22), flight_points(rng)):
        # no ballistic flight from this liftoff height reaches the touchdown state: the
        # prediction's odd continuation, finite, with its Jacobians
        xf = xf.copy()
        th, thd, r, rd = xs
        zd = rd * np.cos(th) - r * thd * np.sin(th)
        xf[2] = r * np.cos(th) + 0.5 * zd**2 + rng.uniform(0.01, 0.2)
        f = time_of_flight_factor(state_key(0), state_key(1), 1.0, noise)
        assert np.isfinite(f.error(values_of(xf, xs)))
        check_jacobians(f, values_of(xf, xs))
    tr = truth_ds.truth
    x_lo_f, _ = slip.stance_to_flight(tr["x_liftoff"][0])
    f = time_of_flight_factor(state_key(0), state_key(1), tr["t_flight"][0], noise)
    np.testing.assert_allclose(f.unwhitenedError(values_of(x_lo_f, tr["x_touchdown"][0])), 0,
                               atol=1e-9)
