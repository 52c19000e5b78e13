"""The quadruped-odometry suite end to end on short runs, its store and its staircase
section."""

import json

import pandas as pd
import pytest

from legfg.cli import main


def test_quadruped_suite_writes_tables_and_reuses_the_store(tmp_path, capsys, monkeypatch):
    from legfg.bench import quadruped_odometry as q

    monkeypatch.setattr(q, "TRAIN_FREQS", (0.75, 1.25))  # a small training set
    monkeypatch.setattr(q, "TRAIN_DURATION", 10.0)
    monkeypatch.setattr(q, "TRAIN_RUNS_PER_CELL", 1)
    monkeypatch.setattr(q, "GROUNDS", ("foil", "linoleum"))
    est = ("ins,ekf-frequency,ekf-multimodal,fls-stride,fls-stride-contact,"
           "fls-stride-contact-between,fls-stride-contact-vel,fls-stride-contact-vel-ob,"
           "ekf-multimodal-2d,fls-stride-2d,fls-stride-vertical,fls-stride-contact-vertical,"
           "fls-stride-2d-vertical,fls-stride-contact-huber-vel,gtsam-invariant-ekf")
    args = ["bench", "quadruped-odometry", "--runs", "1", "--workers", "1", "--quiet",
            "--scenario", "duration=8", "--estimators", est, "--out", str(tmp_path)]
    assert main(args) == 0
    out = json.loads((tmp_path / "summary.json").read_text())
    rows = out["rows"]
    names = {*est.split(",")} - set(q.SMOOTHERS) | {
        f"{s}-{w}" for s in set(q.SMOOTHERS) & {*est.split(",")}
        for w in ("online", "smoothed")}
    assert {(r["ground"], r["estimator"]) for r in rows} == {
        (g, e) for g in ("foil", "linoleum") for e in names}
    for r in rows:
        assert {"ground", "estimator", "mae_m", "mae_pct_distance", "ape_rmse_m"} <= set(r)
        assert r["mae_m"] >= 0 and r["periods"] >= 4
    by = {(r["ground"], r["estimator"]): r for r in rows}
    for g in ("foil", "linoleum"):  # aiding bounds the INS's drift
        assert by[g, "ekf-multimodal"]["mae_m"] < by[g, "ins"]["mae_m"]
        for s in set(q.SMOOTHERS) & set(est.split(",")) - {"fls-stride-contact-vel-ob"}:
            assert by[g, f"{s}-online"]["mae_m"] < by[g, "ins"]["mae_m"]
        # (not the -ob row: where the feet creep, the bias it estimates from them pulls it
        # off -- docs/results/quadruped-odometry.md -- and 6 s of gait give the INS little
        # time to drift)
    # the contact smoother does use the packets' footholds; the stride smoother does not
    runs = pd.read_parquet(tmp_path / "runs.parquet").set_index(["ground", "estimator"])
    for g in ("foil", "linoleum"):
        assert json.loads(runs.loc[(g, "fls-stride-contact-online"), "stats"])["contacts"] > 0
        assert json.loads(runs.loc[(g, "fls-stride-online"), "stats"])["contacts"] == 0
        # the rows add the EKF's constraints between their keyframes (the -vertical row,
        # the library default, does not), at the same keyframes
        nhc, plain = (json.loads(runs.loc[(g, f"{e}-online"), "stats"])
                      for e in ("fls-stride", "fls-stride-vertical"))
        assert plain["nhc_between"] == 0 < 2 * nhc["keyframes"] < nhc["nhc_between"]
        assert nhc["keyframes"] == plain["keyframes"]
        assert json.loads(runs.loc[(g, "fls-stride-contact-online"), "stats"])[
            "nhc_between"] > 0
        # the -vel row reads the packets' foot velocities with its slip-mode footholds
        vel = json.loads(runs.loc[(g, "fls-stride-contact-vel-online"), "stats"])
        assert vel["velocities"] == vel["contacts"] > 0
        # ... and so does the Huber row, without slip modes (a stance's first packet has
        # no velocity factor there: the foot is still braking)
        hv = json.loads(runs.loc[(g, "fls-stride-contact-huber-vel-online"), "stats"])
        assert 0 < hv["velocities"] < hv["contacts"]
        assert by[g, "fls-stride-contact-huber-vel-online"]["mae_m"] not in (
            by[g, "fls-stride-contact-online"]["mae_m"],
            by[g, "fls-stride-contact-vel-online"]["mae_m"])
        # the -ob row estimates the odometer's bias (the plain row has no such variable)
        ob = json.loads(runs.loc[(g, "fls-stride-contact-vel-ob-online"), "stats"])
        assert "odometer_bias" not in vel and ob["odometer_bias"] != 0.0
        assert abs(ob["odometer_bias"]) < 0.05 and ob["velocities"] == vel["velocities"]
        assert by[g, "fls-stride-contact-online"]["mae_m"] != by[g, "fls-stride-online"]["mae_m"]
        for e, plain in (("ekf-multimodal-2d", "ekf-multimodal"),
                         ("fls-stride-2d-online", "fls-stride-online"),
                         ("fls-stride-2d-vertical-online", "fls-stride-vertical-online")):
            assert by[g, e]["mae_m"] != by[g, plain]["mae_m"]
            assert by[g, e]["periods"] == by[g, plain]["periods"]
    # the -2d rows read [forward, lateral] with the two odometers' sigmas
    from dataclasses import replace

    from legfg.bench.store import ResultStore
    from legfg.problems.quadruped import load

    store = ResultStore(tmp_path, "quadruped-odometry")
    n_artifacts = len(list((store.dir / "artifacts").iterdir()))
    odos, _ = q._stored_odometers(store, 0, {"duration": 8.0}, increment=True)
    assert len(list((store.dir / "artifacts").iterdir())) == n_artifacts  # the run's own
    ds = load(replace(q.base_config({"duration": 8.0}), ground="foil"), 0, 0)
    for name in ("ekf-multimodal-2d", "fls-stride-2d", "fls-stride-2d-vertical"):
        est = q.make_estimator(name, ds, odos)
        assert est.lateral_sigma == odos["multimodal-lateral"].validation_rmse_
        assert est.stride_sigma == odos["multimodal-forward"].validation_rmse_
        assert est.odometer.lateral.odometer is odos["multimodal-lateral"]
        # ... and with contact_between every packet's (5x as many at the same keyframes)
        st = {e: json.loads(runs.loc[(g, f"{e}-online"), "stats"])
              for e in ("fls-stride-contact", "fls-stride-contact-between")}
        ratio = st["fls-stride-contact-between"]["contacts"] / st["fls-stride-contact"]["contacts"]
        assert 4.5 < ratio < 5.5
        assert st["fls-stride-contact-between"]["keyframes"] == st["fls-stride-contact"][
            "keyframes"]
    stairs = {r["estimator"]: r for r in out["staircase"]}
    assert set(stairs) == set(q.STAIRCASE)
    for r in stairs.values():  # every estimator climbs the stairs (about 5 m up)
        assert 4.0 < r["final_xyz"][2] < 6.0 and r["spread_top_floor_m"] < 0.1
    assert (tmp_path / "trajectories.png").exists() and (tmp_path / "stride_lengths.png").exists()
    capsys.readouterr()
    assert main(args) == 0  # the same command again: every task read from the store
    assert "0 task(s) computed, 3 reused" in capsys.readouterr().err
    report = (tmp_path / "quadruped-odometry.md").read_text()
    assert "staircase" in report and "| multimodal-forward | multimodal-lateral |" in report
    assert "Track length (mean over the test runs" in report and "do not read" not in report
    # the constraints' sigmas are the training runs' truth's (stored with the odometers),
    # the report gives them, and every row that applies the constraints ran with them
    from legfg.filters.ins import calibrate_nhc

    sig = q._stored_odometers(store, 0, {"duration": 8.0})[1]["nhc"]
    assert sig == calibrate_nhc(q.training_runs(0, {}))
    assert (f"lateral sigma {sig['nhc_sigma']:.3f} m/s, vertical "
            f"{sig['nhc_vertical_sigma']:.3f} m/s" in report)
    for (g, e), row in runs.iterrows():
        if g == "staircase":
            continue
        st = json.loads(row["stats"])
        # the test frequency (1 Hz) is inside the training ones': every period read
        assert st.get("odometer_out_of_range_periods", 0) == 0
        assert ("odometer_out_of_range_periods" in st) == e.startswith(("ekf-", "fls-"))
        if e == "ins" or e.startswith("gtsam-"):
            assert "nhc_sigma" not in st
            continue
        assert (st["nhc_sigma"], st["nhc_vertical_sigma"]) == (sig["nhc_sigma"],
                                                               sig["nhc_vertical_sigma"])
        if e.startswith("fls-"):
            assert st["nhc_mode"] == ("vertical" if "-vertical-" in e else "full+between")
    assert main(["table", str(tmp_path)]) == 0


