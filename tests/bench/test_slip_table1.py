"""The slip-table1 suite end to end on a few runs, and the legfg command line."""

import json

import numpy as np
import pandas as pd
import pytest

from legfg.bench.slip_table1 import PAPER, load_dataset, scenarios
from legfg.cli import main

FIELDS = {"motion", "sensor", "estimator", "runs", "es_mean", "es_std", "nll_mean",
          "converged_pct"}


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    d = tmp_path_factory.mktemp("t1")
    assert main(["bench", "slip-table1", "--runs", "4", "--seed", "3", "--workers", "1",
                 "--out", str(d), "--quiet", "--anchor-runs", "1", "--anchor-batch", "3"]) == 0
    return d


def test_outputs(out):
    summary = json.loads((out / "summary.json").read_text())
    assert [(r["motion"], r["sensor"]) for r in summary] == list(PAPER)
    for r in summary:
        assert FIELDS <= set(r) and r["estimator"] == "ekf" and r["runs"] == 4
    runs = pd.read_parquet(out / "runs.parquet")
    assert len(runs) == 4 * 8 and runs.run.nunique() == 4
    for name in ("table1.md", "fig3_frequency.png", "fig4_cam_vs_aam.png",
                 "fig5_rhodot_error.png", "speed.json"):
        assert (out / name).stat().st_size > 0
    md = (out / "table1.md").read_text()
    assert "legfg bench slip-table1 --runs 4 --seed 3" in md
    speed = json.loads((out / "speed.json").read_text())
    assert speed["anchor_filterpy_steps_per_s"] > 0


def test_same_seed_same_numbers_with_two_workers(out, tmp_path):
    assert main(["bench", "slip-table1", "--runs", "4", "--seed", "3", "--workers", "2",
                 "--chunk", "1", "--out", str(tmp_path), "--quiet", "--no-anchor",
                 "--no-cache"]) == 0
    a = pd.read_parquet(out / "runs.parquet")
    b = pd.read_parquet(tmp_path / "runs.parquet")
    pd.testing.assert_frame_equal(a, b)


def test_cached_dataset_is_identical():
    cfg = scenarios(1, 9)[0]
    a = load_dataset(cfg, 9, 0)
    b = load_dataset(cfg, 9, 0)  # from the cache
    c = load_dataset(cfg, 9, 0, use_cache=False)
    for x in (b, c):
        np.testing.assert_array_equal(a.frames.channels["theta"], x.frames.channels["theta"])
        np.testing.assert_array_equal(a.truth["x"], x.truth["x"])


def test_bad_arguments(capsys):
    assert main(["bench", "slip-table1", "--runs", "0"]) == 2
    assert main(["bench", "slip-table1", "--runs", "2", "--pairs", "AAM-GPS", "--quiet"]) == 2
    assert "AAM-GPS" in capsys.readouterr().err
    assert main(["bench", "no-such-suite"]) == 2
    assert "unknown suite 'no-such-suite'" in capsys.readouterr().err
    assert main(["bench", "slip-table1", "--runs", "2", "--executor", "ray"]) == 2
    assert "unknown executor 'ray'" in capsys.readouterr().err
    assert main(["bench", "slip-table1", "--runs", "2", "--estimators", "ukf"]) == 2
    assert "unknown estimators" in capsys.readouterr().err


def test_scenario_overrides():
    from legfg.bench.slip_table1 import parse_overrides
    from legfg.errors import InvalidParameterError

    o = parse_overrides(["freq_hz=50:80", "event_timing=sample", "n_steps=3", "k=40"])
    assert o == {"freq_hz": (50.0, 80.0), "event_timing": "sample", "n_steps": 3, "k": 40.0}
    cfgs = scenarios(20, 1, o)
    assert all(50 <= c.freq_hz <= 80 and c.k == 40.0 and c.n_steps == 3 for c in cfgs)
    for bad in (["nope=1"], ["k"], ["k=abc"]):
        with pytest.raises(InvalidParameterError):
            parse_overrides(bad)
    with pytest.raises(InvalidParameterError):
        scenarios(3, 1, {"k": -1.0})


