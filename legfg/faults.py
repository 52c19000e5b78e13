"""Fault injection: a corrupted copy of any :class:`~legfg.types.Dataset`, ground truth
untouched.

A fault is a small frozen dataclass; :func:`inject` applies a sequence of them in order,
each with its own random stream derived from ``seed`` (so adding a fault does not change
what the others do), and returns a non-strict dataset (``strict=False``: invalid frames and
out-of-order events are kept, see :mod:`legfg.validation`) whose ``meta["faults"]`` says
what was injected and how often.  Magnitudes are in units of the channel's noise sigma
(``meta["sigma"]`` where the problem gives one, else a robust spread of the channel).

>>> bad = inject(ds, [MissedEvents("touchdown", 0.1), OutlierBursts(0.1, 10.0)], seed=3)
>>> res = legfg.run(estimator, bad, on_invalid="skip")

Faults: :class:`DropSamples`, :class:`OutlierBursts`, :class:`MissedEvents`,
:class:`FalseEvents`, :class:`LateEvents`, :class:`BiasStep`, :class:`TimestampJitter`,
:class:`DuplicateFrames`, :class:`NaNSamples`; :func:`parse_fault` reads one from a string
such as ``"outliers:rate=0.1,magnitude=10"``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields

import numpy as np

from legfg.errors import InvalidParameterError
from legfg.types import Dataset, FrameTable
from legfg.validation import FRAME_KINDS

_SAMPLE = FRAME_KINDS.index("sample")
_EVENT_KINDS = ("touchdown", "liftoff")


class _Columns:
    """A mutable column-wise copy of a frame table."""

    def __init__(self, ft: FrameTable):
        self.t = np.array(ft.t, dtype=float)
        self.kind = np.array(ft.kind_code, dtype=np.int8)
        self.ch = {k: np.array(v, dtype=float) for k, v in ft.channels.items()}
        self.present = {k: np.array(v, dtype=bool) for k, v in ft.present.items()}

    def __len__(self) -> int:
        return self.t.size

    def take(self, idx: np.ndarray) -> None:
        """Keep rows ``idx`` (in that order; repeats duplicate rows)."""
        self.t, self.kind = self.t[idx], self.kind[idx]
        self.ch = {k: v[idx] for k, v in self.ch.items()}
        self.present = {k: v[idx] for k, v in self.present.items()}

    def insert_after(self, rows: np.ndarray, times: np.ndarray, kind: int) -> np.ndarray:
        """New rows copied from ``rows`` with times ``times`` and kind ``kind``, each placed
        right after its source row; returns the new rows' indices."""
        order = np.argsort(np.concatenate([np.arange(len(self)), rows + 0.5]), kind="stable")
        n = len(self)
        self.t = np.concatenate([self.t, times])
        self.kind = np.concatenate([self.kind, np.full(rows.size, kind, np.int8)])
        self.ch = {k: np.concatenate([v, v[rows]]) for k, v in self.ch.items()}
        self.present = {k: np.concatenate([v, v[rows]]) for k, v in self.present.items()}
        self.take(order)
        return np.nonzero(order >= n)[0]

    def table(self) -> FrameTable:
        return FrameTable(self.t, self.kind, self.ch, self.present, strict=False)


def _check(name: str, value: float, lo: float = 0.0, hi: float = np.inf,
           lo_open: bool = False) -> None:
    ok = np.isfinite(value) and (value > lo if lo_open else value >= lo) and value <= hi
    if not ok:
        raise InvalidParameterError(f"must be in {'(' if lo_open else '['}{lo}, {hi}], got "
                                    f"{value!r}", field=name)


def _check_int(name: str, value) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise InvalidParameterError(f"must be an integer >= 1, got {value!r}", field=name)


def _bursts(n: int, rate: float, length: int, rng: np.random.Generator) -> np.ndarray:
    """A mask over ``n`` items: bursts of ``length`` consecutive items starting at random,
    about ``rate * n`` items in all."""
    mask = np.zeros(n, dtype=bool)
    if n == 0 or rate <= 0:
        return mask
    starts = np.nonzero(rng.random(n) < rate / length)[0]
    for s in starts:
        mask[s : s + length] = True
    return mask


