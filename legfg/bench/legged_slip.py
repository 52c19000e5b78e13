"""Suite ``legged-slip``: seed 003's detection and estimation on the simulated quadruped
(first version: the problem, detectors and estimators are in place; see
``docs/results/legged-slip.md`` for what it shows and what it does not yet).

Runs (``--runs`` per gait and ground; ``--scenario`` sets other fields of the config,
``patches`` those of the patches runs, e.g. ``--scenario patches=0.15:0.35:0.05`` for one
strip of friction 0.05; ``--slip-model`` the slip-mode rows' slipping
component, :class:`SlipModes`): the MuJoCo quadruped of
:mod:`legfg.problems.quadruped` with gait ``trot`` or ``bound`` (:data:`GAITS`) at
:data:`FREQ` Hz on dry ground (friction :data:`DRY`) and on dry ground with slippery
patches (:data:`PATCHES`, friction 0.1 -- a wet whiteboard), every run also with one
push of a foot (seed 003's Fig. 7).  Ground truth: the simulator's per-foot slip labels
(in contact and sliding faster than ``slip_speed``).

Estimators on the same runs (all fed the same IMU and contact packets; legfg's smoothers
make a keyframe at every ``CONTACT_EVERY``-th packet, 10 Hz, the rate of GTSAM's own
staircase example, lag 3 s, contact sigma ``CONTACT_SIGMA``, both
:mod:`legfg.bench.quadruped_odometry`'s, shared with its contact smoother; GTSAM's
estimators take all 50 Hz packets with their example's settings -- lag 1 s, contact sigma
(0.03, 0.03, 0.02) m):

- ``fls-contact``: legfg's smoother with leg odometry from footholds (no slip model);
- ``fls-contact-huber``: the same with a Huber kernel on the contact factors;
- ``fls-hmm-gated``: seed 003's HMMs fed by the smoother's estimate; a foot they call
  slipping has its contact dropped;
- ``fls-slip-modes``: the same HMMs' slip probability as the prior of per-foot slip-mode
  (max-mixture) foothold factors, the slip estimated with the trajectory;
- ``fls-slip-modes-eq16``: ``fls-slip-modes`` with the slip HMM's transition indication
  (16) as the paper writes it (``contact_weighted_transitions=False``, see
  :mod:`legfg.filters.contact_hmm`, choice 6): the ablation of that choice;
- ``fls-contact-huber-vel``, ``fls-slip-modes-vel``: ``fls-contact-huber`` and
  ``fls-slip-modes`` with leg odometry's velocity at the keyframes' packets
  (``velocity_sigma`` :data:`VELOCITY_SIGMA`: each stance foot's world velocity from the
  packet's ``foot_vel``, differential kinematics of the joint-velocity sensors, is zero;
  with slip modes one mode for its foothold and velocity, slipping velocity sigma
  :data:`SLIP_VELOCITY_SIGMA`);
- ``fls-slip-modes-vel-cp``: ``fls-slip-modes-vel`` with the velocities of the sphere feet's
  contact points instead of their centres, in the HMMs' input and the smoother's factors
  (``contact_point``, ``foot_radius``: a rolling foot's centre moves at the radius times
  its rate);
- ``fls-slip-modes-vel-every``: ``fls-slip-modes-vel`` with a keyframe at every contact
  packet and GTSAM's lag (:data:`GTSAM_LAG`), the packet rate and lag of GTSAM's
  estimators here (the contact sigma stays legfg's; the lag is one gait period at
  :data:`FREQ`): its mode posterior at every packet (the 10 Hz keyframes' posterior can
  call a slide only at the next keyframe), at five times the keyframes;
  ``fls-slip-modes-vel-cp-every`` the same with ``-cp``'s contact points;
- optional (:data:`OPTIONAL`, run only when named): ``fls-slip-modes-vel-cp-every`` with
  ``-centred`` (each packet's angular velocity the mean of its IMU sample and the next,
  centred on it: loop and smoother wait one IMU period for it,
  ``packet_rate="centred"``), ``-matched`` (the stuck mode's velocity sigma from
  :func:`legfg.factors.stride.matched_velocity_sigma`, so a foot's velocity alone is
  called slipping above the labels' ``slip_speed``, instead of :data:`VELOCITY_SIGMA`),
  both (``-centred-matched``), or both with ``-xy`` (the modes read the horizontal
  velocity only, as the labels do: ``StrideSmoother(slip_tangential=True)``); either of
  the last two with ``-terrain`` (the HMMs' foot heights from the other feet's recent
  contact points in the same estimate, seed 003's terrain, instead of the level plane
  at 0: ``SlipAwareEstimator(terrain="contacts")``);
- ``fls-contact-huber-between``, ``fls-slip-modes-between``: those two with every packet
  between the keyframes as well, tied to the last keyframe through the preintegrated IMU
  (``contact_between``: all 50 Hz packets at the 10 Hz keyframes' cost; the mode posterior
  is still reported at the keyframes);
- ``gtsam-fixed-lag`` / ``gtsam-fixed-lag-robust``, ``gtsam-invariant-ekf`` /
  ``gtsam-invariant-ekf-robust``: GTSAM's legged estimators without and with
  ``useRobustContactNoise`` (the static-phase gyro bias, datasheet noise, as in
  ``quadruped-odometry``).

Scored: slip detection against the labels at every contact packet, for the HMMs alone
(``slip_source = "hmm"``, at every contact packet) and for the smoother's mode posterior
(``"smoother"``, at the packets of its keyframes, 10 Hz -- every packet for ``-every`` --:
its latency has that resolution),
and, as a reference for both, the loop's tangential foot speed thresholded at the labels'
own ``slip_speed`` (``"threshold"``, at every packet, the same velocities the HMMs see;
:class:`legfg.filters.foot_slip.SlipAwareEstimator`'s ``speed_threshold``):
false slip time (% of the unlabelled stance samples flagged, all legs pooled), precision,
recall, F1, the detection latency (ms from a label's onset to the time the first call
within it is made: a ``-centred`` row's call of a packet comes one IMU period after it)
and the share of slip episodes detected at all; estimation: evo APE of the horizontal
position, drift (final horizontal error in % of distance), time per frame and its ratio to
``gtsam-fixed-lag-robust``.
Outputs in ``--out``: ``summary.json`` (rows with gait, ground, estimator, false_slip_pct,
slip_f1, latency_ms, ape_rmse_m, drift_pct_distance, us_per_update), ``runs.parquet``,
``legged-slip.md`` and ``slip_probabilities.png`` (the seed's Figs. 7, 8 and 10: per-foot
contact and slip probabilities over time, true slip shaded).
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd

import legfg
from legfg.bench.quadruped_odometry import (
    CONTACT_EVERY,
    CONTACT_HUBER,
    CONTACT_SIGMA,
    SLIP_SIGMA,
    SLIP_VELOCITY_SIGMA,
    VELOCITY_SIGMA,
)
from legfg.bench.store import (
    infeasible_note,
    infeasible_row,
    split_infeasible,
    summary_json,
    with_infeasible_columns,
)
from legfg.errors import SimulationError

GAITS = ("trot", "bound")
GROUNDS = ("dry", "patches")
FREQ = 1.0
DRY = 1.0
PATCHES = ((0.15, 0.35, 0.1), (0.6, 0.8, 0.1))
PUSH = (6.0, 0, 0.5, 0.0, 0.3)  # t, foot, fx, fy, duration
DURATION = 20.0  # s of gait after the static phase
#: run only when named (``--estimators``): ``-centred``, every packet's angular velocity
#: centred on it, one IMU sample later (``StrideSmoother(packet_rate="centred")``);
#: ``-matched``, the stuck mode's velocity sigma matched to the labels' slip speed
#: (:func:`legfg.factors.stride.matched_velocity_sigma`) instead of ``VELOCITY_SIGMA``;
#: ``-xy``, the slip modes read the feet's horizontal velocity only
#: (``StrideSmoother(slip_tangential=True)``, the matched sigma for two axes);
#: ``-terrain``, the loop's HMMs measure the feet's heights from the other feet's recent
#: contact points (``SlipAwareEstimator(terrain="contacts")``) instead of a level plane
OPTIONAL = tuple(f"fls-slip-modes-vel-cp-every{s}" for s in (
    "-centred", "-matched", "-centred-matched", "-centred-matched-xy",
    "-centred-matched-terrain", "-centred-matched-xy-terrain"))
ESTIMATORS = ("fls-contact", "fls-contact-huber", "fls-contact-huber-between", "fls-hmm-gated",
              "fls-slip-modes", "fls-slip-modes-between", "fls-slip-modes-eq16",
              "fls-contact-huber-vel", "fls-slip-modes-vel", "fls-slip-modes-vel-cp",
              "fls-slip-modes-vel-every", "fls-slip-modes-vel-cp-every",
              "gtsam-fixed-lag", "gtsam-fixed-lag-robust", "gtsam-invariant-ekf",
              "gtsam-invariant-ekf-robust")
ANCHOR = "gtsam-fixed-lag-robust"
#: the estimates' ``modes`` entry each slip source is scored from
SOURCE_KEYS = {"hmm": "slip_hmm", "threshold": "slip_threshold", "smoother": "slip"}
#: the ``modes`` entry naming the packet (frame index) a source's call is of, where the
#: call comes later than the packet (``-centred``: one IMU sample later)
PACKET_KEYS = {"hmm": "packet_index", "threshold": "packet_index", "smoother": "slip_index"}

#: GTSAM's estimators' lag (s, their example's), also ``fls-slip-modes-vel-every``'s
GTSAM_LAG = 1.0
#: the band around the labels' ``slip_speed`` (a fraction of it) whose errors
#: :func:`detection` counts apart: a foot that fast is within the loop's velocity error
#: (about 0.01 m/s) of the threshold either way
NEAR_BAND = 0.2


@dataclass(frozen=True)
class SlipModes:
    """The slipping component of the slip-mode smoothers' max-mixtures (``--slip-model
    FIELD=VALUE``): ``slip_sigma``, a slipping foot's spread about its stance's foothold
    (m per axis, above ``CONTACT_SIGMA``), and ``slip_velocity_sigma``, its world
    velocity's (m/s per axis, above the labels' ``slip_speed`` and ``VELOCITY_SIGMA``).
    The defaults are :mod:`legfg.bench.quadruped_odometry`'s.  ``crossover_speed``: the
    speed (m/s) at which the ``-matched`` rows' modes cross over
    (:func:`legfg.factors.stride.matched_velocity_sigma`); None (default) the labels'
    ``slip_speed``.  A reading's own error makes a stuck foot read above the labels'
    speed now and then; a crossover above it trades recall for fewer such calls."""

    slip_sigma: float = SLIP_SIGMA
    slip_velocity_sigma: float = SLIP_VELOCITY_SIGMA
    crossover_speed: float | None = None


def slip_modes(over: dict | None, slip_speed: float | None = None) -> SlipModes:
    """:class:`SlipModes` with ``over``'s fields, checked (typed errors naming the field)."""
    from dataclasses import fields

    from legfg.errors import InvalidParameterError

    known = {f.name for f in fields(SlipModes)}
    for name in over or {}:
        if name not in known:
            raise InvalidParameterError(f"unknown field; use one of {sorted(known)}",
                                        field=name)
    m = SlipModes(**(over or {}))
    for name, v in asdict(m).items():
        if v is None and name == "crossover_speed":
            continue
        if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v)):
            raise InvalidParameterError(f"must be a finite number, got {v!r}", field=name)
    if not m.slip_sigma > CONTACT_SIGMA:
        raise InvalidParameterError(f"must exceed the contact sigma {CONTACT_SIGMA} m, got "
                                    f"{m.slip_sigma!r}", field="slip_sigma")
    floor = max(VELOCITY_SIGMA, slip_speed or 0.0)
    if not m.slip_velocity_sigma > floor:
        raise InvalidParameterError(f"must exceed {floor} m/s (the stuck velocity sigma and "
                                    f"the labels' slip speed), got {m.slip_velocity_sigma!r}",
                                    field="slip_velocity_sigma")
    if m.crossover_speed is not None and not 0 < m.crossover_speed < m.slip_velocity_sigma:
        raise InvalidParameterError(f"must lie in (0, slip_velocity_sigma = "
                                    f"{m.slip_velocity_sigma}) m/s, got "
                                    f"{m.crossover_speed!r}", field="crossover_speed")
    return m


