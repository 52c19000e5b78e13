"""Seed 001's data-driven "legged odometer" (Reinstein & Hoffmann): stride length from
proprioception, one regression per gait period.

Per gait period (the joint samples from one ``"stride"`` boundary frame inclusive to the
next exclusive, see :mod:`legfg.problems.quadruped`), :func:`period_features` computes, per
channel (4 hips, 4 knees, 4 foot pressures; :data:`MODALITIES` picks subsets):

1. base features: amplitude (max - min), mean, variance (population) and integral
   (trapezoid with the sample period ``dt``): 12 channels x 4 = 48, seed 001's set;
2. their squares and cubes (48 + 48);
3. cross-channel combinations of the amplitudes and of the means (not of the variances or
   integrals, to keep the count manageable): for every channel pair ``i < j`` the sum, the
   ratio ``a_i a_j / (a_j^2 + eps^2)`` (a safe ``a_i / a_j``) and the product
   (66 pairs x 3 x 2 = 396 for the 12 channels);
4. the commanded motor frequency ``f``, ``f^2``, ``f^3`` (in every modality: the
   controller knows its command; ``"frequency"`` is these alone, seed 001's control).

Multimodal: 543 features; one sensor modality (4 channels): 87; frequency: 3.

:class:`LeggedOdometer` fits a scikit-learn pipeline on the periods of training runs
(:func:`stride_table`): :class:`~sklearn.preprocessing.StandardScaler` ->
:class:`~sklearn.feature_selection.SelectKBest` (univariate ``f_regression``) ->
:class:`~sklearn.linear_model.Ridge`.  Seed 001 selected its ~200 of thousands of
features by forward/backward stepwise regression on hours of data; here the univariate
screen (milliseconds, deterministic) is followed by a ridge penalty, which tames the
screen's correlated, redundant picks.  How many features to keep (:data:`K_GRID`, at most
``n_features``, 200 by default as seed 001 kept) and the penalty are chosen together by a
cross-validation grouped by run (strides within a run are correlated, so row-wise folds
would leak).  ``cv_by="frequency"`` holds out whole motor frequencies instead (seed 001's
test frequency is one the odometer has not seen); on validation runs of the
quadruped-odometry set-up (another seed than the benchmark's) it chose heavy penalties,
whose shrinkage biased the odometer on the low-friction grounds, and the INS-LO EKF did
worse with every modality than with folds by run.
On 30 simulated runs (5 grounds x 6 frequencies) the screen + ridge
predicted held-out runs as well as or better than a forward search
(:class:`~sklearn.feature_selection.SequentialFeatureSelector` from a pre-screened pool)
or a LassoCV selection, at 1/100 of their time.  Fits run with single-threaded BLAS:
these matrices are small, and threaded OpenBLAS on a busy 2-core machine was 100x slower.
``validation_rmse_`` is the out-of-fold RMSE of the chosen pipeline in the same folds
(slightly optimistic: the folds also chose ``k`` and the penalty): the stride factor's
noise sigma downstream.

:class:`StrideOdometer` runs a fitted odometer online, frame by frame.

Beyond seed 001, which measures the stride's length only: ``LeggedOdometer(target=...)``
learns either component of the period's horizontal displacement in the frame of the mean
of its two end headings (the frame of
:func:`legfg.factors.stride.stride_increment_factor` and of :class:`legfg.filters.ins.InsEkf`'s
stride update): ``"forward"`` along it and ``"lateral"`` across it (positive to the left).
:class:`IncrementOdometer` runs a forward and a lateral one together and reads
``[forward, lateral]`` at each gait-period end, which both estimators take in place of
``[length, 0]``: a body that crabs (its displacement a few degrees off its heading, as
the simulated quadruped on slippery ground) is no longer taken to move along its heading.
The sideways odometer learns how far the training grounds let the body slide; on unseen
ground it can be biased (``docs/results/quadruped-odometry.md``).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence

import numpy as np
from threadpoolctl import threadpool_limits

from legfg.errors import InvalidDataError, InvalidParameterError
from legfg.models.rigid import mean_heading, yaw_of_quats
from legfg.types import Dataset, Frame
from legfg.validation import FRAME_KINDS, check_number

FEET = ("FL", "FR", "HL", "HR")
#: The 12 channels, in the order of ``[joints (8), pressure (4)]``.
CHANNELS = (*(f"hip_{f}" for f in FEET), *(f"knee_{f}" for f in FEET),
            *(f"p_{f}" for f in FEET))
#: Modality -> indices into :data:`CHANNELS` ("frequency": none, the motor command alone).
MODALITIES: Mapping[str, tuple[int, ...]] = {
    "multimodal": tuple(range(12)),
    "hips": (0, 1, 2, 3),
    "knees": (4, 5, 6, 7),
    "pressure": (8, 9, 10, 11),
    "frequency": (),
}
BASE_TYPES = ("amp", "mean", "var", "int")
#: Base feature types combined across channel pairs.
CROSS_TYPES = ("amp", "mean")
#: Softening of the ratios' denominator (rad or N).
RATIO_EPS = 1e-3
#: How many features SelectKBest may keep: chosen with the ridge penalty by the grouped
#: cross-validation (at most ``n_features``).
K_GRID = (5, 10, 25, 50, 100, 200)
#: The ridge penalty grid (on standardised features).
DEFAULT_ALPHAS = tuple(np.logspace(-4, 3, 15))

_STRIDE = FRAME_KINDS.index("stride")
_N_JOINTS, _N_PRESSURE = 8, 4
#: What an odometer learns of a gait period's horizontal displacement: its length (seed
#: 001's), or its component along / across the mean of the period's end headings.
TARGETS = ("length", "forward", "lateral")


def _check_target(target: str) -> str:
    if target not in TARGETS:
        raise InvalidParameterError(f"must be one of {TARGETS}, got {target!r}",
                                    field="target")
    return target


def _check_modality(modality: str) -> tuple[int, ...]:
    if modality not in MODALITIES:
        raise InvalidParameterError(f"must be one of {tuple(MODALITIES)}, got {modality!r}",
                                    field="modality")
    return MODALITIES[modality]


def feature_names(modality: str = "multimodal") -> list[str]:
    """Names of :func:`period_features`' vector, in its order."""
    chans = [CHANNELS[c] for c in _check_modality(modality)]
    names = [f"{t}({c})" for t in BASE_TYPES for c in chans]
    names += [f"{n}^2" for n in names] + [f"{n}^3" for n in names]
    for t in CROSS_TYPES:
        for i in range(len(chans)):
            for j in range(i + 1, len(chans)):
                a, b = f"{t}({chans[i]})", f"{t}({chans[j]})"
                names += [f"{a}+{b}", f"{a}/{b}", f"{a}*{b}"]
    return names + ["freq", "freq^2", "freq^3"]


