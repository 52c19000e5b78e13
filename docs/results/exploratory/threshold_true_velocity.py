"""Exploratory check behind legged-slip.md, "The threshold with the true body velocity".

Each stance foot's contact-point speed from the packet's kinematics (``foot_vel``,
``foot_rate``), an angular velocity and the true attitude, plus the TRUE body velocity;
called slipping above the labels' 0.05 m/s, scored at every packet after the first second
of gait over the feet the packet flags in contact.

    python docs/results/exploratory/threshold_true_velocity.py DRIVE RATE [JOINT_VEL_NOISE]

DRIVE: hip-sine or foot-path; RATE: gyro (the packet's IMU sample), centred (the mean of
it and the next sample), both less the TRUE gyro bias, or true (MuJoCo's body rate).
Runs 0-9 of seed 0 of the legged-slip suite's configs (simulated, or read from the
cache).
"""

import sys

import numpy as np

from legfg.bench.legged_slip import run_config
from legfg.models.rigid import quat_to_rot
from legfg.problems.quadruped import load

THRESHOLD = 0.05
RUNS = 10


def readings(drive: str, rate: str, over: dict, gait: str, ground: str):
    """``(truth, packet index, foot, contact-point velocity)`` for every foot each packet
    of a cell's runs flags in contact, after the first second of gait: the packet's
    kinematics with the ``rate`` angular velocity, the true attitude and the TRUE body
    velocity (also used by ``detection_bound.py``)."""
    for i in range(RUNS):
        cfg = run_config(gait, ground, {"drive": drive, **over})
        ds = load(cfg, 0, i)
        fr, tr, r = ds.frames, ds.truth, cfg.foot_radius
        gyro = fr.channels["gyro"]
        idx = np.nonzero(fr.present["foot_vel"])[0]
        for n in idx[tr["t"][idx] > cfg.static_s + 1.0]:
            R = quat_to_rot(tr["quat"][n])
            m = min(n + 1, len(gyro) - 1)  # the samples less the TRUE gyro bias
            g0, g1 = gyro[n] - tr["gyro_bias"][n], gyro[m] - tr["gyro_bias"][m]
            w = {"gyro": g0, "centred": 0.5 * (g0 + g1), "true": tr["omega"][n]}[rate]
            f = fr.channels["foot_pos"][n].reshape(4, 3)
            fv = fr.channels["foot_vel"][n].reshape(4, 3)
            fw = fr.channels["foot_rate"][n].reshape(4, 3)
            for k in np.nonzero(fr.channels["contact"][n] > 0.5)[0]:
                yield tr, n, k, (tr["vel"][n] + R @ (np.cross(w, f[k]) + fv[k])
                                 + r * np.cross([0.0, 0.0, 1.0], R @ (w + fw[k])))


def config_fields(args: list[str]) -> dict:
    """``FIELD=VALUE`` arguments as config fields (numbers where they parse as one), as the
    suite's ``--scenario``; also used by ``detection_bound.py`` and ``detection_window.py``."""
    over = {}
    for arg in args:
        k, v = arg.split("=", 1)
        try:
            over[k] = float(v)
        except ValueError:
            over[k] = v
    return over


def score(drive: str, rate: str, over: dict, gait: str, ground: str) -> tuple[float, float]:
    """(false slip %, F1) of the threshold over the runs of one cell."""
    tp = fp = fn = stuck = stuck_fp = 0
    for tr, n, k, v in readings(drive, rate, over, gait, ground):
        call = np.hypot(v[0], v[1]) > THRESHOLD
        if tr["slip"][n, k]:
            tp, fn = tp + call, fn + (not call)
        elif tr["contact"][n, k]:
            fp, stuck, stuck_fp = fp + call, stuck + 1, stuck_fp + call
    p, rc = tp / max(tp + fp, 1), tp / max(tp + fn, 1)
    return 100.0 * stuck_fp / max(stuck, 1), 2 * p * rc / max(p + rc, 1e-12)


if __name__ == "__main__":
    drive, rate = sys.argv[1], sys.argv[2]
    over = {"joint_vel_noise": float(sys.argv[3])} if len(sys.argv) > 3 else {}
    cells = [("trot", "dry"), ("trot", "patches"), ("bound", "dry")]
    if drive == "hip-sine":  # the foot-path bound never reaches a strip
        cells.append(("bound", "patches"))
    for gait, ground in cells:
        false, f1 = score(drive, rate, over, gait, ground)
        print(f"{drive} {gait} {ground} {rate} {over}: false slip {false:.2f} % F1 {f1:.2f}")
