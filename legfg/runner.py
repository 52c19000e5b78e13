"""``legfg.run``: the only estimation loop."""

from __future__ import annotations

import time

import numpy as np

from legfg.errors import InvalidDataError
from legfg.types import Dataset, Estimator, GaussianEstimate, RunResult


def run(estimator: Estimator, dataset: Dataset, prior: GaussianEstimate | None = None) -> RunResult:
    """Reset ``estimator`` to ``prior`` (default: ``dataset.meta["prior"]``) and feed it every
    frame of ``dataset`` in time order.  Returns the estimates and per-frame wall times."""
    if prior is None:
        prior = dataset.meta.get("prior")
    if prior is None:
        raise InvalidDataError("no prior given and the dataset defines none", field="prior")
    estimator.reset(prior)
    estimates: list[GaussianEstimate] = []
    index: list[int] = []
    frames = dataset.frames
    wall = np.empty(len(frames))
    clock = time.perf_counter
    for i, frame in enumerate(frames):
        t0 = clock()
        est = estimator.step(frame)
        wall[i] = clock() - t0
        if est is not None:
            estimates.append(est)
            index.append(i)
    stats = dict(getattr(estimator, "stats", {}) or {})
    return RunResult(estimates, np.asarray(index, dtype=int), wall, stats)
