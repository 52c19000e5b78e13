"""GTSAM's recorded staircase run of a quadruped (``gtsam/Data/legged_staircase``) as a
legfg :class:`~legfg.types.Dataset`.

The recording (``metadata.csv``: format 2, ``staircase_example``, feet FL FR RL RR,
``dense_contact_stream = 1``, ``contact_state_value = 1``, timestamps from the recording):

- ``imu.csv``: 2399 IMU samples over 0.014 .. 23.99 s, about 100 Hz (median period
  9.9 ms, from 1.4 us to 31 ms): gyro (rad/s) and specific force (m/s^2, +g on z at
  rest), in the IMU frame;
- ``contacts.csv``: 269 contact packets (``event_index`` 0 .. 268, no gaps), one row per
  foot **in contact** (a foot absent from a packet is in swing; no packet is empty): the
  foot index, the foot point in the *body* frame (``body_x .. body_z``, m) and
  ``is_new_contact``.  "Dense" means a packet about every 0.10 s while feet are on the
  ground plus one at every touchdown (packets 3 ms to 125 ms apart), not one per IMU
  sample.  ``is_new_contact`` is 1 exactly where a foot is absent from the previous
  packet (a rising edge), except in the first packet, whose two stance feet are flagged
  0 (stance already under way when the recording starts).  Each packet holds 2, 3 or 4
  feet; the first with all four is packet 8 at 0.625 s.

Frames: one per distinct time of the union of IMU and packet times (strictly increasing;
a packet within 1e-12 s of an IMU sample is merged into that sample's frame -- one is,
exactly).  IMU frames carry ``gyro`` and ``acc`` (3 each); packet frames (kind
``"contact"``, the others ``"sample"``) carry ``contact`` (4 floats 0/1), ``foot_pos`` (12:
x y z per foot, body frame, **0 for feet not in contact**) and ``touchdown`` (4 floats
0/1, ``is_new_contact``).  The values are parsed with ``float()`` as GTSAM's example
parses them, so the two feed bit-identical numbers to the estimators.

No ground truth (``truth = {}``).  ``meta``: foot names, rates, the recording's metadata,
the IMU's pose in the body frame (``body_P_imu``, 4x4: translation (0.30, 0, 0.15), GTSAM's
value for this robot), GTSAM's example settings for its estimators (``gtsam_params``:
keyword arguments of :func:`legfg.filters.gtsam_legged.make_params`; ``gtsam_estimator``:
of :class:`~legfg.filters.gtsam_legged.GtsamLeggedEstimator` -- the height prior at 0 m
for the first 8 s, a 1 s lag) and the default ``prior``: the example's initial state, at
the first IMU time -- the IMU at (0, 0, 0.76) m, at rest, level, with the example's
variances (position and velocity 0.05, roll and pitch 1e-2, yaw 1e-6; legfg's order
``(dp, dv, dtheta)``).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from legfg.types import Dataset, FrameTable, GaussianEstimate

#: Flat parts of the recording (s): the ground floor (until the climb starts), the landing
#: and the top floor -- read off the height plateaus of GTSAM's four estimators, which
#: agree on their timing to 0.1 s.  Foothold heights there should be one number each.
FLAT_SEGMENTS = {"ground floor": (0.6, 7.5), "landing": (14.25, 15.75),
                 "top floor": (22.25, 24.0)}
MERGE_TOL = 1e-12  # GTSAM's example treats times this close as one instant
G = 9.81
BODY_P_IMU = np.array([[1.0, 0.0, 0.0, 0.30], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.15],
                       [0.0, 0.0, 0.0, 1.0]])
#: GTSAM's example tuning (``make_legged_estimator_params``), as make_params() arguments.
GTSAM_PARAMS = {"gyro_sigma": 8e-4, "acc_sigma": 2e-2, "integration_sigma": 1e-3,
                "contact_sigma": (0.03, 0.03, 0.02), "height_prior_sigma": 0.02,
                "foothold_process_sigma": 1e-4, "foothold_init_sigma": 0.5,
                "robust": False, "huber_k": 2.0, "bias_acc_walk": 5e-3,
                "bias_gyro_walk": 1e-4, "full_contact_init": True,
                "marginalize_leaving_foot": True, "gravity": G, "body_P_imu": BODY_P_IMU}


def data_dir() -> Path:
    """The directory of GTSAM's installed recording."""
    import gtsam

    return Path(gtsam.findExampleDataFile("legged_staircase/metadata.csv")).parent


def _metadata(path: Path) -> dict:
    out: dict = {}
    with path.open(newline="") as f:
        for row in csv.reader(f):
            if not row or row[0] == "key":
                continue
            values = [v for v in row[1:] if v]
            if row[0] == "foot_names":
                out["foot_names"] = tuple(values)
            elif row[0] == "dense_contact_stream":
                out["dense_contact_stream"] = values[0] == "1"
            elif row[0] in ("contact_state_value", "format_version"):
                out[row[0]] = int(values[0])
            else:
                out[row[0]] = values[0] if len(values) == 1 else tuple(values)
    return out


