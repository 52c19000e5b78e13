"""Trajectory metrics through evo: absolute and relative position error of an estimated
trajectory against the reference, without alignment (a dead-reckoned trajectory starts
from the reference's start; aligning it would hide the drift being measured)."""

from __future__ import annotations

import numpy as np


def _traj(t, p, q):
    from evo.core.trajectory import PoseTrajectory3D

    return PoseTrajectory3D(positions_xyz=np.asarray(p, float),
                            orientations_quat_wxyz=np.asarray(q, float),
                            timestamps=np.asarray(t, float))


def _yaw_only(q: np.ndarray) -> np.ndarray:
    from legfg.models.rigid import quat_to_rot, yaw_of

    yaw = np.array([yaw_of(quat_to_rot(x)) for x in q])
    return np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], axis=1)


def ape_rpe(t, p_est, q_est, p_ref, q_ref, planar: bool = False) -> dict:
    """``{"ape_rmse_m", "ape_max_m", "rpe_rmse_m"}``: evo's APE and RPE (translation part,
    RPE between consecutive poses given -- e.g. gait-period ends) over matching samples.
    ``planar``: the horizontal position only -- z set to 0 and the attitudes reduced to
    their heading in both, so that the RPE's displacements are expressed in a
    heading-only frame (roll and pitch errors do not leak into it)."""
    from evo.core import metrics

    from legfg.errors import InvalidDataError

    t = np.asarray(t, float)
    p_est, p_ref = np.array(p_est, float), np.array(p_ref, float)
    q_est, q_ref = np.array(q_est, float), np.array(q_ref, float)
    n = t.shape[0] if t.ndim == 1 else -1
    if n < 1:
        raise InvalidDataError(f"need a 1-D time array of at least one sample, got shape "
                               f"{t.shape}", field="t")
    for name, a, d in (("p_est", p_est, 3), ("p_ref", p_ref, 3), ("q_est", q_est, 4),
                       ("q_ref", q_ref, 4)):
        if a.shape != (n, d):
            raise InvalidDataError(f"must have shape ({n}, {d}) (positions x y z, "
                                   f"quaternions w x y z; planar trajectories too, with any "
                                   f"z), got {a.shape}", field=name)
        if not np.isfinite(a).all():
            raise InvalidDataError("non-finite values", field=name)
    if planar:
        p_est[:, 2] = 0.0
        p_ref[:, 2] = 0.0
        q_est, q_ref = _yaw_only(q_est), _yaw_only(q_ref)
    ref, est = _traj(t, p_ref, q_ref), _traj(t, p_est, q_est)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    out = {"ape_rmse_m": float(ape.get_statistic(metrics.StatisticsType.rmse)),
           "ape_max_m": float(ape.get_statistic(metrics.StatisticsType.max))}
    if len(t) > 1:
        rpe = metrics.RPE(metrics.PoseRelation.translation_part, delta=1,
                          delta_unit=metrics.Unit.frames, all_pairs=False)
        rpe.process_data((ref, est))
        out["rpe_rmse_m"] = float(rpe.get_statistic(metrics.StatisticsType.rmse))
    else:
        out["rpe_rmse_m"] = float("nan")
    return out
