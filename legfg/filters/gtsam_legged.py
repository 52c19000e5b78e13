"""GTSAM's own legged estimators behind legfg's one estimator interface.

GTSAM 4.3 ships four contact-aided IMU estimators (``gtsam/navigation/LeggedEstimator.h``),
selected here by ``kind``:

- ``"invariant-ekf"``: :class:`gtsam.LeggedInvariantEKF`, a left-linear (invariant) EKF on
  ``ExtendedPose3(2 + k)`` = (R, p, v, one world foothold per foot), sequential contact
  updates (Hartley et al. 2020);
- ``"invariant-iekf"``: :class:`gtsam.LeggedInvariantIEKF`, the same state, each contact
  packet solved as a small nonlinear graph (Levenberg-Marquardt) instead;
- ``"fixed-lag"``: :class:`gtsam.LeggedFixedLagSmoother`, a batch fixed-lag smoother with a
  NavState node per contact packet, ``ImuFactor2`` between them and one IMU bias variable
  (held by a 1e-6 prior: in effect the bias of ``params``);
- ``"combined-fixed-lag"``: :class:`gtsam.LeggedCombinedFixedLagSmoother`, the same with
  ``CombinedImuFactor`` links and a bias per node (random walk).

All four estimate the pose and velocity of the **IMU** frame in the world (z up, gravity
``-g`` on z); contact measurements are foot points in the *body* frame, mapped into the
IMU frame by ``params.body_P_imu`` (identity by default: legfg's simulated robots have the
IMU at the body origin).

Interface (:class:`GtsamLeggedEstimator`):

- ``reset(prior)``: the prior's ``mean = [p, v, q_wxyz]`` (world) and ``cov`` 9x9 over
  ``(dp, dv, dtheta)`` -- legfg's chart, :mod:`legfg.filters.ins`: ``p_true = p + dp``,
  ``v_true = v + dv``, ``R_true = exp([dtheta]x) R`` (attitude error in the world frame).
  GTSAM's chart is the right (body-frame) perturbation ``X = X_hat Exp(xi)`` with ``xi =
  (omega, rho_p, rho_v)``, to first order ``dtheta = R omega``, ``dp = R rho_p``, ``dv = R
  rho_v``; the covariance is rotated and permuted accordingly in both directions (exact
  at the mean).  The foothold blocks of the filters' initial covariance are
  ``footholdInitSigma^2 I`` (as GTSAM's example), the initial footholds zero.
  ``"combined-fixed-lag"`` without the full-contact initialisation puts a separate
  world-frame prior on the velocity (GTSAM's ``PriorFactor<Vector3>``): its block is
  passed in the world frame, and GTSAM drops the pose-velocity correlation.
- ``step(frame)``: (1) IMU prediction; (2) the frame's contact packet, if any; (3) the
  estimate.

**Hold convention** (``hold="previous"``, GTSAM's example ``replay_legged_estimator``): a
frame first predicts over ``(t_prev, t]`` with the IMU sample *held* from the latest
earlier frame that carried one (zero-order hold, forward: a sample acts over the interval
after it), then takes its own ``gyro`` / ``acc`` as the new held sample, then processes
its contact packet.  ``hold="current"``: the frame's own sample is taken first and acts
over the interval that ends at it.  Frames before the first IMU sample do not predict.
``dt`` is the time since the previous frame: a frame without an IMU sample (a contact
packet between two samples) splits the held sample's interval into two predictions with
the same input.

**Contact packets**: a frame carrying ``contact`` (k floats, > 0.5 = in contact, k =
``feet``) and ``foot_pos`` (3k = x y z per foot, body frame, or (k, 3); values of feet not
in contact are ignored but must be finite) is one packet: a ``gtsam.ContactMeasurement``
per foot in contact, with ``touchdown`` from the frame's ``touchdown`` channel (k floats,
> 0.5) if it has one, else the rising edge of that foot's flag since the previous packet
(all feet are "up" before the first packet).  ``processContacts`` is called with every
packet, an empty one (all feet up) too: GTSAM accepts it and uses it to close the feet's
stance episodes.  A frame without ``contact`` is not a packet (``foot_pos`` alone is
rejected).

**Initialisation**: with ``full_contact_init`` (GTSAM's ``useFullContactInitialization``,
the default) the estimators ignore IMU samples until the first packet with *every* foot
in contact (GTSAM needs >= 3 feet for it), where an inverse-kinematics solve fused with
the prior sets roll, pitch, height and zero velocity (x, y and yaw are the prior's; the
terrain is at the height prior's height, else 0).  Until then :meth:`step` returns
**None** -- GTSAM keeps the prior unpropagated, and an estimate that ignores the elapsed
time would be wrong for a moving robot; ``stats["initialized_at"]`` is the time of that
packet.  Without it the estimators start from the prior at once.

**Covariance**: the filters' bindings expose ``covariance()`` (the full (9 + 3k)^2
matrix); its base block, converted to legfg's chart, is the estimate's ``cov``.  The
smoothers' bindings expose no covariance (no marginals of the underlying
``BatchFixedLagSmoother``): their ``cov`` is NaN-filled.  The estimate's ``params`` holds
GTSAM's IMU bias estimate (``b_ax .. b_gz``: the fixed bias of ``params`` for the
filters) with a NaN covariance.

**Height prior**: ``terrain_height`` (None: off) switches GTSAM's foothold height prior on
for every packet within ``height_prior_for`` seconds after the first frame (None: always).

Errors: a frame with non-finite or wrongly shaped ``gyro`` / ``acc`` / ``contact`` /
``foot_pos`` / ``touchdown``, or a time not after the previous frame's, raises
:class:`~legfg.errors.InvalidDataError` (frame index, field) before any state changes; a
packet for another number of feet than ``feet`` raises
:class:`~legfg.errors.InvalidParameterError` (``field="feet"``); an exception inside GTSAM
becomes :class:`~legfg.errors.EstimatorFailure`.

Cost (measured on a loaded 2-core machine, wall time of ``step`` per frame, median):
GTSAM's EKF prediction itself is ~10 us; the adapter (checks, conversion of the estimate
and its covariance) brings an IMU-only frame to 30-70 us for every kind.  A packet: EKF
~0.1-0.2 ms, IEKF ~0.3 ms, the smoothers 3 ms (staircase: ~10 packets per second, lag 1 s)
to 7-11 ms (simulated quadruped: 50 packets per second) -- the batch smoother re-solves
its window, so their cost grows with ``lag`` times the packet rate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import gtsam
import numpy as np

from legfg.errors import EstimatorFailure, InvalidDataError, InvalidParameterError, LegfgError
from legfg.filters.ins import BIAS_NAMES
from legfg.models.rigid import quat_to_rot
from legfg.types import Frame, GaussianEstimate, ParameterEstimate
from legfg.validation import check_prior, frame_order

KINDS = ("invariant-ekf", "invariant-iekf", "fixed-lag", "combined-fixed-lag")
HOLDS = ("previous", "current")
_CLASSES = {
    "invariant-ekf": "LeggedInvariantEKF",
    "invariant-iekf": "LeggedInvariantIEKF",
    "fixed-lag": "LeggedFixedLagSmoother",
    "combined-fixed-lag": "LeggedCombinedFixedLagSmoother",
}
#: Which kinds' bindings expose a covariance.
HAS_COVARIANCE = {"invariant-ekf": True, "invariant-iekf": True, "fixed-lag": False,
                  "combined-fixed-lag": False}
_PARAM_FIELDS = ("preintegrationParams", "body_P_imu", "footholdProcessSigma",
                 "footholdInitSigma", "contactCovariance", "heightPriorSigma",
                 "useRobustContactNoise", "robustContactHuberK", "imuBias",
                 "biasAccRandomWalkSigma", "biasOmegaRandomWalkSigma",
                 "useFullContactInitialization", "marginalizeLeavingFoot")
_NAN9 = np.full((9, 9), np.nan)
_NAN6 = np.full((6, 6), np.nan)


def _positive(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InvalidParameterError(f"must be a number, got {value!r}", field=name) from None
    if not (v > 0 and math.isfinite(v)):
        raise InvalidParameterError(f"must be > 0 and finite, got {value!r}", field=name)
    return v


def _pose3(value, name: str = "body_P_imu") -> gtsam.Pose3:
    """A gtsam.Pose3 from None (identity), a Pose3, a 4x4 homogeneous matrix or a
    translation (3,) (identity rotation)."""
    if value is None:
        return gtsam.Pose3()
    if isinstance(value, gtsam.Pose3):
        return value
    a = np.asarray(value, dtype=float)
    if a.shape == (3,) and np.all(np.isfinite(a)):
        return gtsam.Pose3(gtsam.Rot3(), a)
    if a.shape == (4, 4) and np.all(np.isfinite(a)):
        R = a[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
            raise InvalidParameterError("the rotation block is not a rotation", field=name)
        return gtsam.Pose3(gtsam.Rot3(R), a[:3, 3])
    raise InvalidParameterError("must be None, a gtsam.Pose3, a 4x4 matrix or a "
                                f"translation (3,), got shape {a.shape}", field=name)


def make_params(
    gyro_sigma: float = 8e-4,
    acc_sigma: float = 2e-2,
    contact_sigma: float | Sequence[float] = (0.03, 0.03, 0.02),
    *,
    integration_sigma: float = 1e-3,
    robust: bool = False,
    huber_k: float = 2.0,
    gravity: float = 9.81,
    body_P_imu=None,
    height_prior_sigma: float = 0.02,
    foothold_process_sigma: float = 1e-4,
    foothold_init_sigma: float = 0.5,
    bias: Sequence[float] | None = None,
    bias_acc_walk: float = 5e-3,
    bias_gyro_walk: float = 1e-4,
    full_contact_init: bool = True,
    marginalize_leaving_foot: bool = True,
) -> gtsam.LeggedEstimatorParams:
    """``gtsam.LeggedEstimatorParams`` from SI values.  The defaults are those of GTSAM's
    staircase example (``make_legged_estimator_params``) except ``body_P_imu``.

    gyro_sigma, acc_sigma, integration_sigma : continuous-time noise densities (rad/s/sqrt(Hz),
        m/s^2/sqrt(Hz), m/s/sqrt(Hz)): GTSAM's preintegration covariances are their squares
        times I (the filters' process noise over ``dt`` is ``sigma^2 dt``).  A white noise of
        ``s`` per sample at ``f`` Hz is a density of ``s / sqrt(f)``.
    contact_sigma : the foot-point measurement sigma (m), one number or x y z.
    robust : a Huber contact noise with threshold ``huber_k`` (``useRobustContactNoise``;
        used by the graph-based kinds only -- the invariant EKF ignores it).
    gravity : ``PreintegrationParams.MakeSharedU(gravity)`` (world z up).
    body_P_imu : the IMU's pose in the body frame (None: identity; a gtsam.Pose3, a 4x4
        matrix or a translation); foot points are given in the body frame.
    height_prior_sigma : sigma (m) of the foothold height prior (when switched on).
    foothold_process_sigma, foothold_init_sigma : foothold random walk (m/sqrt(s)) and the
        sigma (m) of a new foothold (touchdown).
    bias : a constant IMU bias ``[b_a (3), b_g (3)]`` removed from the samples (None: zero).
    bias_acc_walk, bias_gyro_walk : bias random walks of ``"combined-fixed-lag"``.
    full_contact_init : wait for the first all-feet packet and initialise from it.
    marginalize_leaving_foot : give a foot that leaves the ground a fresh prior.
    """
    p = gtsam.LeggedEstimatorParams()
    pim = gtsam.PreintegrationParams.MakeSharedU(_positive("gravity", gravity))
    pim.setGyroscopeCovariance(np.eye(3) * _positive("gyro_sigma", gyro_sigma) ** 2)
    pim.setAccelerometerCovariance(np.eye(3) * _positive("acc_sigma", acc_sigma) ** 2)
    pim.setIntegrationCovariance(np.eye(3) * _positive("integration_sigma",
                                                       integration_sigma) ** 2)
    p.preintegrationParams = pim
    p.body_P_imu = _pose3(body_P_imu)
    cs = np.broadcast_to(np.asarray(contact_sigma, dtype=float), (3,)) if np.ndim(
        contact_sigma) in (0, 1) and np.size(contact_sigma) in (1, 3) else None
    if cs is None or not np.all((cs > 0) & np.isfinite(cs)):
        raise InvalidParameterError(f"must be one or three positive sigmas, got "
                                    f"{contact_sigma!r}", field="contact_sigma")
    p.contactCovariance = np.diag(cs ** 2)
    p.heightPriorSigma = _positive("height_prior_sigma", height_prior_sigma)
    p.footholdProcessSigma = _positive("foothold_process_sigma", foothold_process_sigma)
    p.footholdInitSigma = _positive("foothold_init_sigma", foothold_init_sigma)
    p.useRobustContactNoise = bool(robust)
    p.robustContactHuberK = _positive("huber_k", huber_k)
    if bias is None:
        p.imuBias = gtsam.imuBias.ConstantBias()
    else:
        b = np.asarray(bias, dtype=float)
        if b.shape != (6,) or not np.all(np.isfinite(b)):
            raise InvalidParameterError("must be 6 finite numbers [b_a, b_g]", field="bias")
        p.imuBias = gtsam.imuBias.ConstantBias(b[:3], b[3:])
    p.biasAccRandomWalkSigma = _positive("bias_acc_walk", bias_acc_walk)
    p.biasOmegaRandomWalkSigma = _positive("bias_gyro_walk", bias_gyro_walk)
    p.useFullContactInitialization = bool(full_contact_init)
    p.marginalizeLeavingFoot = bool(marginalize_leaving_foot)
    return p


def copy_params(params: gtsam.LeggedEstimatorParams, **overrides) -> gtsam.LeggedEstimatorParams:
    """A field-by-field copy (the bindings have no copy constructor); ``overrides`` sets
    fields by their GTSAM names.  ``preintegrationParams`` is shared (a shared pointer)."""
    out = gtsam.LeggedEstimatorParams()
    for name in _PARAM_FIELDS:
        setattr(out, name, overrides.pop(name, getattr(params, name)))
    if overrides:
        raise InvalidParameterError(f"unknown field(s) {sorted(overrides)}", field="params")
    return out


def _chart(R: np.ndarray) -> np.ndarray:
    """``T`` with ``e = T xi``: legfg's error ``(dp, dv, dtheta)`` from GTSAM's tangent
    ``(omega, rho_p, rho_v)`` (right perturbation) at attitude ``R``; T is orthogonal."""
    T = np.zeros((9, 9))
    T[0:3, 3:6] = R
    T[3:6, 6:9] = R
    T[6:9, 0:3] = R
    return T


@frame_order
class GtsamLeggedEstimator:
    """One of GTSAM's legged estimators (module docstring) as a legfg estimator.

    kind : one of :data:`KINDS`.
    feet : the number of feet, or their names (GTSAM's foot names; default ``foot_i``).
    params : ``gtsam.LeggedEstimatorParams`` (e.g. :func:`make_params`, never modified) or
        None (``make_params()``).
    lag : the smoothers' lag (s).
    robust : None (as ``params`` say) or a Huber contact noise on/off (a copy of
        ``params`` with ``useRobustContactNoise`` set).
    terrain_height, height_prior_for : the height prior (module docstring).
    hold : "previous" (GTSAM's example, the default): a sample acts over the interval
        after it; "current": over the interval that ends at its frame -- the convention of
        IMUs that report the mean (or the integral) over their sample period, such as
        :mod:`legfg.problems.quadruped` (``meta["imu_sample"] == "period-mean"``).
    """

    def __init__(self, kind: str, feet: int | Sequence[str] = 4,
                 params: gtsam.LeggedEstimatorParams | None = None, lag: float = 1.0,
                 robust: bool | None = None, terrain_height: float | None = None,
                 height_prior_for: float | None = None, hold: str = "previous"):
        if hold not in HOLDS:
            raise InvalidParameterError(f"must be one of {HOLDS}, got {hold!r}", field="hold")
        self.hold = hold
        if kind not in KINDS:
            raise InvalidParameterError(f"must be one of {KINDS}, got {kind!r}", field="kind")
        self.kind = kind
        if isinstance(feet, (int, np.integer)) and not isinstance(feet, bool):
            self.feet, self.foot_names = int(feet), []
        elif isinstance(feet, Sequence) and not isinstance(feet, str) and all(
                isinstance(n, str) for n in feet):
            self.feet, self.foot_names = len(feet), list(feet)
            if len(set(self.foot_names)) != self.feet:
                raise InvalidParameterError("foot names must be distinct", field="feet")
        else:
            raise InvalidParameterError(f"must be a number of feet or their names, got "
                                        f"{feet!r}", field="feet")
        if self.feet < 1:
            raise InvalidParameterError(f"must be >= 1, got {self.feet}", field="feet")
        if params is None:
            params = make_params(robust=bool(robust))
        elif not isinstance(params, gtsam.LeggedEstimatorParams):
            raise InvalidParameterError("must be a gtsam.LeggedEstimatorParams or None",
                                        field="params")
        elif robust is not None:
            params = copy_params(params, useRobustContactNoise=bool(robust))
        if params.preintegrationParams is None:
            raise InvalidParameterError("preintegrationParams must be set", field="params")
        self.params = params
        self.full_contact_init = bool(params.useFullContactInitialization)
        if self.full_contact_init and self.feet < 3:
            raise InvalidParameterError(
                "GTSAM's full-contact initialisation needs >= 3 feet (it would never "
                "start); use make_params(full_contact_init=False)", field="feet")
        self.lag = _positive("lag", lag)
        if terrain_height is not None and not math.isfinite(float(terrain_height)):
            raise InvalidParameterError("must be finite or None", field="terrain_height")
        self.terrain_height = None if terrain_height is None else float(terrain_height)
        self.height_prior_for = (None if height_prior_for is None
                                 else float(height_prior_for))
        if self.height_prior_for is not None and not self.height_prior_for >= 0:
            raise InvalidParameterError("must be >= 0 or None", field="height_prior_for")
        self._est = None
        self.stats: dict = {}

    # -- interface -------------------------------------------------------------------------
    def reset(self, prior: GaussianEstimate) -> None:
        m, P = check_prior(prior, 10, 9, quaternion=slice(6, 10), what="[p, v, q_wxyz]")
        R = quat_to_rot(m[6:])
        nav = gtsam.NavState(gtsam.Rot3(R), m[:3].copy(), m[3:6].copy())
        T = _chart(R)
        P9 = T.T @ (0.5 * (P + P.T)) @ T  # GTSAM's chart (omega, rho_p, rho_v)
        k = self.feet
        footholds = np.zeros((3, k))
        cls = getattr(gtsam, _CLASSES[self.kind])
        try:
            if self.kind.startswith("invariant"):
                P0 = np.zeros((9 + 3 * k, 9 + 3 * k))
                P0[:9, :9] = P9
                P0[9:, 9:] = np.eye(3 * k) * self.params.footholdInitSigma ** 2
                self._est = cls(nav, footholds, P0, self.params, self.foot_names)
            else:
                if self.kind == "combined-fixed-lag" and not self.full_contact_init:
                    P9[6:9, 6:9] = P[3:6, 3:6]  # a world-frame velocity prior in GTSAM
                self._est = cls(nav, footholds, P9, self.params, self.lag, self.foot_names)
        except (RuntimeError, ValueError, TypeError, IndexError) as e:
            raise InvalidParameterError(f"GTSAM rejected the estimator: {e}",
                                        field="params") from e
        self._t = float(prior.t)
        self._first_t: float | None = None
        self._held: tuple[np.ndarray, np.ndarray] | None = None
        self._up = np.zeros(k, dtype=bool)  # contact flags of the previous packet
        self._initialized = not self.full_contact_init
        self.stats = {"kind": self.kind, "frames": 0, "imu_samples": 0, "predicts": 0,
                      "packets": 0, "empty_packets": 0, "contacts": 0, "touchdowns": 0,
                      "frames_before_init": 0,
                      "initialized_at": None if self.full_contact_init else self._t}

    def step(self, frame: Frame) -> GaussianEstimate | None:
        # (the frame's order and time, and a reset before it: frame_order)
        imu, packet = self._check(frame)  # nothing changes before this passes
        try:
            if self._first_t is None:
                self._first_t = frame.t
            dt = frame.t - self._t
            if imu is not None and self.hold == "current":
                self._held = imu
            if self._held is not None and dt > 0:
                self._est.predict(self._held[0], self._held[1], dt)
                self.stats["predicts"] += 1
            self._t = frame.t
            if imu is not None:
                self._held = imu
                self.stats["imu_samples"] += 1
            if packet is not None:
                self._process(frame.t, *packet)
        except LegfgError:
            raise
        except Exception as e:  # an error inside GTSAM
            raise EstimatorFailure(f"{_CLASSES[self.kind]}: {e}", index=frame.index) from e
        self.stats["frames"] += 1
        if not self._initialized:
            self.stats["frames_before_init"] += 1
            return None
        return self.estimate()

    def estimate(self) -> GaussianEstimate:
        """The current estimate (``t`` of the last frame; see the module docstring)."""
        x = self._est.estimate()
        rot = x.rotation()
        R = rot.matrix()
        X = x.xMatrix()
        q = rot.toQuaternion()
        s = 1.0 if q.w() >= 0 else -1.0  # w >= 0, as legfg.models.rigid.rot_to_quat
        mean = np.array([*X[:, 0], *X[:, 1], s * q.w(), s * q.x(), s * q.y(), s * q.z()])
        if HAS_COVARIANCE[self.kind]:
            T = _chart(R)
            cov = T @ np.asarray(self._est.covariance())[:9, :9] @ T.T
            cov = 0.5 * (cov + cov.T)
        else:
            cov = _NAN9.copy()
        b = self._est.estimateBias()
        bias = ParameterEstimate(BIAS_NAMES, np.concatenate(
            [np.asarray(b.accelerometer()).ravel(), np.asarray(b.gyroscope()).ravel()]),
            _NAN6.copy())
        return GaussianEstimate(self._t, mean, cov, params=bias)

    @property
    def initialized(self) -> bool:
        """True once the estimator runs (after the first all-feet packet, see above)."""
        return self._initialized

    @property
    def gtsam_estimator(self):
        """The wrapped gtsam object (None before :meth:`reset`)."""
        return self._est

    # -- internals --------------------------------------------------------------------------
    def _check(self, frame: Frame):
        """Validate a frame; returns ``(imu or None, packet or None)``."""
        i, d = frame.index, frame.data
        gyro, acc = d.get("gyro"), d.get("acc")
        imu = None
        if (gyro is None) != (acc is None):
            raise InvalidDataError("an IMU sample needs gyro and acc", index=i,
                                   field="gyro" if gyro is None else "acc")
        if gyro is not None:
            imu = (_vector(gyro, (3,), i, "gyro"), _vector(acc, (3,), i, "acc"))
        k = self.feet
        if "contact" not in d:
            for name in ("foot_pos", "touchdown"):
                if name in d:
                    raise InvalidDataError(f"{name} without contact flags", index=i,
                                           field="contact")
            return imu, None
        c = _vector(d["contact"], None, i, "contact")
        if c.ndim != 1:
            raise InvalidDataError(f"must be one flag per foot, got shape {c.shape}",
                                   index=i, field="contact")
        if c.shape[0] != k:
            raise InvalidParameterError(f"frame {i} has contact flags for {c.shape[0]} feet, "
                                        f"the estimator has {k}", field="feet")
        on = c > 0.5
        fp = None
        if "foot_pos" in d:
            fp = _vector(d["foot_pos"], None, i, "foot_pos")
            if fp.shape == (3 * k,):
                fp = fp.reshape(k, 3)
            elif fp.shape != (k, 3):
                raise InvalidDataError(f"must be {3 * k} numbers (x y z per foot) or ({k}, 3), "
                                       f"got shape {fp.shape}", index=i, field="foot_pos")
        elif on.any():
            raise InvalidDataError("feet in contact without foot_pos", index=i,
                                   field="foot_pos")
        if "touchdown" in d:
            td = _vector(d["touchdown"], (k,), i, "touchdown") > 0.5
        else:
            td = on & ~self._up
        return imu, (on, td, fp)

    def _process(self, t: float, on: np.ndarray, td: np.ndarray, fp) -> None:
        meas = []
        for j in np.nonzero(on)[0]:
            m = gtsam.ContactMeasurement()
            m.foot = int(j)
            m.bodyPoint = fp[j]
            m.touchdown = bool(td[j])
            meas.append(m)
        if self.terrain_height is not None and (
                self.height_prior_for is None or t - self._first_t <= self.height_prior_for):
            self._est.turnHeightPriorOn(self.terrain_height)
        else:
            self._est.turnHeightPriorOff()
        self._est.processContacts(meas)
        self._up = on
        s = self.stats
        s["packets"] += 1
        s["empty_packets"] += not meas
        s["contacts"] += len(meas)
        s["touchdowns"] += int(td[on].sum())
        if not self._initialized and len(meas) == self.feet:
            self._initialized = True  # GTSAM's full-contact initialisation ran
            s["initialized_at"] = t


def _vector(value, shape, index, name) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidDataError(f"not a number: {value!r}", index=index, field=name) from None
    if shape is not None and a.shape != shape:
        raise InvalidDataError(f"must have shape {shape}, got {a.shape}", index=index,
                               field=name)
    if not np.isfinite(a).all():
        raise InvalidDataError("non-finite value", index=index, field=name)
    return a
