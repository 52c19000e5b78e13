"""A fixed-lag smoother as an :class:`legfg.types.Estimator`.

The problem-specific part is a *graph builder* with two methods:

- ``reset(prior, restart=False) -> GraphUpdate``: the first variable, its prior factor and
  time stamp (``restart``: a re-initialisation after a gtsam failure within a run, where a
  builder may keep what it has learned);
- ``add(frame, mean_of) -> GraphUpdate``: the variables and factors a frame brings (possibly
  none); ``mean_of(key)`` gives the current estimate of a variable in the window, for
  initial values, and raises :class:`NotInWindow` for one that has left it (marginalised):
  a builder may tie a new variable to an old one only while the old one is there.

A builder with model-parameter variables also has ``param_key()`` (the current one, or None)
and ``param_estimate(mean, cov) -> ParameterEstimate``: every estimate then carries the
parameters' marginal (``GaussianEstimate.params``).

A :class:`GraphUpdate` also names the variable whose estimate ``step`` returns (``key``) and
may carry ``predict``, a function mapping that variable's (mean, covariance) to the frame's
estimate when the frame adds no variable of its own (a flight sample bridged by one ballistic
factor, say).  The smoother owns everything else: the gtsam smoother, time stamps, the lag,
the record of smoothed estimates as variables leave the window, and recovery from a gtsam
linear-system failure.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import gtsam
import numpy as np

from legfg.errors import EstimatorFailure, InvalidDataError, InvalidParameterError
from legfg.filters.kalman import MAX_RESTART_INFLATION
from legfg.linalg import is_valid_gaussian
from legfg.types import Frame, GaussianEstimate
from legfg.validation import check_number, frame_order, relinearization

REPAIR_STEPS = 3  # relinearisations after a repair (see FixedLagSmoother._repair)
HARD_SIGMA = 1e-9  # the sigma of a hard constraint's rows in the batch smoother's marginals


#: what a failed update raises: gtsam's RuntimeError (indeterminant system), IndexError,
#: and ArithmeticError from a model evaluated at a diverged (finite but huge) state
_FAILURES = (RuntimeError, IndexError, ArithmeticError)
# (MAX_RESTART_INFLATION, the EKFs' cap too: beyond it the marginals lose positive
# definiteness in floating point, and a cold restart is the better answer)


class NotInWindow(IndexError):
    """``mean_of(key)`` of a variable that is not in the smoother (marginalised, or never
    added).  While a builder's ``add`` runs, a variable is still there if no update has
    been pushed since the one that last stamped it, even if the coming update takes it past
    the lag: gtsam marginalises after adding an update's factors, so a factor added then
    carries its information on.  After that push it is gone.  (Keys are the builder's: one
    that reuses key numbers after a restart must forget the old ones itself.)"""


class _Restarted(Exception):
    """Raised after a restart by the sustained-residual check: the frame is processed
    again by the fresh smoother."""


class _Diverged(RuntimeError):
    """A non-finite estimate, an indefinite marginal covariance or a state outside the
    model's domain: handled like a gtsam failure (restart from the last good estimate)."""


@dataclass
class GraphUpdate:
    factors: list = field(default_factory=list)
    values: dict = field(default_factory=dict)  # key -> initial vector
    timestamps: dict = field(default_factory=dict)  # key -> time
    key: int | None = None  # whose estimate step() returns
    predict: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None
    phase: str | None = None
    # (key, frame time, frame index, predict, phase) of estimates to keep as they leave the
    # window; a record leaves with its key, whose time stamp may be earlier than the frame's
    record: list = field(default_factory=list)
    # (old key, new key, factory): pending records of ``old key`` are now estimated from
    # ``new key`` with ``factory(frame time)`` as their predict (e.g. flight samples, once the
    # touchdown closes their flight, from the touchdown end, so that the lag benefits them)
    reanchor: tuple | None = None
    # the sensor-reading factors among ``factors`` (for the sustained-residual check)
    readings: list = field(default_factory=list)
    # a consistency check of the returned estimate (mean, cov) -> None, or why it is not
    # one the model allows (a touchdown far from the leg's rest length, say): a divergence
    check: Callable[[np.ndarray, np.ndarray], str | None] | None = None
    # factors added when the estimate is not acceptable (fails ``check``, the domain test,
    # or is not finite / positive definite), before the frame is given up: a constraint the
    # model implies but the sensors do not give (the leg's rest length at a touchdown), so
    # that the window can fix itself (see FixedLagSmoother._repair)
    repair: list = field(default_factory=list)


