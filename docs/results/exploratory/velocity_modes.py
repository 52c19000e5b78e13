"""Exploratory check behind quadruped-odometry.md, "Huber footholds with the feet's
velocities": which part of ``fls-stride-contact-vel`` breaks on the straight bound.

    python docs/results/exploratory/velocity_modes.py GAIT GROUNDS [OUT]

Run 0 of seed 0 of the suite's test runs with ``gait=GAIT`` on each of GROUNDS
(comma-separated), the odometers and the constraints' sigmas as the suite trains them
(stored in ``OUT``, default ``/tmp/velocity-modes``; the suite's own store for that
scenario is reused).  The contact smoother (the suite's constraints, every 5th packet)
four ways: Huber footholds; slip-mode footholds; slip-mode footholds with the feet's
velocities in the same mode (the suite's ``-vel`` row); Huber footholds and velocities
(the ``-huber-vel`` row).  Prints the MAE in % of distance and the estimated path length
over the true one, both at the gait-period ends.  Not a suite output.
"""

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

import legfg
from legfg.bench import quadruped_odometry as q
from legfg.bench.store import ResultStore
from legfg.filters.ins import InsConfig, initial_estimate
from legfg.filters.legged_odometer import StrideOdometer
from legfg.problems.quadruped import load
from legfg.smoothers.quadruped import StrideSmoother

VARIANTS = {
    "huber": {"contact_huber": q.CONTACT_HUBER},
    "modes, no vel": {"slip_sigma": q.SLIP_SIGMA},
    "modes + vel": {"slip_sigma": q.SLIP_SIGMA, "velocity_sigma": q.VELOCITY_SIGMA,
                    "slip_velocity_sigma": q.SLIP_VELOCITY_SIGMA},
    "huber + vel": {"contact_huber": q.CONTACT_HUBER, "velocity_sigma": q.VELOCITY_SIGMA},
}


def main(gait: str, grounds: list[str], out: Path) -> None:
    over = {"gait": gait}
    odos, info = q._stored_odometers(ResultStore(out, "quadruped-odometry"), 0, over)
    for ground in grounds:
        ds = load(replace(q.base_config(over), ground=ground), 0, 0)
        tr, si = ds.truth, ds.truth["stride_index"]
        cfg = InsConfig.from_dataset(ds, **info["nhc"])
        base = {"odometer": StrideOdometer(odos["multimodal"]), "lag": 3.0, "contacts": True,
                "contact_sigma": q.CONTACT_SIGMA, "contact_every": q.CONTACT_EVERY, **q.NHC}
        for name, kw in VARIANTS.items():
            res = legfg.run(StrideSmoother(cfg, **base, **kw), ds, initial_estimate(ds))
            at = dict(zip(res.frame_index.tolist(), res.estimates))
            ends = [int(k) for k in si[1:] if int(k) in at]
            p, t = np.array([at[k].mean[:2] for k in ends]), tr["pos"][ends, :2]
            true_path = np.linalg.norm(np.diff(t, axis=0), axis=1).sum()
            path = np.linalg.norm(np.diff(p, axis=0), axis=1).sum()
            length = np.linalg.norm(np.diff(tr["pos"][si, :2], axis=0), axis=1).sum()
            mae = 100 * np.linalg.norm(p - t, axis=1).mean() / length
            print(f"{ground} {name}: MAE {mae:.2f} %, est path/true path "
                  f"{path / true_path:.3f}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2].split(","),
         Path(sys.argv[3] if len(sys.argv) > 3 else "/tmp/velocity-modes"))
