"""legfg's stride-increment fixed-lag smoother for a legged robot (seed 001's sensors).

Variables at *keyframes* -- every ``1 / keyframe_hz`` seconds and at every gait-period
boundary (a ``"stride"`` frame) --: pose ``X(k)`` (gtsam ``Pose3``, body to world),
velocity ``V(k)`` (world) and IMU bias ``B(k)``.  Factors:

- gtsam's ``CombinedImuFactor`` between consecutive keyframes (IMU preintegration with
  the bias random walk; an IMU sample covers the period that ends at its frame, as in
  :mod:`legfg.filters.ins`);
- a stride-increment factor (:func:`legfg.factors.stride.stride_increment_factor`; with
  ``increment=False`` the length-only :func:`~legfg.factors.stride.stride_factor`)
  between the keyframes at the start and end of each gait period, the length's sigma
  the odometer's validation error, the sideways displacement's ``lateral_sigma``;
- non-holonomic constraints (:func:`legfg.factors.stride.nhc_factor`) at every keyframe
  after the static phase: by default (``nhc="vertical"``) on the vertical body velocity
  only, the increment factor carrying the lateral one over each period (``"full"``: both
  at every keyframe, ``"none"``); with ``nhc_between``, at ``config.nhc_hz`` between
  keyframes as well (:func:`legfg.factors.stride.preintegrated_nhc_factor`);
- during the static phase (the first ``align_s`` seconds, as the EKF's alignment):
  zero-velocity priors and zero-motion between keyframes (which makes the gyro bias
  observable, as the EKF's alignment assumes a zero rate), so attitude and biases are
  estimated by the graph instead of by a separate alignment;
- priors on the first keyframe from the run's prior, and on its bias.

The window is gtsam's ``IncrementalFixedLagSmoother`` (iSAM2) with lag ``lag`` seconds;
the lag must exceed a gait period (a stride factor needs the keyframe at its period's
start still in the window: if it has left, the stride is skipped and counted in
``stats["strides_skipped"]``).  ``step`` returns, at a keyframe, the smoother's estimate
of the current keyframe with its marginal covariance; between keyframes, the IMU
prediction from the last keyframe (its covariance the keyframe's plus the preintegrated
noise, approximately).  Every keyframe's estimate at the moment it is about to leave the
window is kept (``smoothed``, by frame index) and :meth:`finish` adds the rest.

Estimates follow :mod:`legfg.filters.ins`: ``mean = [p, v, q_wxyz]``, ``cov`` 9x9 over
``(dp, dv, dtheta)`` in the world frame, biases in ``params``.  The smoother keeps its own
(manifold) variables, so it does not use :class:`legfg.smoothers.fixed_lag.FixedLagSmoother`,
whose builders have vector variables; a gtsam failure restarts it from the last estimate
with an inflated covariance (``stats["restarts"]``).
"""

from __future__ import annotations

import dataclasses
import math

import gtsam
import numpy as np

from legfg.errors import EstimatorFailure, InvalidDataError, InvalidParameterError
from legfg.factors.stride import (
    foot_fixed_factor,
    foot_height_factor,
    foot_velocity_factor,
    foothold_factor,
    foothold_residual,
    foothold_velocity_residual,
    nhc_factor,
    odometer_bias_stride_factor,
    preintegrated_foothold_factor,
    preintegrated_foothold_noise,
    preintegrated_nhc_factor,
    preintegrated_nhc_noise,
    slip_components,
    slip_mode_foothold_factor,
    slip_mode_foothold_velocity_factor,
    slip_mode_preintegrated_foothold_factor,
    slip_velocity_components,
    stride_factor,
    stride_increment_factor,
)
from legfg.filters.ins import (
    BIAS_NAMES,
    PACKET_RATES,
    InsConfig,
    centred_rate,
    imu_sample,
    lateral_sigma_of,
    stride_reading,
    stride_sigma_of,
)
from legfg.models.rigid import quat_to_rot, rot_to_quat
from legfg.types import Frame, GaussianEstimate, ParameterEstimate
from legfg.validation import (
    body_in_imu,
    check_number,
    check_prior,
    feet_vectors,
    frame_order,
    relinearization,
)

X = gtsam.symbol_shorthand.X
V = gtsam.symbol_shorthand.V
B = gtsam.symbol_shorthand.B
F = gtsam.symbol_shorthand.F  # footholds
O = gtsam.symbol_shorthand.O  # the odometer's bias, one per stride factor


def preintegration_params(c: InsConfig) -> gtsam.PreintegrationCombinedParams:
    """gtsam's IMU noise from legfg's per-sample sigmas (continuous densities: a per-sample
    sigma at ``imu_hz`` is ``sigma / sqrt(imu_hz)`` per sqrt(Hz))."""
    p = gtsam.PreintegrationCombinedParams.MakeSharedU(c.g)
    p.setAccelerometerCovariance(np.eye(3) * c.acc_noise ** 2 / c.imu_hz)
    p.setGyroscopeCovariance(np.eye(3) * c.gyro_noise ** 2 / c.imu_hz)
    p.setIntegrationCovariance(np.eye(3) * 1e-8)
    p.setBiasAccCovariance(np.eye(3) * max(c.acc_bias_walk, 1e-6) ** 2)
    p.setBiasOmegaCovariance(np.eye(3) * max(c.gyro_bias_walk, 1e-7) ** 2)
    return p


def _world_cov(R: np.ndarray, pose_cov: np.ndarray, vel_cov: np.ndarray) -> np.ndarray:
    """9x9 ``(dp, dv, dtheta)`` world-frame covariance from gtsam's Pose3 marginal
    (``[omega, v]`` in the body frame) and the velocity marginal."""
    A = np.zeros((9, 9))
    A[0:3, 0:3] = pose_cov[3:, 3:]
    A[0:3, 6:9] = pose_cov[3:, :3]
    A[6:9, 0:3] = pose_cov[:3, 3:]
    A[6:9, 6:9] = pose_cov[:3, :3]
    T = np.eye(9)
    T[0:3, 0:3] = R
    T[6:9, 6:9] = R
    out = T @ A @ T.T
    out[3:6, 3:6] = vel_cov
    return out


