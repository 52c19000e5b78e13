"""legfg.factors.flight"""

import gtsam
import numpy as np

from legfg.factors.flight import flight_factor
from legfg.keys import state_key
from tests.factors.conftest import check_jacobians, flight_points, values_of

NOISE = gtsam.noiseModel.Isotropic.Sigma(4, 1e-3)


def test_jacobians():
    rng = np.random.default_rng(0)
    for x in flight_points(rng):
        for dt in (0.003, 0.03, 0.9):
            f = flight_factor(state_key(0), state_key(1), dt, NOISE)
            check_jacobians(f, values_of(x, x + rng.normal(size=4) * 0.1))


def test_zero_error_on_noise_free_flight(truth_ds):
    tr = truth_ds.truth
    fl = np.nonzero(~tr["stance"])[0]
    n_lo = np.searchsorted(tr["t_liftoff"], tr["t"])
    a = fl[0]
    b = fl[fl > a][np.searchsorted(fl[fl > a], a) + 40]  # same flight, 40 samples later
    assert n_lo[a] == n_lo[b]
    f = flight_factor(state_key(0), state_key(1), tr["t"][b] - tr["t"][a], NOISE)
    e = f.unwhitenedError(values_of(tr["x"][a], tr["x"][b]))
    np.testing.assert_allclose(e, 0.0, atol=1e-10)