def period_features(joints: np.ndarray, pressure: np.ndarray, dt: float, freq: float,
                    modality: str = "multimodal") -> tuple[np.ndarray, list[str]]:
    """The feature vector of one gait period and its names (see the module docstring).

    Parameters
    ----------
    joints : (N, 8) joint angles of the period's samples, hips then knees (feet FL FR HL HR).
    pressure : (N, 4) foot pressures at the same samples.
    dt : the joint sample period (s), for the integrals.
    freq : the commanded motor frequency (Hz) of the period.
    modality : one of :data:`MODALITIES`.
    """
    chans = _check_modality(modality)
    J = np.asarray(joints, dtype=float)
    P = np.asarray(pressure, dtype=float)
    if J.ndim != 2 or J.shape[1] != _N_JOINTS or J.shape[0] < 1:
        raise InvalidDataError(f"expected (N >= 1, 8) joint samples, got {J.shape}",
                               field="joints")
    if P.shape != (J.shape[0], _N_PRESSURE):
        raise InvalidDataError(f"expected ({J.shape[0]}, 4) pressures, got {P.shape}",
                               field="pressure")
    if not (np.isfinite(dt) and dt > 0):
        raise InvalidParameterError(f"must be > 0, got {dt!r}", field="dt")
    if not np.isfinite(freq):
        raise InvalidDataError(f"non-finite motor frequency {freq!r}", field="freq")
    f = float(freq)
    out = []
    if chans:
        x = np.hstack([J, P])[:, list(chans)]
        base = np.stack([np.ptp(x, axis=0), x.mean(axis=0), x.var(axis=0),
                         np.trapezoid(x, dx=float(dt), axis=0)])  # (4 types, C)
        flat = base.ravel()
        out += [flat, flat ** 2, flat ** 3]
        iu, ju = np.triu_indices(len(chans), k=1)
        for t in CROSS_TYPES:
            v = base[BASE_TYPES.index(t)]
            a, b = v[iu], v[ju]
            ratio = a * b / (b * b + RATIO_EPS ** 2)
            out.append(np.stack([a + b, ratio, a * b], axis=1).ravel())
    out.append(np.array([f, f * f, f ** 3]))
    return np.concatenate(out), feature_names(modality)


