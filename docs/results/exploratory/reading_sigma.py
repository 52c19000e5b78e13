"""Exploratory check behind legged-slip.md, "A crossover above the labels' speed": the
sensor model's error of a stance foot's horizontal velocity reading, per packet.

    python docs/results/exploratory/reading_sigma.py RUNS [FIELD=VALUE ...]

For runs 0..RUNS-1 of seed 0 of the legged-slip suite's dry trot (``run_config``, with the
FIELD=VALUE overrides of ``--scenario``; simulated, or read from the cache), on both robots:
at every contact packet of a foot in contact (the packet's flag), the standard deviation
of the contact point's forward (body x) velocity that the joint-velocity sensors' white
noise (``joint_vel_noise``) gives through the leg's differential kinematics
(:func:`legfg.problems.quadruped.foot_velocities`, hip and knee pitch) and the rolling
sphere foot (``foot_rate`` times the radius), at the packet's measured joint angles.  The
lateral axis gets none (the legs are planar); the gyro's share (its noise times the lever
arm) is left out: 0.5-1.5 mm/s at the default 0.005 rad/s.  Prints the median and the
10th and 90th percentiles per robot.
"""

import sys

import numpy as np

from legfg.bench.legged_slip import run_config
from legfg.bench.slip_table1 import parse_overrides
from legfg.problems.quadruped import QuadrupedConfig, load


def reading_sigma(ds) -> np.ndarray:
    """The forward velocity reading's sigma (m/s) at each in-contact foot of each packet."""
    c, fr = ds.meta["config"], ds.frames
    js = fr.present["joints"]
    q, contact = fr.channels["joints"][js], fr.channels["contact"][js] > 0
    hip, knee = q[:, :4], q[:, :4] + q[:, 4:]
    l1, l2, r = c["thigh_length"], c["shin_length"], c["foot_radius"]
    # v_x = -(l1 cos(hip) + l2 cos(knee)) d_hip - l2 cos(knee) d_knee_rel, plus the rolling
    # contact point's -r (d_hip + d_knee_rel); each rate with the sensor's white noise
    a_hip = l1 * np.cos(hip) + l2 * np.cos(knee) + r
    a_knee = l2 * np.cos(knee) + r
    return (c["joint_vel_noise"] * np.hypot(a_hip, a_knee))[contact]


def main(argv: list[str]) -> None:
    runs = int(argv[0])
    over = parse_overrides(argv[1:], QuadrupedConfig)
    for drive in ("foot-path", "hip-sine"):
        sig = np.concatenate([reading_sigma(load(run_config("trot", "dry",
                                                            {**over, "drive": drive}), 0, i))
                              for i in range(runs)])
        p50, p10, p90 = 1e3 * np.percentile(sig, [50, 10, 90])
        print(f"{drive}: sigma_x per stance packet {p50:.1f} mm/s median "
              f"(p10 {p10:.1f}, p90 {p90:.1f}), {sig.size} packets")


if __name__ == "__main__":
    main(sys.argv[1:])
