"""Seed 003's loop (its Fig. 2): per-foot contact and slip HMMs fed by legfg's own state
estimate, and the estimate fed by their slip probabilities.

:class:`SlipAwareEstimator` wraps a state estimator (e.g.
:class:`legfg.smoothers.quadruped.StrideSmoother` with ``contacts=True`` and ``slip_sigma``
set) and a :class:`legfg.filters.contact_hmm.FootStateEstimator`.  At every frame with a
contact packet (``contact``, ``foot_pos`` in the body frame, optionally ``pressure``):

1. the feet's inputs from the latest estimate (the previous frame's: position ``p``,
   velocity ``v``, attitude ``R``, biases ``b_a``, ``b_g``, brought to this frame's time
   by one strapdown step with its IMU sample when ``propagate`` and the gap is at most
   :data:`MAX_PROPAGATE_S`) and this frame's kinematics: the
   foot velocity in the world ``v + R (omega x f + df/dt)`` (``omega`` the bias-corrected
   gyro, ``df/dt`` the foot velocity relative to the body: the packet's
   ``foot_vel`` -- differential kinematics of measured joint velocities -- where it has
   one, else finite differences of the forward-kinematics positions between packets,
   which at 50 Hz with noisy angles is of the size of a slow slide) -- with
   ``contact_point`` and a round foot (``foot_radius`` > 0), the velocity of the point
   touching the ground instead, ``+ foot_radius e_z x R (omega + foot_rate)`` (the
   packet's ``foot_rate``: the feet's angular velocities relative to the body): a rolling
   foot's centre moves, that point does not
   (:func:`legfg.factors.stride.foot_velocity_residual`) --, its height above
   the terrain ``p_z + (R f)_z - foot_radius - h`` (``h``: ``terrain_height``, or with
   ``terrain="contacts"`` the height of the other feet's recent contact points, seed 003's
   terrain from its contact points), and the pressure as the force
   reading (a frame without ``pressure``: the packet's contact flag times
   ``flag_force``);
2. one step of the HMMs;
3. the frame, with ``p_slip`` (the HMMs' slip probability per foot) added, goes to the
   wrapped estimator, whose slip-mode factors take it as their prior.

With ``packet_rate="centred"`` the loop waits for the IMU sample after each packet: an
IMU sample is the mean rate over the period ending at its time, so the packet's own lags
its instantaneous joint velocities by half a period and smooths the body's rate through
foot impacts, and ``omega x f`` carries that lag into the foot velocity.  The mean of the
packet's sample and the next is centred on the packet
(:func:`legfg.filters.ins.centred_rate`).  The HMMs then read a packet at the next frame
(one IMU period later: its modes carry ``"packet_index"``, the packet's frame index), and
that frame goes to the wrapped estimator with the packet's slip probabilities as
``p_slip_held``; the wrapped estimator must hold its packets too
(:class:`~legfg.smoothers.quadruped.StrideSmoother` with ``packet_rate="centred"``).
Packets whose next sample is missing or late keep their own
(``stats["detector_rate_uncentred"]``; the smoother's own count ``"rate_uncentred"``), and
a packet still held at the end is read in :meth:`~SlipAwareEstimator.finish`.

With ``speed_threshold`` (m/s) the loop also reports the plainest detector of the same
inputs, ``modes["slip_threshold"]``: 1 for a foot whose packet flags contact and whose
tangential velocity (its world x-y, the flat terrain's plane) exceeds the threshold, else
0 -- a reference for the HMMs (no memory, no tuning beyond the threshold).  Given the
labels' own threshold and ``contact_point`` (the labels measure the contact point) it asks
of the loop's velocities what the labels ask of the true ones; without ``contact_point`` it
reads the foot centre's velocity, which a rolling foot's differs from.

A frame the wrapped estimator rejects (:class:`~legfg.errors.InvalidDataError`) leaves the
detectors as they were.  The terrain frame is the world frame (flat ground).  The estimate
is the IMU's; the packets' feet (positions, velocities and rates, in the body frame) are
brought into its frame by the wrapped estimator's ``body_P_imu`` where it has one (the
IMU's pose in the body frame, as :class:`~legfg.smoothers.quadruped.StrideSmoother`
takes it; identity in :mod:`legfg.problems.quadruped`), and with the default level
terrain the height uses the estimate's absolute z, which only the smoother's vertical
constraint and priors anchor (``terrain="contacts"`` measures it from the estimate's
recent contact points instead).
Estimates are the wrapped estimator's, with ``modes`` holding ``"contact_hmm"`` and
``"slip_hmm"`` (per foot; and ``"slip_threshold"`` with ``speed_threshold``) and the
wrapped estimator's own modes (the smoother's ``"slip"`` posterior).
"""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np