# ------------------------------------------------------------------------------------------
# Training table
# ------------------------------------------------------------------------------------------
def _sample_mask(ds: Dataset) -> np.ndarray:
    ft = ds.frames
    for name in ("joints", "pressure"):
        if name not in ft.channels:
            raise InvalidDataError("a legged odometer needs joint and pressure channels",
                                   field=name)
    return ft.present["joints"] & ft.present["pressure"]


def joint_dt(ds: Dataset) -> float:
    """The joint sample period of ``ds``: ``1 / joint_hz`` of its config where the problem
    gives one, else the median spacing of the samples carrying joints and pressures."""
    cfg = ds.meta.get("config")
    hz = cfg.get("joint_hz") if isinstance(cfg, Mapping) else getattr(cfg, "joint_hz", None)
    if hz is not None:
        return 1.0 / float(hz)
    t = ds.frames.t[_sample_mask(ds)]
    if t.size < 2:
        raise InvalidDataError("fewer than two joint samples: no sample period",
                               field="joints")
    return float(np.median(np.diff(t)))


def _boundary_xy(ds: Dataset, idx: np.ndarray) -> np.ndarray:
    """Truth horizontal positions at the frames ``idx`` (interpolated at their times when
    the truth has its own time grid, e.g. after a fault changed the frames)."""
    if "pos" not in ds.truth:
        raise InvalidDataError("a training run needs the truth's positions", field="pos")
    pos = np.asarray(ds.truth["pos"], dtype=float)
    tt = ds.truth.get("t")
    if tt is None:
        if pos.shape[0] != len(ds.frames):
            raise InvalidDataError("truth positions without times must be given at every "
                                   "frame", field="pos")
        return pos[idx, :2]
    tt = np.asarray(tt, dtype=float)
    t = ds.frames.t[idx]
    return np.stack([np.interp(t, tt, pos[:, 0]), np.interp(t, tt, pos[:, 1])], axis=1)


def _boundary_heading(ds: Dataset, idx: np.ndarray) -> np.ndarray:
    """Truth headings (yaw, rad, in (-pi, pi]) at the frames ``idx``, from the truth's
    ``quat`` (w, x, y, z; body to world), interpolated at their times when the truth has
    its own time grid."""
    if "quat" not in ds.truth:
        raise InvalidDataError("a forward or lateral target needs the truth's attitude",
                               field="quat")
    q = np.asarray(ds.truth["quat"], dtype=float)
    if q.ndim != 2 or q.shape[1] != 4:
        raise InvalidDataError(f"expected (N, 4) quaternions, got {q.shape}", field="quat")
    psi = yaw_of_quats(q)
    tt = ds.truth.get("t")
    if tt is None:
        if q.shape[0] != len(ds.frames):
            raise InvalidDataError("truth attitudes without times must be given at every "
                                   "frame", field="quat")
        return psi[idx]
    # interpolated on the circle: a bad sample spoils its neighbours only, as a position's
    tt, t = np.asarray(tt, dtype=float), ds.frames.t[idx]
    return np.arctan2(np.interp(t, tt, np.sin(psi)), np.interp(t, tt, np.cos(psi)))


