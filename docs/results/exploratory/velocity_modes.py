"""Exploratory check behind quadruped-odometry.md, "Huber footholds with the feet's
velocities" and "Why the slip-mode velocities run fast on the bound": which part of
``fls-stride-contact-vel`` breaks on the straight bound, and why.

    python docs/results/exploratory/velocity_modes.py GAIT GROUNDS [OUT]

Run 0 of seed 0 of the suite's test runs with ``gait=GAIT`` ("turn": the default gait)
on each of GROUNDS (comma-separated), the odometers and the constraints' sigmas as the
suite trains them (stored in ``OUT``, default ``/tmp/velocity-modes``; the suite's own
store for that scenario is reused).

1. The creep: each foot's world velocity along the direction of travel while in stance,
   from the truth's body motion and the packet's (noisy) kinematics, after the standing
   phase (a foot's first packet of a stance left out: it is still braking), for the
   sphere's centre (what the suite's velocity rows read) and for the point touching the
   ground (``foot_radius``, what stays put if the foot does not slip).
2. The contact smoother (the suite's constraints, every 5th packet) six ways: Huber
   footholds; slip-mode footholds; slip-mode footholds with the feet's velocities in the
   same mode (the suite's ``-vel`` row); Huber footholds and velocities (the
   ``-huber-vel`` row); the last two with the contact point (``foot_radius``).  Prints
   the MAE in % of distance and the estimated path length over the true one, both at the
   gait-period ends, and the estimate's mean velocity error along the travel.
3. For the slip-mode velocity rows, the mean velocity (along the travel, as in 1) of the
   stance feet's readings after the standing phase whose mode posterior at the keyframe
   is stuck ("kept") and slipping ("released"), per foot: a smoother that took the kept
   readings alone as zero velocity would be off by minus their mean.

Not a suite output.
"""

import sys
from dataclasses import replace
from pathlib import Path

import gtsam
import numpy as np

import legfg
from legfg.bench import quadruped_odometry as q
from legfg.bench.store import ResultStore
from legfg.factors.stride import foot_velocity_residual
from legfg.filters.ins import InsConfig, initial_estimate
from legfg.filters.legged_odometer import StrideOdometer
from legfg.models.rigid import quat_to_rot
from legfg.problems.quadruped import load
from legfg.smoothers.quadruped import StrideSmoother


def variants(radius: float) -> dict:
    modes = {"slip_sigma": q.SLIP_SIGMA, "velocity_sigma": q.VELOCITY_SIGMA,
             "slip_velocity_sigma": q.SLIP_VELOCITY_SIGMA}
    huber_vel = {"contact_huber": q.CONTACT_HUBER, "velocity_sigma": q.VELOCITY_SIGMA}
    return {"huber": {"contact_huber": q.CONTACT_HUBER},
            "modes, no vel": {"slip_sigma": q.SLIP_SIGMA},
            "modes + vel": modes, "huber + vel": huber_vel,
            "modes + vel, contact point": {**modes, "foot_radius": radius},
            "huber + vel, contact point": {**huber_vel, "foot_radius": radius}}


