"""Exploratory check behind legged-slip.md, "Pooling packets within the latency budget".

``detection_bound.py`` bounds every *memoryless* detector of a speed read with an
independent Gaussian error.  This asks the question it leaves open: can a detector that
pools a foot's packets, within the issue's 20 ms latency budget, meet the pair of
detection targets (false slip time <= 0.1 % on dry ground, F1 >= 0.95 on the slippery
patches, one setting for both grounds)?  Its readings are the packets' own kinematics
with a perfect state: each stance foot's contact-point velocity from the packet
(``foot_vel``, ``foot_rate``, the centred gyro less its TRUE bias, the TRUE attitude and
the TRUE body velocity, :func:`threshold_true_velocity.readings`), horizontal part.  So
the errors are the simulated sensors' (joint angles and velocities, gyro), with their
real structure, and no estimator adds its own.

Detectors, per foot, scored at every packet the packet flags in contact after the first
second of gait (the labels: the truth's ``slip`` at that packet):

- ``mean W``: the speed of the mean horizontal velocity of the foot's last ``W`` packets
  of the current contact (fewer at its start), called slipping above a threshold;
- ``hmm P``: a two-state forward filter per contact, stuck or slipping, with seed 003's
  exponential likelihoods on the squared speed of each packet (stuck ``exp(-v^2 / (2
  s^2))``, slipping ``1 - exp(-v^2 / (2 s^2))``, ``s`` the crossover parameter) and a
  switching probability ``P`` per packet, called slipping above a posterior of 0.5;
  ``s`` is scanned as the threshold is.

The latency is the suite's (``legfg.bench.legged_slip.detection``): from each labelled
episode's first packet to its first call, episodes never called left out.  Per gait and
detector, the best F1 over the patches among the settings whose dry false slip is at most
0.1 % and whose latency over the patches is at most 20 ms, with that setting; and, for
reference, the best F1 at that false slip with no latency limit.

    python docs/results/exploratory/detection_window.py DRIVE [FIELD=VALUE ...]

DRIVE: hip-sine or foot-path; FIELD=VALUE: further config fields as the suite's
``--scenario`` (e.g. ``joint_hz=100``, ``cone=elliptic impratio=10``).  Runs 0-9 of seed
0 of the legged-slip suite's configs (simulated, or read from the cache).
"""

import sys

import numpy as np
from threshold_true_velocity import config_fields, readings  # this directory's

from legfg.bench.legged_slip import detection

CUTS = np.arange(0.030, 0.1201, 0.0010)
WINDOWS = (1, 2, 3, 4, 6, 8)
SWITCH = (0.3, 0.1, 0.03, 0.01)
LATENCY_MS = 20.0
FALSE_PCT = 0.1


def tracks(drive: str, gait: str, ground: str, over: dict) -> list[dict]:
    """Per run and foot, the packets the packet flags in contact: times, horizontal
    velocities, labels and contact-episode ids (a new episode after any gap)."""
    by = {}
    for tr, n, k, v in readings(drive, "centred", over, gait, ground):
        key = (id(tr["t"]), k)  # the times array lives on in the track
        d = by.setdefault(key, {"n": [], "v": [], "slip": [], "t": tr["t"]})
        d["n"].append(n)
        d["v"].append(v[:2])
        d["slip"].append(bool(tr["slip"][n, k]))
    out = []
    for d in by.values():
        n = np.array(d["n"])
        gap = np.r_[True, np.diff(n) > np.median(np.diff(n)) * 1.5]
        out.append({"t": d["t"][n], "v": np.array(d["v"]), "slip": np.array(d["slip"]),
                    "episode": np.cumsum(gap)})
    return out


def window_speed(tk: dict, w: int) -> np.ndarray:
    """The speed of the mean velocity over the last ``w`` packets of the same contact."""
    v, ep = tk["v"], tk["episode"]
    out = np.empty(len(v))
    for i in range(len(v)):
        j = i
        while j > i - w + 1 and j > 0 and ep[j - 1] == ep[i]:
            j -= 1
        out[i] = np.hypot(*v[j:i + 1].mean(axis=0))
    return out