def default_push(over: dict) -> tuple:
    """The suite's pushes for the scenario overrides ``over``: :data:`PUSH` unless the user
    set ``pushes`` or the run ends before the push begins (then none, which the report
    says: :func:`push_note`)."""
    from legfg.problems.quadruped import QuadrupedConfig

    if "pushes" in over:
        return over["pushes"]
    dflt = {f.name: f.default for f in dataclasses.fields(QuadrupedConfig)}
    end = over.get("static_s", dflt["static_s"]) + over.get("duration", DURATION)
    return (PUSH,) if PUSH[0] < end else ()


def push_note(over: dict) -> str:
    """What the report says of the suite's push."""
    if "pushes" in over:
        return "pushes as given"
    if default_push(over):
        return (f"the suite's push of foot {PUSH[1]} at t = {PUSH[0]:g} s "
                f"({PUSH[2]:g}, {PUSH[3]:g}) N for {PUSH[4]:g} s")
    return f"no push: the run ends before the suite's push at t = {PUSH[0]:g} s"


def run_config(gait: str, ground: str, over: dict):
    from legfg.problems.quadruped import QuadrupedConfig

    fields = {"freq": FREQ, "ground": None, "friction": DRY, "duration": DURATION,
              **over, "pushes": default_push(over), "gait": gait}
    fields["patches"] = over.get("patches", PATCHES) if ground == "patches" else ()
    return QuadrupedConfig(**fields)


