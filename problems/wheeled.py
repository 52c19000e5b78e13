"""A differential-drive robot on a course with slip regions (seed 004's set-up, planar).

The robot drives a square of side ``side`` clockwise or counter-clockwise, ``laps`` times,
with a waypoint controller on its true pose (seed 004's robot "draws a square path
roughly" under a motion-capture system).  The floor is planar; what doorsills, a rug and a
mat do to the robot is modelled by their effect on the wheels, not by the body's 3-D
attitude (the seed's roll and pitch on a doorsill are small next to its slip errors).

Wheel slip model (documented, per wheel): each wheel is commanded an angular rate (a
first-order motor of time constant ``motor_tau`` behind the controller's command) and
turns at it whatever the floor does, so the encoder always reports the commanded rotation.
The wheel's contact point moves over the floor at ``(1 - s) r omega`` where ``s`` is the
longitudinal slip ratio of the floor under that wheel: 0 on plain floor, the region's
``slip`` (drawn per run within +-``slip_spread``) inside a :class:`SlipRegion`.  So the
encoders over-report motion inside slip regions, by the slip ratio, and a region under
one wheel only (a mat) turns the robot as well.  A doorsill may block the robot
(``block_prob`` per crossing): the wheels spin for ``block_s`` seconds with the robot
still (``s = 1``), then the robot backs off for ``backoff_s`` seconds and drives on (the
second attempt crosses).  The body moves with ``v = (v_r + v_l) / 2`` and
``omega = (v_r - v_l) / track``, integrated exactly (arcs) at ``sim_hz``.

Sensors: wheel encoders at ``enc_hz`` (``enc``: left and right wheel rates from tick counts
of ``ticks_per_rev`` over the period, plus white noise ``enc_noise``), an IMU at ``imu_hz``
(``gyro``: yaw rate; ``acc``: body-frame forward and lateral acceleration), with constant
biases drawn per run (``gyro_bias``, ``acc_bias``) that random-walk (``gyro_bias_walk``,
``acc_bias_walk`` per sqrt(s)), and white noise (``gyro_noise``, ``acc_noise``).  Truth
at the encoder times: pose ``(x, y, psi)``, body speed and yaw rate, the slip label (a
wheel's slip ratio above ``slip_label_min``, or blocked) and the ``n_ref`` reference
points (evenly spaced in time) at which seed 004 scores position errors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from legfg.errors import InvalidParameterError
from legfg.types import Dataset, FrameTable
from legfg.validation import check_fields

REGION_KINDS = ("doorsill", "rug", "mat")


@dataclass(frozen=True)
class SlipRegion:
    """An axis-aligned rectangle ``[x0, x1] x [y0, y1]`` (m) of the floor where a wheel
    slips with longitudinal slip ratio ``slip`` (in [0, 1)); a doorsill may also block the
    robot with probability ``block_prob`` when it first reaches it."""

    kind: str
    x0: float
    y0: float
    x1: float
    y1: float
    slip: float
    block_prob: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in REGION_KINDS:
            raise InvalidParameterError(f"unknown region kind {self.kind!r}; use one of "
                                        f"{list(REGION_KINDS)}", field="kind")
        check_fields(self, [
            ("x0", lambda v: True, ""), ("y0", lambda v: True, ""),
            ("x1", lambda v: v > self.x0, "must exceed x0"),
            ("y1", lambda v: v > self.y0, "must exceed y0"),
            ("slip", lambda v: 0 <= v < 1, "must be in [0, 1)"),
            ("block_prob", lambda v: 0 <= v <= 1, "must be in [0, 1]"),
        ])

    def contains(self, x: float, y: float) -> bool:
        return self.x0 <= x <= self.x1 and self.y0 <= y <= self.y1


def course(layout: str = "A", side: float = 2.0) -> tuple[SlipRegion, ...]:
    """The slip regions of a course over the square ``[0, side]^2`` the robot drives.

    ``"A"`` (seed 004's kind of course): doorsill A across the bottom side, a rug over the
    right side, a mat under the inner wheel's track of the top side, doorsill B across the
    left side.  ``"B"``: a held-back layout (other places, a wider mat on the bottom side, a
    rug on the top side, one doorsill on the right side) for estimators trained on A."""
    s = float(side)
    if layout == "A":
        return (
            SlipRegion("doorsill", 0.45 * s, -0.3, 0.45 * s + 0.04, 0.3, 0.6, 0.3),
            SlipRegion("rug", s - 0.3, 0.25 * s, s + 0.3, 0.6 * s, 0.12),
            SlipRegion("mat", 0.3 * s, s - 0.25, 0.55 * s, s - 0.05, 0.25),  # inner wheel only
            SlipRegion("doorsill", -0.3, 0.5 * s, 0.3, 0.5 * s + 0.04, 0.6, 0.3),
        )
    if layout == "B":
        return (
            SlipRegion("mat", 0.55 * s, -0.3, 0.8 * s, 0.3, 0.2),
            SlipRegion("doorsill", s - 0.3, 0.65 * s, s + 0.3, 0.65 * s + 0.04, 0.6, 0.3),
            SlipRegion("rug", 0.2 * s, s - 0.3, 0.45 * s, s + 0.3, 0.15),
        )
    raise InvalidParameterError(f"unknown layout {layout!r}; use 'A' or 'B'", field="layout")


@dataclass(frozen=True)
class WheeledConfig:
    """One wheeled-slip run.  Lengths in m, times in s, rates in rad/s.

    Robot: ``wheel_radius``, ``track`` (wheel separation), ``speed`` (cruise), ``turn_rate``
    (in-place turns), ``motor_tau``.  Course: ``side``, ``laps``, ``clockwise``,
    ``layout`` ("A" or "B", see :func:`course`) or explicit ``regions``,
    ``slip_spread`` (each region's slip ratio times a factor drawn in 1 +- spread),
    ``block_s``, ``backoff_s``.  Sensors: see the module docstring.
    """

    wheel_radius: float = 0.05
    track: float = 0.3
    speed: float = 0.3
    turn_rate: float = 1.0
    motor_tau: float = 0.1
    side: float = 2.0
    laps: int = 1
    clockwise: bool = False
    layout: str = "A"
    regions: tuple[SlipRegion, ...] | None = None
    slip_spread: float = 0.3
    block_s: float = 0.5
    backoff_s: float = 1.0
    sim_hz: float = 1000.0
    enc_hz: float = 100.0
    imu_hz: float = 60.0
    ticks_per_rev: int = 2048
    enc_noise: float = 0.02
    gyro_noise: float = 0.005
    gyro_bias: float = 0.01
    gyro_bias_walk: float = 2e-4
    acc_noise: float = 0.05
    acc_bias: float = 0.05
    acc_bias_walk: float = 1e-3
    slip_label_min: float = 0.05
    n_ref: int = 8

    def __post_init__(self) -> None:
        pos = lambda v: v > 0  # noqa: E731
        nonneg = lambda v: v >= 0  # noqa: E731
        check_fields(self, [
            ("wheel_radius", pos, "must be > 0"), ("track", pos, "must be > 0"),
            ("speed", pos, "must be > 0"), ("turn_rate", pos, "must be > 0"),
            ("motor_tau", nonneg, "must be >= 0"), ("side", lambda v: v > self.track,
                                                    "must exceed the track"),
            ("laps", lambda v: v >= 1, "must be >= 1"),
            ("slip_spread", lambda v: 0 <= v < 1, "must be in [0, 1)"),
            ("block_s", nonneg, "must be >= 0"), ("backoff_s", nonneg, "must be >= 0"),
            ("enc_hz", pos, "must be > 0"), ("imu_hz", pos, "must be > 0"),
            ("sim_hz", lambda v: v >= 10 * max(self.enc_hz, self.imu_hz),
             f"must be >= 10x the sensor rates (enc_hz {self.enc_hz!r}, imu_hz "
             f"{self.imu_hz!r}): raise sim_hz with them"),
            ("ticks_per_rev", lambda v: v >= 1, "must be >= 1"),
            ("enc_noise", nonneg, "must be >= 0"), ("gyro_noise", nonneg, "must be >= 0"),
            ("gyro_bias", nonneg, "must be >= 0"), ("gyro_bias_walk", nonneg, "must be >= 0"),
            ("acc_noise", nonneg, "must be >= 0"), ("acc_bias", nonneg, "must be >= 0"),
            ("acc_bias_walk", nonneg, "must be >= 0"),
            ("slip_label_min", lambda v: 0 < v < 1, "must be in (0, 1)"),
            ("n_ref", lambda v: v >= 1, "must be >= 1"),
        ], integers=("laps", "ticks_per_rev", "n_ref"))
        if self.regions is None:
            course(self.layout, self.side)  # validates the layout name
        elif not (isinstance(self.regions, (tuple, list))
                  and all(isinstance(r, SlipRegion) for r in self.regions)):
            raise InvalidParameterError("must be SlipRegion objects", field="regions")

    def slip_regions(self) -> tuple[SlipRegion, ...]:
        return course(self.layout, self.side) if self.regions is None else self.regions


def scenarios(n: int, seed: int = 0, layout: str = "A", **fields) -> list[WheeledConfig]:
    """``n`` runs of seed 004's kind: alternately counter-clockwise and clockwise (its 5 + 5
    driving tests for ``n = 10``), on ``layout``, other fields as given."""
    if n < 1:
        raise InvalidParameterError(f"must be >= 1, got {n}", field="n")
    return [WheeledConfig(layout=layout, clockwise=bool(i % 2), **fields) for i in range(n)]


# ------------------------------------------------------------------------------------------
# Simulation
# ------------------------------------------------------------------------------------------
@dataclass
class _Drive:
    """The waypoint controller's state: the corner it drives to, and the block/back-off
    manoeuvre in progress."""

    target: int = 1
    mode: str = "drive"  # drive | blocked | backoff
    until: float = 0.0
    blocked_regions: set = field(default_factory=set)


def _corners(cfg: WheeledConfig) -> np.ndarray:
    s = cfg.side
    ccw = np.array([[0.0, 0.0], [s, 0.0], [s, s], [0.0, s]])
    return ccw if not cfg.clockwise else ccw[[0, 3, 2, 1]]


def _wheel_points(x, y, psi, track):
    """Contact points of the left and right wheels."""
    nx, ny = -math.sin(psi), math.cos(psi)  # the body's left
    h = 0.5 * track
    return (x + h * nx, y + h * ny), (x - h * nx, y - h * ny)


def simulate(cfg: WheeledConfig, rng: np.random.Generator) -> Dataset:
    """One run: ground truth, encoder and IMU streams (see the module docstring)."""
    regions = cfg.slip_regions()
    slips = [r.slip * (1 + cfg.slip_spread * rng.uniform(-1, 1)) for r in regions]
    slips = [min(max(s, 0.0), 0.95) for s in slips]
    blocks = [rng.random() < r.block_prob for r in regions]  # this run's blocked sills
    corners = _corners(cfg)
    n_legs = 4 * cfg.laps
    dt = 1.0 / cfg.sim_hz
    r, b = cfg.wheel_radius, cfg.track
    x, y = 0.0, 0.0
    psi = math.atan2(*(corners[1] - corners[0])[::-1])
    wl = wr = 0.0  # wheel rates (rad/s)
    drive = _Drive()
    t = 0.0
    T, X, Y, PSI, V, W, WL, WR, SL, SR, BLK = ([] for _ in range(11))
    legs_done = 0
    max_t = 10.0 * n_legs * (cfg.side / cfg.speed + math.pi / cfg.turn_rate + cfg.block_s
                             + cfg.backoff_s)
    while legs_done < n_legs:
        if t > max_t:  # pragma: no cover - a controller bug, not a physical outcome
            raise RuntimeError("the square path did not finish")
        (xl, yl), (xr, yr) = _wheel_points(x, y, psi, b)
        s_l = max([s for reg, s in zip(regions, slips) if reg.contains(xl, yl)], default=0.0)
        s_r = max([s for reg, s in zip(regions, slips) if reg.contains(xr, yr)], default=0.0)
        # -- the controller (on the true pose)
        tx, ty = corners[drive.target % 4]
        if drive.mode == "drive":
            for j, reg in enumerate(regions):
                if (blocks[j] and reg.kind == "doorsill" and j not in drive.blocked_regions
                        and (reg.contains(xl, yl) or reg.contains(xr, yr))):
                    drive.blocked_regions.add(j)
                    drive.mode, drive.until = "blocked", t + cfg.block_s
        if drive.mode == "drive":
            bearing = math.atan2(ty - y, tx - x)
            err = math.remainder(bearing - psi, 2 * math.pi)
            dist = math.hypot(tx - x, ty - y)
            if dist < 0.02:
                drive.target += 1
                legs_done += 1
                v_c, w_c = 0.0, 0.0
            elif abs(err) > 0.3:  # turn in place towards the corner
                v_c, w_c = 0.0, math.copysign(cfg.turn_rate, err)
            else:
                v_c = cfg.speed * min(1.0, dist / 0.1)
                w_c = max(-cfg.turn_rate, min(cfg.turn_rate, 3.0 * err))
        elif drive.mode == "blocked":
            v_c, w_c = cfg.speed, 0.0  # pushing against the sill
            if t >= drive.until:
                drive.mode, drive.until = "backoff", t + cfg.backoff_s
        else:  # backoff
            v_c, w_c = -0.5 * cfg.speed, 0.0
            if t >= drive.until:
                drive.mode = "drive"
        # -- motors, floor, body
        wl_c = (v_c - 0.5 * b * w_c) / r
        wr_c = (v_c + 0.5 * b * w_c) / r
        a = 1.0 if cfg.motor_tau == 0 else 1.0 - math.exp(-dt / cfg.motor_tau)
        wl += a * (wl_c - wl)
        wr += a * (wr_c - wr)
        blocked = drive.mode == "blocked"
        if blocked:
            s_l = s_r = 1.0
        vl, vr = (1 - s_l) * r * wl, (1 - s_r) * r * wr
        v, w = 0.5 * (vl + vr), (vr - vl) / b
        T.append(t), X.append(x), Y.append(y), PSI.append(psi), V.append(v), W.append(w)
        WL.append(wl), WR.append(wr), SL.append(s_l), SR.append(s_r), BLK.append(blocked)
        # exact arc over the step
        if abs(w) > 1e-12:
            x += v / w * (math.sin(psi + w * dt) - math.sin(psi))
            y -= v / w * (math.cos(psi + w * dt) - math.cos(psi))
        else:
            x += v * dt * math.cos(psi)
            y += v * dt * math.sin(psi)
        psi += w * dt
        t += dt
    arr = {k: np.array(v, dtype=float) for k, v in zip(
        ("t", "x", "y", "psi", "v", "omega", "wl", "wr", "s_l", "s_r", "blocked"),
        (T, X, Y, PSI, V, W, WL, WR, SL, SR, BLK))}
    return _sensors(cfg, arr, rng)


def _sensors(cfg: WheeledConfig, sim: dict, rng: np.random.Generator) -> Dataset:
    t = sim["t"]
    dt = 1.0 / cfg.sim_hz
    duration = t[-1]
    # encoders: ticks accumulated over each period -> wheel rates
    t_enc = np.arange(1, int(duration * cfg.enc_hz) + 1) / cfg.enc_hz

    def cumulative(q):  # the integral of a piecewise-constant rate at t_grid
        return np.concatenate([[0.0], np.cumsum(q * dt)])

    ang = {s: cumulative(sim[s]) for s in ("wl", "wr")}
    tick = 2 * math.pi / cfg.ticks_per_rev
    t_grid = np.concatenate([t, [t[-1] + dt]])
    enc = []
    for s in ("wl", "wr"):
        counts = np.floor(np.interp(t_enc, t_grid, ang[s]) / tick)
        rate = np.diff(np.concatenate([[0.0], counts])) * tick * cfg.enc_hz
        enc.append(rate + cfg.enc_noise * rng.standard_normal(t_enc.size))
    enc = np.column_stack(enc)
    # IMU: true body yaw rate and accelerations at the IMU instants, biased, noisy
    t_imu = np.arange(1, int(duration * cfg.imu_hz) + 1) / cfg.imu_hz
    # each IMU sample is its quantity's mean over the sample period before it (an
    # integrating IMU's delta-angle and delta-velocity over the period): the increment of
    # the quantity's integral, exact for the simulation's piecewise-constant rates, so
    # that an impulse (a wheel meeting a doorsill) is counted once, in one sample
    h = 1.0 / cfg.imu_hz

    def at_imu(integral):  # the integral at t_grid -> its mean rate over each period
        return (np.interp(t_imu, t_grid, integral)
                - np.interp(t_imu - h, t_grid, integral)) / h

    n = t_imu.size
    bg = cfg.gyro_bias * rng.uniform(-1, 1) + np.cumsum(
        cfg.gyro_bias_walk * math.sqrt(h) * rng.standard_normal(n))
    ba = cfg.acc_bias * rng.uniform(-1, 1, 2) + np.cumsum(
        cfg.acc_bias_walk * math.sqrt(h) * rng.standard_normal((n, 2)), axis=0)
    gyro = at_imu(cumulative(sim["omega"])) + bg + cfg.gyro_noise * rng.standard_normal(n)
    v_grid = np.append(sim["v"], sim["v"][-1])  # the speed's integral of acceleration
    acc = np.column_stack([at_imu(v_grid), at_imu(cumulative(sim["v"] * sim["omega"]))]) + ba \
        + cfg.acc_noise * rng.standard_normal((n, 2))
    # one stream: every sensor instant (an encoder and an IMU sample at the same time are
    # one frame)
    times = np.union1d(np.round(t_enc, 9), np.round(t_imu, 9))
    ie = np.searchsorted(times, np.round(t_enc, 9))
    ii = np.searchsorted(times, np.round(t_imu, 9))
    L = times.size
    ch = {"enc": np.zeros((L, 2)), "gyro": np.zeros(L), "acc": np.zeros((L, 2))}
    present = {k: np.zeros(L, dtype=bool) for k in ch}
    ch["enc"][ie], present["enc"][ie] = enc, True
    ch["gyro"][ii], present["gyro"][ii] = gyro, True
    ch["acc"][ii], present["acc"][ii] = acc, True
    frames = FrameTable(times, np.zeros(L, dtype=int), ch, present)
    # truth at the encoder instants
    # (the simulation grid is t_i = i dt up to rounding: index by rounding, not by search)
    k = np.clip(np.rint(t_enc * cfg.sim_hz).astype(int), 0, t.size - 1)
    slip = (np.maximum(sim["s_l"][k], sim["s_r"][k]) > cfg.slip_label_min) | \
        (sim["blocked"][k] > 0)
    ref = np.unique(np.linspace(0, t_enc.size - 1, cfg.n_ref + 1)[1:].round().astype(int))
    truth = {"t": t_enc, "x": sim["x"][k], "y": sim["y"][k], "psi": sim["psi"][k],
             "v": sim["v"][k], "omega": sim["omega"][k], "slip": slip,
             "wheel_rates": np.column_stack([sim["wl"][k], sim["wr"][k]]),
             "ref_index": ref, "gyro_bias": bg, "acc_bias": ba, "t_imu": t_imu}
    meta = {"problem": "wheeled", "config": cfg, "duration": float(duration),
            "sigma": {"enc": math.hypot(cfg.enc_noise, tick * cfg.enc_hz / math.sqrt(6)),
                      "gyro": cfg.gyro_noise, "acc": cfg.acc_noise},
            "pose0": np.array([sim["x"][0], sim["y"][0], sim["psi"][0]])}
    return Dataset(frames, truth, meta)


def with_regions(cfg: WheeledConfig, regions) -> WheeledConfig:
    """``cfg`` on explicit slip regions (``()``: a floor with no slip at all)."""
    return replace(cfg, regions=tuple(regions))
