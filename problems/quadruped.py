"""A small bounding quadruped in MuJoCo (seed 001's "Puppy" set-up).

The robot is generated as MJCF from :class:`QuadrupedConfig` (every dimension a field): a
box body, four legs with a position-servo hip (gain ``hip_kp``, a torque limit) and a
passive compliant knee (a spring of stiffness ``knee_stiffness`` about a bent rest angle,
and damping), sphere feet with a touch (pressure) sensor, and an IMU (gyro and
accelerometer) at the body origin.  The legs swing in the sagittal plane (hip and knee
axes along the body's y axis); front knees bend backwards, hind knees forwards.

Gait: the open-loop oscillation of seed 001, ``theta*_i(t) = A_i sin(2 pi f t + phi_i) +
B_i`` on the four hips.  ``gait="bound"``: front legs together (phase 0), hind legs together
(phase ``hind_phase``); ``gait="turn"``: the same with the right legs' amplitude scaled by
``turn_ratio`` (< 1 turns right, as seed 001's right-turning bounding gait).  The robot
stands still for ``static_s`` seconds first (for the estimators' static alignment), then
the amplitude ramps up over one period.

Ground: a plane of friction ``friction`` (:data:`GROUNDS` has seed 001's five substrates),
or with ``patches`` (``(x0, x1, friction)`` strips across the x axis, e.g. a wet
whiteboard at 0.1) a floor of box strips.  ``pushes`` (``(t, foot, fx, fy, duration)``)
push one foot horizontally (N, on its shin) like seed 003's manual displacement.  Gaits
``"trot"`` and ``"walk"`` use the same hip oscillation with the phases of
:data:`GAIT_PHASES`.  ``drive="foot-path"`` (:data:`DRIVES`) gives the knees position
servos too and moves every foot on a stance-and-swing path under its hip by inverse
kinematics (:func:`foot_path`, :func:`leg_ik`): a robot whose stance feet slide less,
closer to seed 003's ANYmal than seed 001's Puppy.
MuJoCo takes the larger friction of two touching geoms, so the feet have a tiny friction
and the floor's value rules.  MuJoCo's friction is isotropic: seed 001's asymmetric
(forward/backward) skin cannot be reproduced; :data:`GROUNDS` uses the low-friction
(sliding) direction's coefficient and keeps the other for reference.

Sensors (the seed's rates): IMU at ``imu_hz`` (gyro rad/s, accelerometer specific force
m/s^2, in the body frame; each sample is the mean over the physics steps of the period
that ends at its time, as a MEMS IMU's decimation filter averages -- instantaneous samples
at 100 Hz would alias the foot impacts; the gyro's mean is of the rates the steps rotate
the body with, so integrating a noise-free sample over its period gives the true
rotation) with white noise and biases drawn per run that random-walk;
joint angles (hips then knees, order :data:`FEET`) and foot pressures (touch force, N) at
``joint_hz``, with white noise; a contact flag per foot (noisy pressure above
``contact_threshold``) and the body-frame foot positions from forward kinematics of the
*noisy* joint angles (:func:`foot_positions`), so contact-based estimators can run; joint
velocities (MuJoCo's joint-velocity sensors, as on a robot with joint encoders and
differentiating drives, white noise ``joint_vel_noise``) and the body-frame foot velocities
relative to the body from differential kinematics of the noisy angles and velocities
(:func:`foot_velocities`), and the feet's angular velocities relative to the body
(:func:`foot_rates`: a sphere foot rolls, so the point touching the ground moves at its
centre's velocity plus ``foot_radius e_z x`` its world angular velocity).

Frames (times in s): a ``"sample"`` frame per IMU sample (channels ``gyro``, ``acc``; at
every joint sample also ``joints`` (8), ``joint_vel`` (8), ``pressure`` (4), ``contact``
(4, 0/1), ``foot_pos`` (12, x y z per foot), ``foot_vel`` (12) and ``foot_rate`` (12));
the sample at each
gait-period boundary (the first sample at or after ``t_gait + k / f``) is a ``"stride"``
frame carrying ``freq`` (the commanded motor frequency) as well.

Truth at every IMU sample: ``t``, ``pos`` (world, z up), ``quat`` (w x y z, body to
world), ``vel`` (world), ``omega`` (body), ``contact`` (4, true touch force > 0),
``foot_slip`` (4, tangential speed of each foot's contact point, m/s, 0 off the ground),
``slip`` (4, the label: in contact and ``foot_slip > slip_speed``);
``stride_index`` (the samples of the gait-period boundaries).  ``meta``: config, seed,
ground, noise, ``g``, ``duration``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np

from legfg.errors import InvalidParameterError, SimulationError
from legfg.types import Dataset, FrameTable
from legfg.validation import check_fields

FEET = ("FL", "FR", "HL", "HR")
#: seed 001's Table I: static friction of the robot's skin on five substrates, in the
#: low-friction (sliding) and the high-friction direction.
GROUNDS = {
    "linoleum": (0.31, 0.40),
    "foil": (0.39, 0.39),
    "cardboard": (0.64, 1.10),
    "styrofoam": (0.74, 1.06),
    "rubber": (0.76, 0.91),
}
GAITS = ("bound", "turn", "trot", "walk")
#: how the legs are driven: seed 001's open-loop hip oscillation with passive knees, or
#: knee servos too and each foot on a path in the body frame (inverse kinematics)
DRIVES = ("hip-sine", "foot-path")
#: MuJoCo's friction cones (``QuadrupedConfig.cone``; MuJoCo's default is pyramidal).
CONES = ("pyramidal", "elliptic")
#: hip phases (rad, order :data:`FEET`) of the symmetric gaits; "bound" and "turn" use
#: ``hind_phase``
GAIT_PHASES = {"trot": (0.0, math.pi, math.pi, 0.0),  # diagonal pairs
               "walk": (0.0, math.pi, 1.5 * math.pi, 0.5 * math.pi)}  # lateral sequence
G = 9.81


#: the longest run one simulation makes, static phase included (s)
MAX_SIM_S = 3600.0


@dataclass(frozen=True)
class QuadrupedConfig:
    """One quadruped run.  Lengths in m, masses in kg, angles in rad, times in s.

    Body: ``body_length``, ``body_width``, ``body_height``, ``body_mass``; hips at
    ``(+-hip_x, +-hip_y, 0)`` in the body frame.  Legs: ``thigh_length``, ``shin_length``,
    ``leg_mass`` (per segment pair), ``foot_radius``; hip servo ``hip_kp`` (N m/rad),
    ``hip_kv``, ``hip_torque``; knee ``knee_stiffness`` (N m/rad), ``knee_damping``,
    ``knee_rest`` (rest bend, rad; the knee may bend up to 1 rad beyond it -- to 2.5 rad with
    ``drive="foot-path"`` -- and extend 0.3 rad past straight.  The default is a slight
    bend: bent further the robot crawls at the faster motor frequencies -- exploratory
    runs at commit 502ee13: the turning bound at 1.75 Hz covers 0.04-0.71 m in 20 s on seed
    001's grounds with a 0.4 rad bend; on linoleum, cardboard and rubber 0.29-1.75 m with
    0.25 rad, 1.0-2.1 m with 0.05 rad).
    Drive ``drive`` (:data:`DRIVES`): ``"hip-sine"`` (seed 001: the hips' open-loop
    oscillation, passive knees) or ``"foot-path"`` (the knees get position servos of gain
    ``knee_kp`` instead of springs, and every foot follows a path under its hip in the body
    frame by inverse kinematics, :func:`foot_path`: stance a straight stroke of
    ``step_length`` backwards at ``foot_depth`` below the hip for the fraction ``duty`` of
    the period, swing a half-sine lift of ``step_height`` forwards; phases as the gait's,
    the turn's right legs' stroke scaled by ``turn_ratio``; ``amplitude`` and the offsets
    are unused).  Gait: see the module docstring (``amplitude`` A,
    ``offset_front`` / ``offset_hind`` B, ``freq`` f in Hz).  Ground: ``friction`` or, if
    ``ground`` names one of :data:`GROUNDS`, its sliding coefficient; each run draws its
    floor's friction from a normal of that mean and ``friction_sd`` (seed 001's Table I
    spread, +-0.00-0.07) and adds white noise of ``servo_noise`` (rad) to the hip commands
    at every IMU period once the gait runs (servo jitter): two runs of one config differ
    in their motion, not only in their sensor noise.  Contact: MuJoCo's friction cone
    ``cone`` (:data:`CONES`) and ``impratio``, the ratio of the frictional to the normal
    constraints' impedance.  The defaults are MuJoCo's (pyramidal, 1), under which a
    soft frictional constraint lets a loaded foot creep well inside its friction cone
    (the default trot's stance feet at a median 0.01 m/s on friction 1.0);
    ``cone="elliptic", impratio=10`` (MuJoCo's advice against slip) stiffens friction
    without changing the friction coefficient: on a dry trot the stance feet then creep
    6-7 times slower, and feet still slide where the friction limit is reached
    (``docs/results/quadruped-odometry.md``).  MuJoCo does not recommend a large
    ``impratio`` with pyramidal cones.  Sensors:
    ``*_noise`` white noise (per sample), ``*_bias`` the standard deviation of the
    per-run bias, ``*_bias_walk`` its random walk per sqrt(s).
    """

    body_length: float = 0.19
    body_width: float = 0.10
    body_height: float = 0.03
    body_mass: float = 0.35
    hip_x: float = 0.08
    hip_y: float = 0.058
    thigh_length: float = 0.05
    shin_length: float = 0.05
    leg_mass: float = 0.035
    foot_radius: float = 0.008
    hip_kp: float = 3.0
    hip_kv: float = 0.03
    hip_torque: float = 0.6
    knee_stiffness: float = 1.0
    knee_damping: float = 0.02
    knee_rest: float = 0.05
    drive: str = "hip-sine"
    step_length: float = 0.04
    step_height: float = 0.02
    foot_depth: float = 0.085
    duty: float = 0.6
    knee_kp: float = 3.0
    gait: str = "bound"
    freq: float = 1.0
    amplitude: float = 0.35
    offset_front: float = -0.5
    offset_hind: float = -0.2
    hind_phase: float = math.pi / 2
    turn_ratio: float = 0.8
    ground: str | None = "cardboard"
    friction: float = 0.64
    patches: tuple[tuple[float, float, float], ...] = ()
    pushes: tuple[tuple[float, int, float, float, float], ...] = ()
    slip_speed: float = 0.05
    friction_sd: float = 0.03
    servo_noise: float = 0.01
    static_s: float = 2.0
    duration: float = 30.0
    timestep: float = 0.001
    imu_hz: float = 100.0
    joint_hz: float = 50.0
    gyro_noise: float = 0.005
    gyro_bias: float = 0.01
    gyro_bias_walk: float = 1e-4
    acc_noise: float = 0.05
    acc_bias: float = 0.05
    acc_bias_walk: float = 1e-3
    joint_noise: float = 0.005
    joint_vel_noise: float = 0.05
    pressure_noise: float = 0.05
    contact_threshold: float = 0.2
    cone: str = "pyramidal"
    impratio: float = 1.0

    def __post_init__(self) -> None:
        pos = (lambda v: v > 0, "must be > 0")
        nonneg = (lambda v: v >= 0, "must be >= 0")
        check_fields(self, [
            *[(f, *pos) for f in ("body_length", "body_width", "body_height", "body_mass",
                                  "hip_x", "hip_y", "thigh_length", "shin_length",
                                  "leg_mass", "foot_radius", "hip_kp", "hip_torque",
                                  "knee_stiffness", "freq", "friction", "duration",
                                  "timestep", "imu_hz", "joint_hz", "contact_threshold",
                                  "impratio")],
            *[(f, *nonneg) for f in ("hip_kv", "knee_damping", "static_s", "friction_sd",
                                     "servo_noise", "gyro_noise",
                                     "gyro_bias", "gyro_bias_walk", "acc_noise", "acc_bias",
                                     "acc_bias_walk", "joint_noise", "joint_vel_noise",
                                     "pressure_noise")],
            ("amplitude", lambda v: 0 <= v < 1.5, "must be in [0, 1.5)"),
            ("offset_front", lambda v: abs(v) < 1.5, "must be in (-1.5, 1.5)"),
            ("offset_hind", lambda v: abs(v) < 1.5, "must be in (-1.5, 1.5)"),
            ("hind_phase", lambda v: True, ""),
            ("turn_ratio", lambda v: 0 <= v <= 1, "must be in [0, 1]"),
            ("knee_rest", lambda v: abs(v) < 1.2, "must be in (-1.2, 1.2)"),
            ("slip_speed", lambda v: v > 0, "must be > 0"),
            ("step_length", lambda v: v >= 0, "must be >= 0"),
            ("step_height", lambda v: v >= 0, "must be >= 0"),
            ("foot_depth", lambda v: v > 0, "must be > 0"),
            ("duty", lambda v: 0 < v < 1, "must be in (0, 1)"),
            ("knee_kp", lambda v: v > 0, "must be > 0"),
        ])
        if self.static_s + self.duration > MAX_SIM_S:  # (memory: one row per IMU sample)
            raise InvalidParameterError(
                f"static_s + duration must be at most {MAX_SIM_S:g} s of simulation, got "
                f"{self.static_s + self.duration:g} s: simulate longer runs in pieces",
                field="duration")
        if self.cone not in CONES:
            raise InvalidParameterError(f"must be one of {CONES}, got {self.cone!r}",
                                        field="cone")
        if self.drive not in DRIVES:
            raise InvalidParameterError(f"must be one of {DRIVES}, got {self.drive!r}",
                                        field="drive")
        reach = math.hypot(self.step_length / 2, self.foot_depth)
        if not (abs(self.thigh_length - self.shin_length) < self.foot_depth - self.step_height
                and reach < 0.98 * self.leg_length):
            raise InvalidParameterError(
                f"the foot path (depth {self.foot_depth}, length {self.step_length}, lift "
                f"{self.step_height}) must stay within the leg's reach", field="foot_depth")
        object.__setattr__(self, "patches", _check_patches(self.patches))
        object.__setattr__(self, "pushes", _check_pushes(self.pushes))
        end = self.static_s + self.duration
        for i, (t_p, *_rest) in enumerate(self.pushes):
            if t_p >= end:  # it would be silently left out of the run
                raise InvalidParameterError(
                    f"push {i} starts at t = {t_p:g} s, after the run ends (static_s + "
                    f"duration = {end:g} s): move or drop it (pushes= for none)",
                    field="pushes")
        if self.gait not in GAITS:
            raise InvalidParameterError(f"must be one of {GAITS}, got {self.gait!r}",
                                        field="gait")
        if self.ground is not None:
            if self.ground not in GROUNDS:
                raise InvalidParameterError(f"must be one of {tuple(GROUNDS)} or None, got "
                                            f"{self.ground!r}", field="ground")
            object.__setattr__(self, "friction", GROUNDS[self.ground][0])
        if self.hip_x * 2 > self.body_length or self.hip_y * 2 > self.body_width + 0.05:
            raise InvalidParameterError("hips must sit on the body", field="hip_x")
        if self.foot_radius >= self.shin_length:
            raise InvalidParameterError("must be shorter than the shin", field="foot_radius")
        n_imu = self.imu_hz * self.timestep
        if abs(1 / n_imu - round(1 / n_imu)) > 1e-9 or round(1 / n_imu) < 1:
            raise InvalidParameterError("the IMU period must be a multiple of the timestep",
                                        field="imu_hz")
        ratio = self.imu_hz / self.joint_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise InvalidParameterError("imu_hz must be a multiple of joint_hz",
                                        field="joint_hz")
        if self.freq >= self.joint_hz / 2:  # a gait period's features need its samples
            raise InvalidParameterError(
                f"must be below joint_hz / 2 = {self.joint_hz / 2:g} Hz (two joint samples "
                f"per gait period at least; seed 001's motor runs at 0.25-1.75 Hz), got "
                f"{self.freq!r}", field="freq")

    @property
    def leg_length(self) -> float:
        return self.thigh_length + self.shin_length


def _sequence(value, field: str, what: str) -> list:
    """``value`` as a list (a sequence of tuples), else a typed error naming ``field``."""
    if not isinstance(value, (str, bytes)):
        try:
            return list(value)
        except TypeError:
            pass
    raise InvalidParameterError(f"must be a sequence of {what}, got {value!r}", field=field)


def _check_patches(patches) -> tuple:
    out = []
    for i, p in enumerate(_sequence(patches, "patches", "(x0, x1, friction)")):
        try:
            x0, x1, mu = (float(v) for v in p)
        except (TypeError, ValueError):
            raise InvalidParameterError(f"patch {i} must be (x0, x1, friction), got {p!r}",
                                        field="patches") from None
        if not (math.isfinite(x0) and math.isfinite(x1) and x0 < x1):
            raise InvalidParameterError(f"patch {i} needs finite x0 < x1, got {p!r}",
                                        field="patches")
        if not (math.isfinite(mu) and mu > 0):
            raise InvalidParameterError(f"patch {i} needs a friction > 0, got {mu!r}",
                                        field="patches")
        out.append((x0, x1, mu))
    out.sort()
    for a, b in zip(out, out[1:]):
        if b[0] < a[1]:
            raise InvalidParameterError(f"patches {a} and {b} overlap", field="patches")
    return tuple(out)


def _check_pushes(pushes) -> tuple:
    out = []
    for i, p in enumerate(_sequence(pushes, "pushes", "(t, foot, fx, fy, duration)")):
        try:
            t, foot, fx, fy, dur = p
            t, fx, fy, dur = float(t), float(fx), float(fy), float(dur)
        except (TypeError, ValueError):
            raise InvalidParameterError(f"push {i} must be (t, foot, fx, fy, duration), got "
                                        f"{p!r}", field="pushes") from None
        if not (isinstance(foot, (int, np.integer)) and 0 <= foot < len(FEET)):
            raise InvalidParameterError(f"push {i}: foot index must be in 0..{len(FEET) - 1},"
                                        f" got {foot!r}", field="pushes")
        if not (all(map(math.isfinite, (t, fx, fy, dur))) and t >= 0 and dur > 0):
            raise InvalidParameterError(f"push {i} needs finite values, t >= 0, duration > "
                                        "0", field="pushes")
        out.append((t, int(foot), fx, fy, dur))
    return tuple(sorted(out))


def on_ground(cfg: QuadrupedConfig, ground: str) -> QuadrupedConfig:
    """``cfg`` on one of seed 001's grounds."""
    return replace(cfg, ground=ground)


# ------------------------------------------------------------------------------------------
# Model
# ------------------------------------------------------------------------------------------
def _hips(cfg: QuadrupedConfig) -> np.ndarray:
    """(4, 3) hip positions in the body frame, order :data:`FEET`."""
    return np.array([[cfg.hip_x, cfg.hip_y, 0.0], [cfg.hip_x, -cfg.hip_y, 0.0],
                     [-cfg.hip_x, cfg.hip_y, 0.0], [-cfg.hip_x, -cfg.hip_y, 0.0]])


def _knee_sign() -> np.ndarray:
    return np.array([-1.0, -1.0, 1.0, 1.0])  # front knees bend backwards


def stand_height(cfg: QuadrupedConfig) -> float:
    """Body height with the legs at their offsets and the knees at rest (approximate; the
    path's depth with ``drive="foot-path"``)."""
    if cfg.drive == "foot-path":
        return cfg.foot_depth + cfg.foot_radius
    z = []
    for b, s in ((cfg.offset_front, -1.0), (cfg.offset_hind, 1.0)):
        z.append(cfg.thigh_length * math.cos(b)
                 + cfg.shin_length * math.cos(b + s * cfg.knee_rest))
    return max(z) + cfg.foot_radius


def mjcf(cfg: QuadrupedConfig, friction: float | None = None) -> str:
    """The MJCF text of the robot on its ground (``friction``: the floor's, default the
    config's)."""
    friction = cfg.friction if friction is None else float(friction)
    r = cfg.foot_radius
    seg = cfg.leg_mass / 2
    legs = []
    for name, hip, ks in zip(FEET, _hips(cfg), _knee_sign()):
        rest = ks * cfg.knee_rest
        bend = 2.5 if cfg.drive == "foot-path" else cfg.knee_rest + 1.0
        lo, hi = sorted((bend * ks, -0.3 * ks))
        stiffness = 0.0 if cfg.drive == "foot-path" else cfg.knee_stiffness
        legs.append(f"""
    <body name="{name}_thigh" pos="{hip[0]} {hip[1]} {hip[2]}">
      <joint name="{name}_hip" type="hinge" axis="0 1 0" damping="0.01" armature="0.0005"/>
      <geom type="capsule" fromto="0 0 0 0 0 {-cfg.thigh_length}" size="0.005" mass="{seg}"
            contype="0" conaffinity="0"/>
      <body name="{name}_shin" pos="0 0 {-cfg.thigh_length}">
        <joint name="{name}_knee" type="hinge" axis="0 1 0" stiffness="{stiffness}"
               damping="{cfg.knee_damping}" springref="{rest}" limited="true"
               range="{lo} {hi}" armature="0.0002"/>
        <geom type="capsule" fromto="0 0 0 0 0 {-cfg.shin_length}" size="0.004"
              mass="{seg * 0.7}" contype="0" conaffinity="0"/>
        <geom name="{name}_foot" type="sphere" pos="0 0 {-cfg.shin_length}" size="{r}"
              mass="{seg * 0.3}" friction="0.001 0.005 0.0001"/>
        <site name="{name}_touch" type="sphere" pos="0 0 {-cfg.shin_length}" size="{r * 1.3}"/>
      </body>
    </body>""")
    servos = "".join(f'\n    <position name="{n}_servo" joint="{n}_hip" kp="{cfg.hip_kp}" '
                     f'kv="{cfg.hip_kv}" forcerange="{-cfg.hip_torque} {cfg.hip_torque}"/>'
                     for n in FEET)
    if cfg.drive == "foot-path":
        servos += "".join(f'\n    <position name="{n}_knee_servo" joint="{n}_knee" '
                          f'kp="{cfg.knee_kp}" kv="{cfg.hip_kv}" '
                          f'forcerange="{-cfg.hip_torque} {cfg.hip_torque}"/>' for n in FEET)
    joints = "".join(f'\n    <jointpos name="{n}_{j}_q" joint="{n}_{j}"/>'
                     for j in ("hip", "knee") for n in FEET)
    joints += "".join(f'\n    <jointvel name="{n}_{j}_dq" joint="{n}_{j}"/>'
                      for j in ("hip", "knee") for n in FEET)
    touch = "".join(f'\n    <touch name="{n}_p" site="{n}_touch"/>' for n in FEET)
    z0 = stand_height(cfg) + 0.01
    # angles in radians: MJCF's default unit is the degree, which would read the knee's
    # range and spring reference (``knee_rest``) as degrees and lock the knee nearly straight
    return f"""<mujoco model="legfg_quadruped">
  <compiler angle="radian"/>
  <option timestep="{cfg.timestep}" integrator="implicitfast" gravity="0 0 {-G}"
          cone="{cfg.cone}" impratio="{cfg.impratio}"/>
  <worldbody>
    {_floor(cfg, friction)}
    <body name="torso" pos="0 0 {z0}">
      <freejoint name="root"/>
      <geom type="box" size="{cfg.body_length / 2} {cfg.body_width / 2} {cfg.body_height / 2}"
            mass="{cfg.body_mass}"/>
      <site name="imu" pos="0 0 0"/>{"".join(legs)}
    </body>
  </worldbody>
  <actuator>{servos}
  </actuator>
  <sensor>
    <gyro name="gyro" site="imu"/>
    <accelerometer name="acc" site="imu"/>{joints}{touch}
  </sensor>
</mujoco>"""


def _floor(cfg: QuadrupedConfig, friction: float) -> str:
    """A plane of the ground's friction, or, with ``patches``, strips of boxes (tops at z =
    0) of the patches' and the ground's friction along x."""
    if not cfg.patches:
        return f'<geom name="floor" type="plane" size="500 500 0.1" friction="{friction} ' \
               '0.005 0.0001"/>'
    edges, strips = -500.0, []
    for x0, x1, mu in cfg.patches:
        if x0 > edges:
            strips.append((edges, x0, friction))
        strips.append((x0, x1, mu))
        edges = x1
    strips.append((edges, 500.0, friction))
    return "\n    ".join(
        f'<geom name="floor{i}" type="box" pos="{(a + b) / 2} 0 -0.05" '
        f'size="{(b - a) / 2} 500 0.05" friction="{mu} 0.005 0.0001"/>'
        for i, (a, b, mu) in enumerate(strips))


def foot_positions(cfg: QuadrupedConfig, joints: np.ndarray) -> np.ndarray:
    """Body-frame foot (sphere centre) positions from joint angles, forward kinematics.

    joints : (..., 8) hips then knees, order :data:`FEET`.  Returns (..., 4, 3)."""
    q = np.asarray(joints, dtype=float)
    hip, knee = q[..., :4], q[..., :4] + q[..., 4:]
    x = -cfg.thigh_length * np.sin(hip) - cfg.shin_length * np.sin(knee)
    z = -cfg.thigh_length * np.cos(hip) - cfg.shin_length * np.cos(knee)
    out = np.zeros(q.shape[:-1] + (4, 3))
    out[..., 0] = x
    out[..., 2] = z
    return out + _hips(cfg)


def foot_velocities(cfg: QuadrupedConfig, joints: np.ndarray,
                    joint_vel: np.ndarray) -> np.ndarray:
    """Body-frame foot (sphere centre) velocities relative to the body, differential
    kinematics: the Jacobian of :func:`foot_positions` at ``joints`` times ``joint_vel``.

    joints, joint_vel : (..., 8) hips then knees, order :data:`FEET` (rad, rad/s).
    Returns (..., 4, 3)."""
    q = np.asarray(joints, dtype=float)
    dq = np.asarray(joint_vel, dtype=float)
    if q.shape != dq.shape or q.shape[-1:] != (8,):
        raise InvalidParameterError(f"joints {q.shape} and joint_vel {dq.shape} must both "
                                    "be (..., 8)", field="joint_vel")
    hip, knee = q[..., :4], q[..., :4] + q[..., 4:]
    d_hip, d_knee = dq[..., :4], dq[..., :4] + dq[..., 4:]
    out = np.zeros(q.shape[:-1] + (4, 3))
    out[..., 0] = (-cfg.thigh_length * np.cos(hip) * d_hip
                   - cfg.shin_length * np.cos(knee) * d_knee)
    out[..., 2] = (cfg.thigh_length * np.sin(hip) * d_hip
                   + cfg.shin_length * np.sin(knee) * d_knee)
    return out


def foot_rates(joint_vel: np.ndarray) -> np.ndarray:
    """Body-frame angular velocities of the feet (their shins) relative to the body, from
    joint velocities: hip and knee turn about the body's y axis, so ``(0, dhip + dknee, 0)``.

    joint_vel : (..., 8) hips then knees, order :data:`FEET`.  Returns (..., 4, 3)."""
    dq = np.asarray(joint_vel, dtype=float)
    if dq.shape[-1:] != (8,):
        raise InvalidParameterError(f"joint_vel must be (..., 8), got {dq.shape}",
                                    field="joint_vel")
    out = np.zeros(dq.shape[:-1] + (4, 3))
    out[..., 1] = dq[..., :4] + dq[..., 4:]
    return out


def _phases(cfg: QuadrupedConfig) -> np.ndarray:
    return np.array(GAIT_PHASES.get(cfg.gait, (0.0, 0.0, cfg.hind_phase, cfg.hind_phase)))


def foot_path(cfg: QuadrupedConfig, t: np.ndarray | float) -> np.ndarray:
    """(..., 4, 3) commanded body-frame foot (sphere centre) positions of
    ``drive="foot-path"`` at time(s) ``t`` (see :class:`QuadrupedConfig`); the stroke and
    lift ramp up over the first period after the static phase."""
    t = np.asarray(t, dtype=float)
    tg = np.maximum(t - cfg.static_s, 0.0)[..., None]
    ramp = np.clip(tg * cfg.freq, 0.0, 1.0)
    u = np.mod(cfg.freq * tg + _phases(cfg) / (2 * np.pi), 1.0)
    stroke = np.full(4, cfg.step_length)
    if cfg.gait == "turn":
        stroke[[1, 3]] *= cfg.turn_ratio  # the right legs
    stance = u < cfg.duty
    s = np.where(stance, u / cfg.duty, (u - cfg.duty) / (1 - cfg.duty))
    x = np.where(stance, 0.5 - s, s - 0.5) * stroke * ramp
    z = -cfg.foot_depth + np.where(stance, 0.0, cfg.step_height * np.sin(np.pi * s)) * ramp
    out = np.zeros(np.shape(x) + (3,))
    out[..., 0], out[..., 2] = x, z
    return out + _hips(cfg)


def leg_ik(cfg: QuadrupedConfig, feet: np.ndarray) -> np.ndarray:
    """(..., 8) joint angles (hips then knees, order :data:`FEET`) that put the feet at
    ``feet`` (..., 4, 3, body frame; only x and z: the legs swing in the sagittal plane),
    each knee bending its own way: the inverse of :func:`foot_positions`."""
    rel = np.asarray(feet, dtype=float) - _hips(cfg)
    x, z = rel[..., 0], rel[..., 2]
    l1, l2 = cfg.thigh_length, cfg.shin_length
    c = np.clip((x * x + z * z - l1 * l1 - l2 * l2) / (2 * l1 * l2), -1.0, 1.0)
    knee = _knee_sign() * np.arccos(c)
    hip = np.arctan2(-x, -z) - np.arctan2(l2 * np.sin(knee), l1 + l2 * np.cos(knee))
    return np.concatenate([hip, knee], axis=-1)


def joint_targets(cfg: QuadrupedConfig, t: np.ndarray | float) -> np.ndarray:
    """The servos' commands at time(s) ``t``: the hips' (..., 4) with ``"hip-sine"``, hips
    then knees (..., 8) with ``"foot-path"``."""
    if cfg.drive == "foot-path":
        return leg_ik(cfg, foot_path(cfg, t))
    return hip_targets(cfg, t)


def hip_targets(cfg: QuadrupedConfig, t: np.ndarray | float) -> np.ndarray:
    """(..., 4) commanded hip angles at time(s) ``t`` (0 = start of the recording)."""
    t = np.asarray(t, dtype=float)
    tg = t - cfg.static_s
    ramp = np.clip(tg * cfg.freq, 0.0, 1.0)
    amp = np.full(4, cfg.amplitude)
    if cfg.gait == "turn":
        amp[[1, 3]] *= cfg.turn_ratio  # the right legs
    phase = _phases(cfg)
    base = np.array([cfg.offset_front, cfg.offset_front, cfg.offset_hind, cfg.offset_hind])
    s = np.sin(2 * np.pi * cfg.freq * np.maximum(tg, 0.0)[..., None] + phase)
    return base + (ramp[..., None] * amp) * s


# ------------------------------------------------------------------------------------------
# Simulation
# ------------------------------------------------------------------------------------------
SETTLE_S = 0.5  # the robot is dropped and settles this long before the recording starts


def simulate(cfg: QuadrupedConfig, rng: np.random.Generator) -> Dataset:
    """Simulate one run and its sensor streams (see the module docstring)."""
    import mujoco

    friction = max(0.02, cfg.friction + cfg.friction_sd * rng.standard_normal())
    model = mujoco.MjModel.from_xml_string(mjcf(cfg, friction))
    data = mujoco.MjData(model)
    servo = rng.normal(0.0, cfg.servo_noise, (int(round((cfg.static_s + cfg.duration)
                                                        * cfg.imu_hz)) + 1, 4))
    per_imu = int(round(1.0 / (cfg.imu_hz * cfg.timestep)))
    n_settle = int(round(SETTLE_S / cfg.timestep))
    n_samples = int(round((cfg.static_s + cfg.duration) * cfg.imu_hz)) + 1
    data.ctrl[:] = joint_targets(cfg, 0.0)
    for _ in range(n_settle):
        mujoco.mj_step(model, data)
    torso = model.body("torso").id
    shins = [model.body(f"{n}_shin").id for n in FEET]
    foot_geoms = [model.geom(f"{n}_foot").id for n in FEET]
    adr = {s: model.sensor(s).adr[0] for s in ("gyro", "acc")}
    q_adr = [model.sensor(f"{n}_{j}_q").adr[0] for j in ("hip", "knee") for n in FEET]
    dq_adr = [model.sensor(f"{n}_{j}_dq").adr[0] for j in ("hip", "knee") for n in FEET]
    p_adr = [model.sensor(f"{n}_p").adr[0] for n in FEET]
    t0 = data.time
    out = {k: np.zeros((n_samples, d)) for k, d in (("pos", 3), ("quat", 4), ("vel", 3),
                                                    ("omega", 3), ("gyro", 3), ("acc", 3),
                                                    ("joints", 8), ("joint_vel", 8),
                                                    ("pressure", 4),
                                                    ("foot_slip", 4))}
    vel6 = np.zeros(6)
    for i in range(n_samples):
        imu = np.zeros(6)
        if i:
            tc = data.time - t0 + cfg.timestep
            data.ctrl[:] = joint_targets(cfg, tc)
            if tc > cfg.static_s:  # servo jitter on the hips
                data.ctrl[:4] += servo[i]
            data.xfrc_applied[:] = 0.0
            for t_p, foot, fx, fy, dur in cfg.pushes:  # a hand pushing one foot
                if t_p <= tc < t_p + dur:
                    data.xfrc_applied[shins[foot], :2] += (fx, fy)
            # mj_step reads the sensors at the state it begins from, then updates the
            # velocities and moves the positions with the *new* ones: a step's rotation
            # is its end state's angular velocity, its velocity change (about) its start
            # state's acceleration (implicitfast's damping term aside).  So the gyro sums
            # steps 2..N and the end state (read after the loop), the accelerometer steps
            # 1..N.  (Summing the gyro from step 1 put it one physics step behind the
            # body: at a foot impact, errors of about 0.2 rad/s, 2-4x the gyro's noise in
            # RMS while bounding.)
            for step in range(per_imu):
                mujoco.mj_step(model, data)
                if step:
                    imu[:3] += data.sensordata[adr["gyro"]:adr["gyro"] + 3]
                imu[3:] += data.sensordata[adr["acc"]:adr["acc"] + 3]
        mujoco.mj_forward(model, data)  # truth and the other sensors at the same instant
        if i:
            imu[:3] += data.sensordata[adr["gyro"]:adr["gyro"] + 3]
        if not np.all(np.isfinite(data.qpos)):
            raise SimulationError(f"the simulation diverged at t = {data.time - t0:.3f} s")
        out["pos"][i] = data.qpos[:3]
        out["quat"][i] = data.qpos[3:7]
        out["vel"][i] = data.qvel[:3]
        out["omega"][i] = data.qvel[3:6]
        if i:  # the IMU's output: the mean over the period since the last sample
            out["gyro"][i], out["acc"][i] = imu[:3] / per_imu, imu[3:] / per_imu
        else:
            out["gyro"][i] = data.sensordata[adr["gyro"]:adr["gyro"] + 3]
            out["acc"][i] = data.sensordata[adr["acc"]:adr["acc"] + 3]
        out["joints"][i] = data.sensordata[q_adr]
        out["joint_vel"][i] = data.sensordata[dq_adr]
        out["pressure"][i] = data.sensordata[p_adr]
        for j, g in enumerate(foot_geoms):
            if out["pressure"][i, j] > 0:
                mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_GEOM, g, vel6, 0)
                v = vel6[3:] + np.cross(vel6[:3], [0.0, 0.0, -cfg.foot_radius])
                out["foot_slip"][i, j] = math.hypot(v[0], v[1])
        if data.xmat[torso][8] < 0.2:
            raise SimulationError(f"the robot tipped over at t = {data.time - t0:.3f} s")
    t = np.arange(n_samples) / cfg.imu_hz
    return _sensors(cfg, t, out, rng, friction)


def _walk(rng, n: int, sigma0: float, walk: float, dt: float) -> np.ndarray:
    """(n, 3) biases: a per-run constant drawn with ``sigma0`` plus a random walk."""
    b0 = rng.normal(0.0, sigma0, 3)
    steps = rng.normal(0.0, walk * math.sqrt(dt), (n, 3))
    steps[0] = 0.0
    return b0 + np.cumsum(steps, axis=0)


def _sensors(cfg: QuadrupedConfig, t: np.ndarray, sim: dict, rng, friction: float) -> Dataset:
    n = t.size
    dt = 1.0 / cfg.imu_hz
    b_g = _walk(rng, n, cfg.gyro_bias, cfg.gyro_bias_walk, dt)
    b_a = _walk(rng, n, cfg.acc_bias, cfg.acc_bias_walk, dt)
    gyro = sim["gyro"] + b_g + rng.normal(0.0, cfg.gyro_noise, (n, 3))
    acc = sim["acc"] + b_a + rng.normal(0.0, cfg.acc_noise, (n, 3))
    every = int(round(cfg.imu_hz / cfg.joint_hz))
    js = np.zeros(n, dtype=bool)
    js[::every] = True
    joints = sim["joints"] + rng.normal(0.0, cfg.joint_noise, (n, 8))
    pressure = sim["pressure"] + rng.normal(0.0, cfg.pressure_noise, (n, 4))
    contact = (pressure > cfg.contact_threshold).astype(float)
    feet = foot_positions(cfg, joints).reshape(n, 12)
    t_gait = cfg.static_s
    k_max = int(math.floor((t[-1] - t_gait) * cfg.freq + 1e-9))
    bounds = np.unique(np.searchsorted(t, t_gait + np.arange(k_max + 1) / cfg.freq - 1e-9))
    bounds = bounds[bounds < n]
    kind = np.array(["sample"] * n, dtype=object)
    kind[bounds] = "stride"
    is_stride = np.zeros(n, dtype=bool)
    is_stride[bounds] = True
    channels = {"gyro": gyro, "acc": acc, "joints": joints, "pressure": pressure,
                "contact": contact, "foot_pos": feet, "freq": np.full(n, cfg.freq)}
    present = {"joints": js, "pressure": js, "contact": js, "foot_pos": js,
               "freq": is_stride}
    # drawn last, so adding the joint-velocity channel left every other stream as it was
    joint_vel = sim["joint_vel"] + rng.normal(0.0, cfg.joint_vel_noise, (n, 8))
    channels["joint_vel"] = joint_vel
    channels["foot_vel"] = foot_velocities(cfg, joints, joint_vel).reshape(n, 12)
    channels["foot_rate"] = foot_rates(joint_vel).reshape(n, 12)
    present["joint_vel"] = present["foot_vel"] = present["foot_rate"] = js
    frames = FrameTable(t, kind.astype(str), channels, present)
    truth = {"t": t, "pos": sim["pos"], "quat": sim["quat"], "vel": sim["vel"],
             "omega": sim["omega"], "contact": sim["pressure"] > 0,
             "slip": (sim["pressure"] > 0) & (sim["foot_slip"] > cfg.slip_speed),
             "foot_slip": sim["foot_slip"], "stride_index": bounds,
             "gyro_bias": b_g, "acc_bias": b_a}
    meta = {"problem": "quadruped", "config": asdict(cfg), "g": G, "duration": float(t[-1]),
            "imu_sample": "period-mean",  # a sample covers the period ending at its time
            "ground": cfg.ground, "friction": friction, "feet": FEET,
            "units": {"t": "s", "pos": "m", "vel": "m/s", "gyro": "rad/s", "acc": "m/s^2",
                      "joints": "rad", "joint_vel": "rad/s", "pressure": "N"},
            "noise": {"gyro": cfg.gyro_noise, "acc": cfg.acc_noise,
                      "joints": cfg.joint_noise, "joint_vel": cfg.joint_vel_noise,
                      "pressure": cfg.pressure_noise}}
    return Dataset(frames, truth, meta)


def load(cfg: QuadrupedConfig, seed: int, i: int = 0, use_cache: bool = True) -> Dataset:
    """Run ``i`` simulated with ``default_rng([seed, i])``, cached under ``$LEGFG_CACHE``
    (:mod:`legfg.cache`; the key includes the simulator's source and MuJoCo's version)."""
    import sys

    import mujoco

    import legfg
    from legfg.cache import cached, source_hash
    from legfg.types import DATA_FORMAT

    key = [source_hash(sys.modules[__name__]), mujoco.__version__, legfg.__version__,
           DATA_FORMAT, asdict(cfg), seed, i]
    return cached("quadruped", key,
                  lambda: simulate(cfg, np.random.default_rng([seed, i])), use_cache)