def _detector(cfg_dict, weighted: bool = True):
    from legfg.filters.contact_hmm import ContactHMMConfig, FootStateEstimator, SlipHMMConfig

    weight = (cfg_dict["body_mass"] + 4 * cfg_dict["leg_mass"]) * 9.81
    return FootStateEstimator(
        4, ContactHMMConfig(sigma_force=weight / 4, sigma_vz=0.1, sigma_height=0.01),
        SlipHMMConfig(sigma_v=cfg_dict["slip_speed"], contact_weighted_transitions=weighted))


def make_estimator(name: str, ds, slip: dict | None = None):
    """The estimator of a row ``name`` for dataset ``ds``; ``slip``, fields of
    :class:`SlipModes` for the slip-mode rows (default: the suite's constants)."""
    from legfg.filters.ins import InsConfig

    c = ds.meta["config"]
    modes = slip_modes(slip, c["slip_speed"])
    cfg = InsConfig.from_dataset(ds)
    if name.startswith("fls-"):
        from legfg.factors.stride import matched_velocity_sigma
        from legfg.filters.foot_slip import SlipAwareEstimator
        from legfg.smoothers.quadruped import StrideSmoother

        kw = {"contacts": True, "contact_sigma": CONTACT_SIGMA,
              "contact_every": CONTACT_EVERY}
        weighted = not name.endswith("-eq16")
        name = name.removesuffix("-eq16")
        terrain = "contacts" if name.endswith("-terrain") else "fixed"  # the loop's ground
        name = name.removesuffix("-terrain")
        tangential = name.endswith("-xy")  # the modes read the horizontal velocity only
        name = name.removesuffix("-xy")
        if tangential:
            kw["slip_tangential"] = True
        matched = name.endswith("-matched")  # the velocity sigma matched to the labels
        name = name.removesuffix("-matched")
        rate = "centred" if name.endswith("-centred") else "sample"
        name = name.removesuffix("-centred")
        if rate == "centred":  # each packet waits for the next IMU sample
            kw["packet_rate"] = rate
        if name.endswith("-every"):  # every packet a keyframe, GTSAM's lag
            kw.update(contact_every=1, lag=GTSAM_LAG)
            name = name.removesuffix("-every")
        contact_point = name.endswith("-cp")
        if contact_point:  # the rolling sphere feet's contact points, loop and smoother
            kw["foot_radius"] = c["foot_radius"]
            name = name.removesuffix("-cp")
        if name.endswith("-vel"):
            crossover = (c["slip_speed"] if modes.crossover_speed is None
                         else modes.crossover_speed)
            kw["velocity_sigma"] = (matched_velocity_sigma(
                crossover, modes.slip_velocity_sigma, CONTACT_SIGMA, modes.slip_sigma,
                tangential) if matched else VELOCITY_SIGMA)
            kw["slip_velocity_sigma"] = modes.slip_velocity_sigma
            name = name.removesuffix("-vel")
        if name.endswith("-between"):
            kw["contact_between"] = True
            name = name[:-len("-between")]
        if name == "fls-contact-huber":
            kw["contact_huber"] = CONTACT_HUBER
        if name == "fls-hmm-gated":
            kw["slip_gate"] = 0.5
        if name == "fls-slip-modes":
            kw["slip_sigma"] = modes.slip_sigma
        sm = StrideSmoother(cfg, **kw)
        looped = name in ("fls-hmm-gated", "fls-slip-modes")  # with seed 003's HMMs
        if terrain != "fixed" and not looped:
            from legfg.errors import InvalidParameterError

            raise InvalidParameterError(f"-terrain sets the HMMs' ground: {name} has none",
                                        field="estimators")
        if looped:
            return SlipAwareEstimator(sm, _detector(c, weighted), foot_radius=c["foot_radius"],
                                      contact_point=contact_point,
                                      speed_threshold=c["slip_speed"], packet_rate=rate,
                                      terrain=terrain)
        return sm
    from legfg.bench.quadruped_odometry import gtsam_params
    from legfg.filters.gtsam_legged import GtsamLeggedEstimator

    kind = name[6:].replace("-robust", "")
    return GtsamLeggedEstimator(kind, params=gtsam_params(ds, cfg.align_s), hold="current",
                                lag=GTSAM_LAG, robust=name.endswith("-robust"))


