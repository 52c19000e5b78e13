"""The one validation layer for frame streams.

Every check legfg makes on input data lives here and reports a :class:`Problem` (frame
index, field, message), which becomes an :class:`~legfg.errors.InvalidDataError` when
raised:

- :func:`table_problems`: a whole frame table (non-finite or non-monotonic/duplicated
  timestamps, non-finite channel values where present);
- :func:`event_order_problems`: touchdowns and liftoffs must alternate;
- :func:`frame_problem`: one frame against the last accepted time, for estimators fed a
  stream that was not validated as a whole (``legfg.run(..., on_invalid="skip")``);
- :func:`frame_order`: an estimator class fed frame by frame outside the run loop keeps
  its frames in time order and ``step()`` between ``reset()`` and ``finish()``;
- :func:`check_fields`: a configuration's numeric fields (the problems' configs);
- :func:`feet_vectors`: a contact packet's per-foot 3-vectors (``foot_pos``, ``foot_vel``,
  ``foot_rate``).

:class:`~legfg.types.FrameTable` and :class:`~legfg.types.Dataset` run the first two on
construction (``strict=True``, the default) and raise the first problem; with
``strict=False`` (what :mod:`legfg.faults` returns: a corrupted copy of a dataset) they
keep every problem in ``.problems`` and leave the decision to the run loop.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from legfg.errors import EstimatorStateError, InvalidDataError, InvalidParameterError

#: Frame kinds known to legfg: periodic samples and asynchronous events.
FRAME_KINDS = ("sample", "touchdown", "liftoff", "stride", "contact")
_TD, _LO = FRAME_KINDS.index("touchdown"), FRAME_KINDS.index("liftoff")


@dataclass(frozen=True)
class Problem:
    """One invalid item of input: where (frame index, field) and what."""

    index: int | None
    field: str | None
    message: str

    def error(self) -> InvalidDataError:
        return InvalidDataError(self.message, index=self.index, field=self.field)

    def as_tuple(self) -> tuple:
        return (self.index, self.field, self.message)


def table_problems(t: np.ndarray, channels: Mapping[str, np.ndarray],
                   present: Mapping[str, np.ndarray], first_only: bool = False) -> list[Problem]:
    """Problems of a column-wise frame stream, in frame order within each check."""
    out: list[Problem] = []
    for i in np.nonzero(~np.isfinite(t))[0]:
        out.append(Problem(int(i), "t", "non-finite timestamp"))
        if first_only:
            return out
    if t.size > 1:
        d = np.diff(t)
        for j in np.nonzero(d <= 0)[0]:  # comparisons with NaN are False: not listed twice
            i = int(j) + 1
            what = "duplicated" if d[j] == 0 else "non-monotonic"
            out.append(Problem(i, "t", f"{what} timestamp {float(t[i])!r} after "
                                          f"{float(t[i - 1])!r}"))
            if first_only:
                return out
    for name, arr in channels.items():
        flat = arr.reshape(arr.shape[0], int(np.prod(arr.shape[1:])))  # (0 rows too)
        ok = np.isfinite(flat).all(axis=1) | ~present[name]
        for i in np.nonzero(~ok)[0]:
            out.append(Problem(int(i), name, "non-finite value"))
            if first_only:
                return out
    return sorted(out, key=lambda p: (p.index, p.field or ""))


def event_order_problems(kind_code: np.ndarray, initial_phase: str | None,
                         first_only: bool = False) -> list[Problem]:
    """Touchdown and liftoff events must alternate (a touchdown needs a preceding liftoff).

    ``initial_phase`` is ``"stance"``, ``"flight"`` or None (the first event may be either).
    An event that does not fit is reported and does not change the expected next event."""
    phases = {"stance": _LO, "flight": _TD, None: None}
    expected = phases.get(initial_phase, "bad") if (
        initial_phase is None or isinstance(initial_phase, str)) else "bad"
    if expected == "bad":
        raise InvalidDataError(f"unknown initial phase {initial_phase!r}", field="initial_phase")
    out: list[Problem] = []
    for i in np.nonzero((kind_code == _TD) | (kind_code == _LO))[0]:
        code = kind_code[i]
        if expected is not None and code != expected:
            prev = "liftoff" if code == _TD else "touchdown"
            out.append(Problem(int(i), "kind", f"{FRAME_KINDS[code]} without a preceding {prev}"))
            if first_only:
                return out
            continue  # the stream's phase is unchanged by an impossible event
        expected = _LO if code == _TD else _TD
    return out


def frame_problem(frame, t_last: float) -> Problem | None:
    """The problem of one frame (a :class:`~legfg.types.Frame`) given the last accepted
    time, or None: a non-finite or not increasing timestamp, an unknown kind, a
    non-numeric or non-finite channel value."""
    t = frame.t
    if not np.isfinite(t):
        return Problem(frame.index, "t", "non-finite timestamp")
    if t <= t_last:
        what = "duplicated" if t == t_last else "non-monotonic"
        return Problem(frame.index, "t",
                       f"{what} timestamp {float(t)!r} after {float(t_last)!r}")
    if frame.kind not in FRAME_KINDS:
        return Problem(frame.index, "kind", f"unknown kind {frame.kind!r}")
    for name, v in frame.data.items():
        try:
            a = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            return Problem(frame.index, name, f"not a number: {v!r}")
        if not np.isfinite(a).all():
            return Problem(frame.index, name, "non-finite value")
    return None


def frame_order(cls):
    """Class decorator for an estimator (``reset``, ``step``, optionally ``finish``): each
    ``step(frame)`` must come after a ``reset()`` and before ``finish()``
    (:class:`~legfg.errors.EstimatorStateError` otherwise), with a finite time after the
    last frame the estimator accepted, or at or after the prior's for the first
    (:class:`~legfg.errors.InvalidDataError`, ``field="t"``, naming the frame: a duplicated
    or earlier timestamp).  Checked before the estimator sees the frame; a frame it
    rejects (an ``InvalidDataError`` of its own) does not count as accepted.  The run loop
    validates a dataset as a whole: this is for estimators fed by hand, frame by frame."""
    reset, step, finish = cls.reset, cls.step, getattr(cls, "finish", None)

    @functools.wraps(reset)
    def ordered_reset(self, prior, *args, **kwargs):
        self._frame_order = None  # a failed reset leaves no run to step into
        out = reset(self, prior, *args, **kwargs)
        self._frame_order = [float(prior.t), True, False]  # last time, first frame, finished
        return out

    @functools.wraps(step)
    def ordered_step(self, frame, *args, **kwargs):
        order = getattr(self, "_frame_order", None)
        if order is None:
            raise EstimatorStateError("step() before reset()", index=frame.index)
        t_last, first, finished = order
        if finished:
            raise EstimatorStateError("step() after finish(): reset() starts a new run",
                                      index=frame.index)
        t = frame.t
        if not math.isfinite(t):
            raise InvalidDataError("non-finite timestamp", index=frame.index, field="t")
        if t < t_last or (t == t_last and not first):
            what = "duplicated" if t == t_last else "non-monotonic"
            raise InvalidDataError(f"{what} timestamp {float(t)!r} after {t_last!r}"
                                   + (" (the prior's)" if first else ""),
                                   index=frame.index, field="t")
        out = step(self, frame, *args, **kwargs)
        order[0], order[1] = float(t), False
        return out

    cls.reset, cls.step = ordered_reset, ordered_step
    if finish is not None:
        @functools.wraps(finish)
        def ordered_finish(self, *args, **kwargs):
            order = getattr(self, "_frame_order", None)
            if order is None:
                raise EstimatorStateError("finish() before reset()")
            out = finish(self, *args, **kwargs)
            order[2] = True
            return out

        cls.finish = ordered_finish
    return cls


def check_fields(config, checks, integers=()) -> None:
    """Check a configuration's numeric fields: ``checks`` is a list of ``(name, ok, msg)``;
    each field must be a finite number (an integer for ``integers``) with ``ok(value)``
    true, else :class:`~legfg.errors.InvalidParameterError` names it (``"{msg}, got
    value"``)."""
    for name, ok, msg in checks:
        check_number(getattr(config, name), name, ok, msg, integer=name in integers)


def check_number(value, field: str, ok=None, msg: str = "out of range",
                 integer: bool = False):
    """``value`` as a float (an int with ``integer``) if it is a finite number (not a
    bool, not a string) with ``ok(value)`` true, else
    :class:`~legfg.errors.InvalidParameterError` naming ``field`` (``"{msg}, got
    value"``)."""
    kinds = (int, np.integer) if integer else (int, float, np.integer, np.floating)
    if isinstance(value, bool) or not isinstance(value, kinds) or not math.isfinite(value):
        what = "an integer" if integer else "a finite number"
        raise InvalidParameterError(f"must be {what}, got {value!r}", field=field)
    if ok is not None and not ok(value):
        raise InvalidParameterError(f"{msg}, got {value!r}", field=field)
    return int(value) if integer else float(value)


def relinearization(threshold, skip) -> tuple[float, int]:
    """iSAM2's ``relinearize_threshold`` (a number >= 0) and ``relinearize_skip`` (an
    integer >= 1: gtsam divides by it, and 0 kills the process), checked: typed errors
    naming the field."""
    return (check_number(threshold, "relinearize_threshold", lambda v: v >= 0, "must be >= 0"),
            check_number(skip, "relinearize_skip", lambda v: v >= 1, "must be >= 1",
                         integer=True))


def check_prior(prior, dim: int, cov_dim: int | None = None, quaternion: slice | None = None,
                what: str = "", definite: bool = True,
                phase: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """``(mean, cov)`` of an estimator's prior, as float arrays, checked: a mean of
    ``dim`` finite numbers, a ``cov_dim`` (default ``dim``) square covariance, finite,
    symmetric (to rounding, relative to the variances) and positive definite (with
    ``definite=False``, semi-definite: a Kalman filter can start from a component known
    exactly; a factor graph's prior cannot), a finite time, with ``quaternion`` a non-zero
    quaternion at ``mean[quaternion]`` and with ``phase`` a SLIP chart ``"stance"`` or
    ``"flight"``.  Else :class:`~legfg.errors.InvalidDataError` naming the field
    (``prior``, ``prior.t``, ``prior.mean``, ``prior.cov``, ``prior.phase``); ``what``
    describes the mean in the message (e.g. "[p, v, q_wxyz]").  The covariance is
    returned symmetrised."""
    cov_dim = dim if cov_dim is None else cov_dim
    if not all(hasattr(prior, a) for a in ("t", "mean", "cov")):
        raise InvalidDataError(f"must be a GaussianEstimate, got {type(prior).__name__}",
                               field="prior")
    check_prior_time(prior)
    try:
        mean = np.array(prior.mean, dtype=float)
        cov = np.array(prior.cov, dtype=float)
    except (TypeError, ValueError) as e:
        raise InvalidDataError(f"mean and covariance must be numeric arrays ({e})",
                               field="prior") from None
    if mean.shape != (dim,):
        raise InvalidDataError(f"the mean{' ' + what if what else ''} must have shape "
                               f"({dim},), got {mean.shape}", field="prior.mean")
    if cov.shape != (cov_dim, cov_dim):
        raise InvalidDataError(f"the covariance must be {cov_dim}x{cov_dim}, got "
                               f"{cov.shape}", field="prior.cov")
    if not np.isfinite(mean).all():
        raise InvalidDataError("non-finite mean", field="prior.mean")
    if not np.isfinite(cov).all():
        raise InvalidDataError("non-finite covariance", field="prior.cov")
    if quaternion is not None and not np.linalg.norm(mean[quaternion]) > 0:
        raise InvalidDataError("the quaternion must be non-zero", field="prior.mean")
    if phase and prior_phase(prior) is None:
        raise InvalidDataError(f"must be 'stance' or 'flight', got "
                               f"{getattr(prior, 'phase', None)!r}", field="prior.phase")
    # symmetric to rounding: an estimator's own covariance (an estimate used as a prior)
    # carries asymmetries of ~1e-16 of its scale, also in entries that should be zero
    scale = np.sqrt(np.abs(np.outer(np.diag(cov), np.diag(cov))))
    if np.any(np.abs(cov - cov.T) > 1e-9 * scale + 1e-12 * np.abs(cov).max()):
        raise InvalidDataError("the covariance must be symmetric", field="prior.cov")
    cov = 0.5 * (cov + cov.T)
    lam = np.linalg.eigvalsh(cov)
    tol = 1e-12 * max(abs(lam).max(), 1e-300)
    if (lam.min() <= 0) if definite else (lam.min() < -tol):
        raise InvalidDataError("the covariance must be positive " + (
            "definite" if definite else "semi-definite"), field="prior.cov")
    return mean, cov


def prior_phase(prior) -> str | None:
    """A SLIP prior's chart, ``"stance"`` or ``"flight"``, or None for anything else."""
    p = getattr(prior, "phase", None)
    return p if isinstance(p, str) and p in ("stance", "flight") else None


def check_prior_time(prior, t_first: float | None = None) -> float:
    """The prior's time as a float: a finite number (the estimators predict from it), not
    after ``t_first`` (the first frame's time) if given (at it: GTSAM's legged estimators
    take the prior at the first packet); else
    :class:`~legfg.errors.InvalidDataError` naming ``prior.t``."""
    t = prior.t
    if isinstance(t, np.ndarray) and t.ndim == 0:  # a 0-d array
        t = t[()]
    if isinstance(t, bool) or not isinstance(t, (int, float, np.integer, np.floating)) \
            or not math.isfinite(t):
        raise InvalidDataError(f"must be a finite number, got {t!r}", field="prior.t")
    if t_first is not None and math.isfinite(t_first) and t > t_first:
        raise InvalidDataError(f"the prior ({float(t)!r}) is after the first frame "
                               f"({float(t_first)!r})", field="prior.t")
    return float(t)


def feet_vectors(frame, field: str, n_feet: int, missing: str | None = None):
    """A contact packet's ``field`` as ``(n_feet, 3)`` (one 3-vector per foot), checked:
    :class:`~legfg.errors.InvalidDataError` naming the frame and field unless it holds
    ``3 n_feet`` finite numbers.  An absent field gives None, or that error with the
    message ``missing`` if one is given."""
    value = frame.data.get(field)
    if value is None:
        if missing is None:
            return None
        raise InvalidDataError(missing, index=frame.index, field=field)
    a = np.asarray(value, dtype=float)
    if a.size != 3 * n_feet or not np.all(np.isfinite(a)):
        raise InvalidDataError(f"must be {3 * n_feet} finite numbers", index=frame.index,
                               field=field)
    return a.reshape(n_feet, 3)


def body_in_imu(body_P_imu, message: str = "must be a 4x4 homogeneous matrix"):
    """``(T, R, t)``: the IMU's pose in the body frame ``body_P_imu`` (4x4; None: identity),
    checked finite and 4x4 (else :class:`~legfg.errors.InvalidParameterError` with
    ``message``, field ``body_P_imu``), as a copy, and the body frame in the IMU's -- a
    body-frame point ``f`` is ``R @ f + t`` in the IMU frame."""
    T = np.eye(4) if body_P_imu is None else np.array(body_P_imu, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InvalidParameterError(message, field="body_P_imu")
    return T, T[:3, :3].T, -T[:3, :3].T @ T[:3, 3]
