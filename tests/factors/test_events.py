"""legfg.factors.events"""

import gtsam
import numpy as np

from legfg.factors.events import liftoff_factor, touchdown_factor
from legfg.keys import state_key
from legfg.models import slip
from tests.factors.conftest import check_jacobians, flight_points, stance_points, values_of

N3 = gtsam.noiseModel.Isotropic.Sigma(3, 1e-3)
N4 = gtsam.noiseModel.Isotropic.Sigma(4, 1e-3)


def test_jacobians():
    rng = np.random.default_rng(2)
    for xs, xf in zip(stance_points(rng, 22), flight_points(rng)):
        check_jacobians(touchdown_factor(state_key(0), state_key(1), N3), values_of(xf, xs))
        check_jacobians(liftoff_factor(state_key(0), state_key(1), N4), values_of(xs, xf))


def test_zero_error_on_noise_free_events(truth_ds):
    tr = truth_ds.truth
    # the flight state at touchdown, propagated ballistically from the previous liftoff
    x_lo_f, _ = slip.stance_to_flight(tr["x_liftoff"][0])
    x_td_f, _ = slip.flight_predict(x_lo_f, tr["t_touchdown"][0] - tr["t_liftoff"][0])
    e = touchdown_factor(state_key(0), state_key(1), N3).unwhitenedError(
        values_of(x_td_f, tr["x_touchdown"][0]))
    np.testing.assert_allclose(e, 0.0, atol=1e-9)
    # the first flight sample after liftoff, propagated back to the liftoff
    i = np.nonzero((~tr["stance"]) & (tr["t"] > tr["t_liftoff"][0]))[0][0]
    back, _ = slip.flight_predict(tr["x"][i], tr["t_liftoff"][0] - tr["t"][i])
    e = liftoff_factor(state_key(0), state_key(1), N4).unwhitenedError(
        values_of(tr["x_liftoff"][0], back))
    np.testing.assert_allclose(e, 0.0, atol=1e-9)