def increment_in_heading_frame(d: np.ndarray, psi_i: float, psi_j: float) -> np.ndarray:
    """A horizontal displacement ``d`` (2,) as ``[forward, lateral]`` in the frame of the
    mean of the headings ``psi_i`` and ``psi_j`` (the shorter way round), the frame of
    :func:`legfg.factors.stride.stride_increment_residual`."""
    phi = mean_heading(psi_i, psi_j)
    c, s = np.cos(phi), np.sin(phi)
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])


def stride_table(datasets: Sequence[Dataset], modality: str = "multimodal", *,
                 counts: dict | None = None, target: str = "length"
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(X, y, groups)`` over every complete gait period of every dataset.

    A period runs from one ``"stride"`` frame to the next (the partial ones before the
    first and after the last boundary are left out); ``X`` holds its features
    (:func:`period_features`, samples = frames carrying both joints and pressures, ``freq``
    from the opening boundary), ``y`` its ``target`` (:data:`TARGETS`; ``"length"``: the
    stride length, the truth's horizontal distance between the two boundaries, m;
    ``"forward"`` / ``"lateral"``: that displacement along / across the mean of the
    truth's headings at the boundaries, :func:`increment_in_heading_frame`) and ``groups``
    the index of its dataset.  Periods
    without joint samples and periods with non-finite values are skipped; ``counts`` (a
    dict, if given) receives ``periods`` (kept), ``no_joint_samples`` and ``non_finite``.
    """
    _check_modality(modality)
    _check_target(target)
    n_feat = len(feature_names(modality))
    rows, ys, groups = [], [], []
    c = {"periods": 0, "no_joint_samples": 0, "non_finite": 0}
    for g, ds in enumerate(datasets):
        ft = ds.frames
        mask = _sample_mask(ds)
        bounds = np.nonzero(ft.kind_code == _STRIDE)[0]
        if bounds.size < 2:
            continue
        dt = joint_dt(ds)
        samples = np.nonzero(mask)[0]
        xy = _boundary_xy(ds, bounds)
        psi = _boundary_heading(ds, bounds) if target != "length" else None
        has_f = "freq" in ft.channels
        for p, (k0, k1) in enumerate(zip(bounds[:-1], bounds[1:])):
            r = samples[(samples >= k0) & (samples < k1)]
            if r.size == 0:
                c["no_joint_samples"] += 1
                continue
            J, P = ft.channels["joints"][r], ft.channels["pressure"][r]
            f = float(ft.channels["freq"][k0]) if has_f and ft.present["freq"][k0] else np.nan
            if psi is None:
                y = float(np.hypot(*(xy[p + 1] - xy[p])))
            else:
                y = float(increment_in_heading_frame(xy[p + 1] - xy[p], psi[p], psi[p + 1])[
                    TARGETS.index(target) - 1])
            if not (np.isfinite(J).all() and np.isfinite(P).all() and np.isfinite(f)
                    and np.isfinite(y)):
                c["non_finite"] += 1
                continue
            rows.append(period_features(J, P, dt, f, modality)[0])
            c["periods"] += 1
            ys.append(y)
            groups.append(g)
    if counts is not None:
        counts.update(c)
    X = np.array(rows).reshape(len(rows), n_feat)
    return X, np.array(ys, dtype=float), np.array(groups, dtype=int)


# ------------------------------------------------------------------------------------------
# The odometer
# ------------------------------------------------------------------------------------------
class LeggedOdometer:
    """Seed 001's legged odometer: stride length from one gait period's features.

    Parameters
    ----------
    modality : one of :data:`MODALITIES`.
    target : what it learns, one of :data:`TARGETS` (see :func:`stride_table`): the
        stride length (default, seed 001's), or the period's displacement along
        (``"forward"``) or across (``"lateral"``) the mean of its end headings, for an
        :class:`IncrementOdometer`.
    n_features : how many features :class:`~sklearn.feature_selection.SelectKBest` keeps
        (at most all of the modality's).
    alphas : the ridge penalty grid.
    n_splits : folds of the grouped cross-validation (at most the number of runs).
    min_strides : the fewest training periods :meth:`fit` accepts.
    cv_by : "frequency" or "run": what the cross-validation's folds hold out.

    After :meth:`fit`: ``pipeline_``, ``feature_names_``, ``selected_features_``,
    ``k_`` and ``alpha_`` (chosen), ``validation_rmse_`` (m per stride, out-of-fold, folds
    grouped by run or frequency),
    ``mean_stride_`` (the target's mean), ``n_strides_``, ``n_runs_``, ``freq_range_``
    (the training periods' lowest and highest commanded frequency: :class:`StrideOdometer`
    does not read outside it by default), ``dt_`` (the training runs' joint sample period)
    and ``counts_`` (:func:`stride_table`'s kept and skipped periods).
    """

    target = "length"  # also what an odometer pickled before targets existed learned

    def __init__(self, modality: str = "multimodal", n_features: int = 200,
                 alphas: Sequence[float] = DEFAULT_ALPHAS, n_splits: int = 5,
                 min_strides: int = 10, cv_by: str = "run", target: str = "length"):
        _check_modality(modality)
        self.target = _check_target(target)
        for name, v, lo in (("n_features", n_features, 1), ("n_splits", n_splits, 2),
                            ("min_strides", min_strides, 2)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise InvalidParameterError(f"must be an integer >= {lo}, got {v!r}",
                                            field=name)
        a = np.asarray(alphas, dtype=float)
        if a.ndim != 1 or a.size == 0 or not (np.isfinite(a).all() and (a > 0).all()):
            raise InvalidParameterError("must be a non-empty sequence of positive numbers",
                                        field="alphas")
        self.modality, self.n_features = modality, int(n_features)
        self.alphas, self.n_splits, self.min_strides = a, int(n_splits), int(min_strides)
        self.k_grid = K_GRID
        if cv_by not in ("frequency", "run"):
            raise InvalidParameterError(f"must be 'frequency' or 'run', got {cv_by!r}",
                                        field="cv_by")
        self.cv_by = cv_by

    def _pipeline(self, n_cols: int, k: int | None = None, alpha: float = 1.0):
        from sklearn.feature_selection import SelectKBest, f_regression
        from sklearn.linear_model import Ridge
        from sklearn.pipeline import Pipeline
        from sklearn.preprocessing import StandardScaler

        k = min(self.n_features if k is None else k, n_cols)
        return Pipeline([("scale", StandardScaler()),
                         ("select", SelectKBest(f_regression, k=k)),
                         ("regress", Ridge(alpha=alpha))])

    def _cv_groups(self, X: np.ndarray, groups: np.ndarray) -> np.ndarray:
        """The cross-validation's groups: the run (default), or with
        ``cv_by="frequency"`` the motor frequency when the training runs span several."""
        f = X[:, feature_names(self.modality).index("freq")]
        by_freq = self.cv_by == "frequency" and np.unique(np.round(f, 9)).size >= 2
        return np.round(f, 9) if by_freq else groups

    def fit(self, datasets: Sequence[Dataset]) -> LeggedOdometer:
        """Fit on every complete gait period of the training runs (their truth gives the
        targets); returns ``self``."""
        datasets = list(datasets)
        counts: dict = {}
        X, y, groups = stride_table(datasets, self.modality, counts=counts,
                                    target=self.target)
        dts = {round(joint_dt(datasets[g]), 12) for g in np.unique(groups)}
        if len(dts) > 1:
            raise InvalidDataError(f"the training runs' joint sample periods differ: "
                                   f"{sorted(dts)}", field="joints")
        self.fit_table(X, y, groups)
        self.dt_ = dts.pop()
        self.counts_ = counts
        return self

    def fit_table(self, X: np.ndarray, y: np.ndarray, groups: np.ndarray) -> LeggedOdometer:
        """Fit on a :func:`stride_table` (rows of this odometer's modality); returns
        ``self``.  ``dt_`` is not set (:meth:`fit` sets it)."""
        from sklearn.model_selection import GroupKFold, cross_val_predict

        names = feature_names(self.modality)
        X = np.asarray(X, dtype=float)
        y = np.asarray(y, dtype=float).reshape(-1)
        groups = np.asarray(groups).reshape(-1)
        if X.ndim != 2 or X.shape[1] != len(names):
            raise InvalidDataError(f"expected ({len(names)})-column rows of modality "
                                   f"{self.modality!r}, got {X.shape}", field="X")
        if not (X.shape[0] == y.size == groups.size):
            raise InvalidDataError(f"{X.shape[0]} rows, {y.size} targets, {groups.size} "
                                   "groups", field="y")
        if y.size < self.min_strides:
            raise InvalidDataError(f"{y.size} gait periods; the odometer needs at least "
                                   f"{self.min_strides}", field="y")
        if not (np.isfinite(X).all() and np.isfinite(y).all()):
            raise InvalidDataError("non-finite features or stride lengths", field="X")
        n_groups = np.unique(groups).size
        if n_groups < 2:
            raise InvalidDataError("the grouped cross-validation needs at least two runs",
                                   field="groups")
        from sklearn.model_selection import GridSearchCV

        cv_groups = self._cv_groups(X, groups)
        cv = GroupKFold(n_splits=min(self.n_splits, np.unique(cv_groups).size))
        ks = sorted({min(k, X.shape[1]) for k in self.k_grid if k <= self.n_features}
                    | {min(self.n_features, X.shape[1])})
        grid = {"select__k": ks, "regress__alpha": list(self.alphas)}
        with threadpool_limits(1, user_api="blas"):
            search = GridSearchCV(self._pipeline(X.shape[1]), grid, cv=cv,
                                  scoring="neg_mean_squared_error")
            search.fit(X, y, groups=cv_groups)
            best = search.best_params_
            self.k_, self.alpha_ = int(best["select__k"]), float(best["regress__alpha"])
            y_cv = cross_val_predict(self._pipeline(X.shape[1], self.k_, self.alpha_), X, y,
                                     groups=cv_groups, cv=cv)
            self.pipeline_ = self._pipeline(X.shape[1], self.k_, self.alpha_).fit(X, y)
        support = self.pipeline_.named_steps["select"].get_support()
        self.feature_names_ = names
        self.selected_features_ = [n for n, s in zip(names, support) if s]
        self.validation_predictions_ = y_cv
        self.validation_rmse_ = float(np.sqrt(np.mean((y_cv - y) ** 2)))
        self.mean_stride_ = float(y.mean())
        self.n_strides_, self.n_runs_ = int(y.size), int(n_groups)
        f = X[:, names.index("freq")]
        self.freq_range_ = (float(f.min()), float(f.max()))
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "pipeline_"):
            raise InvalidParameterError("the odometer is not fitted (call fit first)",
                                        field="odometer")

    def predict(self, X: np.ndarray) -> np.ndarray:
        """The target (m; the stride length by default) of the periods whose features are
        the rows of ``X``."""
        self._check_fitted()
        X = np.asarray(X, dtype=float)
        n = len(self.feature_names_)
        if X.ndim != 2 or X.shape[1] != n:
            raise InvalidDataError(f"expected (N, {n}) features, got {X.shape}", field="X")
        if not np.isfinite(X).all():
            raise InvalidDataError("non-finite features", field="X")
        with threadpool_limits(1, user_api="blas"):
            return self.pipeline_.predict(X)


class StrideOdometer:
    """A fitted :class:`LeggedOdometer` online: :meth:`step` buffers the joint and pressure
    samples of the current gait period and, at each ``"stride"`` frame, returns the
    predicted length (m) of the period just ended (None at the first boundary, at every
    other frame, for a period without joint samples and for one in which no foot's
    pressure reached ``contact_threshold`` (N) -- the robot did not walk on the ground --,
    both counted in ``stats``).

    ``dt``: the joint sample period for the integrals (default: the training runs').
    ``sigma`` is the odometer's ``validation_rmse_``, the prediction's noise sigma.

    ``outside``: what to do with a period whose commanded frequency lies outside the
    training runs' range (``odometer.freq_range_``; a linear model with cubic frequency
    terms extrapolated there can be off by many strides -- at 0.25 Hz, below seed 001's
    trained 0.5-1.75 Hz, by 0.3-0.6 m on a 2-3 cm stride in the quadruped-odometry suite).
    "drop" (default): no reading (counted in ``stats["out_of_range_periods"]``, and a
    warning at the first one after a reset), so an estimator keeps to its other sensors;
    "use": predict anyway (counted in ``stats["extrapolated_periods"]``).  Held-out
    frequencies inside the range, as in seed 001's protocol, are read as usual.  An
    odometer fitted before the range was recorded (no ``freq_range_``) is read
    everywhere.
    """

    def __init__(self, odometer: LeggedOdometer, dt: float | None = None,
                 contact_threshold: float = 0.2, outside: str = "drop"):
        odometer._check_fitted()
        dt = getattr(odometer, "dt_", None) if dt is None else dt
        if dt is None or not (np.isfinite(dt) and dt > 0):
            raise InvalidParameterError(f"must be > 0, got {dt!r} (an odometer fitted by "
                                        "fit_table needs dt)", field="dt")
        if not (np.isfinite(contact_threshold) and contact_threshold >= 0):
            raise InvalidParameterError(f"must be >= 0, got {contact_threshold!r}",
                                        field="contact_threshold")
        if outside not in ("drop", "use"):
            raise InvalidParameterError(f"must be 'drop' or 'use', got {outside!r}",
                                        field="outside")
        self.odometer, self.dt = odometer, float(dt)
        self.contact_threshold = float(contact_threshold)
        self.outside = outside
        self._freq_lo, self._freq_hi = getattr(odometer, "freq_range_", (-np.inf, np.inf))
        self.sigma = odometer.validation_rmse_
        self.reset()

    def reset(self) -> None:
        """Forget the current period (the next boundary opens the first one)."""
        self._joints: list[np.ndarray] = []
        self._pressure: list[np.ndarray] = []
        self._freq: float | None = None
        self.stats = {"frames": 0, "strides": 0, "empty_periods": 0, "no_contact_periods": 0,
                      "out_of_range_periods": 0, "extrapolated_periods": 0}

    def step(self, frame: Frame) -> float | None:
        d = frame.data
        reading = {}
        for name, size in (("joints", _N_JOINTS), ("pressure", _N_PRESSURE)):
            if name in d:
                v = np.asarray(d[name], dtype=float)
                if v.shape != (size,):
                    raise InvalidDataError(f"expected shape ({size},), got {v.shape}",
                                           index=frame.index, field=name)
                if not np.isfinite(v).all():
                    raise InvalidDataError("non-finite value", index=frame.index, field=name)
                reading[name] = v
        stride = frame.kind == "stride"
        if stride:
            f = d.get("freq")
            if f is None or np.size(f) != 1 or not np.isfinite(np.asarray(f, float)).all():
                raise InvalidDataError(f"a stride frame needs a finite motor frequency, got "
                                       f"{f!r}", index=frame.index, field="freq")
        self.stats["frames"] += 1
        out = None
        if stride:
            if self._freq is not None:
                lo, hi = self._freq_lo, self._freq_hi
                inside = lo - 1e-9 <= self._freq <= hi + 1e-9
                if self._joints and np.max(self._pressure) < self.contact_threshold:
                    self.stats["no_contact_periods"] += 1
                elif self._joints and not inside and self.outside == "drop":
                    if not self.stats["out_of_range_periods"]:
                        warnings.warn(
                            f"StrideOdometer: the motor frequency {self._freq:g} Hz is "
                            f"outside the training runs' {lo:g}-{hi:g} Hz; its gait periods "
                            f"are not read (outside='use' extrapolates)", stacklevel=2)
                    self.stats["out_of_range_periods"] += 1
                elif self._joints:
                    self.stats["extrapolated_periods"] += int(not inside)
                    x, _ = period_features(np.array(self._joints), np.array(self._pressure),
                                           self.dt, self._freq, self.odometer.modality)
                    out = float(self.odometer.predict(x[None])[0])
                    self.stats["strides"] += 1
                else:
                    self.stats["empty_periods"] += 1
            self._joints, self._pressure = [], []
            self._freq = float(np.asarray(d["freq"], float).reshape(-1)[0])
        if self._freq is not None and len(reading) == 2:
            self._joints.append(reading["joints"])
            self._pressure.append(reading["pressure"])
        return out


class IncrementOdometer:
    """A gait period's horizontal displacement ``[forward, lateral]`` (m, in the frame of
    the mean of its end headings) from two online odometers read at the same frames:
    ``forward`` and ``lateral`` are :class:`StrideOdometer` s of odometers fitted with
    ``target="forward"`` and ``target="lateral"`` (:meth:`from_models` builds them), or
    any objects with ``step(frame) -> float | None``, ``reset()`` and ``sigma``.

    :meth:`step` returns the 2-vector at a gait-period end where both read a finite value
    (None elsewhere; a period only one of them read is counted in ``stats["unpaired"]``).
    ``sigma`` is the forward reading's sigma and ``lateral_sigma`` the lateral one's:
    :class:`legfg.filters.ins.InsEkf` and :class:`legfg.smoothers.quadruped.StrideSmoother`
    take them for the stride update's two components (seed 001's odometer: ``[length, 0]``
    with the configured sideways sigma).
    """

    def __init__(self, forward, lateral):
        for name, odo, want in (("forward", forward, "forward"),
                                ("lateral", lateral, "lateral")):
            if not all(hasattr(odo, a) for a in ("step", "reset", "sigma")):
                raise InvalidParameterError("needs an online odometer (step, reset, sigma), "
                                            f"got {type(odo).__name__}", field=name)
            model = getattr(odo, "odometer", None)
            target = getattr(model, "target", None) if model is not None else None
            if model is not None and target != want:
                raise InvalidParameterError(f"its odometer was fitted with target="
                                            f"{target or 'length'!r}, not {want!r}",
                                            field=name)
            check_number(odo.sigma, name, lambda v: v > 0, "its sigma must be > 0")
        self.forward, self.lateral = forward, lateral
        self.sigma, self.lateral_sigma = float(forward.sigma), float(lateral.sigma)
        self.reset()

    @classmethod
    def from_models(cls, forward: LeggedOdometer, lateral: LeggedOdometer,
                    dt: float | None = None, contact_threshold: float = 0.2,
                    outside: str = "drop") -> IncrementOdometer:
        """From two fitted :class:`LeggedOdometer` s (targets ``"forward"`` and
        ``"lateral"``), each run by a :class:`StrideOdometer` with ``dt``,
        ``contact_threshold`` and ``outside``."""
        return cls(StrideOdometer(forward, dt, contact_threshold, outside),
                   StrideOdometer(lateral, dt, contact_threshold, outside))

    def reset(self) -> None:
        self.forward.reset()
        self.lateral.reset()
        self._unpaired = 0

    @property
    def stats(self) -> dict:
        return {**getattr(self.forward, "stats", {}), "unpaired": self._unpaired}

    def step(self, frame: Frame) -> np.ndarray | None:
        f = _finite(self.forward.step(frame))
        s = _finite(self.lateral.step(frame))
        if f is None and s is None:
            return None
        if f is None or s is None:
            self._unpaired += 1
            return None
        return np.array([f, s])


def _finite(reading) -> float | None:
    if reading is None:
        return None
    v = float(reading)
    return v if np.isfinite(v) else None
