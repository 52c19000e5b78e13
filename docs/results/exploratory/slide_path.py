"""Exploratory check behind legged-slip.md, "A faster gait on lower friction": how far a
slipping foot slides within one stance.

    python docs/results/exploratory/slide_path.py RUNS [FIELD=VALUE ...]

For runs 0..RUNS-1 of seed 0 of the legged-slip suite's configs (``run_config``, with the
FIELD=VALUE overrides of ``--scenario``; simulated, or read from the cache), per gait and
ground: the share of the in-contact samples labelled slipping, and the distribution over
contact episodes (the truth's contact flag on for at least 3 IMU samples, all feet; a
stance whose contact flickers counts as several) of the path the contact point travels
in the episode (the simulator's tangential speed ``foot_slip`` integrated over it).
"""

import sys

import numpy as np

from legfg.bench.legged_slip import GAITS, GROUNDS, run_config
from legfg.bench.slip_table1 import parse_overrides
from legfg.problems.quadruped import QuadrupedConfig, load


def stance_paths(tr) -> list[float]:
    """The contact point's path (m) in each contact episode of a run's truth."""
    c = tr["contact"].astype(bool)
    dt = float(np.median(np.diff(tr["t"])))
    paths = []
    for j in range(c.shape[1]):
        edges = np.flatnonzero(np.diff(np.r_[0, c[:, j].astype(int), 0]))
        for a, b in zip(edges[::2], edges[1::2]):
            if b - a >= 3:
                paths.append(float(np.sum(tr["foot_slip"][a:b, j]) * dt))
    return paths


if __name__ == "__main__":
    runs = int(sys.argv[1])
    over = parse_overrides(sys.argv[2:], QuadrupedConfig)
    for gait in GAITS:
        for ground in GROUNDS:
            paths, slip, contact = [], 0, 0
            for i in range(runs):
                tr = load(run_config(gait, ground, over), 0, i).truth
                paths += stance_paths(tr)
                slip += int(tr["slip"].sum())
                contact += int(tr["contact"].sum())
            p = 100 * np.percentile(paths, [50, 90])
            print(f"{gait} {ground} {over}: slipping {100 * slip / contact:.0f} % of the "
                  f"contact samples; path per contact episode median {p[0]:.2f} cm, 90th "
                  f"percentile {p[1]:.2f} cm ({len(paths)} episodes)")
