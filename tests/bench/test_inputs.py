"""The suites' command-line inputs and summaries at their edges: every bad value a typed
error naming its field (never a traceback), no run dropped from a table for lying outside
Table I's bands, and summary.json strict JSON: an undefined figure (NaN) is null and an
infinity ("never") the number ``1e999``, never the ``NaN``/``Infinity`` tokens."""

import json
import math

import numpy as np
import pandas as pd
import pytest

from legfg.bench.slip_table1 import RHODOT_BANDS, band_tables, bands, freq_bands, parse_overrides
from legfg.bench.store import summary_json
from legfg.cli import main
from legfg.errors import InvalidParameterError
from legfg.problems.quadruped import QuadrupedConfig
from legfg.problems.wheeled import WheeledConfig


def test_tuple_bool_and_optional_fields_parse():
    o = parse_overrides(["patches=0.15:0.35:0.05,0.6:0.8:0.1", "pushes=6:0:0.5:0:0.2"],
                        QuadrupedConfig)
    assert o == {"patches": ((0.15, 0.35, 0.05), (0.6, 0.8, 0.1)),
                 "pushes": ((6, 0, 0.5, 0, 0.2),)}
    cfg = QuadrupedConfig(**o)  # the config takes them as parsed (the foot an int)
    assert cfg.patches == ((0.15, 0.35, 0.05), (0.6, 0.8, 0.1))
    assert cfg.pushes == ((6.0, 0, 0.5, 0.0, 0.2),)
    assert parse_overrides(["patches="], QuadrupedConfig) == {"patches": ()}
    assert parse_overrides(["clockwise=true"], WheeledConfig) == {"clockwise": True}
    assert parse_overrides(["clockwise=0"], WheeledConfig) == {"clockwise": False}
    assert parse_overrides(["sample_phase=none"]) == {"sample_phase": None}


@pytest.mark.parametrize("item, cls, field, message", [
    ("regions=1", WheeledConfig, "regions", "set it from Python"),  # an object
    ("transition=0.9", None, "transition", "set it from Python"),  # a bare tuple
    ("clockwise=maybe", WheeledConfig, "clockwise", "expected true or false"),
    ("patches=a:b:c", QuadrupedConfig, "patches", "could not convert"),
    ("k=abc", None, "k", "could not convert"),
])
def test_unparseable_values_are_typed_errors(item, cls, field, message):
    from legfg.smoothers.wheeled import SlipModeModel

    with pytest.raises(InvalidParameterError) as e:
        parse_overrides([item], cls or (SlipModeModel if field == "transition" else None))
    assert e.value.field == field and message in str(e.value)


def test_refused_fields_are_refused_before_their_value_is_read():
    with pytest.raises(InvalidParameterError) as e:
        parse_overrides(["clockwise=maybe"], WheeledConfig, {"clockwise": "set by the suite"})
    assert "set by the suite" in str(e.value)


def test_every_config_field_is_readable_or_refused():
    """Each field of every class a suite parses from the command line has a kind the
    parser reads; only the object fields are refused (a new annotation style must not
    make a field unreadable)."""
    from dataclasses import fields

    from legfg.bench.legged_slip import SlipModes
    from legfg.bench.slip_table1 import field_kind
    from legfg.problems.slip_hopper import SlipHopperConfig
    from legfg.problems.slip_params import SlipParamsConfig
    from legfg.smoothers.wheeled import SlipModeModel

    other = set()
    for cls in (SlipHopperConfig, SlipParamsConfig, QuadrupedConfig, WheeledConfig,
                SlipModes, SlipModeModel):
        for f in fields(cls):
            kind, _ = field_kind(cls, f.name)
            assert kind in ("bool", "str", "int", "float", "tuples", "other")
            if kind == "other":
                other.add((cls.__name__, f.name))
    assert other == {("WheeledConfig", "regions"), ("SlipModeModel", "transition")}
    assert field_kind(QuadrupedConfig, "patches") == ("tuples", False)
    assert field_kind(SlipHopperConfig, "sample_phase") == ("float", True)


@pytest.mark.parametrize("fields, field", [
    ({"patches": 0.1}, "patches"), ({"pushes": 1}, "pushes"), ({"patches": "ab"}, "patches"),
    ({"patches": ((0.1,),)}, "patches"),
])
def test_quadruped_tuple_fields_reject_non_sequences(fields, field):
    with pytest.raises(InvalidParameterError) as e:
        QuadrupedConfig(**fields)
    assert e.value.field == field


