"""The legged-slip suite end to end on short runs, and its store."""

import json

import numpy as np
import pandas as pd
import pytest

from legfg.bench.legged_slip import detection, on_strips
from legfg.cli import main


def test_detection_metrics_by_hand():
    t = np.arange(10) * 0.01
    label = np.zeros((10, 2), bool)
    label[3:7, 0] = True
    p = np.zeros((10, 2))
    p[5:8, 0] = 0.9  # called 20 ms after the onset, one sample too long
    p[1, 1] = 0.9  # a false call on the other foot
    stance = np.ones((10, 2), bool)
    d = detection(p, label, stance, t)
    assert (d["tp"], d["fp"], d["fn"]) == (2, 2, 2)
    assert np.isclose(d["latency_ms"], 20.0) and np.isclose(d["slip_f1"], 0.5)
    assert np.isclose(d["false_slip_pct"], 100 * 2 / 16)
    late = detection(p, label, stance, t, t + 0.01)  # each call made 10 ms after its packet
    assert np.isclose(late["latency_ms"], 30.0)
    assert {k: v for k, v in late.items() if k != "latency_ms"} == {
        k: v for k, v in d.items() if k != "latency_ms"}
    per = json.loads(d["per_foot"])  # foot 0: 2 hits, 1 false, 2 misses; foot 1: 1 false
    assert per == {"tp": [2, 0], "fp": [1, 1], "fn": [2, 0], "false_calls": [1, 1],
                   "quiet_samples": [6, 10]}


def test_errors_near_the_threshold_by_hand():
    """Given the true speeds, the false calls of feet within ``NEAR_BAND`` below the
    threshold and the misses within it above are counted apart; the summary's shares and
    the false slip time of the others follow from them."""
    from legfg.bench.legged_slip import NEAR_BAND, summarize

    assert 0 < NEAR_BAND < 1
    thr = 0.05
    label = np.array([[False], [False], [False], [True], [True], [True], [False], [False]])
    p = np.array([[0.9], [0.9], [0.1], [0.1], [0.1], [0.9], [0.1], [0.9]])
    # a false call far below the threshold, one just below it; misses just above it and
    # far above it; a call of a foot in the air (not a stance sample: no false call)
    speed = np.array([[0.01], [0.045], [0.0], [0.055], [0.2], [0.3], [0.0], [0.045]])
    stance = np.ones_like(label)
    stance[7] = False
    d = detection(p, label, stance, np.arange(8) * 0.01, speed=speed, slip_speed=thr)
    assert (d["false_calls"], d["false_calls_near"]) == (2, 1)
    assert (d["fn"], d["misses_near"]) == (2, 1)
    assert "false_calls_near" not in detection(p, label, stance, np.arange(8.0))
    row = {"gait": "trot", "ground": "dry", "estimator": "e", "slip_source": "smoother",
           "run": 0, "us_per_update": 1.0, "ape_rmse_m": 0.0, "drift_pct_distance": 0.0,
           **{k: v for k, v in d.items() if k != "per_foot"}}
    s = summarize(pd.DataFrame([row, {**row, "run": 1}]))[0]
    assert s["false_near_share"] == 0.5 and s["miss_near_share"] == 0.5
    assert np.isclose(s["false_slip_pct_far"], 100 * 2 / 8)  # 2 far calls of 8 quiet


def test_feet_over_the_strips_by_hand():
    """A foot is over a strip when its world x (body position plus the rotated body-frame
    foot) lies in a patch's [x0, x1]; a yaw of 180 degrees puts a front foot behind."""
    from types import SimpleNamespace

    feet = np.array([[0.1, 0.05, -0.1], [-0.1, 0.05, -0.1]]).ravel()
    ds = SimpleNamespace(
        truth={"pos": np.array([[0.2, 0.0, 0.1], [0.2, 0.0, 0.1]]),
               "quat": np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])},
        frames=SimpleNamespace(channels={"foot_pos": np.array([feet, feet])}),
        meta={"config": {"patches": [(0.25, 0.35, 0.1)]}, "feet": ("F", "H")})
    np.testing.assert_array_equal(on_strips(ds, np.array([0, 1])),
                                  [[True, False], [False, True]])
    ds.meta["config"]["patches"] = [(0.05, 0.15, 0.1)]
    np.testing.assert_array_equal(on_strips(ds, np.array([1, 0])),
                                  [[True, False], [False, True]])


