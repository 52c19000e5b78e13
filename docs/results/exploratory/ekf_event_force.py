"""Exploratory check behind slip-smoother.md, "Events stamped at the next sample": the
EKF with sample stamps, with and without the leg force's variance over the event time's
error (``SlipEKFConfig.event_force``, which the smoother always adds).

    python docs/results/exploratory/ekf_event_force.py on|off RUNS

Runs 0..RUNS-1 of seed 11 with ``event_timing=sample``, EKF only, pairs CAM-RSM, AAM-ESMt
and CAM-ESMt; prints per pair the share of runs converged (seed 000's criterion), the
median Es and NEES and the runs whose mean NEES exceeds 1e3.
"""

import functools
import sys

import pandas as pd

import legfg.bench.slip_table1 as st

SEED = 11


def main(force: bool, runs: int) -> None:
    st.SlipEKFConfig = functools.partial(st.SlipEKFConfig, event_force=force)
    cfgs = st.scenarios(runs, SEED, st.parse_overrides(["event_timing=sample"]))
    rows = []
    for a in range(0, runs, 16):
        items = [(i, cfgs[i]) for i in range(a, min(runs, a + 16))]
        r, _ = st.evaluate_chunk(items, SEED, [("CAM", "RSM"), ("AAM", "ESMt"), ("CAM", "ESMt")],
                                 estimators=("ekf",), with_nees=True)
        rows += r
    df = pd.DataFrame(rows)
    for (m, s), g in df.groupby(["motion", "sensor"]):
        print(f"event_force={force} {m}-{s}: converged {100 * g.converged.mean():.1f} %, "
              f"median Es {g.es.median():.3g}, median NEES {g.nees_mean.median():.3g}, "
              f"runs with mean NEES > 1e3: {int((g.nees_mean > 1e3).sum())} of {len(g)}")


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] not in ("on", "off"):
        raise SystemExit(__doc__)
    main(sys.argv[1] == "on", int(sys.argv[2]))