def scores(tp: int, fp: int, fn: int) -> dict:
    """Slip precision, recall and F1 from the counts of hits, false calls and misses
    (None where a ratio is undefined)."""
    return {"slip_precision": tp / (tp + fp) if tp + fp else None,
            "slip_recall": tp / (tp + fn) if tp + fn else None,
            "slip_f1": 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else None}


def detection(p: np.ndarray, label: np.ndarray, stance: np.ndarray, t: np.ndarray,
              t_call: np.ndarray | None = None, speed: np.ndarray | None = None,
              slip_speed: float | None = None) -> dict:
    """Slip calls ``p > 0.5`` against the labels (per foot-sample, all feet pooled; the
    counts per foot in ``per_foot``, JSON): false
    slip time (% of the unlabelled stance samples flagged), precision, recall, F1, and the
    mean latency (ms) from each labelled episode's onset to its first call (episodes never
    called are left out of the latency, counted in ``episodes`` but not in
    ``episodes_detected``, and their samples are misses in the recall).  ``t``: the
    packets' times; ``t_call``: when each packet's call was made (default ``t``), the
    latency's end.  Given the true contact points' ``speed`` (the labels' ``foot_slip``)
    and the labels' ``slip_speed``, also the errors near the threshold:
    ``false_calls_near``, the false calls of feet at least ``1 - NEAR_BAND`` times the
    threshold fast, and ``misses_near``, the missed samples at most ``1 + NEAR_BAND``
    times it."""
    t_call = t if t_call is None else t_call
    call = p > 0.5
    tp, fp, fn = int((call & label).sum()), int((call & ~label).sum()), int((~call & label).sum())
    quiet = stance & ~label
    lat, episodes = [], 0
    for j in range(label.shape[1]):
        lab = label[:, j]
        onsets = np.nonzero(lab & ~np.r_[False, lab[:-1]])[0]
        for o in onsets:
            episodes += 1
            end = o
            while end < lab.size and lab[end]:
                end += 1
            hit = np.nonzero(call[o:end, j])[0]
            if hit.size:
                lat.append(1e3 * (t_call[o + hit[0]] - t[o]))
    per_foot = {"tp": (call & label).sum(axis=0), "fp": (call & ~label).sum(axis=0),
                "fn": (~call & label).sum(axis=0), "false_calls": (call & quiet).sum(axis=0),
                "quiet_samples": quiet.sum(axis=0)}
    near = {}
    if speed is not None:
        near = {"false_calls_near": int((call & quiet & (
            speed >= (1 - NEAR_BAND) * slip_speed - 1e-12)).sum()),
                "misses_near": int((~call & label & (
                    speed <= (1 + NEAR_BAND) * slip_speed + 1e-12)).sum())}
    return {"per_foot": json.dumps({k: v.astype(int).tolist() for k, v in per_foot.items()}),
            "false_slip_pct": float(100 * (call & quiet).sum() / max(1, quiet.sum())),
            "false_calls": int((call & quiet).sum()), "quiet_samples": int(quiet.sum()),
            "episodes": episodes, "episodes_detected": len(lat),
            **{k: float("nan") if v is None else v for k, v in scores(tp, fp, fn).items()},
            "latency_ms": float(np.mean(lat)) if lat else float("nan"),
            "tp": tp, "fp": fp, "fn": fn, **near}


