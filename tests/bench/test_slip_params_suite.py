"""The ``slip-params`` suite on a tiny size: every setting x estimator, the summary's
fields, the per-stride table, and a rerun read back from the store."""

import json

import pandas as pd

from legfg.bench.slip_params import ESTIMATORS, SETTINGS, _steps_to
from legfg.cli import main

TINY = ["bench", "slip-params", "--runs", "1", "--seed", "5", "--scenario", "n_strides=3",
        "--scenario", "k=120", "--scenario", "freq_hz=100", "--workers", "1", "--quiet"]


def test_slip_params_suite_writes_every_setting_and_reuses_the_store(tmp_path, capsys):
    assert main([*TINY, "--out", str(tmp_path)]) == 0
    rows = json.loads((tmp_path / "summary.json").read_text())["rows"]
    assert {(r["setting"], r["estimator"]) for r in rows} == {
        (s, e) for s in SETTINGS for e in ESTIMATORS}
    for r in rows:
        assert {"estimator", "k_err_pct", "d_err_pct", "apex_err_pct", "steps_to_1pct"} <= set(r)
    by = {(r["setting"], r["estimator"]): r for r in rows}
    # no identification: the nominal leg stays 20 % off
    assert abs(by["constant-OSM", "ekf-nominal"]["k_err_pct"] - 20.0) < 1e-9
    # the smoother with full-state readings moves well toward the true leg in 3 strides
    assert by["constant-OSM", "fls"]["k_err_pct"] < 10.0
    runs = pd.read_parquet(tmp_path / "runs.parquet")
    assert set(runs.stride[runs.stride >= 0]) <= {0, 1, 2}
    assert (tmp_path / "k_error_vs_stride.png").exists()
    md = (tmp_path / "slip-params.md").read_text()
    assert "seed 002" in md and "With 3 strides per run, `at 5` is at stride 2, the last." in md
    capsys.readouterr()
    assert main([*TINY, "--out", str(tmp_path)]) == 0
    assert "0 task(s) computed, 1 reused" in capsys.readouterr().err
    # a scenario with no design gait beside it is left out and named, not a failure
    from legfg.bench.slip_params import write_report

    bad = pd.DataFrame([{"run": 7, "setting": s, "estimator": e, "stride": -1,
                         "fell": False, "failed": False, "infeasible": True,
                         "error": "design gait: no stance sample"}
                        for s in SETTINGS for e in ESTIMATORS])
    info = json.loads((tmp_path / "summary.json").read_text())["info"]
    text = write_report(tmp_path / "mixed", pd.concat([runs, bad]), info, plots=False)
    assert "Left out: 1 scenario(s) with no gait for the nominal leg" in text
    assert "run 7: design gait: no stance sample" in text
    mixed = json.loads((tmp_path / "mixed" / "summary.json").read_text())
    assert mixed["rows"] == rows and mixed["info"]["infeasible_runs"] == {
        "7": "design gait: no stance sample"}


def test_steps_to_tolerance():
    assert _steps_to([5.0, 2.0, 0.5, 0.2], 1.0) == 2
    assert _steps_to([0.5, 2.0, 0.5, 0.2], 1.0) == 2
    assert _steps_to([0.5, 0.5], 1.0) == 0
    assert _steps_to([0.5, 3.0], 1.0) == float("inf")


def test_fixed_leg_design_noise_covers_a_leg_off_by_the_spread():
    """The fixed-leg estimators' Q: the nominal model's errors on gaits of legs 20 % off
    are far larger than on the nominal gait alone (the exact-bottom RK4's ~1e-7), so a
    filter that cannot move its leg does not trust it blindly; the spread 0 is the
    nominal calibration itself."""
    import numpy as np

    from legfg.bench.slip_params import FIXED_LEG_SPREAD, design_noise
    from legfg.problems.slip_params import SlipParamsConfig

    cfg = SlipParamsConfig(k=90.0, zeta=0.1, freq_hz=150.0)
    q0 = design_noise(cfg, "RK4", 3)
    np.testing.assert_array_equal(q0, design_noise(cfg, "RK4", 3, 0.0))
    q1 = design_noise(cfg, "RK4", 3, FIXED_LEG_SPREAD)
    assert (np.diag(q1) > 100 * np.diag(q0)).all()


def test_a_setting_that_over_damps_the_leg_names_the_field_a_user_can_change():
    """step-OSM raises the damping by 30 % at mid-run: with zeta 0.85 that over-damps the
    leg.  The error names the setting and zeta, not step_c, which the setting owns (the
    command line refuses it)."""
    import pytest

    from legfg import InvalidParameterError
    from legfg.bench.slip_params import check_settings
    from legfg.problems.slip_params import SlipParamsConfig

    with pytest.raises(InvalidParameterError, match="setting 'step-OSM'") as e:
        check_settings([SlipParamsConfig(zeta=0.85, miscal_c=0.0)])
    assert e.value.field == "zeta"
    check_settings([SlipParamsConfig(zeta=0.1)])
