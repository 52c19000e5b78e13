import os

import numpy as np
import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(autouse=True, scope="session")
def _cache_dir(tmp_path_factory):
    """Keep the dataset cache of the test session out of the user's home."""
    os.environ["LEGFG_CACHE"] = str(tmp_path_factory.mktemp("legfg-cache"))


def numeric_jacobian(f, x, eps=1e-6):
    """Central differences of f at x (x a 1-D array); f returns an array or a scalar."""
    x = np.asarray(x, dtype=float)
    cols = []
    for i in range(x.size):
        d = np.zeros_like(x)
        d[i] = eps
        cols.append((np.asarray(f(x + d)) - np.asarray(f(x - d))) / (2 * eps))
    return np.stack(cols, axis=-1)