def hmm_calls(tk: dict, s: np.ndarray, p: float) -> np.ndarray:
    """(len(s), packets): the forward filter's slip calls (posterior > 0.5) for each
    crossover parameter in ``s``, restarted stuck at each contact."""
    sq = (tk["v"] ** 2).sum(axis=1)
    like_stuck = np.exp(-sq[None, :] / (2 * s[:, None] ** 2))
    like_slip = 1.0 - like_stuck
    post, ep = np.zeros(s.size), tk["episode"]
    out = np.zeros((s.size, sq.size), dtype=bool)
    for i in range(sq.size):
        if i == 0 or ep[i] != ep[i - 1]:
            post = np.zeros(s.size)
        prior = post * (1 - p) + (1 - post) * p
        a, b = prior * like_slip[:, i], (1 - prior) * like_stuck[:, i]
        post = np.where(a + b > 0, a / np.maximum(a + b, 1e-300), prior)
        out[:, i] = post > 0.5
    return out


def score(tks: list[dict], calls: list[np.ndarray]) -> tuple[float, float, float]:
    """(false slip %, F1, latency ms) pooled over the tracks, as the suite scores them."""
    tp = fp = fn = quiet = false = 0
    lat = []
    for tk, c in zip(tks, calls):
        r = detection(c[:, None].astype(float), tk["slip"][:, None],
                      np.ones((len(c), 1), dtype=bool), tk["t"])
        tp, fp, fn = tp + r["tp"], fp + r["fp"], fn + r["fn"]
        quiet, false = quiet + r["quiet_samples"], false + r["false_calls"]
        if r["episodes_detected"]:
            lat.extend([r["latency_ms"]] * r["episodes_detected"])
    f1 = 2 * tp / max(1, 2 * tp + fp + fn)
    return 100.0 * false / max(1, quiet), f1, float(np.mean(lat)) if lat else float("nan")


def settings(tks: list[dict]):
    """(detector, parameter, calls per track) for every setting."""
    for w in WINDOWS:
        speeds = [window_speed(tk, w) for tk in tks]
        for cut in CUTS:
            yield f"mean {w}", cut, [sp > cut for sp in speeds]
    s = CUTS / 2.0  # the crossover of the two likelihoods is near 1.18 s
    for p in SWITCH:
        calls = [hmm_calls(tk, s, p) for tk in tks]
        for j, sj in enumerate(s):
            yield f"hmm {p}", sj, [c[j] for c in calls]


if __name__ == "__main__":
    drive = sys.argv[1]
    over = config_fields(sys.argv[2:])  # further config fields, e.g. cone=elliptic
    gaits = ("trot", "bound") if drive == "hip-sine" else ("trot",)
    for gait in gaits:
        dry, wet = tracks(drive, gait, "dry", over), tracks(drive, gait, "patches", over)
        best = {}
        for (name, par, cd), (_, _, cw) in zip(settings(dry), settings(wet)):
            fd, _, _ = score(dry, cd)
            b = best.setdefault(name, {"any": (-1.0, None, None), "fast": (-1.0, None, None)})
            if fd > FALSE_PCT:
                continue
            _, f1, lat = score(wet, cw)
            if f1 > b["any"][0]:
                b["any"] = (f1, par, lat)
            if lat <= LATENCY_MS and f1 > b["fast"][0]:
                b["fast"] = (f1, par, lat)
        print(f"{drive} {gait} {over}: best F1 over the patches at dry false slip <= "
              f"{FALSE_PCT} % (setting, latency ms); with latency <= {LATENCY_MS:g} ms | "
              "any latency")
        for name, b in best.items():
            cols = [f"{f1:.3f} ({1e3 * par:.1f} mm/s, {lat:.1f} ms)" if par is not None
                    else "none" for f1, par, lat in (b["fast"], b["any"])]
            print(f"  {name}: {cols[0]} | {cols[1]}")