def on_strips(ds, k: np.ndarray) -> np.ndarray:
    """(len(k), n_feet): whether each foot is over a slippery strip at packets ``k``: its
    world x (true body pose and the packet's kinematics) within a patch's ``[x0, x1]``."""
    from legfg.models.rigid import quat_to_rot

    tr, fr = ds.truth, ds.frames
    patches = ds.meta["config"]["patches"]
    out = np.zeros((len(k), len(ds.meta["feet"])), dtype=bool)
    for row, i in enumerate(k):
        x = tr["pos"][i, 0] + fr.channels["foot_pos"][i].reshape(-1, 3) @ quat_to_rot(
            tr["quat"][i])[0]
        out[row] = np.any([(x >= a) & (x <= b) for a, b, _ in patches], axis=0)
    return out


def evaluate_run(gait: str, ground: str, i: int, cfg, seed: int, estimators,
                 slip: dict | None = None) -> list[dict]:
    from legfg.filters.ins import initial_estimate
    from legfg.metrics.trajectory import ape_rpe
    from legfg.problems.quadruped import load

    try:
        ds = load(cfg, seed, i)
    except SimulationError as e:  # the robot fell or diverged: stored, left out
        return [infeasible_row(f"{gait} on {ground}, run {i} of seed {seed}: {e}",
                               gait=gait, ground=ground, run=int(i))]
    tr = ds.truth
    fr = ds.frames
    length = float(np.sum(np.linalg.norm(np.diff(tr["pos"][::10, :2], axis=0), axis=1)))
    rows = []
    for name in estimators:
        est = make_estimator(name, ds, slip)
        t0 = time.perf_counter()
        res = legfg.run(est, ds, initial_estimate(ds))
        wall = time.perf_counter() - t0
        idx = res.frame_index
        p = res.means()
        err = np.linalg.norm(p[:, :2] - tr["pos"][idx, :2], axis=1)
        m = ape_rpe(tr["t"][idx][::10], p[::10, :3], p[::10, 6:10], tr["pos"][idx][::10],
                    tr["quat"][idx][::10], planar=True)
        base = {"gait": gait, "ground": ground, "run": i, "estimator": name,
                "length_m": length, "ape_rmse_m": m["ape_rmse_m"],
                "drift_pct_distance": float(100 * err[-1] / max(length, 1e-9)),
                "us_per_update": 1e6 * wall / len(fr),
                "stats": json.dumps({k: v for k, v in res.stats.items()
                                     if isinstance(v, (int, float, type(None)))})}
        sources = []
        if name == "fls-hmm-gated" or name.startswith("fls-slip-modes"):
            sources += ["hmm", "threshold"]
        if name.startswith("fls-slip-modes"):
            sources.append("smoother")
        if not sources:
            rows.append({**base, "slip_source": "none"})
        for src in sources:
            k, pk, t_call = calls(res, idx, fr, src)
            P = np.array([res.estimates[j].modes[SOURCE_KEYS[src]] for j in pk])
            row = {**base, "slip_source": src,
                   **detection(P, tr["slip"][k], tr["contact"][k], fr.t[k], t_call,
                               tr["foot_slip"][k], cfg.slip_speed)}
            if ground == "patches":  # the same, over the strips only
                on = on_strips(ds, k)
                strip = detection(np.where(on, P, 0.0), tr["slip"][k] & on,
                                  tr["contact"][k] & on, fr.t[k], t_call)
                row.update({f"strip_{c}": strip[c] for c in STRIP_FIELDS})
            if i == 0 and gait == GAITS[0] and src != "threshold":  # the figures' runs
                C = np.array([(res.estimates[j].modes or {}).get("contact_hmm", np.zeros(4))
                              for j in pk])
                row.update({"t_p": fr.t[k][::2].round(3).tolist(),
                            "p_slip": P[::2].round(3).tolist(),
                            "p_contact": C[::2].round(3).tolist(),
                            "label": tr["slip"][k][::2].tolist()})
            rows.append(row)
    return rows


