"""Exploratory check behind legged-slip.md, "How fine a velocity the two targets need".

The labels call a stance foot slipping when its contact point's true tangential speed
exceeds ``slip_speed`` (0.05 m/s).  A detector reads that speed with an error; this asks
what the best such detector could score when the error is Gaussian, ``sigma`` m/s per
horizontal axis, and independent from packet to packet: the true speeds of the suite's
runs (the labels' ``foot_slip`` at every packet after the first second of gait, of the
feet both the packet and the simulator have in contact -- the suite's stuck samples also
count the unflagged ones, so its false slip times have a slightly larger denominator),
a noisy reading
``|(s + n_x, n_y)|`` drawn ``DRAWS`` times, and a threshold anywhere in ``CUTS``:

- per cell, ``min false``: the lowest false slip time (% of the stuck samples called
  slipping) of a threshold whose F1 is at least 0.95, and ``F1 at 0.1 %``: the highest F1
  of a threshold whose false slip time is at most 0.1 %;
- and, for comparison with the loops' threshold detector, the false slip time and F1 of
  the labels' own threshold (0.05 m/s) at that error;
- per gait, the issue's pair of targets (false slip on dry ground, F1 on the slippery
  patches), one threshold for both grounds: the highest F1 over the patches of a
  threshold whose false slip time on dry ground is at most 0.1 %.

Any rule on a single reading is, for a speed read with an error of this kind, a
threshold on it (the likelihood ratio grows with the reading), so the figures bound
every memoryless detector with that error; a detector that averages packets trades
latency for error, and one whose errors are not independent of the foot's (a smoother
fitting the body velocity to the stance feet) is not covered.  Each cell's line also
gives the error of the packets' kinematics alone: the contact point's speed from the
packet (``foot_vel``, ``foot_rate``, the centred gyro less its TRUE bias, the true
attitude and the TRUE body velocity) less the label's speed, over the samples between
0.03 and 0.08 m/s (there the speed's error is the error along the velocity, one axis'
worth): its rms, its Gaussian core (1.4826 times the median absolute deviation) and its mean.

    python docs/results/exploratory/detection_bound.py DRIVE [FIELD=VALUE ...]

DRIVE: hip-sine or foot-path; FIELD=VALUE: further fields of the runs' config, as the
suite's ``--scenario`` (e.g. ``cone=elliptic impratio=10``).  Runs 0-9 of seed 0 of the
legged-slip suite's configs (simulated, or read from the cache); the draws are seeded.
"""

import sys

import numpy as np
from threshold_true_velocity import config_fields, readings  # this directory's

THRESHOLD = 0.05  # the labels' slip_speed
DRAWS = 20
SIGMAS = (0.0, 0.0025, 0.005, 0.0075, 0.01)
CUTS = np.arange(0.030, 0.1501, 0.0005)


def samples(drive: str, gait: str, ground: str, over: dict):
    """(true speeds, labels, kinematic speeds with the true body velocity) of a cell."""
    speed, label, kin = [], [], []
    for tr, n, k, v in readings(drive, "centred", over, gait, ground):
        if tr["contact"][n, k]:
            speed.append(tr["foot_slip"][n, k])
            label.append(bool(tr["slip"][n, k]))
            kin.append(np.hypot(v[0], v[1]))
    return np.array(speed), np.array(label), np.array(kin)


def curves(speed: np.ndarray, label: np.ndarray, sigma: float,
           rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(false slip %, F1) at each of ``CUTS``, means over ``DRAWS`` noisy readings."""
    false = np.zeros(CUTS.size)
    f1 = np.zeros(CUTS.size)
    for _ in range(DRAWS):
        n = rng.normal(0.0, sigma, (2, speed.size))
        est = np.hypot(speed + n[0], n[1])
        call = est[None, :] > CUTS[:, None]
        tp = (call & label).sum(axis=1)
        fp = (call & ~label).sum(axis=1)
        fn = (~call & label).sum(axis=1)
        false += 100.0 * fp / max(1, (~label).sum())
        f1 += 2 * tp / np.maximum(1, 2 * tp + fp + fn)
    return false / DRAWS, f1 / DRAWS


def _best(values: np.ndarray, ok: np.ndarray, pick) -> float:
    return float(pick(values[ok])) if ok.any() else float("nan")


if __name__ == "__main__":
    drive = sys.argv[1]
    over = config_fields(sys.argv[2:])  # further config fields, e.g. cone=elliptic
    cells = [("trot", "dry"), ("trot", "patches"), ("bound", "dry")]
    if drive == "hip-sine":  # the foot-path bound never reaches a strip
        cells.append(("bound", "patches"))
    rng = np.random.default_rng(0)
    got = {}
    for gait, ground in cells:
        speed, label, kin = samples(drive, gait, ground, over)
        near = (speed > 0.03) & (speed < 0.08)
        d = kin[near] - speed[near]
        err = float(np.sqrt(np.mean(d ** 2)))
        mad = float(1.4826 * np.median(np.abs(d - np.median(d))))  # its Gaussian core
        cols = []
        for s in SIGMAS:
            false, f1 = got[gait, ground, s] = curves(speed, label, s, rng)
            at = int(np.argmin(np.abs(CUTS - THRESHOLD)))  # the labels' own threshold
            cols.append(f"{1e3 * s:.1f} mm/s: {_best(false, f1 >= 0.95, np.min):.2f} % / "
                        f"{_best(f1, false <= 0.1, np.max):.3f} (at the labels' "
                        f"threshold {false[at]:.2f} % / {f1[at]:.3f})")
        print(f"{drive} {gait} {ground} (kinematics' speed error near the threshold: rms "
              f"{1e3 * err:.1f} mm/s, 1.4826 MAD {1e3 * mad:.1f} mm/s, mean "
              f"{1e3 * np.mean(d):+.1f} mm/s): " + "; ".join(cols))
    for gait in ("trot", "bound"):
        if (gait, "patches", 0.0) not in got:
            continue
        cols = []
        for s in SIGMAS:
            dry, (_, f1) = got[gait, "dry", s][0], got[gait, "patches", s]
            ok = dry <= 0.1
            cut = CUTS[ok][np.argmax(f1[ok])] if ok.any() else float("nan")
            cols.append(f"{1e3 * s:.1f} mm/s: {_best(f1, ok, np.max):.3f} "
                        f"(cut {1e3 * cut:.1f} mm/s)")
        print(f"{drive} {gait}: F1 over the patches at a dry false slip <= 0.1 %: "
              + "; ".join(cols))