def _sigma(ds: Dataset, cols: _Columns, name: str) -> float:
    sig = (ds.meta or {}).get("sigma")
    if isinstance(sig, dict) and name in sig and np.isfinite(sig[name]) and sig[name] > 0:
        return float(sig[name])
    v = cols.ch[name][(cols.kind == _SAMPLE) & cols.present[name]]
    v = v.reshape(v.shape[0], -1)[:, 0] if v.size else v
    v = v[np.isfinite(v)]
    if v.size < 3:
        return 1.0
    d = np.diff(v)
    mad = float(np.median(np.abs(d - np.median(d))))
    sig = 1.4826 * mad / np.sqrt(2)
    return sig if np.isfinite(sig) and sig > 0 else 1.0


@dataclass(frozen=True)
class Fault:
    """Base class: ``apply`` corrupts the columns in place and returns a count."""

    name = "fault"

    def apply(self, cols: _Columns, ds: Dataset, rng: np.random.Generator) -> int:
        raise NotImplementedError


@dataclass(frozen=True)
class DropSamples(Fault):
    """Drop about ``rate`` of the periodic samples, in bursts of ``burst`` samples."""

    rate: float = 0.1
    burst: int = 1
    name = "drop"

    def __post_init__(self):
        _check("rate", self.rate, 0, 1)
        _check_int("burst", self.burst)

    def apply(self, cols, ds, rng):
        s = np.nonzero(cols.kind == _SAMPLE)[0]
        drop = s[_bursts(s.size, self.rate, int(self.burst), rng)]
        keep = np.setdiff1d(np.arange(len(cols)), drop)
        cols.take(keep)
        return int(drop.size)


@dataclass(frozen=True)
class OutlierBursts(Fault):
    """Replace about ``rate`` of the samples' readings (bursts of ``duration`` samples) by
    the reading plus ``magnitude`` sigmas of random sign, on ``channels`` (default: every
    channel a sample carries)."""

    rate: float = 0.1
    magnitude: float = 10.0
    duration: int = 1
    channels: tuple | None = None
    name = "outliers"

    def __post_init__(self):
        _check("rate", self.rate, 0, 1)
        _check("magnitude", self.magnitude, 0)
        _check_int("duration", self.duration)

    def apply(self, cols, ds, rng):
        s = np.nonzero(cols.kind == _SAMPLE)[0]
        rows = s[_bursts(s.size, self.rate, int(self.duration), rng)]
        for name in self.channels or tuple(cols.ch):
            if name not in cols.ch:
                raise InvalidParameterError(f"no channel {name!r}", field="channels")
            r = rows[cols.present[name][rows]]
            sign = rng.choice([-1.0, 1.0], size=cols.ch[name][r].shape)
            cols.ch[name][r] += sign * self.magnitude * _sigma(ds, cols, name)
        return int(rows.size)


def _event_code(kind: str) -> list[int]:
    if kind == "both":
        return [FRAME_KINDS.index(k) for k in _EVENT_KINDS]
    if kind not in _EVENT_KINDS:
        raise InvalidParameterError(f"must be touchdown, liftoff or both, got {kind!r}",
                                    field="kind")
    return [FRAME_KINDS.index(kind)]


@dataclass(frozen=True)
class MissedEvents(Fault):
    """Remove each ``kind`` event ("touchdown", "liftoff" or "both") with probability
    ``rate``."""

    kind: str = "touchdown"
    rate: float = 0.1
    name = "missed"

    def __post_init__(self):
        _event_code(self.kind)
        _check("rate", self.rate, 0, 1)

    def apply(self, cols, ds, rng):
        ev = np.nonzero(np.isin(cols.kind, _event_code(self.kind)))[0]
        miss = ev[rng.random(ev.size) < self.rate]
        cols.take(np.setdiff1d(np.arange(len(cols)), miss))
        return int(miss.size)