def test_wheeled_regions_reject_a_number():
    with pytest.raises(InvalidParameterError) as e:
        WheeledConfig(regions=1)
    assert e.value.field == "regions"


@pytest.mark.parametrize("argv, message", [
    (["wheeled-slip", "--scenario", "layout=B"], "layouts A and B"),
    (["wheeled-slip", "--scenario", "clockwise=1"], "layouts A and B"),
    (["wheeled-slip", "--scenario", "regions=1"], "set it from Python"),
    (["legged-slip", "--scenario", "patches=0.1"], "patch 0 must be"),
    (["slip-lag", "--lags", "abc"], "'abc'"),
    (["slip-lag", "--lags", "0.5,-1"], "'-1'"),
    (["slip-lag", "--lags", ""], "''"),
    (["slip-lag", "--lags", "1,1.0"], "twice"),
    (["quadruped-odometry", "--scenario", "patches=0.1"], "patch 0 must be"),
    # a setting's own overrides make the scenario invalid: the setting and field named
    (["slip-params", "--scenario", "apex_z=1.05"],
     "[parameter 'goal_amp_z'] setting 'sinusoid-OSM' (it sets goal_amp_z=0.05"),
    # the nominal leg (20 % off) over-damped: named by the field the user set
    (["slip-params", "--scenario", "zeta=0.9", "--scenario", "k=25"],
     "[parameter 'zeta'] the nominal leg"),
    # a field a setting owns (it was applied to every setting, or replaced in its own)
    (["slip-params", "--scenario", "step_stride=2"], "set by the suite's setting 'step-OSM'"),
    (["slip-params", "--scenario", "goal_period=3"], "setting 'sinusoid-OSM'"),
    # an option the suite does not read was silently ignored
    (["slip-lag", "--q-scale", "5"], "suite 'slip-lag' does not read --q-scale"),
    (["faults", "--pairs", "CAM-RSM"], "suite 'faults' does not read --pairs"),
    (["quadruped-odometry", "--no-long"], "does not read --no-long"),
    (["legged-slip", "--no-cache"], "does not read --no-cache"),
    # numeric options out of range (a numpy traceback, a clamp, or an unnamed error)
    (["slip-table1", "--seed", "-1"], "--seed must be >= 0"),
    (["slip-table1", "--chunk", "0"], "--chunk must be >= 1"),
    (["sweep-scaling", "--repeat", "0"], "--repeat must be >= 1"),
    (["slip-table1", "--q-scale", "0"], "[parameter 'q_scale'] --q-scale must be"),
    (["slip-table1", "--lag-strides", "-1"], "[parameter 'lag_strides']"),
    # a field given twice (the last won) and a reversed range
    (["slip-table1", "--scenario", "k=50", "--scenario", "k=60"], "given twice"),
    (["slip-table1", "--scenario", "freq_hz=100:50"], "LO <= HI"),
    (["wheeled-slip", "--scenario", "enc_hz=200"], "raise sim_hz with them"),
    # a numpy out-of-memory traceback (2.9 TiB) before
    (["legged-slip", "--scenario", "duration=1e9"], "at most 3600 s of simulation"),
    # a 50 Hz gait sampled at 50 Hz: accepted, then minutes of simulation
    (["legged-slip", "--scenario", "freq=50"], "must be below joint_hz / 2"),
    (["sweep-scaling", "--workers", "1"], "does not read --workers"),
    # a push after the run's end was silently left out
    (["legged-slip", "--scenario", "duration=1", "--scenario", "pushes=6:0:0.5:0:0.3"],
     "push 0 starts at t = 6 s, after the run"),
])
def test_cli_refuses_bad_inputs_before_work(argv, message, tmp_path, capsys):
    assert main(["bench", *argv, "--runs", "1", "--workers", "1", "--out",
                 str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()  # refused before any output


def test_bands_keep_runs_outside_table1():
    f = freq_bands(pd.Series([60.0, 100.0, 249.9, 250.0, 999.0, 1000.0, 2000.0]))
    assert list(f) == ["<100", "100-250", "100-250", "250-550", "550-1000", ">=1000", ">=1000"]
    e = bands(pd.Series([0.0, 4.9, 20.0, 55.0]), RHODOT_BANDS, "<0", ">=20")
    assert list(e) == ["0-5", "0-5", "15-20", ">=20"]
    # a sweep at 60 Hz with 50 % errors: its runs are in the tables, not dropped
    df = pd.DataFrame({"motion": "AAM", "sensor": "RSM", "estimator": "ekf", "finite": True,
                       "converged": True, "freq_hz": [60.0, 70.0], "rhodot_err": 0.5,
                       "es": [1.0, 3.0]})
    text = band_tables(df)
    assert "| <100 |" in text and "| >=20 |" in text
    assert "| AAM | RSM | ekf | 2.00 |" in text


def test_summary_json_is_strict_json():
    text = summary_json({"rows": [{"es_std": float("nan"), "steps": math.inf,
                                   "x": np.float64("nan"), "n": np.int64(3),
                                   "low": -np.float64("inf"), "label": "Infinity",
                                   "per_foot": [1.0, float("nan"), math.inf]}]}, indent=2)
    rows = json.loads(text)["rows"]
    assert rows == [{"es_std": None, "steps": math.inf, "x": None, "n": 3,
                     "low": -math.inf, "label": "Infinity",
                     "per_foot": [1.0, None, math.inf]}]
    # A strict parser (RFC 8259, as JavaScript's and jq's) reads it: no NaN/Infinity token.
    def refuse(token):
        raise ValueError(token)

    strict = json.loads(text, parse_constant=refuse)
    assert strict["rows"][0]["steps"] == math.inf
    assert "NaN" not in text and text.count("Infinity") == 1  # only the string


def test_legged_slip_figures_over_no_sample_are_null():
    from legfg.bench.legged_slip import _mean, _pct

    assert _pct(0, 0) is None and _pct(1, 4) == 25.0
    assert _mean(pd.Series([np.nan, np.nan])) is None
    assert _mean(pd.Series([np.nan, 2.0, 4.0])) == 3.0


def test_slip_lag_below_100_hz_has_its_rows(tmp_path):
    """A sweep outside Table I's rates (here 50-60 Hz) reports its runs in a band of their
    own (it wrote an empty table before)."""
    assert main(["bench", "slip-lag", "--runs", "1", "--workers", "1", "--no-anchor",
                 "--quiet", "--lags", "1", "--scenario", "freq_hz=50:60", "--scenario",
                 "n_steps=3", "--out", str(tmp_path)]) == 0
    rows = json.loads((tmp_path / "summary.json").read_text())["rows"]
    assert [(r["lag_strides"], r["freq_band_hz"], r["runs"]) for r in rows] == [(1.0, "<100", 1)]
    assert "| <100 |" in (tmp_path / "slip-lag.md").read_text()


def test_slip_lag_goes_on_past_a_failed_ekf(tmp_path, monkeypatch):
    """At 10-20 Hz the single-run EKF used to raise at a liftoff after its own failed
    touchdown, aborting the sweep; it absorbs that liftoff now (so the first sweep has no
    failed EKF), and an EKF failure of any other kind leaves that run's EKF columns out
    instead of aborting (the second, with an EKF made to fail)."""
    import legfg.bench.slip_lag as sl
    from legfg.errors import EstimatorFailure

    args = ["bench", "slip-lag", "--runs", "2", "--workers", "1", "--no-anchor", "--quiet",
            "--lags", "1", "--pairs", "CAM-OSM", "--scenario", "freq_hz=10:20"]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    rows = json.loads((tmp_path / "a" / "summary.json").read_text())["rows"]
    assert sum(r["runs"] for r in rows) == 2 and all(r["ekf_failed_runs"] == 0 for r in rows)

    class Failing(sl.SlipEKF):
        def step(self, frame):
            if frame.index == 5:
                raise EstimatorFailure("made to fail")
            return super().step(frame)

    monkeypatch.setattr(sl, "SlipEKF", Failing)
    assert main([*args, "--out", str(tmp_path / "b"), "--no-cache"]) == 0
    rows = json.loads((tmp_path / "b" / "summary.json").read_text())["rows"]
    assert sum(r["ekf_failed_runs"] for r in rows) == 2
    assert all(r["es_ekf_mean"] is None and r["es_online_mean"] is not None for r in rows)
    runs = pd.read_parquet(tmp_path / "b" / "runs.parquet")
    assert runs.ekf_error.str.contains("made to fail").all()
    assert "The EKF failed on 2 run-lag row(s)" in (tmp_path / "b" / "slip-lag.md").read_text()


def test_table1_with_one_run_has_no_spread():
    from legfg.bench.slip_table1 import markdown_table

    row = {"motion": "AAM", "sensor": "ESMt", "estimator": "ekf", "runs": 1, "es_mean": 2.0,
           "es_std": float("nan"), "paper_es_mean": 3.83, "paper_es_std": 1.96,
           "es_after_first_stride_mean": 2.0, "nll_mean": -5.0, "paper_nll_mean": 6.43,
           "converged_pct": 100.0, "paper_converged_pct": 99.97,
           "converged_final_only_pct": 100.0, "converged_per_stride_pct": 100.0,
           "es_rel_diff_pct": -48.0}
    line = markdown_table([row]).splitlines()[-1]
    assert "| n/a (1.96) |" in line and "nan" not in line


def test_figure_bins_cover_runs_outside_table1():
    from legfg.bench.slip_table1 import _cover

    edges = np.array([100.0, 175.0, 250.0])
    assert list(_cover(edges, [60.0, 120.0])) == [60.0, 100.0, 175.0, 250.0]
    out = _cover(edges, [120.0, 300.0])
    assert list(out[:3]) == [100.0, 175.0, 250.0] and 300.0 < out[3] < 300.001
    assert list(_cover(edges, [120.0, 200.0, np.nan])) == [100.0, 175.0, 250.0]
    # every value falls in a bin of its own range (np.digitize, as the figures bin)
    v = np.array([60.0, 120.0, 300.0])
    b = np.digitize(v, _cover(edges, v)) - 1
    assert list(b) == [0, 1, 3]


def test_an_infeasible_scenario_names_its_run():
    from legfg.bench.slip_table1 import load_dataset, scenarios
    from legfg.errors import SimulationError

    cfg = scenarios(1, 0, {"k": 10.0, "c": 6.0, "apex_ydot": 3.0})[0]
    with pytest.raises(SimulationError, match=r"run 0 of seed 0 \(k=10, c=6, .*apex_ydot=3"):
        load_dataset(cfg, 0, 0, use_cache=False)


@pytest.mark.parametrize("argv", [
    ["legged-slip", "--scenario", "friction=0.5:1.0"],
    ["wheeled-slip", "--scenario", "speed=0.2:0.4"],
    ["wheeled-slip", "--slip-model", "slip_v=0.1:0.3"],
    ["quadruped-odometry", "--scenario", "freq=1:2"],
])
def test_suites_that_draw_nothing_refuse_a_range(argv, tmp_path, capsys):
    assert main(["bench", *argv, "--runs", "1", "--workers", "1", "--out",
                 str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "draws no field from a range" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()
    # the SLIP suites do draw them
    assert parse_overrides(["freq_hz=50:60"]) == {"freq_hz": (50.0, 60.0)}


#: runs 0 and 1 of seed 0 have no deadbeat gait (apex_ydot 3 with these legs), 2 and 3 do
MIXED = ["--scenario", "k=10:40", "--scenario", "apex_ydot=3", "--scenario", "c=0:6",
         "--scenario", "freq_hz=100"]


def test_an_infeasible_run_is_left_out_not_fatal(tmp_path, capsys):
    """slip-table1: the runs with no gait are stored, named in the report and left out of
    every figure; the others are evaluated; a second command recomputes nothing; a sweep
    of infeasible runs only is a typed error, its results stored all the same."""
    out = tmp_path / "t1"
    argv = ["bench", "slip-table1", "--runs", "4", "--workers", "1", "--no-anchor",
            "--quiet", "--estimators", "ekf,fls", "--pairs", "AAM-ESMt", *MIXED,
            "--out", str(out)]
    assert main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert {r["estimator"] for r in summary} == {"ekf", "fls-online", "fls-smoothed"}
    assert all(r["runs"] == 2 and r["runs_infeasible"] == 2 for r in summary)
    assert all(math.isfinite(r["es_mean"]) for r in summary)
    # the bool columns stay bool beside the infeasible rows' missing fields
    assert all(r["nonfinite_runs"] == 0 for r in summary)
    md = (out / "table1.md").read_text()
    assert "**2 of 4 runs left out**" in md and "run 1 of seed 0 (k=23.48" in md
    df = pd.read_parquet(out / "runs.parquet")
    assert df.infeasible.dtype == bool
    assert sorted(df[df.infeasible].run.unique()) == [0, 1]
    assert sorted(df[~df.infeasible].run.unique()) == [2, 3]
    assert json.loads((out / "speed.json").read_text())["infeasible_runs"] == [0, 1]
    capsys.readouterr()
    assert main(argv) == 0  # resumed: nothing simulated again, the infeasible runs included
    assert "0 of 8 run x pair x estimator results computed" in capsys.readouterr().out
    assert main(["table", str(out)]) == 0 and main(["plot", str(out)]) == 0
    assert json.loads((out / "summary.json").read_text()) == summary
    argv[3] = "2"  # runs 0-1 only
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "SimulationError: every run of the sweep (2) is infeasible" in err
    assert "Traceback" not in err


def test_slip_lag_and_faults_leave_an_infeasible_run_out(tmp_path):
    from legfg.bench import faults
    from legfg.bench.slip_table1 import parse_overrides, scenarios

    assert main(["bench", "slip-lag", "--runs", "3", "--workers", "1", "--no-anchor",
                 "--quiet", "--lags", "1", *MIXED, "--out", str(tmp_path / "lag")]) == 0
    rows = json.loads((tmp_path / "lag" / "summary.json").read_text())["rows"]
    assert [(r["runs"], r["runs_infeasible"]) for r in rows] == [(1, 2)]
    assert "**2 of 3 runs left out**" in (tmp_path / "lag" / "slip-lag.md").read_text()
    # the fault matrix (a run's 40-odd cells take a minute: the report from made-up rows)
    cfg = scenarios(1, 0, parse_overrides(MIXED[1::2]))[0]
    bad = faults.evaluate_run(0, cfg, 0, use_cache=False)
    assert len(bad) == 1 and bad[0]["infeasible"] and "run 0 of seed 0" in bad[0][
        "infeasible_error"]
    good = [{"run": 2, "fault": f, "severity": "", "estimator": "ekf", "freq_hz": 100.0,
             "problems": 0, "completed": True, "nonfinite": False, "es": es, "recoveries": 0,
             "skipped": 0, "synthetic": 0, "gated": 0, "error": ""}
            for f, es in (("clean", 2.0), ("NaN samples", 3.0))]
    info = {"command": "test", "wall_s": 1.0, "workers": 1, "runs": 2, "scenario": {}}
    text = faults.write_report(tmp_path / "f", pd.DataFrame(bad + good), info)
    assert "**1 of 2 runs left out**" in text
    s = json.loads((tmp_path / "f" / "summary.json").read_text())
    assert s["info"]["infeasible_runs"] == [0]
    assert [(r["fault"], r["runs"], r["metric_ratio"]) for r in s["rows"]] == [
        ("clean", 1, 1.0), ("NaN samples", 1, 1.5)]


def test_a_one_stride_run_has_no_after_first_stride_error(tmp_path):
    """n_steps=1 passes the config check; its runs have no sample after the first stride,
    so that figure is undefined (null, "n/a"), not a failed sweep."""
    out = tmp_path / "one"
    assert main(["bench", "slip-table1", "--runs", "1", "--workers", "1", "--no-anchor",
                 "--quiet", "--pairs", "AAM-ESM", "--scenario", "n_steps=1", "--scenario",
                 "freq_hz=100", "--out", str(out)]) == 0
    row, = json.loads((out / "summary.json").read_text())
    assert row["es_after_first_stride_mean"] is None and math.isfinite(row["es_mean"])
    assert "| n/a |" in (out / "table1.md").read_text()


def test_a_drawn_scenario_the_config_refuses_names_its_run_and_draws():
    """c=20 is valid for a stiff leg only: with k drawn, the error names the run and what
    it drew (more runs used to turn a working command into an unexplained error)."""
    from legfg.bench.slip_table1 import scenarios

    with pytest.raises(InvalidParameterError, match=r"c\^2 < 4k.*\(run \d+ of seed 0, "
                                                    r"drawn k=[0-9.]+"):
        scenarios(10, 0, {"c": 20.0})


def test_slip_params_all_infeasible_is_a_simulation_error(tmp_path, capsys):
    """A scenario with no design gait is infeasible, not an estimator's failure: a sweep
    of such runs only is a typed error (its results stored), as in slip-table1."""
    assert main(["bench", "slip-params", "--runs", "1", "--workers", "1", "--quiet",
                 "--scenario", "freq_hz=1e-3", "--out", str(tmp_path / "sp")]) == 2
    err = capsys.readouterr().err
    assert "SimulationError: every run of the sweep (1) is infeasible" in err
    assert "design gait" in err and "Traceback" not in err