def calls(res, idx: np.ndarray, fr, src: str) -> tuple[np.ndarray, list[int], np.ndarray]:
    """A slip source's calls in a run: ``(packet frames, estimate positions, call times)``,
    one per packet called, each at the first estimate carrying it.  The HMMs call at every
    packet, the smoother at its keyframes' packets only; a call naming its packet
    (:data:`PACKET_KEYS`) is of that packet, made at its estimate's time, else of the
    estimate's own frame if that is a packet."""
    key, at = SOURCE_KEYS[src], PACKET_KEYS[src]
    seen: set[int] = set()
    k, pk, t_call = [], [], []
    for j, f in enumerate(idx):
        modes = res.estimates[j].modes or {}
        if key not in modes:
            continue
        packet = int(modes[at][0]) if at in modes else int(f)
        if packet in seen or not fr.present["contact"][packet]:
            continue
        seen.add(packet)
        k.append(packet)
        pk.append(j)
        t_call.append(fr.t[f])
    return np.array(k, dtype=int), pk, np.array(t_call)


#: the detection counts kept for the samples over the strips (``strip_`` columns)
STRIP_FIELDS = ("tp", "fp", "fn", "false_calls", "quiet_samples", "latency_ms", "episodes",
                "episodes_detected")


def _task(items, seed, estimators, slip=None):
    t0 = time.perf_counter()
    rows = [r for gait, ground, i, cfg in items
            for r in evaluate_run(gait, ground, i, cfg, seed, estimators, slip)]
    return rows, {"core_s": time.perf_counter() - t0}


def summarize(df: pd.DataFrame) -> list[dict]:
    out = []
    anchor = {(g, gr): float(d.us_per_update.mean()) for (g, gr), d in
              df[df.estimator == ANCHOR].groupby(["gait", "ground"])}
    for (gait, ground, est, src), g in df.groupby(["gait", "ground", "estimator",
                                                    "slip_source"], sort=False):
        det = src != "none"
        tp, fp, fn = (int(g[c].sum()) if det else 0 for c in ("tp", "fp", "fn"))
        us = float(g.us_per_update.mean())
        a = anchor.get((gait, ground))
        out.append({"gait": gait, "ground": ground, "estimator": est, "slip_source": src,
                    "runs": int(len(g)),
                    "false_slip_pct": (_pct(g.false_calls.sum(), g.quiet_samples.sum())
                                       if det else None),
                    "episode_recall": (float(g.episodes_detected.sum() / g.episodes.sum())
                                       if det and g.episodes.sum() else None),
                    **scores(tp, fp, fn),  # all None without detection (no counts)
                    "latency_ms": _mean(g.latency_ms) if det else None,
                    "ape_rmse_m": float(g.ape_rmse_m.mean()),
                    "drift_pct_distance": float(g.drift_pct_distance.mean()),
                    "us_per_update": us, "time_ratio_to_gtsam_robust": us / a if a else None,
                    **(_per_foot(g) if det else {}), **(_on_strips(g) if det else {}),
                    **(_near(g) if det else {})})
    return out


def _pct(part, whole) -> float | None:
    """``100 part / whole``, or None (JSON null) where there is nothing to divide: no such
    sample (e.g. a run that never reaches a strip)."""
    return float(100 * part / whole) if whole else None


def _mean(x: pd.Series) -> float | None:
    """The mean of the finite values, or None where there are none (no episode detected)."""
    x = x[np.isfinite(x.to_numpy(dtype=float))]
    return float(x.mean()) if len(x) else None


def _on_strips(g: pd.DataFrame) -> dict:
    """Detection over the slippery strips only (``patches`` rows): false slip time, F1
    and latency of the samples whose foot is over a strip."""
    if "strip_tp" not in g or g.strip_tp.isna().any():
        return {}
    tp, fp, fn = (int(g[f"strip_{c}"].sum()) for c in ("tp", "fp", "fn"))
    return {"strip_false_slip_pct": _pct(g.strip_false_calls.sum(),
                                         g.strip_quiet_samples.sum()),
            **{f"strip_{k}": v for k, v in scores(tp, fp, fn).items()},
            "strip_latency_ms": _mean(g.strip_latency_ms),
            "strip_samples": int(tp + fn + g.strip_quiet_samples.sum())}


def _near(g: pd.DataFrame) -> dict:
    """The share of the false calls and of the misses near the threshold (see
    :func:`detection`; rows of stores written before it have none)."""
    if "false_calls_near" not in g or g.false_calls_near.isna().any():
        return {}
    fc, fn = g.false_calls.sum(), g.fn.sum()
    return {"false_near_share": float(g.false_calls_near.sum() / fc) if fc else None,
            "miss_near_share": float(g.misses_near.sum() / fn) if fn else None,
            "false_slip_pct_far": _pct(fc - g.false_calls_near.sum(), g.quiet_samples.sum())}


def _per_foot(g: pd.DataFrame) -> dict:
    """Per foot (order :data:`legfg.problems.quadruped.FEET`), summed over the runs: false
    slip time (%) and F1 -- the seed's Tables I (per leg) and II."""
    if "per_foot" not in g or g.per_foot.isna().any():
        return {}
    c = {k: np.sum([json.loads(x)[k] for x in g.per_foot], axis=0)
         for k in ("tp", "fp", "fn", "false_calls", "quiet_samples")}
    f1 = [scores(tp, fp, fn)["slip_f1"] for tp, fp, fn in zip(c["tp"], c["fp"], c["fn"])]
    return {"false_slip_pct_per_foot": [_pct(a, b) for a, b in
                                        zip(c["false_calls"], c["quiet_samples"])],
            "slip_f1_per_foot": [None if v is None else float(v) for v in f1]}


