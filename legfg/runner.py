"""``legfg.run``: the only estimation loop."""

from __future__ import annotations

import time

import numpy as np

from legfg.errors import InvalidDataError, InvalidParameterError
from legfg.types import Dataset, Estimator, GaussianEstimate, RunResult
from legfg.validation import Problem, frame_problem

ON_INVALID = ("raise", "skip")


def run(estimator: Estimator, dataset: Dataset, prior: GaussianEstimate | None = None,
        on_invalid: str = "raise") -> RunResult:
    """Reset ``estimator`` to ``prior`` (default: ``dataset.meta["prior"]``) and feed it every
    frame of ``dataset`` in time order.  Returns the estimates and per-frame wall times.

    on_invalid : "raise" (default): the first invalid frame raises its
        :class:`~legfg.errors.InvalidDataError` (frame index and field) -- for a
        non-strict dataset the first of its ``problems`` (out-of-order events included),
        before any frame is processed.  "skip": invalid
        frames -- those :func:`legfg.validation.frame_problem` rejects (a non-strict
        dataset's frames are checked one by one against the last accepted time) and
        those the estimator rejects with an ``InvalidDataError`` (an estimator must reject a
        frame before changing its state) -- are skipped and listed in
        ``stats["skipped"]`` as ``(index, field, message)``, with their count in
        ``stats["n_skipped"]``.
    """
    if on_invalid not in ON_INVALID:
        raise InvalidParameterError(f"must be one of {ON_INVALID}, got {on_invalid!r}",
                                    field="on_invalid")
    if prior is None:
        prior = dataset.meta.get("prior")
    if prior is None:
        raise InvalidDataError("no prior given and the dataset defines none", field="prior")
    frames = dataset.frames
    check = not (dataset.strict and frames.strict)  # a strict dataset is valid as a whole
    skip = on_invalid == "skip"
    if check and not skip and dataset.problems:
        raise dataset.problems[0].error()
    estimator.reset(prior)
    estimates: list[GaussianEstimate] = []
    index: list[int] = []
    skipped: list[Problem] = []
    t_last = float(prior.t) if np.isfinite(prior.t) else -np.inf
    wall = np.zeros(len(frames))
    clock = time.perf_counter
    for i, frame in enumerate(frames):
        t0 = clock()
        problem = frame_problem(frame, t_last) if check else None
        if problem is None:
            try:
                est = estimator.step(frame)
            except InvalidDataError as e:
                if not skip:
                    raise
                problem = Problem(frame.index if e.index is None else e.index, e.field, e.detail)
        wall[i] = clock() - t0
        if problem is not None:
            if not skip:
                raise problem.error()
            skipped.append(problem)
            continue
        t_last = frame.t
        if est is not None:
            estimates.append(est)
            index.append(i)
    stats = dict(getattr(estimator, "stats", {}) or {})
    if skip:
        stats["skipped"] = [p.as_tuple() for p in skipped]
        stats["n_skipped"] = len(skipped)
    return RunResult(estimates, np.asarray(index, dtype=int), wall, stats)