@frame_order
class FixedLagSmoother:
    """Fixed-lag smoothing over a graph builder.

    lag : window length in the problem's time unit.
    kind : "incremental" (gtsam IncrementalFixedLagSmoother, iSAM2; default) or "batch"
        (BatchFixedLagSmoother, Levenberg-Marquardt over the window).
    qr : use QR factorisation (iSAM2; multifrontal QR in the batch smoother's
        Levenberg-Marquardt), needed when some noise sigmas are ~1e-6 or less.
    relinearize_threshold, relinearize_skip : iSAM2 relinearisation settings.
    marginalize_every : if given (a time > 0), variables leave the window in blocks: time
        stamps are rounded down to multiples of it and gtsam's lag is ``lag +
        marginalize_every``, so every variable keeps at least ``lag`` (and at most ``lag + 2
        marginalize_every``) behind it.  Why: gtsam's IncrementalFixedLagSmoother orders the
        variables it marginalises first, which re-eliminates the whole window; once that
        is most of the tree, iSAM2 relinearises *every* factor in the window (its batch
        path).  Marginalising at every update makes each update cost the whole window;
        in blocks, that cost is paid once per block.  ``None``: at every update (the
        window is exactly ``lag``).
    divergence_chi2 : sustained-inconsistency check (off if None): when the mean whitened
        squared residual per degree of freedom of the builder's sensor readings
        (``GraphUpdate.readings``, at the estimate after their update) over the last
        ``divergence_window`` readings exceeds it, the smoother restarts from its last
        good estimate with the covariance times ``recovery_inflation``
        (``stats["nis_resets"]``).
    recovery_inflation : covariance factor of a restart after a sustained inconsistency
        or a rejected frame.
    max_consecutive_rejections : a frame that fails again after the restart (a gtsam
        failure, a non-finite or indefinite estimate, or -- when the builder has an
        ``outside_domain(mean, update)`` method -- a state outside the model's domain) is
        not applied: the smoother restarts from the last good estimate with the covariance
        times ``recovery_inflation ** n`` (n consecutive rejections, the factor at most
        :data:`MAX_RESTART_INFLATION`) and lists the frame in ``stats["rejected_frames"]``.
        More consecutive rejections than this make a cold restart (from the last good mean
        with the run's prior covariance added -- in another chart, the last covariance
        times :data:`MAX_RESTART_INFLATION` --; the builder's learned quantities back to
        their priors through its optional ``forget()``; ``stats["cold_restarts"]``); as
        many again after it raise :class:`~legfg.errors.EstimatorFailure`.  A rejected
        frame's estimate is the restart point (held, as the EKFs hold theirs; it is a
        sample's smoothed estimate too).  A rejected frame that changes the phase (the
        builder's optional ``event_restart``: a touchdown the flight estimate cannot reach)
        restarts the smoother in the new phase instead (``stats["event_restarts"]``); it
        stays counted as a rejection, and only a frame that is applied ends a run of
        rejections.  Frames that add nothing (a flight sample) neither end nor extend one.
        During a run of rejections, an event the builder refuses because it contradicts the
        smoother's phase (``InvalidDataError`` on field ``kind``: a liftoff in flight after
        the touchdown was rejected) is the smoother's own doing: it is listed with the
        rejected frames, held, and not applied, instead of raised.

    Before a frame is given up, its update's ``repair`` factors (if any) are added and the
    smoother iterates (``stats["repairs"]``, see :meth:`_repair`).
    """

    def __init__(self, builder, lag: float, kind: str = "incremental", qr: bool = True,
                 relinearize_threshold: float = 1e-3, relinearize_skip: int = 1,
                 marginalize_every: float | None = None,
                 divergence_chi2: float | None = None, divergence_window: int = 20,
                 recovery_inflation: float = 4.0, max_consecutive_rejections: int = 20):
        lag = check_number(lag, "lag", lambda v: v > 0, "must be > 0")
        if kind not in ("incremental", "batch"):
            raise InvalidParameterError(f"unknown smoother {kind!r}", field="kind")
        if marginalize_every is not None:
            check_number(marginalize_every, "marginalize_every", lambda v: v > 0,
                         "must be > 0 or None")
        self.builder, self.lag, self.kind = builder, float(lag), kind
        self._block = None if marginalize_every is None else float(marginalize_every)
        # the lag gtsam applies to the (rounded) time stamps
        self._gtsam_lag = self.lag if self._block is None else self.lag + self._block
        if divergence_chi2 is not None:
            check_number(divergence_chi2, "divergence_chi2", lambda v: v > 1,
                         "must be > 1 or None")
        check_number(divergence_window, "divergence_window", lambda v: v >= 1,
                     "must be >= 1", integer=True)
        check_number(recovery_inflation, "recovery_inflation", lambda v: v >= 1,
                     "must be >= 1")
        self._div_chi2, self._div_window = divergence_chi2, int(divergence_window)
        self._inflation = float(recovery_inflation)
        if not (isinstance(max_consecutive_rejections, (int, np.integer))
                and max_consecutive_rejections >= 0):
            raise InvalidParameterError("must be an integer >= 0",
                                        field="max_consecutive_rejections")
        self._max_rejected = int(max_consecutive_rejections)
        self._qr = qr
        self._thr, self._skip = relinearization(relinearize_threshold, relinearize_skip)
        self.smoothed: dict[int, GaussianEstimate] = {}  # frame index -> lagged estimate
        self._stats: dict = {}

    # -- gtsam plumbing -------------------------------------------------------------------
    def _new_smoother(self):
        if self.kind == "batch":
            lm = gtsam.LevenbergMarquardtParams()
            if self._qr:
                lm.setLinearSolverType("MULTIFRONTAL_QR")
            return gtsam.BatchFixedLagSmoother(self._gtsam_lag, lm)
        p = gtsam.ISAM2Params()
        if self._qr:
            p.setFactorization("QR")
        p.setRelinearizeThreshold(self._thr)
        p.relinearizeSkip = self._skip
        return gtsam.IncrementalFixedLagSmoother(self._gtsam_lag, p)

    def _stamps(self, timestamps: dict) -> dict:
        """The time stamps gtsam sees (rounded down to blocks, see ``marginalize_every``)."""
        if self._block is None:
            return {k: float(t) for k, t in timestamps.items()}
        b = self._block
        return {k: np.floor(t / b) * b for k, t in timestamps.items()}

    def _push(self, upd: GraphUpdate) -> None:
        graph = gtsam.NonlinearFactorGraph()
        for f in upd.factors:
            graph.add(f)
        values = gtsam.Values()
        for k, v in upd.values.items():
            values.insert(k, np.asarray(v, dtype=float))
        stamps = self._stamps(upd.timestamps)
        self._smoother.update(graph, values, stamps)
        self._stamp.update(stamps)
        self._cache = {}  # estimates change only when the smoother updates
        self._t_now = max([self._t_now, *stamps.values()])

    def _mean(self, key: int) -> np.ndarray:
        try:
            return np.asarray(self._smoother.calculateEstimateVector(key))
        except IndexError as e:  # gtsam's: not in the estimate
            raise NotInWindow(f"{gtsam.DefaultKeyFormatter(key)} is not in the smoother's "
                              f"window ({e})") from None

    def _estimate(self, key: int) -> tuple[np.ndarray, np.ndarray]:
        if key in self._cache:
            return self._cache[key]
        mean = self._mean(key)
        if self.kind == "incremental":
            cov = self._smoother.marginalCovariance(key)
        else:
            cov = self._batch_marginal(key)
        self._cache[key] = out = (np.asarray(mean), np.asarray(cov))
        return out

    def _batch_marginal(self, key: int) -> np.ndarray:
        """Marginal covariance of ``key`` in the batch smoother's window by a dense QR of the
        whitened Jacobian with ``key`` ordered last: ``(R_kk^T R_kk)^-1``.  (gtsam's
        ``Marginals`` factorises by Cholesky, which fails on tight noise models; the window
        is small, the batch smoother is the slow reference anyway.)  Hard constraints
        (``noiseModel.Constrained``) enter as rows of weight ``1 / HARD_SIGMA``, placed first
        so that Householder QR stays accurate."""
        values = self._smoother.calculateEstimate()
        window = self._smoother.getFactors()
        graph = gtsam.NonlinearFactorGraph()  # without the slots of removed factors
        for i in range(window.size()):
            if window.exists(i):
                graph.add(window.at(i))
        gfg = graph.linearize(values)
        for i in range(gfg.size()):
            f = gfg.at(i)
            if isinstance(f, gtsam.JacobianFactor) and f.isConstrained():
                sig = np.asarray(f.get_model().sigmas(), dtype=float)
                f.setModel(False, np.where(sig == 0, HARD_SIGMA, sig))
        keys = [k for k in graph.keyVector() if k != key] + [key]
        A, _ = gfg.jacobian(gtsam.Ordering(keys))
        A = A[np.argsort(-np.abs(A).max(axis=1), kind="stable")]
        d = values.atVector(key).size
        R = np.linalg.qr(A, mode="r")
        Rkk = R[-d:, -d:]
        try:
            inv = np.linalg.inv(Rkk)
        except np.linalg.LinAlgError:
            raise _Diverged("singular marginal information") from None
        return inv @ inv.T

    # -- Estimator interface ---------------------------------------------------------------
    @property
    def stats(self) -> dict:
        """Frames, recoveries from gtsam failures or non-finite estimates (with the frame
        index and reason in ``failures``), and the builder's own counts (its ``stats()``)."""
        out = self._stats
        if hasattr(self.builder, "stats"):
            out.update(self.builder.stats())
        return out

    def reset(self, prior: GaussianEstimate) -> None:
        self._smoother = self._new_smoother()
        self._t_now = -np.inf
        self._window: deque = deque()
        self._online: dict[int, GaussianEstimate] = {}  # of the frames in the window
        self._stamp: dict[int, float] = {}
        self._cache: dict = {}
        self.smoothed = {}
        self._stats = {"frames": 0, "recoveries": 0, "failures": [], "rejected_frames": []}
        self._rejected_run = 0
        self._cold = False  # a cold restart since the last accepted frame
        self._residuals: deque = deque(maxlen=self._div_window)
        self._last = self._prior = self._restart_point = prior
        self._push(self.builder.reset(prior))

    def step(self, frame: Frame) -> GaussianEstimate | None:
        try:
            est = self._attempt(frame)
        except InvalidDataError as e:
            if not (self._rejected_run and e.field == "kind"):
                raise
            # an event that contradicts the smoother's phase while it is rejecting frames
            # (a liftoff in flight after the touchdown was rejected): its own doing, not the
            # data's.  Not applied, listed with the rejected frames; the state is untouched
            # (as legfg.run(on_invalid="skip") would leave it).
            self._stats["rejected_frames"].append((frame.index, str(e)[:200]))
            return self._hold(frame)
        except _FAILURES as e:  # gtsam: indeterminant system; a model overflowing on a
            # diverged state (a finite but huge mean); and the like
            if self._last is None:
                raise EstimatorFailure(f"gtsam failed before any estimate: {e}",
                                       index=frame.index) from e
            self._stats["failures"].append((frame.index, str(e).splitlines()[0][:200]))
            self._stats["recoveries"] += 1
            try:
                self._restart(self._last)  # exactly the last good estimate: a gtsam failure
                est = self._attempt(frame)  # is often the linearisation's, not the state's
            except _FAILURES as e2:  # the frame itself is the trouble: it is not applied
                est = self._reject(frame, e2)
                if est is None:
                    return self._hold(frame)
                self._last = est  # restarted in the new phase: the restart point from now
                return est  # on, but still a rejection (the run of them goes on)
        self._stats["frames"] += 1  # accepted frames
        if est is not None:  # (a frame that adds nothing does not end a run of rejections)
            self._last = est
            self._rejected_run, self._cold = 0, False
        return est

    def _attempt(self, frame: Frame) -> GaussianEstimate | None:
        """``_step``, once more after a sustained-inconsistency restart; inconsistent again
        right after it is a divergence like any other."""
        try:
            return self._step(frame)
        except _Restarted:  # inconsistent: start again from the last good estimate
            pass
        try:
            return self._step(frame)
        except _Restarted as e:
            raise _Diverged("inconsistent again right after a restart") from e

    def _reject(self, frame: Frame, error: Exception) -> GaussianEstimate | None:
        """A frame that fails again after a restart is not applied: restart from the last
        good estimate, less confident (the covariance times ``recovery_inflation`` to the
        number of consecutive rejections, at most :data:`MAX_RESTART_INFLATION`: a state
        off by many sigmas is let go of geometrically), and count it.  If the frame is a
        phase change (the builder's optional ``event_restart(frame, last)`` gives an
        estimate in the new phase from the frame's readings and that inflated last good
        estimate), the restart is from that estimate, which is returned as the frame's
        (``stats["event_restarts"]``); the frame is still listed as rejected, since its
        factors were not applied.  After
        ``max_consecutive_rejections`` in a row the smoother is lost: it starts afresh (a
        cold restart, ``stats["cold_restarts"]``) from the last good mean with the run's
        initial prior covariance added, forgetting what it learned (model-error means, the
        leg's parameters: back to their priors, through the builder's ``forget()``); the
        cold estimate is the restart point until a frame is accepted; as many rejections
        again raise
        :class:`~legfg.errors.EstimatorFailure`."""
        self._stats["rejected_frames"].append((frame.index, str(error).splitlines()[0][:200]))
        self._rejected_run += 1
        if self._rejected_run > self._max_rejected and self._cold:
            raise EstimatorFailure(
                f"{self._rejected_run} consecutive frames failed after re-initialising, a "
                f"cold restart included; the last: {error}", index=frame.index) from error
        try:
            if self._rejected_run <= self._max_rejected:
                factor = min(self._inflation ** self._rejected_run, MAX_RESTART_INFLATION)
                last = self._inflated(self._last, factor)
                est = self._event_restart(frame, last)
                if est is None:
                    self._restart(last)
                return est
            self._cold, self._rejected_run = True, 0
            self._stats["cold_restarts"] = self._stats.get("cold_restarts", 0) + 1
            last = self._last
            if self._prior.phase == last.phase and np.shape(self._prior.cov) == np.shape(
                    last.cov):  # the prior's and the last good covariance: at least as
                # wide as either, and positive definite
                cov = np.asarray(self._prior.cov, float) + np.asarray(last.cov, float)
            else:  # another chart: the prior's covariance does not apply
                cov = MAX_RESTART_INFLATION * np.asarray(last.cov, float)
            # the cold estimate is the restart point from now on (no learned parameters)
            self._last = GaussianEstimate(last.t, last.mean, cov, phase=last.phase)
            self._restart(self._last, cold=True)
            return None
        except _FAILURES as e:
            raise EstimatorFailure(f"cannot re-initialise from the last good estimate: {e}",
                                   index=frame.index) from e

    def _event_restart(self, frame: Frame, last: GaussianEstimate) -> GaussianEstimate | None:
        """Restart in the phase a rejected frame starts (see :meth:`_reject`); None if the
        builder has no ``event_restart``, the frame is no phase change, or the estimate
        there is not a valid one (then the usual restart from ``last`` follows)."""
        hook = getattr(self.builder, "event_restart", None)
        prior = None if hook is None else hook(frame, last)
        if prior is None or not is_valid_gaussian(prior.mean, prior.cov):
            return None
        try:
            upd = self._restart(prior)
            mean, cov, why = self._validated(upd)
            if why is not None:
                return None
            est = GaussianEstimate(frame.t, mean.copy(), cov.copy(), phase=prior.phase,
                                   params=self._params())
        except _FAILURES:
            return None
        self._stats["event_restarts"] = self._stats.get("event_restarts", 0) + 1
        if frame.kind == "sample":  # a sample taken as the event: the restart is its estimate
            self._window.append((upd.key, self._stamp[upd.key], frame.index, None,
                                 prior.phase, float(frame.t)))
            self._online[frame.index] = est
        return est

    def _hold(self, frame: Frame) -> GaussianEstimate:
        """The estimate of a rejected frame: the point the smoother restarted from (the
        last good estimate, inflated; after a cold restart the cold estimate) at the frame's
        time -- what the EKFs return for a frame they do not apply -- with the last good
        estimate's discrete modes, if any.  It is a sample's smoothed estimate too (the
        frame never entered the graph)."""
        p = self._restart_point
        modes = p.modes if p.modes is not None else self._last.modes
        est = GaussianEstimate(frame.t, np.array(p.mean, dtype=float),
                               np.array(p.cov, dtype=float), modes=modes, phase=p.phase,
                               params=p.params)
        if frame.kind == "sample":
            self.smoothed[frame.index] = est
        return est

    def _inflated(self, est: GaussianEstimate, factor: float) -> GaussianEstimate:
        """``est`` with its covariance times ``factor`` (its model parameters', if any, times
        ``recovery_inflation`` at most: slow variables, not what ran away)."""
        p = est.params
        if p is not None:
            p = dataclasses.replace(p, cov=min(factor, self._inflation) * p.cov)
        return GaussianEstimate(est.t, est.mean, factor * est.cov, modes=est.modes,
                                phase=est.phase, params=p)

    def _restart(self, prior: GaussianEstimate, cold: bool = False) -> GraphUpdate:
        """A fresh gtsam smoother from ``prior`` (the last good estimate, inflated or
        not; a cold estimate; or an event restart's estimate in the new phase).  The pending
        lagged records lose their smoothing (counted in ``stats["lost_smoothed"]``): their
        smoothed estimate is their online one.  The old smoother already holds the frame
        that failed, so what it would give for them is not an estimate from good data (on
        40 CAM-RSM runs at 50-100 Hz, taking it where it was valid made the smoothed Es
        worse on average, 28.0 against 15.3 %, with some runs several times worse)."""
        self._stats["lost_smoothed"] = self._stats.get("lost_smoothed", 0) + len(self._window)
        for rec in self._window:
            if rec[2] in self._online:
                self.smoothed[rec[2]] = self._online[rec[2]]
        self._window, self._online = deque(), {}
        self._restart_point = prior
        self._smoother = self._new_smoother()
        self._stamp, self._cache, self._t_now = {}, {}, -np.inf
        if cold and hasattr(self.builder, "forget"):  # learned quantities back to priors
            self.builder.forget()
        upd = self.builder.reset(prior, restart=True)
        self._push(upd)
        self._keep_records(upd)  # (a builder's readings it can only place at the restart)
        return upd

    def _step(self, frame: Frame) -> GaussianEstimate | None:
        upd = self.builder.add(frame, self._mean)
        if upd.reanchor is not None:  # before the records leave: they move to the new key
            old, new, factory = upd.reanchor
            stamp = self._stamps({new: upd.timestamps[new]})[new]
            self._window = deque(
                (new, stamp, i, factory(t), ph, t) if k == old else (k, st, i, pr, ph, t)
                for k, st, i, pr, ph, t in self._window)
        if self._push_new(upd):
            if self._div_chi2 is not None and upd.readings:
                self._check_residuals(upd.readings)
        if upd.key is None:
            self._keep_records(upd)
            return None
        mean, cov, why = self._validated(upd)
        if why is not None and upd.repair:
            mean, cov, why = self._repair(upd)
        if why is not None:
            raise _Diverged(why)
        modes_of = getattr(self.builder, "modes_of", None)  # discrete modes, if it has any
        est = GaussianEstimate(frame.t, mean.copy(), cov.copy(), phase=upd.phase,
                               params=self._params(),
                               modes=None if modes_of is None else modes_of(self._mean))
        self._keep_records(upd)  # only once the frame is accepted
        # (the stand-in for its smoothed estimate if a restart loses the window; a builder
        # whose readings are recorded by later updates says so with ``defers_records``)
        if upd.record or getattr(self.builder, "defers_records", False):
            self._online[frame.index] = est
        return est

    def _push_new(self, upd: GraphUpdate) -> bool:
        """Add an update's factors and values, if it has any, after keeping the records
        it will marginalise; whether it had any."""
        if not (upd.factors or upd.values):
            return False
        self._record_leaving(max([self._t_now, *self._stamps(upd.timestamps).values()]))
        self._push(upd)
        return True

    def _repair(self, upd: GraphUpdate) -> tuple[np.ndarray, np.ndarray, str | None]:
        """Add ``upd.repair`` and iterate: iSAM2 takes one Gauss-Newton step per
        relinearisation, which happens every ``relinearize_skip`` updates, so the smoother
        is updated (without new factors) until the estimate passes or
        :data:`REPAIR_STEPS` relinearisations have been made.  (The batch smoother's
        Levenberg-Marquardt converges within the update: no iteration.)
        ``stats["repairs"]`` counts the repaired updates (a frame retried after a restart
        counts again)."""
        self._stats["repairs"] = self._stats.get("repairs", 0) + 1
        self._push(GraphUpdate(factors=list(upd.repair)))
        mean, cov, why = self._validated(upd)
        if self.kind == "batch":
            return mean, cov, why
        skip = max(1, int(self._skip))
        for i in range(REPAIR_STEPS * skip):
            if why is None:
                break
            self._push(GraphUpdate())
            if (i + 1) % skip == 0:
                mean, cov, why = self._validated(upd)
        return mean, cov, why

    def _validated(self, upd: GraphUpdate) -> tuple[np.ndarray, np.ndarray, str | None]:
        """The estimate ``step`` would return for ``upd`` and why it is not acceptable
        (None if it is): non-finite, not positive definite, outside the model's domain (the
        builder's ``outside_domain``), or failing the update's ``check``."""
        mean, cov = self._estimate(upd.key)
        if upd.predict is not None:
            mean, cov = upd.predict(mean, cov)
        if not (np.isfinite(mean).all() and np.isfinite(cov).all()):
            return mean, cov, "non-finite estimate"
        if not is_valid_gaussian(mean, cov):
            return mean, cov, "marginal covariance not positive definite"
        outside = getattr(self.builder, "outside_domain", None)
        if outside is not None and outside(mean, upd):
            return mean, cov, "state outside the model's domain"
        return mean, cov, None if upd.check is None else upd.check(mean, cov)

    def _keep_records(self, upd: GraphUpdate) -> None:
        for key, t, index, predict, phase in upd.record:
            self._window.append((key, self._stamp[key], index, predict, phase, t))

    def _params(self):
        """The builder's model-parameter estimate, if it has parameter variables: the
        marginal of its current one (``builder.param_key()``), converted by
        ``builder.param_estimate(mean, cov)``."""
        key_of = getattr(self.builder, "param_key", None)
        key = key_of() if key_of is not None else None
        if key is None:
            return None
        mean, cov = self._estimate(key)
        if not is_valid_gaussian(mean, cov):
            raise _Diverged("parameter marginal not finite or not positive definite")
        return self.builder.param_estimate(mean, cov)

    def _check_residuals(self, readings: list) -> None:
        """The sustained-inconsistency check (see ``divergence_chi2``).  A reading whose
        variables the update has just marginalised (the time of flight's liftoff variable,
        with a lag shorter than the flight) is not checked: it has no current estimate."""
        for f in readings:
            v = gtsam.Values()
            try:
                for k in f.keys():
                    v.insert(k, self._mean(k))
            except NotInWindow:
                continue
            self._residuals.append(2.0 * f.error(v) / f.dim())
        if len(self._residuals) >= self._div_window:
            m = float(np.mean(self._residuals))
            self._residuals.clear()
            if m > self._div_chi2 and self._last is not None:
                last = self._last
                self._stats["nis_resets"] = self._stats.get("nis_resets", 0) + 1
                self._restart(self._inflated(last, self._inflation))
                raise _Restarted

    def _record_leaving(self, t_next: float) -> None:
        """Keep the estimate of each recorded variable that the next update (to time
        ``t_next``) marginalises out: its estimate with (almost) the full lag behind it."""
        horizon = t_next - self._gtsam_lag
        while self._window and self._window[0][1] <= horizon + 1e-9 * max(1.0, abs(horizon)):
            key, _, index, predict, phase, t = self._window.popleft()
            online = self._online.pop(index, None)
            mean, cov = self._estimate(key)
            if predict is not None:
                mean, cov = predict(mean, cov)
            if not is_valid_gaussian(mean, cov):  # from a diverged smoother: its smoothing
                # is lost (counted), and the online estimate stands in
                self._stats["lost_smoothed"] = self._stats.get("lost_smoothed", 0) + 1
                if online is not None:
                    self.smoothed[index] = online
                continue
            self.smoothed[index] = GaussianEstimate(t, mean, cov, phase=phase)

    def window_estimates(self) -> dict[int, GaussianEstimate]:
        """Current smoothed estimates of the recorded frames still inside the window (frame
        index -> estimate), without changing anything."""
        out = {}
        for key, _, index, predict, phase, t in self._window:
            mean, cov = self._estimate(key)
            if predict is not None:
                mean, cov = predict(mean, cov)
            out[index] = GaussianEstimate(t, mean.copy(), cov.copy(), phase=phase)
        return out

    def finish(self) -> dict[int, GaussianEstimate]:
        """Smoothed estimates of every recorded frame: those that left the window with the
        full lag, and the rest from the final window.  Call after the last frame.  A
        builder with readings still waiting for others (its optional ``flush()``) adds them
        first."""
        flush = getattr(self.builder, "flush", None)
        if flush is not None:
            upd = flush(self._mean)
            self._push_new(upd)
            self._keep_records(upd)
        while self._window:
            key, _, index, predict, phase, t = self._window.popleft()
            self._online.pop(index, None)
            mean, cov = self._estimate(key)
            if predict is not None:
                mean, cov = predict(mean, cov)
            self.smoothed[index] = GaussianEstimate(t, mean, cov, phase=phase)
        return dict(sorted(self.smoothed.items()))