from legfg.errors import InvalidDataError, InvalidParameterError
from legfg.filters.contact_hmm import FootStateEstimator
from legfg.filters.ins import BIAS_NAMES, PACKET_RATES, centred_rate, imu_sample, strapdown_step
from legfg.models.rigid import quat_to_rot
from legfg.types import Frame, GaussianEstimate
from legfg.validation import body_in_imu, feet_vectors, frame_order

#: the longest gap (s) over which the last estimate is propagated to a packet's time
MAX_PROPAGATE_S = 0.05
#: ``SlipAwareEstimator(terrain=)``: the ground the feet's heights are measured from
TERRAINS = ("fixed", "contacts")


def _biases(params) -> np.ndarray:
    """``[b_a, b_g]`` from an estimate's parameters, by name
    (:data:`~legfg.filters.ins.BIAS_NAMES`), else its first six entries, else zero."""
    if params is None:
        return np.zeros(6)
    names = list(getattr(params, "names", ()) or ())
    if all(n in names for n in BIAS_NAMES):
        return np.array([params.mean[names.index(n)] for n in BIAS_NAMES])
    return params.mean[:6] if params.mean.size >= 6 else np.zeros(6)


@frame_order
class SlipAwareEstimator:
    """See the module docstring.  ``terrain_height`` (m), ``foot_radius`` (m: the foot
    positions are sphere centres), ``flag_force`` (the force reading standing for a
    contact flag when a frame has no ``pressure``), ``propagate`` (bring the last
    estimate to a packet's time, see the module docstring), ``g`` (m/s^2, > 0; default
    the wrapped estimator's ``config.g``, else 9.81), ``contact_point`` (the feet's
    velocities at their contact points, from the packets' ``foot_rate``; off by default:
    on the ``legged-slip`` runs it helped in three cells of four and raised the false
    slip time of dry bounding, see ``docs/results/legged-slip.md``), ``speed_threshold``
    (m/s, > 0, or None: the threshold detector of the module docstring), ``packet_rate``
    ("sample" or "centred": the angular velocity in the feet's velocities, see the module
    docstring), ``terrain`` (the ground under the feet, for their heights: "fixed", the
    default, a level plane at ``terrain_height`` in the estimate's world frame; or
    "contacts", seed 003's terrain from the recent contact points (its Sec. II, note 3):
    each foot's ground is the mean height of the other feet's latest contact points --
    the lowest point of a round foot -- as the estimates at their latest packets flagged
    in contact placed them (not revised by later corrections), ``terrain_height`` until
    another foot has one.  An offset of the estimate's height, and its drift slower than
    a stride, then cancel from the heights: with "fixed" a body estimate a few
    centimetres high reads the stance feet as lifted, which lowers the contact
    probability and, through its correction, the slip probability)."""

    def __init__(self, inner, detector: FootStateEstimator, terrain_height: float = 0.0,
                 foot_radius: float = 0.0, flag_force: float = 5.0,
                 propagate: bool = True, g: float | None = None,
                 contact_point: bool = False, speed_threshold: float | None = None,
                 packet_rate: str = "sample", terrain: str = "fixed"):
        g = float(getattr(getattr(inner, "config", None), "g", 9.81)) if g is None else g
        for name, v in (("terrain_height", terrain_height), ("foot_radius", foot_radius),
                        ("flag_force", flag_force), ("g", g)):
            if not np.isfinite(v):
                raise InvalidParameterError(f"must be finite, got {v!r}", field=name)
        if not g > 0:
            raise InvalidParameterError(f"must be > 0, got {g!r}", field="g")
        self.propagate, self.g = bool(propagate), float(g)
        if contact_point and not foot_radius > 0:
            raise InvalidParameterError("contact points need round feet (foot_radius > 0)",
                                        field="contact_point")
        self.contact_point = bool(contact_point)
        if speed_threshold is not None and (
                isinstance(speed_threshold, bool)
                or not isinstance(speed_threshold, (int, float, np.integer, np.floating))
                or not (math.isfinite(speed_threshold) and speed_threshold > 0)):
            raise InvalidParameterError(f"must be a finite number > 0, got "
                                        f"{speed_threshold!r}", field="speed_threshold")
        self.speed_threshold = None if speed_threshold is None else float(speed_threshold)
        if packet_rate not in PACKET_RATES:
            raise InvalidParameterError(f"must be one of {PACKET_RATES}, got "
                                        f"{packet_rate!r}", field="packet_rate")
        if packet_rate == "centred" and getattr(inner, "packet_rate", None) != "centred":
            raise InvalidParameterError("a centred rate holds each packet for the next IMU "
                                        "sample: the wrapped estimator must hold it too "
                                        "(packet_rate='centred')", field="packet_rate")
        self.packet_rate = packet_rate
        if terrain not in TERRAINS:
            raise InvalidParameterError(f"must be one of {TERRAINS}, got {terrain!r}",
                                        field="terrain")
        self.terrain = terrain
        self._imu_hz = float(getattr(getattr(inner, "config", None), "imu_hz", 100.0))
        self.inner, self.detector = inner, detector
        self.terrain_height, self.foot_radius = float(terrain_height), float(foot_radius)
        self.flag_force = float(flag_force)
        # the body frame's feet in the IMU's (the estimate's) frame: the wrapped smoother's
        _, self._R_ib, self._t_ib = body_in_imu(
            getattr(inner, "body_P_imu", None),
            "the wrapped estimator's body_P_imu must be a finite 4x4 homogeneous matrix")
        self._counts: dict = {}

    @property
    def stats(self) -> dict:
        """The wrapped estimator's counts and this wrapper's (``packets``)."""
        return {**(getattr(self.inner, "stats", None) or {}), **self._counts}

    def reset(self, prior: GaussianEstimate) -> None:
        self.inner.reset(prior)
        self.detector.reset()
        self._last = prior
        self._prev: tuple[float, np.ndarray] | None = None
        self._gyro = np.zeros(3)
        self._acc = None
        self._modes = None
        self._counts = {"packets": 0}
        if self.packet_rate == "centred":
            self._counts["detector_rate_uncentred"] = 0
        self._held = None  # packet_rate="centred": the packet waiting for the next sample
        # terrain="contacts": each foot's latest contact point's height (NaN: none yet)
        self._ground = np.full(self.detector.n_feet, np.nan)

    @property
    def smoothed(self):
        return getattr(self.inner, "smoothed", {})

    def finish(self):
        """The wrapped estimator's; a packet still held for the next IMU sample
        (``packet_rate="centred"``) is read first with its own sample, and its slip
        probabilities go to the wrapped estimator's held keyframe."""
        if self._held is None:
            return self.inner.finish()
        ps = self._release(np.inf, None)
        return self.inner.finish(p_slip_held=ps)

    def step(self, frame: Frame) -> GaussianEstimate | None:
        d = frame.data
        saved_gyro = self._gyro
        g, a = imu_sample(frame)
        gyro = saved_gyro if g is None else g
        saved = ((copy.deepcopy(self.detector), self._prev, self._modes, dict(self._counts),
                  self._held, self._ground.copy())
                 if "contact" in d or self._held is not None else None)
        saved_acc = self._acc
        self._gyro, self._acc = gyro, a
        try:
            extra = {}
            if self._held is not None:  # the packet that waited for this sample
                extra["p_slip_held"] = self._release(frame.t, g)
            if "contact" in d:
                if self.packet_rate == "centred":  # its own sample (or none), the last
                    self._held = (frame.t, frame.index, *self._read(frame), g, saved_gyro, a)
                else:
                    extra["p_slip"] = self._detect(frame.t, frame.index, *self._read(frame),
                                                   gyro, a)
            if extra:
                frame = Frame(frame.t, frame.kind, {**d, **extra}, frame.index)
            est = self.inner.step(frame)
        except InvalidDataError:  # a frame we or the wrapped estimator reject: as if unseen
            if saved is not None:
                (self.detector, self._prev, self._modes, self._counts, self._held,
                 self._ground) = saved
            self._gyro, self._acc = saved_gyro, saved_acc
            raise
        if est is None:
            return None
        self._last = est
        modes = dict(est.modes or {})
        if self._modes is not None:
            modes.update(self._modes)
        return dataclasses.replace(est, modes=modes)

    def _read(self, frame: Frame) -> tuple:
        """A contact packet's readings, checked, in the estimate's (IMU) frame:
        ``(contact, feet, force, foot velocities, foot rates or None, dt since the last
        packet or None)``."""
        d = frame.data
        n = self.detector.n_feet
        c = np.asarray(d["contact"], dtype=float)
        if c.shape != (n,) or not np.all(np.isfinite(c)):
            raise InvalidDataError(f"must be {n} finite flags", index=frame.index,
                                   field="contact")
        feet = feet_vectors(frame, "foot_pos", n, f"must be {3 * n} finite numbers")
        feet = feet @ self._R_ib.T + self._t_ib
        if "pressure" in d:
            force = np.asarray(d["pressure"], dtype=float)
            if force.shape != (n,) or not np.all(np.isfinite(force)):
                raise InvalidDataError(f"must be {n} finite numbers", index=frame.index,
                                       field="pressure")
        else:
            force = (c > 0.5) * self.flag_force
        dt = (frame.t - self._prev[0] if self._prev is not None and frame.t > self._prev[0]
              else None)
        fdot = feet_vectors(frame, "foot_vel", n)  # differential kinematics of joint rates
        if fdot is not None:
            fdot = fdot @ self._R_ib.T
        else:
            fdot = np.zeros_like(feet) if dt is None else (feet - self._prev[1]) / dt
        rate = (feet_vectors(frame, "foot_rate", n, "contact_point needs each packet's "
                             "foot_rate") if self.contact_point else None)  # rolling feet
        if rate is not None:
            rate = rate @ self._R_ib.T
        self._prev = (frame.t, feet.copy())  # the packet is checked: now keep it
        return c, feet, force, fdot, rate, dt

    def _terrain(self) -> np.ndarray | float:
        """The ground's height under each foot (see ``terrain``)."""
        if self.terrain == "fixed":
            return self.terrain_height
        g = self._ground
        known = np.isfinite(g)
        n = known.sum() - known  # the other feet's contact points
        total = np.where(known, g, 0.0)
        others = (total.sum() - total) / np.maximum(n, 1)
        return np.where(n > 0, others, self.terrain_height)

    def _release(self, t: float, gyro: np.ndarray | None) -> np.ndarray:
        """``packet_rate="centred"``: the held packet's detection with the rate centred
        on it (``gyro``: the next sample, at ``t``); its slip probabilities."""
        held, self._held = self._held, None
        tp, index, c, feet, force, fdot, rate, dt, own, last, acc = held
        w, centred = centred_rate(own, tp, gyro, t, 1.0 / self._imu_hz, last)
        self._counts["detector_rate_uncentred"] += int(not centred)
        if w is None:  # no IMU sample at all yet: as the sample mode, a zero rate
            w = np.zeros(3)
        return self._detect(tp, index, c, feet, force, fdot, rate, dt, w, acc)

    def _detect(self, t: float, index: int, c, feet, force, fdot, rate, dt, gyro,
                acc) -> np.ndarray:
        """One step of the detectors for a packet at ``t`` (``gyro``, ``acc``: the IMU
        sample used for it); sets the modes, returns the slip probabilities."""
        m = self._last.mean
        p, v, R = m[:3], m[3:6], quat_to_rot(m[6:10])
        bias = _biases(self._last.params)
        omega = gyro - bias[3:]
        step = t - self._last.t
        if self.propagate and acc is not None and 0.0 < step <= MAX_PROPAGATE_S:
            # the last estimate is one IMU period old: bring it to this packet's time with
            # this frame's sample (under impacts the body's velocity changes by ~0.1 m/s
            # in 10 ms, twice a slow slide)
            p, v, R, _ = strapdown_step(p, v, R, omega, acc - bias[:3], step, self.g)
        vel = v + (np.cross(omega, feet) + fdot) @ R.T
        if rate is not None:
            vel = vel + self.foot_radius * np.cross([0.0, 0.0, 1.0], (omega + rate) @ R.T)
        low = p[2] + feet @ R[2] - self.foot_radius  # each foot's lowest point
        height = low - self._terrain()
        if self.terrain == "contacts":
            self._ground = np.where(c > 0.5, low, self._ground)
        pc, ps = self.detector.update(dt if dt is not None else 1e-3, force, vel, height)
        self._modes = {"contact_hmm": pc, "slip_hmm": ps}
        if self.speed_threshold is not None:
            fast = np.hypot(vel[:, 0], vel[:, 1]) > self.speed_threshold
            self._modes["slip_threshold"] = (fast & (c > 0.5)).astype(float)
        if self.packet_rate == "centred":
            self._modes["packet_index"] = np.array([index])
        self._counts["packets"] += 1
        return ps
