"""Exploratory check behind slip-smoother.md, "Narrowed or outside the Table I ranges"
(noisy sensors): does relinearising at every update (``RELIN_SKIP["fls"]`` 1 instead of
the suites' 10), which made the online estimate consistent with 20-25 dB sensors
(``relinearize_snr.py``), change the smoother on Table I's own scenarios?

    python docs/results/exploratory/relinearize_table1.py RUNS [SEED [FIELD=RANGE ...]]

Runs 0..RUNS-1 of the suite's scenario stream (seed SEED, default 0, with any
``--scenario`` overrides), the four ESMt/RSM pairs, the default smoother with each
setting, on two worker processes; prints the mean and median Es and NEES per row and
setting.
"""

import sys
from multiprocessing import Pool

import pandas as pd

import legfg.bench.slip_table1 as st

PAIRS = [("AAM", "ESMt"), ("AAM", "RSM"), ("CAM", "ESMt"), ("CAM", "RSM")]


def _one(args):
    i, skip, runs, seed, overrides = args
    st.RELIN_SKIP["fls"] = skip  # (in the worker: the default constant-rate smoother's)
    cfg = st.scenarios(runs, seed, st.parse_overrides(overrides))[i]
    rows, _ = st.evaluate_chunk([(i, cfg)], seed, PAIRS, estimators=("fls",), with_nees=True)
    keys = ("run", "motion", "sensor", "estimator", "es", "nees_mean")
    return [{**{k: r[k] for k in keys}, "skip": skip} for r in rows]


def main(runs: int, seed: int, overrides: list[str]) -> None:
    with Pool(2) as p:
        rows = sum(p.map(_one, [(i, s, runs, seed, overrides) for i in range(runs)
                                for s in (10, 1)]), [])
    df = pd.DataFrame(rows)
    print(f"runs 0-{runs - 1} of seed {seed} {' '.join(overrides)}: RELIN_SKIP['fls'] 10 / 1")
    print(df.groupby(["motion", "sensor", "estimator", "skip"])[["es", "nees_mean"]]
          .agg(["mean", "median"]).round(3).to_string())


if __name__ == "__main__":
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    main(int(sys.argv[1]), int(sys.argv[2]) if len(sys.argv) > 2 else 0, sys.argv[3:])
