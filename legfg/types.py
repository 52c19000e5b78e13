"""Core data types: Frame, FrameTable, Dataset, GaussianEstimate, RunResult, Estimator.

A dataset's frames are stored column-wise (:class:`FrameTable`): one time array, one kind
array and one array per named channel, with a presence mask.  Frames are materialised lazily
when iterated, so a sweep over thousands of runs does not create millions of Python objects,
while ``dataset.frames[i]`` is still an ordinary :class:`Frame`.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from legfg.errors import InvalidDataError, InvalidParameterError
from legfg.validation import FRAME_KINDS, Problem, event_order_problems, table_problems

#: Version of the pickled layout of these classes: caches of datasets key on it, so a
#: changed class never unpickles a stale object.
DATA_FORMAT = 3

__all__ = ["DATA_FORMAT", "FRAME_KINDS", "Dataset", "Estimator", "Frame", "FrameTable",
           "GaussianEstimate", "ParameterEstimate", "Problem", "RunResult",
           "check_event_order"]


@dataclass(frozen=True)
class Frame:
    """One item of the time-ordered input stream.

    ``t`` is the time (dimensionless for SLIP problems, seconds otherwise), ``kind`` is
    ``"sample"`` for periodic sensors or an event name, ``data`` maps channel names to values
    and ``index`` is the frame's position in its dataset (used in error messages).
    """

    t: float
    kind: str
    data: Mapping[str, Any]
    index: int = -1


class FrameTable(Sequence[Frame]):
    """Column-wise, validated storage of a frame stream (a ``Sequence[Frame]``).

    Parameters
    ----------
    t : (L,) times, strictly increasing and finite.
    kind : (L,) kind names (strings) or integer codes into :data:`FRAME_KINDS`.
    channels : name -> (L,) or (L, d) float array.
    present : name -> (L,) bool, where the channel carries a value (default: everywhere).
    strict : raise the first invalid time or value (default); with False the table keeps
        them and lists them in ``problems`` (see :mod:`legfg.validation`).  Shapes, kinds
        and non-numbers are always errors: such a table cannot be stored.
    """

    def __init__(
        self,
        t: np.ndarray,
        kind: Sequence[str] | np.ndarray,
        channels: Mapping[str, np.ndarray],
        present: Mapping[str, np.ndarray] | None = None,
        strict: bool = True,
    ):
        try:
            t = np.array(t, dtype=float)
        except (TypeError, ValueError):
            raise InvalidDataError("times are not numbers", field="t") from None
        if t.ndim != 1:
            raise InvalidDataError(f"times must be 1-D, got shape {t.shape}", field="t")
        n = t.shape[0]
        kind_arr = np.asarray(kind)
        if kind_arr.shape != (n,):
            raise InvalidDataError(f"kind must have shape ({n},), got {kind_arr.shape}",
                                   field="kind")
        if kind_arr.dtype.kind in "iu":
            bad = np.nonzero((kind_arr < 0) | (kind_arr >= len(FRAME_KINDS)))[0]
            if bad.size:
                raise InvalidDataError(
                    f"unknown kind code {kind_arr[bad[0]]}", index=int(bad[0]), field="kind"
                )
            codes = kind_arr.astype(np.int8)
        else:
            lookup = {k: i for i, k in enumerate(FRAME_KINDS)}
            codes = np.empty(n, dtype=np.int8)
            for i, k in enumerate(kind_arr.tolist()):
                if k not in lookup:
                    raise InvalidDataError(
                        f"unknown kind {k!r}; known: {FRAME_KINDS}", index=i, field="kind"
                    )
                codes[i] = lookup[k]
        self.t = t
        self.kind_code = codes
        self.channels: dict[str, np.ndarray] = {}
        self.present: dict[str, np.ndarray] = {}
        present = dict(present or {})
        for name, arr in channels.items():
            try:
                arr = np.array(arr, dtype=float)  # a copy: the table is read-only
            except (TypeError, ValueError):
                raise InvalidDataError("channel values are not numbers", field=name) from None
            if arr.ndim == 0 or arr.shape[0] != n:
                raise InvalidDataError(
                    f"channel has shape {arr.shape}, expected ({n}, ...)", field=name
                )
            mask = np.array(present.pop(name, np.ones(n, dtype=bool)), dtype=bool)
            if mask.shape != (n,):
                raise InvalidDataError(f"presence mask has shape {mask.shape}", field=name)
            self.channels[name] = arr
            self.present[name] = mask
        if present:
            raise InvalidDataError("presence mask without a channel", field=next(iter(present)))
        for a in (self.t, self.kind_code, *self.channels.values(), *self.present.values()):
            a.setflags(write=False)
        if not isinstance(strict, (bool, np.bool_)):
            raise InvalidParameterError(f"must be a bool, got {strict!r}", field="strict")
        self.strict = bool(strict)
        self.problems: list[Problem] = table_problems(self.t, self.channels, self.present,
                                                      first_only=self.strict)
        if self.strict and self.problems:
            raise self.problems[0].error()

    # -- Sequence protocol ---------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.t.shape[0])

    def __getitem__(self, i):  # type: ignore[override]
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        n = len(self)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(i)
        data = {k: v[i] for k, v in self.channels.items() if self.present[k][i]}
        return Frame(float(self.t[i]), FRAME_KINDS[self.kind_code[i]], data, i)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self[i]

    def kinds(self) -> list[str]:
        return [FRAME_KINDS[c] for c in self.kind_code]

    @classmethod
    def from_frames(cls, frames: Sequence[Frame], strict: bool = True) -> FrameTable:
        """Build a table from Frame objects (channels absent from a frame are masked out)."""
        n = len(frames)
        values: list[dict[str, np.ndarray]] = []
        for i, f in enumerate(frames):
            data = getattr(f, "data", None)
            if not isinstance(data, Mapping):
                raise InvalidDataError(f"a frame's data must be a mapping of channels, got "
                                       f"{type(data).__name__}", index=i, field="data")
            row = {}
            for k, v in data.items():
                try:
                    row[k] = np.asarray(v, dtype=float)
                except (TypeError, ValueError):
                    raise InvalidDataError(f"not a number or an array of numbers: {v!r}",
                                           index=i, field=k) from None
            values.append(row)
        names: dict[str, tuple[int, ...]] = {}
        for row in values:
            for k, v in row.items():
                names.setdefault(k, v.shape)
        channels = {k: np.zeros((n,) + s) for k, s in names.items()}
        present = {k: np.zeros(n, dtype=bool) for k in names}
        for i, row in enumerate(values):
            for k, v in row.items():
                if v.shape != names[k]:
                    raise InvalidDataError(
                        f"shape {v.shape} differs from {names[k]}", index=i, field=k
                    )
                channels[k][i] = v
                present[k][i] = True
        return cls([f.t for f in frames], [f.kind for f in frames], channels, present,
                   strict=strict)


def check_event_order(frames: FrameTable, initial_phase: str | None) -> None:
    """Touchdown and liftoff events must alternate (a touchdown needs a preceding liftoff).

    ``initial_phase`` is ``"stance"``, ``"flight"`` or None (the first event may be either).
    """
    problems = event_order_problems(frames.kind_code, initial_phase, first_only=True)
    if problems:
        raise problems[0].error()


@dataclass(frozen=True)
class Dataset:
    """Ground truth, time-stamped sensor streams and asynchronous events of one run.

    ``frames`` is validated on construction (times, finiteness, event order); ``truth`` holds
    ground-truth arrays on the problem's own grid (empty for recorded data); ``meta`` holds the
    problem name, config, seed, sensor noise, units and, where the problem defines one, a
    default ``prior`` (:class:`GaussianEstimate`).

    ``strict=False`` keeps invalid frames and out-of-order events (a corrupted copy, see
    :mod:`legfg.faults`) and lists them in ``problems``; ``legfg.run`` then raises the
    first or, with ``on_invalid="skip"``, skips the frames it or the estimator rejects and
    records them (out-of-order events are the estimator's to reject or recover from).
    """

    frames: FrameTable
    truth: Mapping[str, np.ndarray] = field(default_factory=dict)
    meta: Mapping[str, Any] = field(default_factory=dict)
    strict: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.strict, (bool, np.bool_)):
            raise InvalidParameterError(f"must be a bool, got {self.strict!r}", field="strict")
        if not isinstance(self.frames, FrameTable):
            if isinstance(self.frames, (str, bytes, Mapping)) or not hasattr(
                    self.frames, "__iter__"):
                raise InvalidDataError(f"must be a FrameTable or a sequence of Frames, got "
                                       f"{type(self.frames).__name__}", field="frames")
            object.__setattr__(self, "frames",
                               FrameTable.from_frames(list(self.frames), strict=self.strict))
        if self.strict and not self.frames.strict:
            raise InvalidDataError("a strict dataset needs a strict frame table "
                                   "(FrameTable(..., strict=True))", field="frames")
        events = event_order_problems(self.frames.kind_code, self.meta.get("initial_phase"),
                                      first_only=self.strict)
        if self.strict and events:
            raise events[0].error()
        object.__setattr__(self, "_problems", sorted(
            [*self.frames.problems, *events], key=lambda p: (p.index, p.field or "")))

    @property
    def problems(self) -> list[Problem]:
        """Invalid frames and out-of-order events of a non-strict dataset (empty if strict)."""
        return list(self._problems)


@dataclass(frozen=True)
class ParameterEstimate:
    """An estimate of model parameters (e.g. a leg's spring and damping constants,
    ``names = ("k", "c")``): mean and marginal covariance, in the names' order."""

    names: tuple[str, ...]
    mean: np.ndarray
    cov: np.ndarray

    def __getitem__(self, name: str) -> float:
        return float(self.mean[self.names.index(name)])

    def std(self, name: str) -> float:
        i = self.names.index(name)
        return float(np.sqrt(self.cov[i, i]))


@dataclass(frozen=True)
class GaussianEstimate:
    """A Gaussian state estimate at time ``t``.

    ``phase`` names the chart of ``mean`` where a problem has several (SLIP: ``"stance"`` or
    ``"flight"``); ``modes`` holds discrete mode probabilities where an estimator has them;
    ``params`` the current estimate of model parameters where an estimator identifies them.
    """

    t: float
    mean: np.ndarray
    cov: np.ndarray
    modes: Mapping[str, np.ndarray] | None = None
    phase: str | None = None
    params: ParameterEstimate | None = None


@dataclass(frozen=True)
class RunResult:
    """What :func:`legfg.run` returns: one estimate per frame that produced one."""

    estimates: list[GaussianEstimate]
    frame_index: np.ndarray  # index of the frame that produced each estimate
    wall_time: np.ndarray  # seconds spent in step() for each frame (all frames)
    stats: Mapping[str, Any] = field(default_factory=dict)

    def means(self) -> np.ndarray:
        return np.array([e.mean for e in self.estimates])

    def covs(self) -> np.ndarray:
        return np.array([e.cov for e in self.estimates])

    def times(self) -> np.ndarray:
        return np.array([e.t for e in self.estimates])


@runtime_checkable
class Estimator(Protocol):
    """The one estimator interface: every filter and smoother implements it."""

    def reset(self, prior: GaussianEstimate) -> None: ...

    def step(self, frame: Frame) -> GaussianEstimate | None: ...