def test_legged_slip_suite_writes_its_tables(tmp_path, capsys):
    est = "fls-contact,fls-slip-modes,fls-slip-modes-between,gtsam-invariant-ekf-robust"
    args = ["bench", "legged-slip", "--runs", "1", "--workers", "1", "--quiet",
            "--scenario", "duration=7", "--estimators", est, "--out", str(tmp_path)]
    assert main(args) == 0
    rows = json.loads((tmp_path / "summary.json").read_text())["rows"]
    got = {(r["gait"], r["ground"], r["estimator"], r["slip_source"]) for r in rows}
    for g in ("trot", "bound"):
        for gr in ("dry", "patches"):
            assert {(g, gr, "fls-contact", "none"), (g, gr, "fls-slip-modes", "hmm"),
                    (g, gr, "fls-slip-modes", "smoother"),
                    (g, gr, "fls-slip-modes", "threshold"),
                    (g, gr, "fls-slip-modes-between", "smoother")} <= got
    runs = pd.read_parquet(tmp_path / "runs.parquet")
    for _, d in runs.groupby(["gait", "ground"]):  # between: every packet's contacts
        c = {e: json.loads(d[d.estimator == e].stats.iloc[0])["contacts"]
             for e in ("fls-slip-modes", "fls-slip-modes-between")}
        assert 4 < c["fls-slip-modes-between"] / c["fls-slip-modes"] < 6
    for r in rows:
        assert {"gait", "ground", "estimator", "false_slip_pct", "slip_f1", "latency_ms",
                "ape_rmse_m", "drift_pct_distance", "us_per_update"} <= set(r)
        if r["slip_source"] != "none":
            assert 0 <= r["slip_f1"] <= 1 and 0 <= r["false_slip_pct"] <= 100
            # per foot: the pooled false slip time is their quiet-sample-weighted mean
            assert len(r["slip_f1_per_foot"]) == len(r["false_slip_pct_per_foot"]) == 4
            assert min(r["false_slip_pct_per_foot"]) <= r["false_slip_pct"] + 1e-9
            assert r["false_slip_pct"] <= max(r["false_slip_pct_per_foot"]) + 1e-9
        if r["ground"] == "patches" and r["slip_source"] != "none":
            # over the strips: a subset of the run's stance samples, scored the same way
            assert 0 < r["strip_samples"]
            assert r["strip_slip_f1"] is None or 0 <= r["strip_slip_f1"] <= 1
    assert (tmp_path / "slip_probabilities.png").exists()
    capsys.readouterr()
    assert main(args) == 0
    assert "0 task(s) computed, 4 reused" in capsys.readouterr().err