@dataclass(frozen=True)
class FalseEvents(Fault):
    """Insert ``rate`` spurious ``kind`` events per real one, each halfway between two
    random consecutive samples, carrying the earlier sample's readings (and, for a
    touchdown with a time-of-flight channel, the time since the previous liftoff)."""

    kind: str = "touchdown"
    rate: float = 0.1
    name = "false"

    def __post_init__(self):
        if self.kind not in _EVENT_KINDS:
            raise InvalidParameterError(f"must be touchdown or liftoff, got {self.kind!r}",
                                        field="kind")
        _check("rate", self.rate, 0)

    def apply(self, cols, ds, rng):
        code = FRAME_KINDS.index(self.kind)
        n_ev = int((cols.kind == code).sum())
        n_new = int(rng.poisson(self.rate * max(n_ev, 1)))
        s = np.nonzero(cols.kind == _SAMPLE)[0]
        s = s[s < len(cols) - 1]
        if n_new == 0 or s.size == 0:
            return 0
        rows = np.sort(rng.choice(s, size=min(n_new, s.size), replace=False))
        times = 0.5 * (cols.t[rows] + cols.t[rows + 1])
        new = cols.insert_after(rows, times, code)
        if self.kind == "touchdown" and "t_flight" in cols.ch:
            lo = FRAME_KINDS.index("liftoff")
            for r in new:
                prev = np.nonzero(cols.kind[:r] == lo)[0]
                if prev.size:
                    cols.ch["t_flight"][r] = cols.t[r] - cols.t[prev[-1]]
                    cols.present["t_flight"][r] = True
        return int(new.size)


@dataclass(frozen=True)
class LateEvents(Fault):
    """Delay each ``kind`` event (with probability ``rate``) by ``delay`` time units: its
    time stamp is the late one and it arrives after the samples it should have preceded,
    as from a slow detector."""

    kind: str = "touchdown"
    delay: float = 0.01
    rate: float = 1.0
    name = "late"

    def __post_init__(self):
        _event_code(self.kind)
        _check("delay", self.delay, 0)
        _check("rate", self.rate, 0, 1)

    def apply(self, cols, ds, rng):
        ev = np.nonzero(np.isin(cols.kind, _event_code(self.kind)))[0]
        late = ev[rng.random(ev.size) < self.rate]
        cols.t[late] += self.delay
        # move only the late rows: each goes before the first later row (of the others, in
        # their order, which earlier faults such as jitter may have left non-monotonic)
        # stamped after it
        is_late = np.zeros(len(cols), dtype=bool)
        is_late[late] = True
        others = np.nonzero(~is_late)[0]
        slots: dict[int, list[int]] = {}
        for r in late:
            j = int(np.searchsorted(others, r))  # first other row after r's old place
            while j < others.size and cols.t[others[j]] <= cols.t[r]:
                j += 1
            slots.setdefault(j, []).append(int(r))
        order = []
        for j, o in enumerate(others):
            order += slots.get(j, [])
            order.append(int(o))
        order += slots.get(others.size, [])
        cols.take(np.array(order, dtype=int))
        return int(late.size)


@dataclass(frozen=True)
class BiasStep(Fault):
    """Add ``magnitude`` sigmas to ``channel`` from the fraction ``at`` of the run on."""

    channel: str = "theta"
    magnitude: float = 3.0
    at: float = 0.5
    name = "bias"

    def __post_init__(self):
        _check("at", self.at, 0, 1)
        if not np.isfinite(self.magnitude):
            raise InvalidParameterError("must be finite", field="magnitude")

    def apply(self, cols, ds, rng):
        if self.channel not in cols.ch:
            raise InvalidParameterError(f"no channel {self.channel!r}", field="channel")
        t0 = cols.t[0] + self.at * (cols.t[-1] - cols.t[0])
        rows = np.nonzero((cols.t >= t0) & cols.present[self.channel])[0]
        cols.ch[self.channel][rows] += self.magnitude * _sigma(ds, cols, self.channel)
        return int(rows.size)