def test_smoother_rows_and_paired_comparison(tmp_path):
    assert main(["bench", "slip-table1", "--runs", "2", "--seed", "5", "--workers", "1",
                 "--pairs", "AAM-ESMt", "--estimators", "ekf,fls,fls-affine,fls-trend",
                 "--scenario",
                 "freq_hz=100:120", "--scenario", "n_steps=3", "--out", str(tmp_path),
                 "--quiet", "--no-anchor"]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [r["estimator"] for r in summary] == ["ekf", "fls-online", "fls-smoothed",
                                                 "fls-affine-online", "fls-affine-smoothed",
                                                 "fls-trend-online", "fls-trend-smoothed"]
    for r in summary:
        assert FIELDS <= set(r) and r["runs"] == 2
        # NEES comes with the smoother, for the EKF too, with the 95 % band of 2 runs
        assert r["nees_mean"] > 0 and r["nees_band_lo"] < 4 < r["nees_band_hi"]
    assert 0 <= summary[2]["beats_ekf_pct"] <= 100
    assert 0 <= summary[1]["beats_ekf_first_stride_pct"] <= 100
    assert "mean NEES" in (tmp_path / "table1.md").read_text()
    runs = pd.read_parquet(tmp_path / "runs.parquet")
    assert runs.finite.all()
    sm = runs[runs.estimator == "fls-smoothed"].es.to_numpy()
    ekf = runs[runs.estimator == "ekf"].es.to_numpy()
    assert (sm < ekf).all()  # the lagged estimate is better on these runs
    # the affine and trend variants are also compared run by run with the constant-rate
    # smoother
    for r in summary[3:]:
        kind = r["estimator"].rsplit("-", 1)[1]
        a = runs[runs.estimator == r["estimator"]].sort_values("run").es.to_numpy()
        c = runs[runs.estimator == f"fls-{kind}"].sort_values("run").es.to_numpy()
        assert r["beats_fls_pct"] == pytest.approx(100.0 * np.mean(a < c))
    assert "beats fls (paired)" in (tmp_path / "table1.md").read_text()


def test_slip_lag_takes_one_known_pair(tmp_path, capsys):
    """slip-lag sweeps one pair: a list of them, or an unknown one, is a typed error naming
    the field, reported by the command line with exit status 2 (a second pair used to be
    dropped without a word)."""
    for pairs, why in (("CAM-ESMt,AAM-ESMt", "sweeps one pair"), ("XYZ-ESMt", "unknown")):
        assert main(["bench", "slip-lag", "--runs", "1", "--pairs", pairs, "--out",
                     str(tmp_path), "--quiet", "--no-anchor"]) == 2
        err = capsys.readouterr().err
        assert "InvalidParameterError" in err and "'pairs'" in err and why in err
    assert not (tmp_path / "summary.json").exists()


def test_slip_lag_suite(tmp_path):
    assert main(["bench", "slip-lag", "--runs", "2", "--workers", "1", "--lags", "0.5,1",
                 "--scenario", "freq_hz=100:110", "--scenario", "n_steps=3",
                 "--out", str(tmp_path), "--quiet", "--no-anchor"]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    rows = summary["rows"]
    assert [r["lag_strides"] for r in rows] == [0.5, 1.0]
    for r in rows:
        assert r["es_smoothed_mean"] < r["es_online_mean"] and r["us_per_sample_median"] > 0
    assert "slip-lag (AAM + ESMt)" in (tmp_path / "slip-lag.md").read_text()
    # the NEES columns: each run's mean over its samples, independently recomputed for the
    # EKF, and their average over the runs with the 95 % band of that average
    import legfg
    from legfg.bench.slip_lag import _config
    from legfg.filters import SlipEKF
    from legfg.metrics.slip import nees_band

    df = pd.read_parquet(tmp_path / "runs.parquet")
    cfgs = scenarios(2, 0, {"freq_hz": (100.0, 110.0), "n_steps": 3})
    d = load_dataset(cfgs[1], 0, 1)
    ecfg, prior, _ = _config(d, "AAM", "ESMt")
    res = legfg.run(SlipEKF(ecfg), d, prior)
    s = d.frames.kind_code[res.frame_index] == 0
    E = np.array([e.mean for e in res.estimates])[s] - d.truth["x"]
    P = np.array([e.cov for e in res.estimates])[s]
    own = np.mean([e @ np.linalg.solve(p, e) for e, p in zip(E, P)])
    assert df[df.run == 1].nees_ekf.to_numpy() == pytest.approx(own, rel=1e-9)
    for r in rows:
        g = df[df.lag_strides == r["lag_strides"]]
        assert r["nees_online_mean"] == pytest.approx(g.nees_online.mean())
        assert r["nees_smoothed_mean"] == pytest.approx(g.nees_smoothed.mean())
        assert r["nees_band"] == pytest.approx(list(nees_band(4, 2)))
        assert 0 < r["nees_smoothed_mean"] < 20 and r["nees_ekf_mean"] > 0
    # the runs are in the store: legfg table rebuilds the same summary without recomputing
    before = (tmp_path / "summary.json").read_text()
    (tmp_path / "summary.json").unlink()
    assert main(["table", str(tmp_path)]) == 0
    assert (tmp_path / "summary.json").read_text() == before


def test_band_tables_keep_runs_below_the_table1_bands():
    import pandas as pd

    from legfg.bench.slip_table1 import band_tables

    df = pd.DataFrame({"motion": "AAM", "sensor": "ESMt", "estimator": "ekf",
                       "finite": True, "converged": True, "es": [1.0, 2.0, 3.0],
                       "freq_hz": [60.0, 70.0, 80.0], "rhodot_err": [0.01, 0.07, -0.12]})
    text = band_tables(df)
    # every run below the 100 Hz band: in a band of its own, not dropped
    freq, err = text.split("initial rho_dot error")
    assert "| <100 |" in freq and "| AAM | ESMt | ekf | 2.00 |" in freq
    assert "| AAM | ESMt | ekf | 1.00 | 2.00 | 3.00 |" in err


def test_prior_protocol_draws_the_initial_error_from_the_prior():
    """``paper_prior(draw=)``: theta, theta_dot and rho start at the truth plus the draw
    times their prior sigmas (rho_dot keeps the scenario's one-sigma error), so the NEES of
    the prior itself averages 4 over runs; the paper's prior gives exactly 1."""
    from scipy.stats import chi2

    from legfg.bench.slip_table1 import initial_draws, paper_prior, plant_leg
    from legfg.errors import InvalidParameterError
    from legfg.filters.slip_ekf import calibrate_process_noise
    from legfg.metrics.slip import nees

    cfg = scenarios(1, 4)[0]
    ds = load_dataset(cfg, 4, 0)
    Q = calibrate_process_noise(ds, "AAM", **plant_leg(ds))
    x0 = ds.meta["x0"]
    paper = paper_prior(ds, Q)
    assert nees(paper.mean, paper.cov, x0) == pytest.approx(1.0)
    n = 400
    draws = np.array([initial_draws(4, i) for i in range(n)])
    ne = []
    for z in draws:
        p = paper_prior(ds, Q, z)
        np.testing.assert_array_equal(p.cov, paper.cov)
        assert p.mean[3] == paper.mean[3]
        np.testing.assert_allclose((p.mean[:3] - x0[:3]) / np.sqrt(np.diag(Q)[:3]), z,
                                   atol=1e-8)
        ne.append(nees(p.mean, p.cov, x0))
    # sum of 3 squared standard normals + 1: mean 4, sum over runs chi-square(3n) + n
    lo, hi = chi2.ppf([0.0005, 0.9995], 3 * n)
    assert lo <= np.sum(ne) - n <= hi
    # its own stream: not the scenario's (runs with equal scenarios differ in the draw)
    assert not np.allclose(initial_draws(4, 0), initial_draws(5, 0))
    for bad in ([1.0, 2.0], [np.nan, 0.0, 0.0]):
        with pytest.raises(InvalidParameterError):
            paper_prior(ds, Q, np.array(bad))


def test_prior_protocol_in_the_sweep(tmp_path):
    """``--initial-errors prior`` changes only the priors: other store keys than the
    paper protocol's (whose keys do not name it) in one store, the same datasets, other
    estimates; the EKF and the smoother of a run start from the same drawn prior."""
    from legfg.bench.slip_table1 import unit_payload

    base = {"q_scale": 1.0, "lag_strides": 1.0, "with_nees": True}
    assert "initial_errors" not in unit_payload({**base, "initial_errors": "paper"}, "r",
                                                "AAM", "ESMt", "ekf")
    assert unit_payload({**base, "initial_errors": "prior"}, "r", "AAM", "ESMt",
                        "fls")["initial_errors"] == "prior"
    rows, d = {}, tmp_path / "sweep"  # one store for both protocols
    for proto in ("paper", "prior"):
        assert main(["bench", "slip-table1", "--runs", "2", "--seed", "6", "--workers", "1",
                     "--pairs", "AAM-RSM", "--estimators", "ekf", "--nees", "--scenario",
                     "freq_hz=100:120", "--scenario", "n_steps=3", "--initial-errors", proto,
                     "--out", str(d), "--quiet", "--no-anchor"]) == 0
        rows[proto] = pd.read_parquet(d / "runs.parquet").sort_values("run")
        assert ("Initial errors: **prior**" in (d / "table1.md").read_text()) == (
            proto == "prior")
    a, b = rows["paper"], rows["prior"]
    assert a.finite.all() and b.finite.all()
    np.testing.assert_array_equal(a.n_frames, b.n_frames)
    np.testing.assert_array_equal(a.freq_hz, b.freq_hz)
    assert not np.allclose(a.nees_mean, b.nees_mean)  # computed, not read back
    # a run's draw goes by its index, not by its place in a task: run 1 alone = run 1 of two
    from legfg.bench.slip_table1 import evaluate_chunk

    cfgs = scenarios(2, 6, {"freq_hz": (100.0, 120.0), "n_steps": 3})
    out = [evaluate_chunk(items, 6, [("AAM", "RSM")], True, estimators=("ekf", "fls"),
                          with_nees=True, initial_errors="prior")[0]
           for items in ([(0, cfgs[0]), (1, cfgs[1])], [(1, cfgs[1])])]
    both = pd.DataFrame(out[0]).query("run == 1").reset_index(drop=True)
    pd.testing.assert_frame_equal(both, pd.DataFrame(out[1]), rtol=1e-6)
    prior_rows = pd.DataFrame(out[0]).query("estimator == 'ekf'").sort_values("run")
    np.testing.assert_allclose(prior_rows.nees_mean, b.nees_mean, rtol=1e-9)


def test_unknown_initial_error_protocol(capsys):
    assert main(["bench", "slip-table1", "--runs", "2", "--initial-errors", "truth"]) == 2
    assert "unknown protocol 'truth'" in capsys.readouterr().err


def test_bandwidth_reaches_the_smoothers_calibration(tmp_path, capsys):
    """``--bandwidth``: the store keys name it only off the default (earlier stores hold);
    the EKF's results are shared, the smoother's are not; fewer lags leave a smaller white
    remainder, so the same runs' smoother is more confident (a higher NEES); a bad value
    is a typed error."""
    from legfg.bench.slip_table1 import unit_payload

    base = {"q_scale": 1.0, "lag_strides": 1.0, "with_nees": True, "initial_errors": "paper"}
    assert "bandwidth" not in unit_payload({**base, "bandwidth": "segment"}, "r", "CAM",
                                           "RSM", "fls")
    assert unit_payload({**base, "bandwidth": 0}, "r", "CAM", "RSM", "fls")["bandwidth"] == 0
    assert "bandwidth" not in unit_payload({**base, "bandwidth": 0}, "r", "CAM", "RSM", "ekf")
    assert "bandwidth" not in unit_payload({**base, "bandwidth": 0}, "r", "CAM", "RSM",
                                           "fls-white")  # it has no model-error variables
    assert unit_payload({**base, "bandwidth": "nw94"}, "r", "CAM", "RSM",
                        "fls-trend")["bandwidth"] == "nw94"
    from types import SimpleNamespace

    from legfg.bench.slip_table1 import _bandwidth

    assert _bandwidth(SimpleNamespace(bandwidth=0)) == 0  # a programmatic 0 is kept
    assert _bandwidth(SimpleNamespace()) == "segment"
    rows, d = {}, tmp_path / "sweep"
    for bw in ("segment", "0"):
        assert main(["bench", "slip-table1", "--runs", "2", "--seed", "4", "--workers", "1",
                     "--pairs", "CAM-RSM", "--estimators", "ekf,fls", "--scenario",
                     "freq_hz=300:400", "--scenario", "n_steps=3", "--bandwidth", bw,
                     "--out", str(d), "--quiet", "--no-anchor"]) == 0
        rows[bw] = pd.read_parquet(d / "runs.parquet").set_index(["run", "estimator"])
        md = (d / "table1.md").read_text()
        assert ("bandwidth: **0**" in md) == (bw == "0")
        # the second sweep computes the smoother's units only: the EKF's are read back
        assert ("2 of 4 run x pair x estimator results read back" in md) == (bw == "0")
    a, b = rows["segment"], rows["0"]
    assert a.nees_mean.notna().all()
    pd.testing.assert_series_equal(a.loc[(slice(None), "ekf"), "es"],
                                   b.loc[(slice(None), "ekf"), "es"])
    for est in ("fls-online", "fls-smoothed"):
        assert (b.loc[(slice(None), est), "nees_mean"].to_numpy()
                > a.loc[(slice(None), est), "nees_mean"].to_numpy()).all()
    for bad in ("wide", "\u00b2", "-1"):
        assert main(["bench", "slip-table1", "--runs", "2", "--bandwidth", bad]) == 2
        assert "InvalidParameterError" in capsys.readouterr().err
    # a suite that does not read an option refuses it rather than ignore it
    for argv in (["slip-lag", "--bandwidth", "nw94"],
                 ["slip-table1", "--slip-model", "slip_sigma=0.02"]):
        assert main(["bench", *argv, "--runs", "1", "--out", str(tmp_path / "no")]) == 2
        assert "does not read" in capsys.readouterr().err