def test_every_packet_row_has_a_posterior_at_every_packet():
    """``fls-slip-modes-vel-every``: a keyframe, and so a mode posterior, at every contact
    packet after the alignment, against one in ``CONTACT_EVERY`` for ``fls-slip-modes-vel``,
    with GTSAM's lag."""
    import legfg
    from legfg.bench.legged_slip import CONTACT_EVERY, GTSAM_LAG, make_estimator, run_config
    from legfg.filters.ins import initial_estimate
    from legfg.problems.quadruped import load

    ds = load(run_config("trot", "dry", {"duration": 2.0}), 0, 0)
    packets = {}
    for name in ("fls-slip-modes-vel", "fls-slip-modes-vel-every"):
        est = make_estimator(name, ds)
        res = legfg.run(est, ds, initial_estimate(ds))
        k = [i for e, i in zip(res.estimates, res.frame_index)
             if "slip" in (e.modes or {}) and ds.frames.present["contact"][i]]
        packets[name] = len(k)
        assert res.stats["keyframes"] == len(k)  # a posterior at each keyframe, only there
    assert est.inner.lag == GTSAM_LAG and est.inner.contact_every == 1
    cp = make_estimator("fls-slip-modes-vel-cp-every", ds)  # the suffixes combine
    assert cp.contact_point and cp.inner.foot_radius > 0 and cp.inner.contact_every == 1
    assert packets["fls-slip-modes-vel-every"] == est.stats["packets"]  # every packet
    # -centred: each packet's calls one IMU sample late, scored against that packet
    from legfg.bench.legged_slip import CONTACT_SIGMA, SLIP_SIGMA, SLIP_VELOCITY_SIGMA, calls
    from legfg.factors.stride import matched_velocity_sigma

    cm = make_estimator("fls-slip-modes-vel-cp-every-centred-matched", ds)
    assert cm.packet_rate == cm.inner.packet_rate == "centred" and cm.contact_point
    assert cm.inner.velocity_sigma == matched_velocity_sigma(
        ds.meta["config"]["slip_speed"], SLIP_VELOCITY_SIGMA, CONTACT_SIGMA, SLIP_SIGMA)
    xy = make_estimator("fls-slip-modes-vel-cp-every-centred-matched-xy", ds)
    assert xy.inner.slip_tangential and not cm.inner.slip_tangential
    assert xy.inner.velocity_sigma == matched_velocity_sigma(
        ds.meta["config"]["slip_speed"], SLIP_VELOCITY_SIGMA, CONTACT_SIGMA, SLIP_SIGMA, True)
    assert cm.terrain == xy.terrain == "fixed"
    for name in ("fls-slip-modes-vel-cp-every-centred-matched-terrain",
                 "fls-slip-modes-vel-cp-every-centred-matched-xy-terrain"):
        tc = make_estimator(name, ds)  # the loop's ground from the contact points
        assert tc.terrain == "contacts" and tc.packet_rate == "centred"
        assert tc.inner.slip_tangential == name.endswith("-xy-terrain")
    from legfg.errors import InvalidParameterError

    with pytest.raises(InvalidParameterError):  # a row without the HMMs has no ground
        make_estimator("fls-contact-huber-vel-terrain", ds)
    res = legfg.run(cm, ds, initial_estimate(ds))
    for src in ("smoother", "hmm", "threshold"):
        k, pk, t_call = calls(res, res.frame_index, ds.frames, src)
        assert np.all(ds.frames.present["contact"][k]) and np.all(np.diff(k) > 0)
        np.testing.assert_allclose(t_call - ds.frames.t[k], 1.0 / ds.meta["config"]["imu_hz"])
        n = res.stats["keyframes"] if src == "smoother" else cm.stats["packets"]
        assert n - 1 <= len(k) <= n and len(k) > 50
    n = packets["fls-slip-modes-vel"]
    assert CONTACT_EVERY * n - CONTACT_EVERY <= packets["fls-slip-modes-vel-every"] \
        <= CONTACT_EVERY * n + CONTACT_EVERY


def test_fields_the_suites_iterate_over_are_refused(tmp_path, capsys):
    for suite, field in (("legged-slip", "gait=walk"), ("quadruped-odometry", "ground=foil")):
        assert main(["bench", suite, "--runs", "1", "--scenario", field, "--out",
                     str(tmp_path / suite)]) == 2
        assert "InvalidParameterError" in capsys.readouterr().err


def test_slip_model_sets_the_slipping_component(tmp_path, capsys):
    """``--slip-model``: the slip-mode rows take its sigmas (the matched velocity sigma
    follows them), the rows without slip modes are unchanged, and bad values are typed
    errors before any simulation."""
    from legfg.bench.legged_slip import (
        CONTACT_SIGMA,
        SLIP_SIGMA,
        SLIP_VELOCITY_SIGMA,
        make_estimator,
        run_config,
        slip_modes,
    )
    from legfg.errors import InvalidParameterError
    from legfg.factors.stride import matched_velocity_sigma
    from legfg.problems.quadruped import load

    ds = load(run_config("trot", "dry", {"duration": 2.0}), 0, 0)
    over = {"slip_sigma": 0.02, "slip_velocity_sigma": 0.3}
    assert make_estimator("fls-slip-modes", ds).inner.slip_sigma == SLIP_SIGMA
    assert make_estimator("fls-slip-modes", ds, over).inner.slip_sigma == 0.02
    vel = make_estimator("fls-slip-modes-vel-cp-every-centred-matched", ds, over).inner
    assert vel.slip_sigma == 0.02 and vel.slip_velocity_sigma == 0.3
    assert vel.velocity_sigma == matched_velocity_sigma(
        ds.meta["config"]["slip_speed"], 0.3, CONTACT_SIGMA, 0.02)
    assert vel.velocity_sigma != matched_velocity_sigma(
        ds.meta["config"]["slip_speed"], SLIP_VELOCITY_SIGMA, CONTACT_SIGMA, SLIP_SIGMA)
    assert make_estimator("fls-contact-huber", ds, over).slip_sigma is None
    # a crossover above the labels' speed: a larger stuck velocity sigma, the same modes
    raised = make_estimator("fls-slip-modes-vel-cp-every-centred-matched", ds,
                            {**over, "crossover_speed": 0.06}).inner
    assert raised.velocity_sigma == matched_velocity_sigma(0.06, 0.3, CONTACT_SIGMA, 0.02)
    assert raised.velocity_sigma > vel.velocity_sigma and raised.slip_sigma == 0.02
    for bad in ({"slip_sigma": CONTACT_SIGMA}, {"slip_velocity_sigma": 0.04},
                {"slip_sigma": float("nan")}, {"crossover_speed": 0.5},
                {"crossover_speed": 0.0}, {"crossover_speed": True}):
        with pytest.raises(InvalidParameterError) as e:
            slip_modes(bad, 0.05)
        assert e.value.field == next(iter(bad))
    for bad in ("slip_sigma=0.005", "slip_speed=0.1", "slip_sigma=0.02:0.03"):
        assert main(["bench", "legged-slip", "--runs", "1", "--slip-model", bad,
                     "--out", str(tmp_path / "x")]) == 2
        assert "InvalidParameterError" in capsys.readouterr().err
    assert not (tmp_path / "x" / "summary.json").exists()
    for bad in ({"slip_sigma": True}, {"sigma": 0.02}):
        with pytest.raises(InvalidParameterError):
            slip_modes(bad, 0.05)