@frame_order
class StrideSmoother:
    """The smoother of the module docstring.

    config : IMU and aiding noise (:class:`legfg.filters.ins.InsConfig`; its
        ``align_s`` is the zero-velocity window, ``nhc_*`` the constraints' sigmas).
    odometer : ``step(frame) -> float | None`` and ``reset()`` (e.g.
        :class:`legfg.filters.legged_odometer.StrideOdometer`), or one that reads
        ``[forward, lateral]`` (:class:`~legfg.filters.legged_odometer.IncrementOdometer`,
        for the increment factor without ``odometer_bias``); None: no stride factors.
    stride_sigma, lateral_sigma : the stride reading's sigmas along and across the mean
        heading (default: the odometer's ``sigma`` and ``lateral_sigma`` where it has them,
        else the config's).
    lag : window (s); keyframe_hz : keyframe rate (Hz).
    nhc_between : the non-holonomic constraints (``nhc``'s axes and sigmas) also between
        keyframes, at the config's ``nhc_hz`` (the EKF's rate), each tied to the last
        keyframe's pose, velocity and IMU bias through the IMU preintegrated since it
        (:func:`~legfg.factors.stride.preintegrated_nhc_factor`, its noise the
        constraint's plus the preintegrated one); they join the next keyframe's update:
        the constraints' rate without a keyframe each (counted in
        ``stats["nhc_between"]``, those a restart drops included).  Off by default.
    contacts : leg odometry from contact packets (frames with ``contact`` and
        ``foot_pos``, optionally ``touchdown``): a keyframe at every ``contact_every``-th
        packet, and for every foot in contact at this packet and the previous one (and
        not touching down anew) a :func:`~legfg.factors.stride.foot_fixed_factor`
        ``contact_model="pairwise"``), or -- the default, ``"foothold"`` -- a foothold
        variable per stance episode with a :func:`~legfg.factors.stride.foothold_factor`
        at every packet (sigma ``contact_sigma`` m per axis; a Huber kernel of threshold
        ``contact_huber`` if given).  ``contact_between`` (footholds only): the packets
        between keyframes are used as well, each stance foot's reading tied to the last
        keyframe's pose and velocity through the IMU preintegrated since it
        (:func:`~legfg.factors.stride.preintegrated_foothold_factor`, its noise the
        kinematics' plus the preintegrated one): every packet's leg odometry at the cost of
        ``contact_every``-sparse keyframes (with slip modes, each packet's factor a
        max-mixture with its own ``p_slip``; the mode posterior is reported at the
        keyframes).  ``body_P_imu``: the IMU's pose in the body frame
        (4x4) when the feet are given in the body frame and the IMU is elsewhere.
        ``terrain_height``: a height prior (sigma ``height_prior_sigma``) on every stance
        foot of a keyframe's packet within ``height_prior_for`` seconds of the first frame
        (None: always) -- GTSAM's legged estimators' option of the same name.
    slip_sigma : with footholds, a discrete slip mode per stance foot and packet: the
        foothold factor becomes a max-mixture (:mod:`legfg.factors.slip_mode`) of stuck
        (``contact_sigma``) and slipping (``slip_sigma``, m) components, prior weights
        from the frame's ``p_slip`` channel (one probability per foot, e.g. seed 003's
        slip HMM; with ``contact_every > 1`` the largest since the last packet used) or
        ``slip_prior``; estimates then carry ``modes={"slip": (k,)}``, each
        stance foot's mode posterior at the estimate.
    velocity_sigma : leg odometry's velocity as well (m/s per axis; None: not used): at a
        keyframe's packet with ``foot_vel`` (12, body-frame foot velocities relative to
        the body, differential kinematics of measured joint velocities), every foothold
        factor's foot also has a :func:`~legfg.factors.stride.foot_velocity_factor` (its
        world velocity ``v + R (omega x f + df/dt)`` is zero; ``omega`` the frame's gyro
        less the bias estimate); with slip modes the two are one reading with one mode
        (:func:`~legfg.factors.stride.slip_mode_foothold_velocity_factor`; slipping
        velocity sigma ``slip_velocity_sigma``), so a slide shows at once, before the
        foot has moved by ``contact_sigma``.  Without slip modes a foot's first packet of
        a stance has no velocity factor (it is still braking; a Huber kernel,
        ``contact_huber``, applies to the velocity factors too).  Keyframe packets whose
        velocities cannot be used (no ``foot_vel``, or no gyro sample yet) are counted in
        ``stats["velocity_skipped"]``.
    packet_rate : the angular velocity in the velocity factors.  "sample" (default): the
        packet's own IMU sample, the mean over the IMU period that ends at the packet
        (half a period behind the instantaneous joint velocities).  "centred": the mean
        of that sample and the next (:func:`legfg.filters.ins.centred_rate`), so each
        packet's keyframe is made one IMU sample late, when the next sample arrives (the
        estimate returned at the packet's own frame is the IMU prediction; the keyframe's
        slip posterior is reported at the next frame, with ``modes["slip_index"]`` the
        packet's frame index).  A ``p_slip_held`` channel on that next frame (one
        probability per foot, e.g. a detector that also waited for the sample:
        :class:`legfg.filters.foot_slip.SlipAwareEstimator` with ``packet_rate=
        "centred"``) is then the held packet's slip prior in place of its own ``p_slip``.
        Needs ``velocity_sigma``, ``contact_every=1`` and no ``contact_between``; a packet
        whose frame has no sample of its own, or whose next sample is missing or more
        than :data:`~legfg.filters.ins.CENTRE_GAP` periods (``config.imu_hz``) later, is
        not centred (``stats["rate_uncentred"]``).
    slip_tangential : with slip modes and velocities, a slide is along the ground: the
        velocity's vertical axis has ``velocity_sigma`` in both modes (it holds the foot
        to the ground, and says nothing of the mode; see
        :func:`~legfg.factors.stride.slip_velocity_components`).  Off by default.
    foot_radius : with ``velocity_sigma``, the feet are spheres of this radius (m; 0: point
        feet) centred at ``foot_pos``, and what stays put is the point touching the (flat,
        level) ground, not the rolling sphere's centre: the packets must then carry
        ``foot_rate`` (12, each foot's angular velocity relative to the body, body frame)
        -- see :func:`~legfg.factors.stride.foot_velocity_residual`.
    slip_gate : drop a stance foot's foothold factor at a packet whose ``p_slip`` for it
        exceeds this (seed 003's use of its detector: a slipping foot is not a contact);
        counted in ``stats["gated"]``.
    odometer_bias : the stride odometer's bias as a variable (prior sigma, m per gait
        period; None, the default: none): a reading is the true length plus the bias
        (:func:`~legfg.factors.stride.odometer_bias_stride_factor`), one variable per
        stride factor tied to the previous one by a random walk of
        ``odometer_bias_walk`` (m per gait period).  A learned odometer's validation error
        says nothing of its bias on ground or at a speed it was not trained on; with leg
        odometry (``contacts``) or velocities the smoother estimates it (the estimate:
        ``stats["odometer_bias"]``, m).  A variable that has left the window is started
        again from its last estimate with the prior's sigma.
    smoothed_cov : "strides" (default): the smoothed record has marginal covariances at the
        gait-period boundaries only (the points seed 001 scores) and NaN elsewhere -- the
        marginal of a keyframe at the old end of the window costs ~0.5 ms, 5-10x the
        current one's; "all": everywhere.
    """

    def __init__(self, config: InsConfig | None = None, odometer=None, lag: float = 3.0,
                 keyframe_hz: float = 5.0, nhc: str = "vertical", nhc_between: bool = False,
                 increment: bool = True,
                 lateral_sigma: float | None = None,
                 stride_sigma: float | None = None, relinearize_threshold: float = 0.01,
                 relinearize_skip: int = 1, smoothed_cov: str = "strides",
                 contacts: bool = False, contact_sigma: float = 0.02,
                 contact_every: int = 1, contact_huber: float | None = None,
                 contact_model: str = "foothold", contact_between: bool = False,
                 body_P_imu: np.ndarray | None = None, terrain_height: float | None = None,
                 height_prior_for: float | None = None, height_prior_sigma: float = 0.02,
                 hold: str = "current", slip_sigma: float | None = None,
                 slip_prior: float = 0.1, slip_gate: float | None = None,
                 velocity_sigma: float | None = None, slip_velocity_sigma: float = 0.5,
                 foot_radius: float = 0.0, odometer_bias: float | None = None,
                 odometer_bias_walk: float = 0.001, packet_rate: str = "sample",
                 slip_tangential: bool = False):
        self.config = config or InsConfig()
        self.slip_tangential = bool(slip_tangential)
        if packet_rate not in PACKET_RATES:
            raise InvalidParameterError(f"must be one of {PACKET_RATES}, got "
                                        f"{packet_rate!r}", field="packet_rate")
        if packet_rate == "centred" and (velocity_sigma is None or contact_every != 1
                                         or contact_between):
            raise InvalidParameterError("a centred rate is for the velocity factors of "
                                        "every packet: it needs velocity_sigma, "
                                        "contact_every=1 and no contact_between",
                                        field="packet_rate")
        self.packet_rate = packet_rate
        for name, v, optional in (("odometer_bias", odometer_bias, True),
                                  ("odometer_bias_walk", odometer_bias_walk, False)):
            if (v is not None or not optional) and not (
                    isinstance(v, (int, float)) and not isinstance(v, bool)
                    and math.isfinite(v) and v > 0):
                raise InvalidParameterError(f"must be > 0, got {v!r}", field=name)
        if odometer_bias is not None and odometer is None:
            raise InvalidParameterError("an odometer bias needs an odometer",
                                        field="odometer_bias")
        self.odometer_bias = None if odometer_bias is None else float(odometer_bias)
        self.odometer_bias_walk = float(odometer_bias_walk)
        for name, v in (("lag", lag), ("keyframe_hz", keyframe_hz)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InvalidParameterError(f"must be > 0, got {v!r}", field=name)
        if nhc not in ("full", "vertical", "none"):
            raise InvalidParameterError(f"must be 'full', 'vertical' or 'none', got {nhc!r}",
                                        field="nhc")
        self.odometer, self.lag, self.keyframe_hz, self.nhc = odometer, float(lag), \
            float(keyframe_hz), nhc
        if nhc_between and nhc == "none":
            raise InvalidParameterError("constraints between keyframes need nhc='vertical' "
                                        "or 'full'", field="nhc_between")
        self.nhc_between = bool(nhc_between)
        self.increment = bool(increment)
        self.lateral_sigma = lateral_sigma_of(lateral_sigma, odometer, self.config)
        self.stride_sigma = stride_sigma_of(stride_sigma, odometer, self.config)
        if hasattr(odometer, "lateral_sigma") and (not self.increment
                                                   or self.odometer_bias is not None):
            raise InvalidParameterError("an odometer of the sideways displacement needs the "
                                        "increment factor (increment=True) and no "
                                        "odometer_bias", field="odometer")
        contact_sigma = check_number(contact_sigma, "contact_sigma", lambda v: v > 0,
                                     "must be > 0")
        if smoothed_cov not in ("all", "strides"):
            raise InvalidParameterError(f"must be 'all' or 'strides', got {smoothed_cov!r}",
                                        field="smoothed_cov")
        self._cov_all = smoothed_cov == "all"
        self._thr, self._skip = relinearization(relinearize_threshold, relinearize_skip)
        if hold not in ("current", "previous"):
            raise InvalidParameterError(f"must be 'current' or 'previous', got {hold!r}",
                                        field="hold")
        self.hold = hold
        if slip_sigma is not None and not (math.isfinite(slip_sigma)
                                           and slip_sigma > contact_sigma):
            raise InvalidParameterError(f"must exceed contact_sigma, got {slip_sigma!r}",
                                        field="slip_sigma")
        if not (0 < slip_prior < 1):
            raise InvalidParameterError(f"must be in (0, 1), got {slip_prior!r}",
                                        field="slip_prior")
        self.slip_sigma, self.slip_prior = slip_sigma, float(slip_prior)
        if slip_gate is not None and not (0 < slip_gate < 1):
            raise InvalidParameterError(f"must be in (0, 1) or None, got {slip_gate!r}",
                                        field="slip_gate")
        self.slip_gate = slip_gate
        for name, v in (("velocity_sigma", velocity_sigma),
                        ("slip_velocity_sigma", slip_velocity_sigma)):
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v)
                                      and v > 0):
                raise InvalidParameterError(f"must be > 0, got {v!r}", field=name)
        if velocity_sigma is not None and not (contacts and contact_model == "foothold"):
            raise InvalidParameterError("foot velocities need contacts=True and "
                                        "contact_model='foothold'", field="velocity_sigma")
        if velocity_sigma is not None and not slip_velocity_sigma > velocity_sigma:
            raise InvalidParameterError(f"must exceed velocity_sigma, got "
                                        f"{slip_velocity_sigma!r}", field="slip_velocity_sigma")
        self.velocity_sigma = None if velocity_sigma is None else float(velocity_sigma)
        if not (isinstance(foot_radius, (int, float)) and math.isfinite(foot_radius)
                and foot_radius >= 0):
            raise InvalidParameterError(f"must be >= 0, got {foot_radius!r}",
                                        field="foot_radius")
        if foot_radius and velocity_sigma is None:
            raise InvalidParameterError("the contact point's velocity needs velocity_sigma",
                                        field="foot_radius")
        self.foot_radius = float(foot_radius)
        self.slip_velocity_sigma = float(slip_velocity_sigma)
        self._contact_sigma = contact_sigma
        self.contacts = bool(contacts)
        if not (isinstance(contact_every, int) and contact_every >= 1):
            raise InvalidParameterError(f"must be an integer >= 1, got {contact_every!r}",
                                        field="contact_every")
        self.contact_every = contact_every
        if contact_model not in ("foothold", "pairwise"):
            raise InvalidParameterError(f"must be 'foothold' or 'pairwise', got "
                                        f"{contact_model!r}", field="contact_model")
        self.contact_model = contact_model
        if contact_between and (contact_model != "foothold" or not contacts):
            raise InvalidParameterError("packets between keyframes need contacts=True and "
                                        "contact_model='foothold'", field="contact_between")
        self.contact_between = bool(contact_between)
        if contact_huber is not None and not (math.isfinite(contact_huber)
                                              and contact_huber > 0):
            raise InvalidParameterError(f"must be > 0 or None, got {contact_huber!r}",
                                        field="contact_huber")
        self._contact_huber = None if contact_huber is None else float(contact_huber)
        self._contact_noise = self._robust(
            gtsam.noiseModel.Isotropic.Sigma(3, float(contact_sigma)))
        self._velocity_noise = None if self.velocity_sigma is None else self._robust(
            gtsam.noiseModel.Isotropic.Sigma(3, self.velocity_sigma))
        self.body_P_imu, self._imu_R_body, self._imu_t_body = body_in_imu(body_P_imu)
        self.terrain_height = None if terrain_height is None else float(terrain_height)
        self.height_prior_for = None if height_prior_for is None else float(height_prior_for)
        self.height_prior_sigma = float(height_prior_sigma)
        self._pim_params = preintegration_params(self.config)
        self.stats: dict = {}
        self.smoothed: dict[int, GaussianEstimate] = {}

    # -- interface -------------------------------------------------------------------------
    def reset(self, prior: GaussianEstimate) -> None:
        m, P0 = check_prior(prior, 10, 9, quaternion=slice(6, 10), what="[p, v, q_wxyz]")
        self._prior = prior
        self.stats = {"keyframes": 0, "strides": 0, "strides_skipped": 0, "restarts": 0,
                      "contacts": 0, "no_imu": 0, "gated": 0, "velocities": 0,
                      "velocity_skipped": 0, "nhc_between": 0}
        if self.odometer_bias is not None:
            self.stats["odometer_bias"] = 0.0
        if self.packet_rate == "centred":
            self.stats["rate_uncentred"] = 0
        self._held_kf = None  # packet_rate="centred": the keyframe waiting for a sample
        self._obias_key = None  # the current odometer-bias variable
        self._n_obias = 0
        self._obias_periods = 0  # gait periods since it (the walk's steps)
        self._foot_vel = self._foot_rate = None
        self._gyro = None
        self._n_packets = 0
        self._lifted = None
        self._p_slip = None
        self._p_slip_acc = None
        self._mode_feet: list = []
        self._n_feet = 0
        self.smoothed = {}
        self._held = None
        if self.odometer is not None:
            self.odometer.reset()
        self._start(float(prior.t), m, P0,
                    gtsam.imuBias.ConstantBias(), None)
        self._t0 = None

    def step(self, frame: Frame) -> GaussianEstimate | None:
        gyro, acc = imu_sample(frame)
        # checked before anything changes
        held_prior = self._held_prior(frame.data.get("p_slip_held"), frame.index)
        packet = self._packet(frame) if self.contacts else None
        length = stride_reading(self.odometer.step(frame) if self.odometer is not None
                                else None, frame.index)
        if length is not None and length[1] != 0.0 and (not self.increment
                                                       or self.odometer_bias is not None):
            raise InvalidParameterError("a sideways stride reading needs the increment "
                                        "factor (increment=True) and no odometer_bias",
                                        field="odometer")
        if self._t0 is None:
            self._t0 = frame.t
        # the held packet's keyframe, with this sample, before it is integrated
        flushed = self._flush(frame.t, gyro, held_prior) if self._held_kf else None
        if gyro is None:  # a missing IMU sample: the last one is held over the gap
            self.stats["no_imu"] += 1
        sample = None if gyro is None else (np.asarray(acc, float), np.asarray(gyro, float))
        if sample is not None:
            self._gyro = sample[1]
        if sample is not None and self.hold == "current":
            self._held = sample
        dt = frame.t - self._t_last
        if self._held is not None and dt > 0:
            self._pim.integrateMeasurement(self._held[0], self._held[1], dt)
        if sample is not None:
            self._held = sample
        self._t_last = frame.t
        stride = frame.kind == "stride"
        timer = frame.t - self._t_kf >= 1.0 / self.keyframe_hz - 1e-9
        if packet is not None:
            self._n_packets += 1
            on = packet[0]
            # a foot that was up or touched down in a skipped packet starts a new stance
            lifted = ~on if packet[2] is None else (~on | packet[2])
            self._lifted = lifted if self._lifted is None else (self._lifted | lifted)
            keyed = not (self._n_packets - 1) % self.contact_every
            # contact_between: a packet at a stride or timer keyframe is read there
            keyed = keyed or (self.contact_between and (stride or timer))
            if self._p_slip is not None and not self.contact_between:
                # the most slip any skipped packet reported
                self._p_slip_acc = (self._p_slip if self._p_slip_acc is None
                                    else np.maximum(self._p_slip_acc, self._p_slip))
            if keyed or self.contact_between:
                if self._p_slip_acc is not None:
                    self._p_slip, self._p_slip_acc = self._p_slip_acc, None
                td = self._lifted & on
                packet = (on, packet[1], td if packet[2] is None else (td | packet[2]))
                self._lifted = None
                if not keyed:  # contact_between: tied to the last keyframe
                    self._between(frame, packet)
                    packet = None
            else:
                packet = None
        if packet is not None and self.packet_rate == "centred":  # wait for the next sample
            self._held_kf = (frame, stride, length, packet, self._p_slip, self._foot_vel,
                             self._foot_rate, gyro, self._gyro)
            est = self._predicted(frame.t)
        elif stride or packet is not None or timer:
            try:
                self._keyframe(frame, stride, length, packet)
            except RuntimeError as e:  # gtsam: an indeterminant system
                self._restart(frame, e)
            est = self._current
        else:
            if self.nhc_between and frame.t >= self._next_nhc:
                self._nhc_between(frame.t)
            est = self._predicted(frame.t)
        if flushed and not est.modes:  # the held keyframe's slip posterior
            est = dataclasses.replace(est, modes=flushed)
        return est

    def _held_prior(self, ps, index: int) -> np.ndarray | None:
        """A ``p_slip_held`` (the held packet's slip prior, from frame ``index``),
        checked; None without one or without a held packet."""
        if ps is None or self._held_kf is None:
            return None
        ps = np.asarray(ps, dtype=float)
        if ps.shape != self._held_kf[3][0].shape or not np.all((ps >= 0) & (ps <= 1)):
            raise InvalidDataError("must be one probability per foot", index=index,
                                   field="p_slip_held")
        return ps

    def _flush(self, t: float, gyro: np.ndarray | None, prior: np.ndarray | None):
        """``packet_rate="centred"``: make the held packet's keyframe with the rate
        centred on it (``gyro``: the sample after it, at ``t``); its modes."""
        frame, stride, length, packet, ps, fv, rate, own, last = self._held_kf
        self._held_kf = None
        w, centred = centred_rate(own, frame.t, gyro, t, 1.0 / self.config.imu_hz, last)
        self.stats["rate_uncentred"] += int(not centred)
        now = self._p_slip, self._foot_vel, self._foot_rate, self._gyro
        self._p_slip = ps if prior is None else prior
        self._foot_vel, self._foot_rate, self._gyro = fv, rate, w
        try:
            self._keyframe(frame, stride, length, packet)
        except RuntimeError as e:  # gtsam: an indeterminant system
            self._restart(frame, e)
        finally:
            self._p_slip, self._foot_vel, self._foot_rate, self._gyro = now
        if not self._current.modes:
            return None
        return {**self._current.modes, "slip_index": np.array([frame.index])}

    def finish(self, p_slip_held: np.ndarray | None = None) -> dict[int, GaussianEstimate]:
        """Smoothed estimates of every keyframe (frame index -> estimate): those recorded
        as they left the window, and the final window's (after the packets read since the
        last keyframe, ``contact_between``, and the constraints since it, ``nhc_between``,
        have joined the graph; a packet held for
        the next IMU sample, ``packet_rate="centred"``, with its own, and ``p_slip_held``
        as its slip prior if given)."""
        if self._held_kf:
            self._flush(np.inf, None, self._held_prior(p_slip_held, -1))
        graph, values, stamps = self._pending
        if graph.size():
            self._pending = (gtsam.NonlinearFactorGraph(), gtsam.Values(), {})
            try:
                self._smoother.update(graph, values, stamps)
            except RuntimeError:  # gtsam: the window's estimates stay as they were
                pass
            key = self._obias_key
            if key is not None and self._smoother.getLinearizationPoint().exists(key):
                self.stats["odometer_bias"] = float(
                    self._smoother.calculateEstimateVector(key)[0])
        for k, (idx, tk) in list(self._kf.items()):
            if idx >= 0 and idx not in self.smoothed:
                self.smoothed[idx] = self._estimate(k, tk)
        return dict(sorted(self.smoothed.items()))

    # -- internals --------------------------------------------------------------------------
    def _start(self, t: float, mean: np.ndarray, cov: np.ndarray, bias, bias_cov,
               index: int = -1) -> None:
        p = gtsam.ISAM2Params()
        p.setRelinearizeThreshold(self._thr)
        p.relinearizeSkip = self._skip
        p.setFactorization("QR")  # the bias random walk is tight next to the readings
        self._smoother = gtsam.IncrementalFixedLagSmoother(self.lag, p)
        self._k = 0
        R = quat_to_rot(mean[6:])
        pose = gtsam.Pose3(gtsam.Rot3(R), mean[:3])
        pose_cov = np.zeros((6, 6))  # body-frame [omega, v]
        RT = R.T
        pose_cov[:3, :3] = RT @ cov[6:9, 6:9] @ R
        pose_cov[3:, 3:] = RT @ cov[0:3, 0:3] @ R
        pose_cov[:3, 3:] = RT @ cov[6:9, 0:3] @ R
        pose_cov[3:, :3] = pose_cov[:3, 3:].T
        c = self.config
        if bias_cov is None:
            bias_cov = np.diag([c.acc_bias0 ** 2] * 3 + [c.gyro_bias0 ** 2] * 3)
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.PriorFactorPose3(X(0), pose, gtsam.noiseModel.Gaussian.Covariance(
            pose_cov + np.eye(6) * 1e-12)))
        graph.add(gtsam.PriorFactorVector(V(0), mean[3:6], gtsam.noiseModel.Gaussian.Covariance(
            cov[3:6, 3:6] + np.eye(3) * 1e-12)))
        graph.add(gtsam.PriorFactorConstantBias(B(0), bias, gtsam.noiseModel.Gaussian.Covariance(
            bias_cov)))
        values = gtsam.Values()
        values.insert(X(0), pose)
        values.insert(V(0), mean[3:6])
        values.insert(B(0), bias)
        self._smoother.update(graph, values, {X(0): t, V(0): t, B(0): t})
        self._t_kf = self._t_last = t
        self._next_nhc = -np.inf  # nhc_between: the next constraint's time
        self._kf: dict[int, tuple[int, float]] = {0: (index, t)}  # keyframe -> (frame, t)
        self._nav = gtsam.NavState(pose, mean[3:6])
        self._bias = bias
        self._pim = gtsam.PreintegratedCombinedMeasurements(self._pim_params, bias)
        self._stride_kf: int | None = None
        self._stride_kfs: set[int] = set()
        self._last_packet = None
        self._mode_feet = []  # a restart forgets the failed update's slip-mode factors
        # packets between keyframes (contact_between): factors and new footholds for the
        # next keyframe's update (a restart forgets them)
        self._pending = (gtsam.NonlinearFactorGraph(), gtsam.Values(), {})
        self._footholds: dict[int, int] = {}  # foot -> its current foothold variable
        self._n_footholds = getattr(self, "_n_footholds", 0)
        self._current = self._estimate(0, t)

    def _packet(self, frame: Frame):
        """A frame's contact packet as ``(in_contact (k,), feet (k, 3) in the IMU frame,
        touchdown (k,) or None)``, checked; None without one."""
        c = frame.data.get("contact")
        if c is None:
            return None
        c = np.asarray(c, dtype=float)
        if c.ndim != 1 or not np.all(np.isfinite(c)):
            raise InvalidDataError("must be a finite vector", index=frame.index,
                                   field="contact")
        f = feet_vectors(frame, "foot_pos", c.size, f"must be {3 * c.size} finite numbers")
        td = frame.data.get("touchdown")
        if td is not None:
            td = np.asarray(td, dtype=float)
            if td.shape != c.shape or not np.all(np.isfinite(td)):
                raise InvalidDataError("must match contact", index=frame.index,
                                       field="touchdown")
            td = td > 0.5
        feet = f @ self._imu_R_body.T + self._imu_t_body
        ps = frame.data.get("p_slip")
        if ps is not None:
            ps = np.asarray(ps, dtype=float)
            if ps.shape != c.shape or not np.all((ps >= 0) & (ps <= 1)):
                raise InvalidDataError("must be one probability per foot", index=frame.index,
                                       field="p_slip")
        fv = (feet_vectors(frame, "foot_vel", c.size) if self.velocity_sigma is not None
              else None)
        if fv is not None:  # a fixed lever arm has no velocity relative to the body
            fv = fv @ self._imu_R_body.T
        rate = None
        if fv is not None and self.foot_radius:
            rate = feet_vectors(frame, "foot_rate", c.size,
                                "foot_radius > 0 needs each packet's foot_rate")
            rate = rate @ self._imu_R_body.T
        # the packet is checked: now keep it
        self._p_slip, self._foot_vel, self._foot_rate = ps, fv, rate
        return c > 0.5, feet, td

    def _keyframe(self, frame: Frame, stride: bool, length, packet=None) -> None:
        k0, k = self._k, self._k + 1
        pred = self._pim.predict(self._nav, self._bias)
        graph, values, stamps = self._pending
        self._pending = (gtsam.NonlinearFactorGraph(), gtsam.Values(), {})
        graph.add(gtsam.CombinedImuFactor(X(k0), V(k0), X(k), V(k), B(k0), B(k), self._pim))
        c = self.config
        static = frame.t - self._t0 <= c.align_s and c.align_s > 0
        if static:  # standing still: zero velocity, and no rotation (the gyro bias)
            graph.add(gtsam.PriorFactorVector(V(k), np.zeros(3),
                                              gtsam.noiseModel.Isotropic.Sigma(3, 1e-3)))
            graph.add(gtsam.BetweenFactorPose3(X(k0), X(k), gtsam.Pose3(),
                                               gtsam.noiseModel.Isotropic.Sigma(6, 1e-4)))
        elif self.nhc != "none":
            graph.add(nhc_factor(X(k), V(k), self._nhc_lateral_sigma(), c.nhc_vertical_sigma))
            self._next_nhc = frame.t + 1.0 / c.nhc_hz - 1e-9
        if stride:
            self._obias_periods += 1
            if self._stride_kf is not None and length is not None:
                length, side = length
                if self._smoother.getLinearizationPoint().exists(X(self._stride_kf)):
                    if self.odometer_bias is not None:
                        kb = self._odometer_bias_key(graph, values, stamps, frame.t)
                        graph.add(odometer_bias_stride_factor(
                            X(self._stride_kf), X(k), kb, float(length), self.stride_sigma,
                            self.lateral_sigma if self.increment else None))
                    elif self.increment:
                        graph.add(stride_increment_factor(X(self._stride_kf), X(k),
                                                          length, self.stride_sigma,
                                                          self.lateral_sigma, side))
                    else:
                        graph.add(stride_factor(X(self._stride_kf), X(k), float(length),
                                                self.stride_sigma))
                    self.stats["strides"] += 1
                else:
                    self.stats["strides_skipped"] += 1
            self._stride_kf = k
            self._stride_kfs.add(k)
        if packet is not None:
            on, feet, td = packet
            self._n_feet = on.size
            last = self._last_packet
            on_last = last[1] if last is not None else np.zeros_like(on)
            new = td if td is not None else on & ~on_last
            lp = self._smoother.getLinearizationPoint()
            if self.contact_model == "pairwise" and last is not None and lp.exists(
                    X(last[0])):
                for i in np.nonzero(on & on_last & ~new)[0]:
                    graph.add(foot_fixed_factor(X(last[0]), X(k), last[2][i], feet[i],
                                                self._contact_noise))
                    self.stats["contacts"] += 1
            elif self.contact_model == "foothold":
                fv = self._foot_vel if self._gyro is not None else None
                if self.velocity_sigma is not None and fv is None:
                    self.stats["velocity_skipped"] += 1  # no foot_vel, or no gyro yet
                omega = None if fv is None else self._gyro - self._bias.gyroscope()
                for i in np.nonzero(on)[0]:
                    if self._gated(int(i)):
                        continue
                    landed = bool(new[i] or not on_last[i])
                    key = self._foothold(int(i), landed, lp, values, stamps,
                                         pred.pose().transformFrom(feet[i]), frame.t)
                    vel = None if fv is None else (
                        fv[i].copy(), omega,
                        None if self._foot_rate is None else self._foot_rate[i].copy(),
                        self.foot_radius)
                    p = self.slip_prior if self._p_slip is None else self._p_slip[i]
                    if self.slip_sigma is None:
                        graph.add(foothold_factor(X(k), key, feet[i], self._contact_noise))
                        # a foot that has just landed is still braking (tenths of a m/s
                        # in its first samples): only a slip mode may read its velocity
                        vel = None if landed else vel
                        if vel is not None:
                            graph.add(foot_velocity_factor(X(k), V(k), feet[i], *vel[:2],
                                                           self._velocity_noise, *vel[2:]))
                    elif vel is None:
                        graph.add(slip_mode_foothold_factor(X(k), key, feet[i],
                                                            self._contact_sigma,
                                                            self.slip_sigma, p))
                        self._mode_feet.append((int(i), key, feet[i].copy(), float(p), None))
                    else:
                        graph.add(slip_mode_foothold_velocity_factor(
                            X(k), key, V(k), feet[i], *vel[:2], self._contact_sigma,
                            self.slip_sigma, self.velocity_sigma, self.slip_velocity_sigma, p,
                            *vel[2:], tangential=self.slip_tangential))
                        self._mode_feet.append((int(i), key, feet[i].copy(), float(p), vel))
                    self.stats["contacts"] += 1
                    self.stats["velocities"] += int(vel is not None)
            self._last_packet = (k, on, feet)
            if self.terrain_height is not None and (
                    self.height_prior_for is None
                    or frame.t - self._t0 <= self.height_prior_for):
                for i in np.nonzero(on)[0]:
                    graph.add(foot_height_factor(X(k), feet[i], self.terrain_height,
                                                 self.height_prior_sigma))
        values.insert(X(k), pred.pose())
        values.insert(V(k), pred.velocity())
        values.insert(B(k), self._bias)
        stamps.update({X(k): frame.t, V(k): frame.t, B(k): frame.t})
        self._record(frame.t)  # before the update marginalises them
        self._smoother.update(graph, values, stamps)
        self._k = k
        self._kf[k] = (frame.index, frame.t)
        self._t_kf = frame.t
        self.stats["keyframes"] += 1
        est = self._smoother.calculateEstimate()
        self._nav = gtsam.NavState(est.atPose3(X(k)), est.atVector(V(k)))
        self._bias = est.atConstantBias(B(k))
        self._pim = gtsam.PreintegratedCombinedMeasurements(self._pim_params, self._bias)
        self._current = self._estimate(k, frame.t, est)
        if self._obias_key is not None and est.exists(self._obias_key):
            self.stats["odometer_bias"] = float(est.atVector(self._obias_key)[0])
        if self._mode_feet:
            self._current = dataclasses.replace(self._current,
                                                modes={"slip": self._slip_posterior(k, est)})
            self._mode_feet = []

    def _nhc_lateral_sigma(self) -> float:
        return self.config.nhc_sigma if self.nhc == "full" else 1e3  # "vertical": none

    def _nhc_between(self, t: float) -> None:
        """``nhc_between``: the constraints at ``t``, between keyframes, from the last
        keyframe through the IMU preintegrated since it (after the static phase); the factor
        joins the next keyframe's update."""
        c = self.config
        if t - self._t0 <= c.align_s and c.align_s > 0:
            return
        pim = self._pim
        dt = pim.deltaTij()
        if dt <= 0:
            return
        dR, dv = pim.deltaRij().matrix(), np.asarray(pim.deltaVij())
        g = np.asarray(self._pim_params.n_gravity, dtype=float)
        pose, vel = self._nav.pose(), self._nav.velocity()
        cov = preintegrated_nhc_noise(self._nhc_lateral_sigma(), c.nhc_vertical_sigma, pose,
                                      vel, dt, dR, dv, g, pim.preintMeasCov())
        self._pending[0].add(preintegrated_nhc_factor(
            X(self._k), V(self._k), B(self._k), pim, g,
            gtsam.noiseModel.Gaussian.Covariance(cov)))
        self._next_nhc = t + 1.0 / c.nhc_hz - 1e-9
        self.stats["nhc_between"] += 1

    def _odometer_bias_key(self, graph, values: gtsam.Values, stamps: dict, t: float) -> int:
        """A new odometer-bias variable for a stride factor at ``t``: a random-walk step
        from the previous one (over the gait periods since it, if strides were skipped),
        or, if that has left the window (or there is none), a prior at the last estimate
        with ``odometer_bias`` as its sigma."""
        key, prev = O(self._n_obias), self._obias_key
        self._n_obias += 1
        last = np.array([self.stats["odometer_bias"]])
        if prev is not None and self._smoother.getLinearizationPoint().exists(prev):
            walk = self.odometer_bias_walk * math.sqrt(max(1, self._obias_periods))
            graph.add(gtsam.BetweenFactorVector(
                prev, key, np.zeros(1), gtsam.noiseModel.Isotropic.Sigma(1, walk)))
        else:
            graph.add(gtsam.PriorFactorVector(
                key, last, gtsam.noiseModel.Isotropic.Sigma(1, self.odometer_bias)))
        values.insert(key, last)
        stamps[key] = t
        self._obias_key, self._obias_periods = key, 0
        return key

    def _robust(self, noise: gtsam.noiseModel.Base) -> gtsam.noiseModel.Base:
        if self._contact_huber is None:
            return noise
        return gtsam.noiseModel.Robust.Create(
            gtsam.noiseModel.mEstimator.Huber.Create(self._contact_huber), noise)

    def _gated(self, foot: int) -> bool:
        """``slip_gate``: a foot the detector calls slipping at this packet has its contact
        dropped (counted) and gets a new foothold when it sticks again."""
        if (self.slip_gate is None or self._p_slip is None
                or not self._p_slip[foot] > self.slip_gate):
            return False
        self.stats["gated"] += 1
        self._footholds.pop(foot, None)
        return True

    def _foothold(self, foot: int, new: bool, lp: gtsam.Values, values: gtsam.Values,
                  stamps: dict, guess: np.ndarray, t: float) -> int:
        """The foothold variable of a stance foot at time ``t``: its current one, or a new
        one (inserted in ``values`` at ``guess``) when the foot touched down anew or its
        variable has left the window; kept in the window while in use."""
        key = self._footholds.get(foot)
        if new or key is None or not (lp.exists(key) or values.exists(key)):
            key = F(self._n_footholds)
            self._n_footholds += 1
            self._footholds[foot] = key
            values.insert(key, guess)
        stamps[key] = t
        return key

    def _between(self, frame: Frame, packet) -> None:
        """A contact packet between keyframes (``contact_between``): each stance foot's
        reading against its foothold, from the last keyframe through the IMU preintegrated
        since; the factors join the next keyframe's update."""
        on, feet, td = packet
        k0 = self._k
        lp = self._smoother.getLinearizationPoint()
        last = self._last_packet
        on_last = last[1] if last is not None else np.zeros_like(on)
        graph, values, stamps = self._pending
        pim = self._pim
        dt, dR, dp = pim.deltaTij(), pim.deltaRij().matrix(), np.asarray(pim.deltaPij())
        cov = np.asarray(pim.preintMeasCov())
        pose = pim.predict(self._nav, self._bias).pose()
        R = self._nav.attitude().matrix()
        g = np.asarray(self._pim_params.n_gravity, dtype=float)
        self._n_feet = on.size
        for i in np.nonzero(on)[0]:
            if self._gated(int(i)):
                continue
            key = self._foothold(int(i), bool(td[i] or not on_last[i]), lp, values, stamps,
                                 pose.transformFrom(feet[i]), frame.t)
            C = preintegrated_foothold_noise(0.0, R, dR, feet[i], cov)
            if self.slip_sigma is None:
                noise = self._robust(gtsam.noiseModel.Gaussian.Covariance(
                    C + np.eye(3) * self._contact_sigma ** 2))
                graph.add(preintegrated_foothold_factor(X(k0), V(k0), key, feet[i], dt, dR,
                                                        dp, g, noise))
            else:  # this packet's own slip probability (none is skipped)
                p = self.slip_prior if self._p_slip is None else self._p_slip[i]
                graph.add(slip_mode_preintegrated_foothold_factor(
                    X(k0), V(k0), key, feet[i], dt, dR, dp, g, C, self._contact_sigma,
                    self.slip_sigma, p))
            self.stats["contacts"] += 1
        self._last_packet = (k0, on, feet)

    def _slip_posterior(self, k: int, est: gtsam.Values) -> np.ndarray:
        """Each stance foot's slip probability at the current estimate: the mode
        posterior of its foothold residual (0 for feet without a slip-mode factor here)."""
        from legfg.factors.slip_mode import responsibilities

        comps = slip_components(self._contact_sigma, self.slip_sigma)
        vel_comps = (None if self.velocity_sigma is None else slip_velocity_components(
            self._contact_sigma, self.slip_sigma, self.velocity_sigma,
            self.slip_velocity_sigma, self.slip_tangential))
        out = np.zeros(self._n_feet)
        pose = est.atPose3(X(k))
        for i, key, foot, p, vel in self._mode_feet:
            q = min(max(p, 1e-6), 1 - 1e-6)  # as the factor's weights
            if vel is None:
                r, _ = foothold_residual(pose, est.atVector(key), foot)
                out[i] = responsibilities(r, comps, [1 - q, q])[1]
            else:
                r, _ = foothold_velocity_residual(pose, est.atVector(key), est.atVector(V(k)),
                                                  foot, *vel)
                out[i] = responsibilities(r, vel_comps, [1 - q, q])[1]
        return out

    def _estimate(self, k: int, t: float, est: gtsam.Values | None = None,
                  cov: bool = True) -> GaussianEstimate:
        s = self._smoother
        if est is None:
            pose, v = s.calculateEstimatePose3(X(k)), s.calculateEstimateVector(V(k))
            b = s.calculateEstimateConstantBias(B(k))
        else:
            pose, v, b = est.atPose3(X(k)), est.atVector(V(k)), est.atConstantBias(B(k))
        R = pose.rotation().matrix()
        if cov:
            P9 = _world_cov(R, s.marginalCovariance(X(k)), s.marginalCovariance(V(k)))
            Pb = s.marginalCovariance(B(k))
        else:
            P9, Pb = np.full((9, 9), np.nan), np.full((6, 6), np.nan)
        mean = np.concatenate([pose.translation(), v, rot_to_quat(R)])
        bias = np.concatenate([b.accelerometer(), b.gyroscope()])
        params = ParameterEstimate(BIAS_NAMES, bias, Pb)
        return GaussianEstimate(t, mean, P9, params=params)

    def _predicted(self, t: float) -> GaussianEstimate:
        nav = self._pim.predict(self._nav, self._bias)
        R = nav.attitude().matrix()
        mean = np.concatenate([nav.position(), nav.velocity(), rot_to_quat(R)])
        # preintegrated noise in the tangent [theta, p, v] of the keyframe's frame; the
        # keyframe's own covariance is added unpropagated (an approximation between
        # keyframes: it understates the position uncertainty a velocity error builds)
        Q = np.asarray(self._pim.preintMeasCov())[:9, :9]
        Ri = self._nav.attitude().matrix()
        T = np.zeros((9, 9))  # -> (p, v, theta), world frame
        T[0:3, 3:6] = Ri
        T[3:6, 6:9] = Ri
        T[6:9, 0:3] = Ri
        cov = self._current.cov + T @ Q @ T.T
        return GaussianEstimate(t, mean, cov, params=self._current.params)

    def _record(self, t_new: float) -> None:
        """Keep the estimates of the keyframes an update at ``t_new`` marginalises (with a
        margin: gtsam's own comparison of time stamps is not exact)."""
        edge = t_new - self.lag + 0.5 / self.keyframe_hz
        for k in [k for k, (_, tk) in self._kf.items() if tk < edge]:
            idx, tk = self._kf.pop(k)
            if idx >= 0:
                self.smoothed[idx] = self._estimate(
                    k, tk, cov=self._cov_all or k in self._stride_kfs)
            self._stride_kfs.discard(k)

    def _restart(self, frame: Frame, err: Exception) -> None:
        """A gtsam failure: record what the old window holds, then start afresh from the
        IMU prediction to this frame with an inflated covariance."""
        self.stats["restarts"] += 1
        if self.stats["restarts"] > 20:
            raise EstimatorFailure(f"gtsam failed repeatedly: {err}", index=frame.index)
        try:
            self._record(np.inf)  # every keyframe of the old window
        except RuntimeError:
            pass
        last = self._predicted(frame.t)
        bias = gtsam.imuBias.ConstantBias(last.params.mean[:3], last.params.mean[3:])
        self._start(frame.t, last.mean, last.cov * 4.0, bias, last.params.cov * 4.0,
                    index=frame.index)