def _fmt(v, spec):
    return "n/a" if v is None or not np.isfinite(v) else format(v, spec)


def markdown(summary: list[dict], info: dict) -> str:
    md = ["# legged-slip: seed 003's slip detection and slip-aware estimation", "",
          f"Command: `{info['command']}`  ",
          f"Wall time: {info['wall_s']:.1f} s on {info['workers']} worker(s); {info['runs']} "
          f"run(s) per gait and ground, scenario {info['scenario']}"
          + (f", slip modes {info['slip_model']}" if info.get("slip_model") else "")
          + (f"; {info['push']}" if info.get("push") else "") + ".", "",
          "Detection at every contact packet against the simulator's labels (slip source: "
          "the HMMs, the smoother's mode posterior, or the threshold reference: the loop's "
          "tangential foot speed above the labels' slip_speed); estimation: horizontal APE "
          "and final "
          f"drift; time per frame and its ratio to {ANCHOR}.", "",
          "| gait | ground | estimator | slip source | false slip [%] | precision | recall "
          "| F1 | latency [ms] | episodes found | APE [m] | drift [% dist] | us/frame "
          "| x gtsam robust |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    rows = [r for r in summary if r.get("slip_f1_per_foot")]
    if rows:
        from legfg.problems.quadruped import FEET

        feet = " | ".join(f"F1 {f}" for f in FEET)
        fs = " | ".join(f"false {f} [%]" for f in FEET)
        per = ["", "Per foot (the seed's Tables I and II are per leg): false slip time on the "
               "unlabelled stance samples and F1, summed over the runs.", "",
               f"| gait | ground | estimator | slip source | {fs} | {feet} |",
               "|---|---|---|---|" + "---|" * (2 * len(FEET))]
        for r in rows:
            per.append(f"| {r['gait']} | {r['ground']} | {r['estimator']} | "
                       f"{r['slip_source']} | "
                       + " | ".join(_fmt(v, ".2f") for v in r["false_slip_pct_per_foot"])
                       + " | " + " | ".join(_fmt(v, ".2f") for v in r["slip_f1_per_foot"])
                       + " |")
    else:
        per = []
    strips = [r for r in summary if r.get("strip_samples")]
    if strips:
        per += ["", "Over the slippery strips only (the `patches` runs' stance samples whose "
                "foot is over a strip, by the true body pose and the packet's kinematics):", "",
                "| gait | estimator | slip source | samples | false slip [%] | precision | "
                "recall | F1 | latency [ms] |", "|---|---|---|---|---|---|---|---|---|"]
        for r in strips:
            per.append(f"| {r['gait']} | {r['estimator']} | {r['slip_source']} | "
                       f"{r['strip_samples']} | {_fmt(r['strip_false_slip_pct'], '.2f')} | "
                       f"{_fmt(r['strip_slip_precision'], '.2f')} | "
                       f"{_fmt(r['strip_slip_recall'], '.2f')} | "
                       f"{_fmt(r['strip_slip_f1'], '.2f')} | "
                       f"{_fmt(r['strip_latency_ms'], '.0f')} |")
    never = sorted({(r["gait"], r["estimator"]) for r in summary
                    if r.get("strip_samples") == 0})
    if never and strips:
        per += ["", "Not in that table: the runs of " + ", ".join(f"{g} / {e}" for g, e in never)
                + " never put a foot over a strip (no strip samples)."]
    near = [r for r in summary if "false_near_share" in r]
    if near:
        lo, hi = 1 - NEAR_BAND, 1 + NEAR_BAND
        per += ["", f"Errors near the threshold: the share of the false calls whose foot's true "
                f"speed is at least {lo:g} x slip_speed, of the misses at most {hi:g} x "
                "slip_speed, and the false slip time of the other false calls (not a "
                "target: what a detector's velocity error of that size cannot avoid).", "",
                "| gait | ground | estimator | slip source | false slip [%] | false calls "
                "near | misses near | false slip far from it [%] |",
                "|---|---|---|---|---|---|---|---|"]
        for r in near:
            per.append(f"| {r['gait']} | {r['ground']} | {r['estimator']} | "
                       f"{r['slip_source']} | {_fmt(r['false_slip_pct'], '.2f')} | "
                       f"{_fmt(r['false_near_share'], '.2f')} | "
                       f"{_fmt(r['miss_near_share'], '.2f')} | "
                       f"{_fmt(r['false_slip_pct_far'], '.3f')} |")
    for r in summary:
        md.append(f"| {r['gait']} | {r['ground']} | {r['estimator']} | {r['slip_source']} "
                  f"| {_fmt(r['false_slip_pct'], '.2f')} | {_fmt(r['slip_precision'], '.2f')} "
                  f"| {_fmt(r['slip_recall'], '.2f')} | {_fmt(r['slip_f1'], '.2f')} "
                  f"| {_fmt(r['latency_ms'], '.0f')} | {_fmt(r['episode_recall'], '.2f')} "
                  f"| {r['ape_rmse_m']:.3f} "
                  f"| {r['drift_pct_distance']:.1f} | {r['us_per_update']:.0f} "
                  f"| {_fmt(r['time_ratio_to_gtsam_robust'], '.2f')} |")
    return "\n".join(md + per)


def plot(out: Path, df: pd.DataFrame) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if "p_slip" not in df:
        return
    g = df[(df.run == 0) & (df.ground == "patches") & (df.slip_source == "hmm")
           & df.p_slip.notna()]
    if g.empty:
        return
    r = g.iloc[0]
    t = np.asarray(r.t_p, float)
    P = np.array([np.asarray(x, float) for x in r.p_slip])
    C = np.array([np.asarray(x, float) for x in r.p_contact])
    L = np.array([np.asarray(x, bool) for x in r.label])
    fig, axes = plt.subplots(4, 1, figsize=(10, 7), sharex=True)
    from legfg.problems.quadruped import FEET

    for j, ax in enumerate(axes):
        ax.fill_between(t, 0, 1, where=L[:, j], color="tab:red", alpha=0.2, step="mid",
                        label="true slip")
        ax.plot(t, C[:, j], "k-", lw=0.7, label="P(contact)")
        ax.plot(t, P[:, j], "b-", lw=0.9, label="P(slip)")
        ax.set_ylabel(FEET[j])
        ax.set_ylim(-0.05, 1.05)
    axes[0].legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"{r.estimator}: per-foot contact and slip probabilities, {r.gait} over "
                 "slippery patches, run 0")
    fig.tight_layout()
    fig.savefig(out / "slip_probabilities.png", dpi=110)
    plt.close(fig)