@dataclass(frozen=True)
class TimestampJitter(Fault):
    """Add Gaussian noise of ``sigma`` median sample periods to the time stamps of a fraction
    ``rate`` of the samples (in arrival order: jitter larger than half a period makes time
    stamps go backwards, which the run loop must reject)."""

    sigma: float = 0.1
    rate: float = 1.0
    name = "jitter"

    def __post_init__(self):
        _check("sigma", self.sigma, 0)
        _check("rate", self.rate, 0, 1)

    def apply(self, cols, ds, rng):
        s = np.nonzero(cols.kind == _SAMPLE)[0]
        dt = float(np.median(np.diff(cols.t[s]))) if s.size > 1 else 0.0
        rows = s[rng.random(s.size) < self.rate]
        cols.t[rows] += rng.standard_normal(rows.size) * self.sigma * dt
        return int(rows.size)


@dataclass(frozen=True)
class DuplicateFrames(Fault):
    """Deliver a fraction ``rate`` of the frames twice (same time stamp and readings)."""

    rate: float = 0.05
    name = "duplicate"

    def __post_init__(self):
        _check("rate", self.rate, 0, 1)

    def apply(self, cols, ds, rng):
        n = len(cols)
        dup = rng.random(n) < self.rate
        cols.take(np.repeat(np.arange(n), np.where(dup, 2, 1)))
        return int(dup.sum())


@dataclass(frozen=True)
class NaNSamples(Fault):
    """Replace the readings of a fraction ``rate`` of the samples by NaN (on ``channels``,
    default every channel)."""

    rate: float = 0.05
    channels: tuple | None = None
    name = "nan"

    def __post_init__(self):
        _check("rate", self.rate, 0, 1)

    def apply(self, cols, ds, rng):
        s = np.nonzero(cols.kind == _SAMPLE)[0]
        rows = s[rng.random(s.size) < self.rate]
        for name in self.channels or tuple(cols.ch):
            if name not in cols.ch:
                raise InvalidParameterError(f"no channel {name!r}", field="channels")
            r = rows[cols.present[name][rows]]
            cols.ch[name][r] = np.nan
        return int(rows.size)


FAULTS = {c.name: c for c in (DropSamples, OutlierBursts, MissedEvents, FalseEvents,
                              LateEvents, BiasStep, TimestampJitter, DuplicateFrames,
                              NaNSamples)}


def inject(dataset: Dataset, faults: Sequence[Fault], seed: int = 0) -> Dataset:
    """A corrupted copy of ``dataset`` with ``faults`` applied in order; ground truth and
    the rest of ``meta`` are shared, untouched.  Seeded: the same call gives the same copy,
    and fault ``k`` draws from its own stream ``(seed, k)``."""
    cols = _Columns(dataset.frames)
    applied = []
    for k, f in enumerate(faults):
        if not isinstance(f, Fault):
            raise InvalidParameterError(f"not a fault: {f!r}", field="faults")
        count = f.apply(cols, dataset, np.random.default_rng([int(seed), k]))
        applied.append({"fault": f.name, **asdict(f), "count": count})
    meta = {**dict(dataset.meta), "faults": applied, "fault_seed": int(seed)}
    return Dataset(cols.table(), dataset.truth, meta, strict=False)


def parse_fault(text: str) -> Fault:
    """``"name"`` or ``"name:field=value,..."`` (names: :data:`FAULTS`)."""
    name, _, rest = text.partition(":")
    cls = FAULTS.get(name.strip())
    if cls is None:
        raise InvalidParameterError(f"unknown fault {name!r}; known: {sorted(FAULTS)}",
                                    field="fault")
    types = {f.name: f.type for f in fields(cls)}
    kw = {}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, _, val = item.partition("=")
        if key not in types:
            raise InvalidParameterError(f"{name} has no field {key!r}", field="fault")
        if key == "channels":
            kw[key] = tuple(val.split("+"))
        elif key in ("kind", "channel"):
            kw[key] = val
        elif key in ("burst", "duration"):
            kw[key] = int(val)
        else:
            kw[key] = float(val)
    return cls(**kw)