def test_a_run_that_falls_is_stored_and_left_out(tmp_path, monkeypatch):
    import legfg.problems.quadruped as quad
    from legfg.bench import quadruped_odometry as q
    from legfg.errors import SimulationError

    def fall(cfg, seed, i=0, use_cache=True):
        raise SimulationError("the robot tipped over at t = 1.000 s")

    monkeypatch.setattr(quad, "load", fall)
    rows = q.evaluate_run("foil", 3, q.base_config({}), 0, {})
    assert rows == [{"ground": "foil", "run": 3, "infeasible": True,
                     "infeasible_error": "foil, run 3 of seed 0: the robot tipped over at "
                                         "t = 1.000 s"}]
    info = {"runs": 1, "command": "test"}
    with pytest.raises(SimulationError, match="every run of the sweep"):
        q.write_report(tmp_path, pd.DataFrame(rows * len(q.GROUNDS)).assign(
            ground=list(q.GROUNDS), run=0), info)
    assert pd.read_parquet(tmp_path / "runs.parquet").infeasible.all()


def test_a_training_run_that_falls_is_left_out(monkeypatch):
    import legfg.problems.quadruped as quad
    from legfg.bench import quadruped_odometry as q
    from legfg.errors import SimulationError

    def load(cfg, seed, i=0, use_cache=True):
        if i == 1:
            raise SimulationError("the robot tipped over at t = 2.000 s")
        return (cfg.ground, cfg.freq, i)

    monkeypatch.setattr(quad, "load", load)
    fallen = []
    runs = q.training_runs(0, {}, fallen)
    cells = len(q.TRAIN_GROUNDS) * len(q.TRAIN_FREQS) * q.TRAIN_RUNS_PER_CELL
    assert len(runs) == cells - 1 and 1 not in [r[2] for r in runs]
    assert len(fallen) == 1 and fallen[0].startswith("training run 1 (")
    assert "the robot tipped over" in fallen[0]

    def fall(cfg, seed, i=0, use_cache=True):
        raise SimulationError("the robot tipped over at t = 2.000 s")

    monkeypatch.setattr(quad, "load", fall)
    with pytest.raises(SimulationError, match="every odometer training run"):
        q.training_runs(0, {})