def load_staircase(directory: str | Path | None = None) -> Dataset:
    """The recording as a Dataset (module docstring); ``directory``: another copy of it."""
    d = data_dir() if directory is None else Path(directory)
    meta_csv = _metadata(d / "metadata.csv")
    feet = meta_csv["foot_names"]
    k = len(feet)
    with (d / "imu.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    t_imu = np.array([float(r["timestamp_s"]) for r in rows])
    gyro = np.array([[float(r[f"omega_{a}"]) for a in "xyz"] for r in rows])
    acc = np.array([[float(r[f"acc_{a}"]) for a in "xyz"] for r in rows])
    packets: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = []
    with (d / "contacts.csv").open(newline="") as f:
        current = None
        for r in csv.DictReader(f):
            e = int(r["event_index"])
            if e != current:
                current = e
                packets.append((float(r["timestamp_s"]), np.zeros(k), np.zeros(3 * k),
                                np.zeros(k)))
            _, on, pos, td = packets[-1]
            j = int(r["foot_index"])
            on[j] = 1.0
            pos[3 * j:3 * j + 3] = [float(r[f"body_{a}"]) for a in "xyz"]
            td[j] = float(r["is_new_contact"] == "1")
    t_pk = np.array([p[0] for p in packets])

    # the union of times; a packet within MERGE_TOL of an IMU time joins that frame
    j_imu = np.clip(np.searchsorted(t_imu, t_pk), 1, len(t_imu) - 1)
    near = np.where(np.abs(t_imu[j_imu - 1] - t_pk) <= np.abs(t_imu[j_imu] - t_pk),
                    j_imu - 1, j_imu)
    merged = np.abs(t_imu[near] - t_pk) < MERGE_TOL
    t_all = np.concatenate([t_imu, t_pk[~merged]])
    order = np.argsort(t_all, kind="stable")
    t = t_all[order]
    n, n_imu = t.size, t_imu.size
    pos_of = np.empty(n, dtype=int)
    pos_of[order] = np.arange(n)
    imu_row = pos_of[:n_imu]
    pk_row = np.empty(len(packets), dtype=int)
    pk_row[merged] = imu_row[near[merged]]
    pk_row[~merged] = pos_of[n_imu:]
    if merged.any():  # the frame of a merged packet takes the earlier of the two times
        t[pk_row[merged]] = np.minimum(t_imu[near[merged]], t_pk[merged])

    ch = {"gyro": np.zeros((n, 3)), "acc": np.zeros((n, 3)), "contact": np.zeros((n, k)),
          "foot_pos": np.zeros((n, 3 * k)), "touchdown": np.zeros((n, k))}
    has_imu, has_pk = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    ch["gyro"][imu_row], ch["acc"][imu_row], has_imu[imu_row] = gyro, acc, True
    for row, (_, on, pos, td) in zip(pk_row, packets):
        ch["contact"][row], ch["foot_pos"][row], ch["touchdown"][row] = on, pos, td
    has_pk[pk_row] = True
    present = {"gyro": has_imu, "acc": has_imu, "contact": has_pk, "foot_pos": has_pk,
               "touchdown": has_pk}
    kind = np.where(has_pk, "contact", "sample")
    frames = FrameTable(t, kind, ch, present)

    n_on = np.array([p[1].sum() for p in packets])
    full = np.nonzero(n_on == k)[0]
    prior = GaussianEstimate(
        float(t[0]), np.array([0.0, 0.0, 0.76, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]),
        np.diag([0.05] * 3 + [0.05] * 3 + [1e-2, 1e-2, 1e-6]))
    meta = {
        "problem": "legged_staircase", "source": str(d), "recording": meta_csv,
        "feet": feet, "foot_names": feet, "g": G,
        "duration": float(t[-1] - t[0]),
        "rates": {"imu_hz": float(1.0 / np.median(np.diff(t_imu))),
                  "contact_hz": float(1.0 / np.median(np.diff(t_pk)))},
        "n_imu": int(n_imu), "n_packets": len(packets), "n_merged": int(merged.sum()),
        "packet_sizes": {int(s): int((n_on == s).sum()) for s in np.unique(n_on)},
        "first_full_contact_t": float(t_pk[full[0]]) if full.size else None,
        "body_P_imu": BODY_P_IMU.copy(),
        "gtsam_params": dict(GTSAM_PARAMS),
        "gtsam_estimator": {"feet": feet, "terrain_height": 0.0, "height_prior_for": 8.0,
                            "lag": 1.0},
        "units": {"t": "s", "gyro": "rad/s", "acc": "m/s^2", "foot_pos": "m"},
        "prior": prior,
    }
    return Dataset(frames, {}, meta)