def write_report(out: Path, df: pd.DataFrame, info: dict, plots: bool = True) -> str:
    out.mkdir(parents=True, exist_ok=True)
    drop = [c for c in ("t_p", "p_slip", "p_contact", "label") if c in df]
    with_infeasible_columns(df.drop(columns=drop)).to_parquet(out / "runs.parquet",
                                                              index=False)
    df, bad = split_infeasible(df)
    left_out = infeasible_note(bad, info["runs"] * len(GAITS) * len(GROUNDS),
                               keys=("gait", "ground", "run"),
                               what="the robot fell or its simulation diverged")
    summary = summarize(df)
    (out / "summary.json").write_text(summary_json({"rows": summary, "info": {
        **{k: v for k, v in info.items() if k != "keys"},
        "infeasible_runs": bad[["gait", "ground", "run"]].to_dict("records")}},
        indent=2, default=str))
    text = markdown(summary, info)
    if left_out:
        text += "\n\n" + "\n".join(left_out[:-1])
    (out / "legged-slip.md").write_text(text + "\n")
    if plots:
        plot(out, df)
    return text


def main(args) -> int:
    from functools import partial

    from legfg.bench.quadruped_odometry import chosen_estimators
    from legfg.bench.slip_table1 import parse_overrides
    from legfg.bench.store import ResultStore
    from legfg.bench.sweep import run_suite_tasks
    from legfg.problems.quadruped import QuadrupedConfig

    runs, seed = args.runs, args.seed
    why = f"the suite runs {GAITS} on dry ground and over patches; it cannot be set"
    over = parse_overrides(args.scenario, QuadrupedConfig, {"gait": why, "ground": why},
                           ranges=False)
    estimators = chosen_estimators(args, ESTIMATORS, OPTIONAL)
    slip = parse_overrides(getattr(args, "slip_model", None), SlipModes, option="slip_model",
                           ranges=False)
    # every config and the slip model checked before any work (or any output directory)
    cfgs = {(gait, ground): run_config(gait, ground, over) for gait in GAITS
            for ground in GROUNDS}
    slip_modes(slip, cfgs[GAITS[0], GROUNDS[0]].slip_speed)
    out = Path(args.out or "bench-out/legged-slip")
    store = ResultStore(out, "legged-slip")
    t0 = time.perf_counter()
    tasks, payloads = [], []
    for gait in GAITS:
        for ground in GROUNDS:
            cfg = cfgs[gait, ground]
            for i in range(runs):
                tasks.append([(gait, ground, i, cfg)])
                payloads.append({"task": "legged-slip", "seed": seed, "gait": gait,
                                 "ground": ground, "run": i, "config": asdict(cfg),
                                 "estimators": list(estimators),
                                 **({"slip_model": slip} if slip else {})})
    keys, stats, workers = run_suite_tasks(args, store, partial(_task, seed=seed,
                                                                estimators=estimators,
                                                                slip=slip or None),
                                           tasks, payloads, "legged-slip")
    info = {"suite": "legged-slip", "keys": keys, "runs": runs, "seed": seed,
            "scenario": over, **({"slip_model": slip} if slip else {}),
            "push": push_note(over),
            "wall_s": time.perf_counter() - t0, "workers": workers,
            "tasks_computed": stats.computed, "tasks_reused": stats.reused,
            "command": args.command or f"legfg bench legged-slip --runs {runs} --seed {seed}"}
    store.record_run(info)
    print(write_report(out, store.frame(keys), info))
    print(f"\nwrote {out}/summary.json, runs.parquet, legged-slip.md ({stats.computed} "
          f"task(s) computed, {stats.reused} reused)", file=sys.stderr)
    return 0


def report_from_store(store, tables: bool = True, plots: bool = True) -> int:
    from legfg.bench.sweep import report_tables_and_plots

    return report_tables_and_plots(store, write_report, plot, tables, plots)
