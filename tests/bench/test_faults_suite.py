"""The ``faults`` suite on a tiny size: every cell of the matrix for every estimator, the
summary's fields, and a rerun that reads everything back from the store."""

import json

from legfg.bench.faults import MATRIX
from legfg.cli import main

TINY = ["bench", "faults", "--runs", "1", "--seed", "3", "--scenario", "n_steps=3",
        "--scenario", "freq_hz=100:120", "--workers", "1", "--quiet"]


def test_faults_suite_writes_the_matrix_and_reuses_the_store(tmp_path, capsys):
    assert main([*TINY, "--out", str(tmp_path)]) == 0
    rows = json.loads((tmp_path / "summary.json").read_text())["rows"]
    cells = {(r["fault"], r["severity"]) for r in rows}
    assert cells == {("clean", ""), *MATRIX}
    estimators = {r["estimator"] for r in rows}
    assert estimators == {"ekf-AAM", "ekf-AAM-gated", "ekf-CAM", "fls-online", "fls-smoothed",
                          "fls-huber-online", "fls-huber-smoothed", "ekf-aug", "ekf-aug-gated",
                          "law-aam",
                          "fls-params-huber-online", "fls-params-huber-smoothed"}
    for r in rows:
        assert {"fault", "severity", "estimator", "completed_pct", "nonfinite_pct",
                "recoveries_mean", "metric_ratio"} <= set(r)
        assert r["completed_pct"] == 100.0 and r["nonfinite_pct"] == 0.0
    clean = [r for r in rows if r["fault"] == "clean"]
    assert all(r["metric_ratio"] == 1.0 for r in clean)
    md = (tmp_path / "faults.md").read_text()
    assert "legfg bench faults" in md and "missed touchdown" in md
    capsys.readouterr()
    assert main([*TINY, "--out", str(tmp_path)]) == 0
    assert "0 task(s) computed, 1 reused" in capsys.readouterr().err
    assert main(["table", str(tmp_path)]) == 0
