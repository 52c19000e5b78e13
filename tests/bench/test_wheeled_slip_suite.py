"""The wheeled-slip suite end to end on one run per layout, and its store."""

import json

from legfg.cli import main


def test_wheeled_slip_suite_writes_table4_and_reuses_the_store(tmp_path, capsys,
                                                               monkeypatch):
    from legfg.bench import wheeled_slip

    monkeypatch.setattr(wheeled_slip, "LONG_LAPS", 2)  # the timing run, short
    args = ["bench", "wheeled-slip", "--runs", "1", "--workers", "1", "--quiet",
            "--scenario", "side=1.5", "--out", str(tmp_path)]
    assert main(args) == 0
    rows = json.loads((tmp_path / "summary.json").read_text())["rows"]
    assert {(r["layout"], r["estimator"]) for r in rows} == {
        (lay, e) for lay in "AB" for e in ("odometry", "ekf1", "imm", "flaimm",
                                            "fls-slip-online", "fls-slip-smoothed")}
    for r in rows:
        assert {"estimator", "mean_err_m", "median_err_m", "slip_precision", "slip_recall",
                "us_per_step"} <= set(r)
        assert r["points"] == 8 and r["mean_err_m"] >= 0
        if r["estimator"].endswith("-smoothed"):  # no modes or time of its own
            assert r["slip_precision"] is None and r["slip_recall"] is None
            continue
        assert r["us_per_step"] > 0
        assert 0 <= r["slip_precision"] <= 1 and 0 <= r["slip_recall"] <= 1
    odo = {r["layout"]: r for r in rows if r["estimator"] == "odometry"}
    assert all(o["slip_recall"] == 0 for o in odo.values())  # it never calls slip
    assert (tmp_path / "mode_probabilities.png").exists()
    assert len(list((tmp_path / "store" / "artifacts").glob("fis-*.pkl"))) == 1
    capsys.readouterr()
    assert main(args) == 0  # the same command again: every task read from the store
    assert "0 task(s) computed, 3 reused" in capsys.readouterr().err
    md = (tmp_path / "wheeled-slip.md").read_text()
    assert "long run" in md and "| us/update |" in md
    assert main(["table", str(tmp_path)]) == 0
    # another slip model is another task (the FIS is reused), and the report says so
    capsys.readouterr()
    assert main(args + ["--slip-model", "q_v=0.01", "--no-long"]) == 0
    assert "2 task(s) computed, 0 reused" in capsys.readouterr().err
    assert "slip model {'q_v': 0.01}" in (tmp_path / "wheeled-slip.md").read_text()
    assert len(list((tmp_path / "store" / "artifacts").glob("fis-*.pkl"))) == 1


def test_wheeled_slip_suite_refuses_a_bad_slip_model(tmp_path, capsys):
    for bad, field in (("q_vv=0.01", "slip_model"), ("q_v=-1", "q_v")):
        assert main(["bench", "wheeled-slip", "--runs", "1", "--slip-model", bad,
                     "--out", str(tmp_path)]) != 0
        assert f"InvalidParameterError: [parameter '{field}']" in capsys.readouterr().err
    assert not (tmp_path / "store").exists()  # refused before any work


def test_the_long_run_table_says_n_a_past_the_runs_end():
    import numpy as np
    import pandas as pd

    from legfg.bench.wheeled_slip import long_table

    row = {"layout": "long", "duration_s": 300.0, "frames": 30000}
    for m, v in ((1, 80.0), (5, 90.0), (10, np.nan)):
        row[f"us_per_step_{m}min"], row[f"us_per_step_mean_{m}min"] = v, v + 10
    lines = long_table(pd.DataFrame([row, {**row, "layout": "A"}]))
    assert lines[0] == "" and "(5.0 min" in lines[1]  # a blank line before the section
    assert lines[-1] == "| us/update | 80 (90) | 90 (100) | n/a |"
    assert long_table(pd.DataFrame([{**row, "layout": "A"}])) == []