def foot_velocity(ds, k: int, data: dict, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The true world velocity (n_feet, 3) of each foot's sphere centre and contact point
    at frame ``k``, from the truth's body motion and the packet's kinematics: the velocity
    factors' residual (:func:`~legfg.factors.stride.foot_velocity_residual`) at the truth."""
    tr = ds.truth
    T = gtsam.Pose3(gtsam.Rot3(quat_to_rot(tr["quat"][k])), tr["pos"][k])
    f, df, rate = (np.asarray(data[c], float).reshape(-1, 3)
                   for c in ("foot_pos", "foot_vel", "foot_rate"))
    return tuple(np.array([foot_velocity_residual(T, tr["vel"][k], f[i], df[i],
                                                  tr["omega"][k], rate[i], r)[0]
                           for i in range(len(f))]) for r in (0.0, radius))


def creep(ds, radius: float, travel: np.ndarray, t0: float) -> None:
    prev, rows = None, []
    for fr in ds.frames:
        if "foot_vel" not in fr.data:
            continue
        if fr.t <= t0:  # standing still before the gait
            prev = None
            continue
        on = np.asarray(fr.data["contact"]) > 0.5
        if prev is not None:
            centre, point = foot_velocity(ds, fr.index, fr.data, radius)
            rows += [(i, centre[i] @ travel, point[i] @ travel)
                     for i in np.nonzero(on & prev)[0]]
        prev = on
    a = np.array(rows)
    for i in np.unique(a[:, 0]).astype(int):
        m = a[:, 0] == i
        print(f"  foot {i}: centre mean {a[m, 1].mean():+.4f} median {np.median(a[m, 1]):+.4f}"
              f" m/s, contact point mean {a[m, 2].mean():+.4f} median "
              f"{np.median(a[m, 2]):+.4f} m/s ({m.sum()} packets)")


def kept_released(ds, res, radius: float, travel: np.ndarray, point: bool,
                  t0: float) -> None:
    frames = {fr.index: fr for fr in ds.frames}
    sums = {"kept": {}, "released": {}}
    for k, est in zip(res.frame_index.tolist(), res.estimates):
        if (not est.modes or "slip" not in est.modes or "foot_vel" not in frames[k].data
                or frames[k].t <= t0):
            continue
        data = frames[k].data
        v = foot_velocity(ds, k, data, radius)[int(point)] @ travel
        for i in np.nonzero(np.asarray(data["contact"]) > 0.5)[0]:
            side = "released" if est.modes["slip"][i] > 0.5 else "kept"
            sums[side].setdefault(int(i), []).append(v[i])
    for side, per_foot in sums.items():
        allv = np.concatenate([np.asarray(x) for x in per_foot.values()])
        feet = ", ".join(f"{i}: {np.mean(x):+.3f} ({len(x)})"
                         for i, x in sorted(per_foot.items()))
        print(f"    {side}: mean {allv.mean():+.4f} m/s over {allv.size} readings; "
              f"per foot {feet}")


def main(gait: str, grounds: list[str], out: Path) -> None:
    over = {} if gait == "turn" else {"gait": gait}
    odos, info = q._stored_odometers(ResultStore(out, "quadruped-odometry"), 0, over)
    for ground in grounds:
        cfg_sim = replace(q.base_config(over), ground=ground)
        ds = load(cfg_sim, 0, 0)
        tr, si = ds.truth, ds.truth["stride_index"]
        disp = tr["pos"][si[-1], :2] - tr["pos"][si[0], :2]
        travel = np.r_[disp / np.linalg.norm(disp), 0.0]
        t0 = float(tr["t"][si[0]])  # the gait's start: the standing phase is left out
        moving = tr["t"] > t0
        print(f"{ground}: mean velocity along the travel "
              f"{(tr['vel'][moving] @ travel).mean():.4f} m/s; stance feet's velocity along "
              f"it, standing phase and a stance's first packet left out:")
        creep(ds, cfg_sim.foot_radius, travel, t0)
        cfg = InsConfig.from_dataset(ds, **info["nhc"])
        base = {"odometer": StrideOdometer(odos["multimodal"]), "lag": 3.0, "contacts": True,
                "contact_sigma": q.CONTACT_SIGMA, "contact_every": q.CONTACT_EVERY, **q.NHC}
        for name, kw in variants(cfg_sim.foot_radius).items():
            res = legfg.run(StrideSmoother(cfg, **base, **kw), ds, initial_estimate(ds))
            idx = res.frame_index
            at = dict(zip(idx.tolist(), res.estimates))
            ends = [int(k) for k in si[1:] if int(k) in at]
            p, t = np.array([at[k].mean[:2] for k in ends]), tr["pos"][ends, :2]
            true_path = np.linalg.norm(np.diff(t, axis=0), axis=1).sum()
            path = np.linalg.norm(np.diff(p, axis=0), axis=1).sum()
            length = np.linalg.norm(np.diff(tr["pos"][si, :2], axis=0), axis=1).sum()
            mae = 100 * np.linalg.norm(p - t, axis=1).mean() / length
            m = tr["t"][idx] > t0
            verr = (np.array([e.mean[3:6] for e in res.estimates])[m]
                    - tr["vel"][idx[m]]) @ travel
            print(f"  {name}: MAE {mae:.2f} %, est path/true path {path / true_path:.3f}, "
                  f"velocity error along the travel {verr.mean():+.4f} m/s", flush=True)
            if "slip_sigma" in kw and "velocity_sigma" in kw:
                kept_released(ds, res, cfg_sim.foot_radius, travel, "foot_radius" in kw, t0)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2].split(","),
         Path(sys.argv[3] if len(sys.argv) > 3 else "/tmp/velocity-modes"))
