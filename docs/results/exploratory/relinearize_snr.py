"""Exploratory check behind slip-smoother.md, "Narrowed or outside the Table I ranges"
(noisy sensors): the smoother's online NEES with 20-25 dB sensors against how often iSAM2
may relinearise (``RELIN_SKIP["fls"]``, 10 in the suites).

    python docs/results/exploratory/relinearize_snr.py SKIP

Runs 0-15 of seed 11 with ``snr_db`` drawn in [20, 25], pair AAM-ESMt, estimators ekf and
fls, on two worker processes; prints the mean and median Es and NEES per estimator row.
"""

import sys
from multiprocessing import Pool

import pandas as pd

import legfg.bench.slip_table1 as st

SEED, RUNS = 11, 16


def _one(args):
    i, skip = args
    st.RELIN_SKIP["fls"] = skip  # (in the worker: the default constant-rate smoother's)
    cfg = st.scenarios(RUNS, SEED, st.parse_overrides(["snr_db=20:25"]))[i]
    rows, _ = st.evaluate_chunk([(i, cfg)], SEED, [("AAM", "ESMt")], estimators=("ekf", "fls"),
                                with_nees=True)
    return [{k: r[k] for k in ("run", "estimator", "es", "nees_mean")} for r in rows]


def main(skip: int) -> None:
    with Pool(2) as p:
        rows = sum(p.map(_one, [(i, skip) for i in range(RUNS)]), [])
    df = pd.DataFrame(rows)
    print(f"RELIN_SKIP['fls'] = {skip}, runs 0-{RUNS - 1} of seed {SEED}, snr_db 20-25")
    print(df.groupby("estimator")[["es", "nees_mean"]].agg(["mean", "median"]).round(2)
          .to_string())


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit(__doc__)
    main(int(sys.argv[1]))
