"""The suites' command-line inputs and summaries at their edges: every bad value a typed
error naming its field (never a traceback), no run dropped from a table for lying outside
Table I's bands, and summary.json valid JSON where a figure is undefined."""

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


@pytest.mark.parametrize("item, cls, field", [
    ("regions=1", WheeledConfig, "regions"),  # an object: no text gives it
    ("clockwise=maybe", WheeledConfig, "clockwise"),
    ("patches=a:b:c", QuadrupedConfig, "patches"),
    ("k=abc", None, "k"),
])
def test_unparseable_values_are_typed_errors(item, cls, field):
    with pytest.raises(InvalidParameterError) as e:
        parse_overrides([item], cls)
    assert e.value.field == field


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
])
def test_cli_refuses_bad_inputs_before_work(argv, message, tmp_path, capsys):
    assert main(["bench", *argv, "--runs", "1", "--workers", "1", "--out",
                 str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "out" / "summary.json").exists()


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


def test_summary_json_writes_undefined_figures_as_null():
    text = summary_json({"rows": [{"es_std": float("nan"), "steps": math.inf,
                                   "x": np.float64("nan"), "n": np.int64(3),
                                   "per_foot": [1.0, float("nan")]}]})
    rows = json.loads(text)["rows"]
    assert rows == [{"es_std": None, "steps": math.inf, "x": None, "n": 3,
                     "per_foot": [1.0, None]}]
    assert "NaN" not in text


def test_legged_slip_figures_over_no_sample_are_null():
    from legfg.bench.legged_slip import _mean, _pct

    assert _pct(0, 0) is None and _pct(1, 4) == 25.0
    assert _mean(pd.Series([np.nan, np.nan])) is None
    assert _mean(pd.Series([np.nan, 2.0, 4.0])) == 3.0
