"""``legfg.run``: the estimation loop; ``run_closed_loop``: the same loop when the data
depend on the estimates (a controller acting on them)."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from legfg.errors import (
    EstimatorFailure,
    InvalidDataError,
    InvalidParameterError,
    SimulationError,
)
from legfg.types import Dataset, Estimator, GaussianEstimate, RunResult
from legfg.validation import Problem, check_prior_time, frame_problem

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
    # (a non-strict dataset's frames are each checked against the last accepted time)
    t_last = check_prior_time(prior, float(frames.t[0]) if len(frames) and not check
                              else None)
    estimator.reset(prior)
    estimates: list[GaussianEstimate] = []
    index: list[int] = []
    skipped: list[Problem] = []
    wall = np.zeros(len(frames))
    clock = time.perf_counter
    for i, frame in enumerate(frames):
        t0 = clock()
        est, problem = _feed(estimator, frame, t_last, check, skip)
        wall[i] = clock() - t0
        if problem is not None:
            skipped.append(problem)
            continue
        t_last = frame.t
        if est is not None:
            estimates.append(est)
            index.append(i)
    return RunResult(estimates, np.asarray(index, dtype=int), wall,
                     _stats(estimator, skipped if skip else None))


def _feed(estimator: Estimator, frame, t_last: float, check: bool, skip: bool):
    """One frame: ``(estimate or None, None)``, or ``(None, Problem)`` for a frame skipped
    (``skip``); raises the frame's error otherwise."""
    problem = frame_problem(frame, t_last) if check else None
    if problem is None:
        try:
            return estimator.step(frame), None
        except InvalidDataError as e:
            if not skip:
                raise
            problem = Problem(frame.index if e.index is None else e.index, e.field, e.detail)
    if not skip:
        raise problem.error()
    return None, problem


def _stats(estimator: Estimator, skipped: list | None) -> dict:
    stats = dict(getattr(estimator, "stats", {}) or {})
    if skipped is not None:
        stats["skipped"] = [p.as_tuple() for p in skipped]
        stats["n_skipped"] = len(skipped)
    return stats


@dataclass(frozen=True)
class ClosedLoopResult:
    """What :func:`run_closed_loop` returns: the run's estimates (as :func:`run`), the
    control of each completed stride and the estimate the controller acted on before it;
    ``fell``: the stride at which the plant or the controller failed (the hopper fell, or no
    control could be found or executed), and ``failed``: the stride at which the estimator
    gave up (:class:`~legfg.errors.EstimatorFailure`); None if the run completed."""

    result: RunResult
    controls: list[np.ndarray]
    decisions: list[GaussianEstimate]
    fell: int | None = None
    fall_reason: str = ""
    failed: int | None = None  # the stride at which the estimator failed (EstimatorFailure)
    failure: str = ""


def run_closed_loop(estimator: Estimator, plant, controller, prior: GaussianEstimate,
                    n_strides: int, on_invalid: str = "raise") -> ClosedLoopResult:
    """The closed loop: the data of a stride depend on the estimates before it.

    For each stride ``n``: ``u = controller(estimate, n)`` from the latest estimate (the
    prior, then the estimate after the previous stride's last frame), then the stride's
    frames ``plant.stride(u)`` go to the estimator one by one, checked as in :func:`run`
    (``on_invalid`` likewise).  A :class:`~legfg.errors.SimulationError` from the plant
    or the controller ends the run (``fell``), an
    :class:`~legfg.errors.EstimatorFailure` too (``failed``); what was done so far is
    returned.  The controller's ``stats``, if any, are in ``result.stats["controller"]``."""
    if on_invalid not in ON_INVALID:
        raise InvalidParameterError(f"must be one of {ON_INVALID}, got {on_invalid!r}",
                                    field="on_invalid")
    if not (isinstance(n_strides, (int, np.integer)) and n_strides >= 1):
        raise InvalidParameterError(f"must be an integer >= 1, got {n_strides!r}",
                                    field="n_strides")
    skip = on_invalid == "skip"
    t_last = check_prior_time(prior)
    estimator.reset(prior)
    est = prior
    estimates: list[GaussianEstimate] = []
    index: list[int] = []
    wall: list[float] = []
    skipped: list[Problem] = []
    controls, decisions = [], []
    fell, reason = None, ""
    clock = time.perf_counter
    failed, failure = None, ""
    for n in range(n_strides):
        try:
            u = np.asarray(controller(est, n), dtype=float)
            frames = plant.stride(u)
        except SimulationError as e:
            fell, reason = n, str(e)
            break
        decisions.append(est)
        controls.append(u)
        try:
            for frame in frames:
                t0 = clock()
                new, problem = _feed(estimator, frame, t_last, True, skip)
                wall.append(clock() - t0)
                if problem is not None:
                    skipped.append(problem)
                    continue
                t_last = frame.t
                if new is not None:
                    est = new
                    estimates.append(new)
                    index.append(frame.index)
        except EstimatorFailure as e:
            failed, failure = n, str(e)
            break
    stats = _stats(estimator, skipped if skip else None)
    if getattr(controller, "stats", None) is not None:
        stats["controller"] = dict(controller.stats)
    res = RunResult(estimates, np.asarray(index, dtype=int), np.asarray(wall), stats)
    return ClosedLoopResult(res, controls, decisions, fell, reason, failed, failure)
