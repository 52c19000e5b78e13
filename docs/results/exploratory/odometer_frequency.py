"""Exploratory check behind quadruped-odometry.md, "Why the slip-mode velocities run fast
on the bound": the stride length against the motor frequency, and the learned odometer's
bias at the held-out test frequency.

    python docs/results/exploratory/odometer_frequency.py GAIT [OUT] [TEST_RUNS]

``GAIT`` as the suite's ``--scenario gait=`` ("turn": the default gait).  For each
training ground, the mean true stride length (horizontal displacement per gait period)
of the suite's training runs at each training frequency, and of test runs
``0..TEST_RUNS-1`` (default 3) at the test frequency, with the straight line between the
two training frequencies around it.  Then, for every ground, the multimodal odometer's
(trained as the suite trains it, stored in ``OUT``, default ``/tmp/odometer-frequency``;
the suite's own store for that scenario is reused) bias and RMSE per period on those test
runs, in mm.  Not a suite output.
"""

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from legfg.bench import quadruped_odometry as q
from legfg.bench.store import ResultStore
from legfg.filters.legged_odometer import stride_table
from legfg.problems.quadruped import load


def stride_lengths(ds) -> np.ndarray:
    """Each gait period's true stride length (the odometers' training target)."""
    return stride_table([ds], "frequency")[1]


def main(gait: str, out: Path, test_runs: int) -> None:
    over = {} if gait == "turn" else {"gait": gait}
    train = replace(q.training_config(over), duration=q.TRAIN_DURATION)
    f_test = q.base_config(over).freq
    i = 0  # the training runs' index, in the order of q.training_runs
    for ground in q.TRAIN_GROUNDS:
        means = {}
        for f in q.TRAIN_FREQS:
            lengths = []
            for _ in range(q.TRAIN_RUNS_PER_CELL):
                lengths += list(stride_lengths(load(replace(train, ground=ground, freq=f),
                                                    1000, i)))
                i += 1
            means[f] = 1e3 * float(np.mean(lengths))
        test = [v for r in range(test_runs) for v in stride_lengths(
            load(replace(q.base_config(over), ground=ground), 0, r))]
        below = [f for f in q.TRAIN_FREQS if f < f_test]
        above = [f for f in q.TRAIN_FREQS if f > f_test]
        line = ""
        if below and above:
            a, b = max(below), min(above)
            line = (f"; the line between {a:g} and {b:g} Hz: "
                    f"{means[a] + (means[b] - means[a]) * (f_test - a) / (b - a):.1f}")
        print(f"{ground}: mean stride [mm] " + ", ".join(
            f"{f:g} Hz {m:.1f}" for f, m in means.items())
            + f"; test {f_test:g} Hz {1e3 * np.mean(test):.1f}{line}", flush=True)
    odos, _ = q._stored_odometers(ResultStore(out, "quadruped-odometry"), 0, over)
    for ground in q.GROUNDS:
        X, y, _ = stride_table([load(replace(q.base_config(over), ground=ground), 0, r)
                                for r in range(test_runs)])  # as the suite scores them
        e = 1e3 * (odos["multimodal"].predict(X) - y)
        print(f"{ground}: multimodal odometer at {f_test:g} Hz, bias {e.mean():+.2f} mm, "
              f"RMSE {np.sqrt(np.mean(e ** 2)):.2f} mm per period ({e.size} periods)",
              flush=True)


if __name__ == "__main__":
    main(sys.argv[1], Path(sys.argv[2] if len(sys.argv) > 2 else "/tmp/odometer-frequency"),
         int(sys.argv[3]) if len(sys.argv) > 3 else 3)