def test_the_report_gives_track_lengths_and_flags_an_extrapolated_frequency():
    from legfg.bench import quadruped_odometry as q

    rows = [{"ground": "foil", "estimator": "ekf-multimodal", "length_m": 1.7651},
            {"ground": "foil", "estimator": "ins", "length_m": 1.7651},
            {"ground": "rubber", "estimator": "ins", "length_m": 0.153},
            {"ground": "linoleum", "estimator": "ins", "length_m": None},
            {"ground": "styrofoam", "estimator": "ins", "length_m": float("nan")},
            {"ground": "staircase", "estimator": "ins", "length_m": 9.0}]
    inside = "\n".join(q._scenario_notes(rows, 1.0))
    assert "foil 1.77 m, rubber 0.15 m." in inside
    assert "linoleum" not in inside and "staircase" not in inside and "nan" not in inside
    assert "do not read" not in inside
    lo, hi = min(q.TRAIN_FREQS), max(q.TRAIN_FREQS)
    for f in (lo / 2, hi + 0.25):
        assert (f"The test frequency, {f:g} Hz, is outside the training frequencies' range "
                f"({lo:g}-{hi:g} Hz)") in "\n".join(q._scenario_notes(rows, f))
    for f in (lo, hi, 1.0):  # the ends and a held-out frequency between them
        assert "do not read" not in "\n".join(q._scenario_notes(rows, f))
    # the odometer table names the held-out frequency, or none if it was trained on
    df = pd.DataFrame([{"ground": "foil", "estimator": "odometer-strides",
                        **{f"odo_{k}_{m}_m": 0.01 for k in ("rmse", "bias")
                           for m in q.MODALITIES}}])
    assert "(held out: 0.25 Hz, and two unseen grounds)" in q.odometer_table(df, 0.25)[1]
    assert "(held out: two unseen grounds)" in q.odometer_table(df, q.TRAIN_FREQS[0])[1]
    # ... and the report passes the scenario's frequency to both
    row = {"mae_m": 0.1, "mae_pct_distance": 5.0, "paper_pct": None, "ape_rmse_m": 0.1,
           "rpe_rmse_m": 0.01, "final_err_m": 0.2, "us_per_frame": 100.0,
           "time_ratio_to_gtsam_fixed_lag": None}
    info = {"command": "legfg bench quadruped-odometry", "wall_s": 1.0, "workers": 1,
            "train_s": 1.0, "runs": 1, "odometers": {"multimodal": {"validation_rmse_m": 0.01}},
            "scenario": {"freq": 0.25}}
    md = q.markdown([{**r, **row} for r in rows[:3]], info)
    assert "The test frequency, 0.25 Hz, is outside" in md and "foil 1.77 m" in md
    assert "outside" not in q.markdown([{**r, **row} for r in rows[:3]],
                                       {**info, "scenario": {}})