def test_slip_model_reaches_every_run_and_its_store_key(tmp_path, monkeypatch):
    """``main`` hands ``--slip-model`` to every task and into the store key, and leaves the
    key as before when the option is not given."""
    import legfg.bench.sweep as sweep

    seen = {}

    class Stop(Exception):
        pass

    def fake(args, store, fn, tasks, payloads, suite):
        seen["fn"], seen["payloads"] = fn, payloads
        raise Stop

    monkeypatch.setattr(sweep, "run_suite_tasks", fake)
    for extra, slip in (([], None), (["--slip-model", "slip_sigma=0.02"],
                                     {"slip_sigma": 0.02})):
        with pytest.raises(Stop):
            main(["bench", "legged-slip", "--runs", "1", "--estimators", "fls-slip-modes",
                  *extra, "--out", str(tmp_path / "s")])
        assert seen["fn"].keywords["slip"] == slip
        assert all(p.get("slip_model") == slip for p in seen["payloads"])
        assert all(("slip_model" in p) == bool(slip) for p in seen["payloads"])


def test_a_run_that_falls_is_left_out(tmp_path, monkeypatch):
    """A robot that falls (the simulator's SimulationError) on one gait and ground is
    stored and named, the other cells are evaluated; every run fallen is a typed error."""
    import legfg.problems.quadruped as quad
    from legfg.errors import SimulationError

    real = quad.load

    def load(cfg, seed, i=0, use_cache=True):
        if cfg.gait == "bound" and cfg.patches:
            raise SimulationError("the robot tipped over at t = 1.000 s")
        return real(cfg, seed, i, use_cache)

    monkeypatch.setattr(quad, "load", load)
    args = ["bench", "legged-slip", "--runs", "1", "--workers", "1", "--quiet",
            "--scenario", "duration=3", "--estimators", "fls-contact", "--out",
            str(tmp_path)]
    assert main(args) == 0
    out = json.loads((tmp_path / "summary.json").read_text())
    assert {(r["gait"], r["ground"]) for r in out["rows"]} == {
        ("trot", "dry"), ("trot", "patches"), ("bound", "dry")}
    assert out["info"]["infeasible_runs"] == [{"gait": "bound", "ground": "patches", "run": 0}]
    md = (tmp_path / "legged-slip.md").read_text()
    assert "**1 of 4 runs left out**" in md
    assert "bound on patches, run 0 of seed 0: the robot tipped over" in md
    runs = pd.read_parquet(tmp_path / "runs.parquet")
    assert runs.infeasible.sum() == 1
    assert main(["plot", str(tmp_path)]) == 0  # the figures from the store alone

    def fall(cfg, seed, i=0, use_cache=True):
        raise SimulationError("the robot tipped over at t = 1.000 s")

    monkeypatch.setattr(quad, "load", fall)
    assert main([*args[:-1], str(tmp_path / "all")]) == 2