def test_the_report_warns_where_the_robot_advances_less_than_the_odometer_errs():
    from legfg.bench import quadruped_odometry as q

    # foil: 1.5 m in 30 periods (5 cm each); rubber: 0.3 m in 30 (1 cm each), two runs
    rows = [{"ground": "foil", "estimator": "ins", "length_m": 1.5, "runs": 2, "periods": 60},
            {"ground": "rubber", "estimator": "ins", "length_m": 0.3, "runs": 2,
             "periods": 60}]
    notes = "\n".join(q._scenario_notes(rows, 1.0, odometer_rmse_m=0.003))
    assert "foil 1.50 m (5.0 cm per gait period), rubber 0.30 m (1.0 cm per gait period)" \
        in notes
    assert "**On rubber the robot advances less per gait period than 5 times" in notes
    assert "foil" not in notes.split("**On ")[1]
    # at the ratio's edge: 5 cm is not under 5 x 1 cm, 1 cm is; no odometer, no warning
    assert "**On rubber the" in "\n".join(q._scenario_notes(rows, 1.0, 0.01))
    assert "**On" not in "\n".join(q._scenario_notes(rows, 1.0, 0.0019))
    assert "**On" not in "\n".join(q._scenario_notes(rows, 1.0))
    assert "**On foil, rubber" in "\n".join(q._scenario_notes(rows, 1.0, 0.0101))


def test_a_rows_stats_count_the_odometers_unread_periods():
    from types import SimpleNamespace

    from legfg.bench import quadruped_odometry as q

    odo = SimpleNamespace(stats={"out_of_range_periods": 7, "strides": 0})
    assert q.odometer_counts(SimpleNamespace(odometer=odo)) == {
        "odometer_out_of_range_periods": 7}
    inc = SimpleNamespace(forward=odo, stats={**odo.stats, "unpaired": 0})  # as an
    # IncrementOdometer's: its forward odometer's stats
    assert q.odometer_counts(SimpleNamespace(odometer=inc)) == {
        "odometer_out_of_range_periods": 7}
    assert q.odometer_counts(SimpleNamespace(odometer=None)) == {}
    assert q.odometer_counts(object()) == {}
