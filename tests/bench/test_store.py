"""The sweep result store, the executors and resuming an interrupted sweep."""

import json
import os
import signal
import subprocess
import sys
import time

import pandas as pd
import pytest

from legfg.bench.executor import LocalExecutor, make_executor
from legfg.bench.store import ResultStore, content_key
from legfg.cli import main
from legfg.errors import ExecutorError, InvalidParameterError, StoreError

# a small sweep: one pair, short runs at a low rate, one run per task
SMALL = ["bench", "slip-table1", "--runs", "6", "--seed", "2", "--pairs", "AAM-ESMt",
         "--scenario", "n_steps=3", "--scenario", "freq_hz=100:150", "--chunk", "1",
         "--no-anchor", "--quiet"]
SMALL_1 = [*SMALL, "--workers", "1"]


def test_store_round_trip_and_keys(tmp_path):
    st = ResultStore(tmp_path, "slip-table1")
    k = st.key({"runs": [1, 2], "seed": 0})
    assert k == content_key("slip-table1", {"seed": 0, "runs": [1, 2]})  # order-free
    assert k != st.key({"runs": [1, 2], "seed": 1})
    assert not st.has(k)
    st.put(k, [{"run": 1, "es": 0.5, "finite": True}], {"t": 1.0})
    df, meta = st.get(k)
    assert st.has(k) and st.finished() == {k} and meta == {"t": 1.0}
    assert df.to_dict("records") == [{"run": 1, "es": 0.5, "finite": True}]
    assert not any(p.name.endswith(".tmp") for p in st.tasks.iterdir())


def test_incompatible_store_is_refused_and_left_untouched(tmp_path):
    ResultStore(tmp_path, "slip-table1")
    manifest = tmp_path / "store" / "manifest.json"
    m = json.loads(manifest.read_text())
    m["store_format"] = 0
    manifest.write_text(json.dumps(m))
    before = manifest.read_bytes()
    with pytest.raises(StoreError, match="store format 0"):
        ResultStore(tmp_path, "slip-table1")
    assert main([*SMALL_1, "--out", str(tmp_path)]) == 2
    assert manifest.read_bytes() == before
    assert list((tmp_path / "store" / "tasks").iterdir()) == []
    with pytest.raises(StoreError, match="holds suite"):
        ResultStore(tmp_path / "other", "slip-table1")
        ResultStore(tmp_path / "other", "slip-lag")
    with pytest.raises(StoreError, match="no result store"):
        ResultStore.open_existing(tmp_path / "nothing")


def test_executor_arguments():
    with pytest.raises(InvalidParameterError):
        make_executor("ray")
    with pytest.raises(InvalidParameterError):
        make_executor("local", workers=0)
    with pytest.raises(InvalidParameterError):
        make_executor("local", scheduler="tcp://127.0.0.1:1")
    with LocalExecutor(1) as ex:
        assert sorted(ex.map_unordered(lambda x: x * x, [1, 2, 3])) == [(0, 1), (1, 4), (2, 9)]
    with pytest.raises(ExecutorError, match="tcp://HOST:PORT"):  # not an address at all
        make_executor("dask", scheduler="garbage")


def _die(task):
    if task == 1:
        os.kill(os.getpid(), signal.SIGKILL)  # a worker lost mid-task
    return task


def test_a_worker_that_dies_gives_a_typed_error_that_says_how_to_resume():
    with LocalExecutor(2, in_process=False) as ex:
        with pytest.raises(ExecutorError, match="run the same command again"):
            list(ex.map_unordered(_die, [0, 1, 2]))


def test_suites_with_their_own_estimators_refuse_estimators(tmp_path, capsys):
    assert main(["bench", "slip-lag", "--runs", "1", "--estimators", "ukf", "--out",
                 str(tmp_path)]) == 2
    assert "drop --estimators" in capsys.readouterr().err


def test_rerun_reuses_every_task_and_table_regenerates(tmp_path):
    assert main([*SMALL_1, "--out", str(tmp_path)]) == 0
    speed = json.loads((tmp_path / "speed.json").read_text())
    assert (speed["tasks"], speed["tasks_computed"]) == (6, 6)
    summary = (tmp_path / "summary.json").read_text()
    assert main([*SMALL_1, "--out", str(tmp_path)]) == 0
    assert json.loads((tmp_path / "speed.json").read_text())["tasks_reused"] == 6
    assert (tmp_path / "summary.json").read_text() == summary
    # a changed estimator setting recomputes; the old tasks stay in the store
    assert main([*SMALL_1, "--q-scale", "2", "--out", str(tmp_path)]) == 0
    assert json.loads((tmp_path / "speed.json").read_text())["tasks_computed"] == 6
    assert len(ResultStore(tmp_path, "slip-table1").finished()) == 12
    # legfg table / plot rewrite the newest command's outputs from the store alone
    (tmp_path / "summary.json").unlink()
    (tmp_path / "fig3_frequency.png").unlink()
    assert main(["table", str(tmp_path)]) == 0
    assert main(["plot", str(tmp_path)]) == 0
    assert (tmp_path / "fig3_frequency.png").stat().st_size > 0
    rows = json.loads((tmp_path / "summary.json").read_text())
    assert rows[0]["runs"] == 6 and rows[0]["es_mean"] != json.loads(summary)[0]["es_mean"]


def _runs_arg(args, runs):
    out = list(args)
    out[out.index("--runs") + 1] = str(runs)
    return out


def test_more_runs_or_another_pair_computes_only_those(tmp_path):
    """Results are stored per run x pair x estimator: a larger sweep, an added pair or a
    different chunking reuses what is stored, and the summary equals a fresh sweep's."""
    out = tmp_path / "grow"
    base = [*SMALL_1, "--out", str(out)]
    assert main(_runs_arg(base, 4)) == 0
    assert main(base) == 0  # 6 runs: runs 0-3 are the same scenarios, read back
    speed = json.loads((out / "speed.json").read_text())
    assert (speed["units"], speed["units_computed"], speed["units_reused"]) == (6, 2, 4)
    assert speed["tasks_computed"] == 2
    two = [*base[:base.index("AAM-ESMt")], "AAM-ESMt,CAM-ESMt",
           *base[base.index("AAM-ESMt") + 1:]]
    assert main(two) == 0
    speed = json.loads((out / "speed.json").read_text())
    assert (speed["units"], speed["units_computed"], speed["units_reused"]) == (12, 6, 6)
    # other chunks and workers: every result is read back
    assert main([*two[:two.index("--chunk") + 1], "4", *two[two.index("--chunk") + 2:]]) == 0
    assert json.loads((out / "speed.json").read_text())["units_computed"] == 0
    assert "tasks of up to 1 runs" in (out / "table1.md").read_text()  # as stored
    # a fresh sweep batching all 6 runs in one EKF task gives the same rows
    fresh = tmp_path / "fresh"
    six = [*two[:two.index("--chunk") + 1], "6", *two[two.index("--chunk") + 2:]]
    assert main([*six[:six.index("--out") + 1], str(fresh)]) == 0
    assert "tasks of up to 6 runs" in (fresh / "table1.md").read_text()
    assert (out / "summary.json").read_text() == (fresh / "summary.json").read_text()
    a, b = (pd.read_parquet(d / "runs.parquet") for d in (out, fresh))
    pd.testing.assert_frame_equal(a, b)
    # legfg table rebuilds the newest command's rows from the units alone
    (out / "summary.json").unlink()
    assert main(["table", str(out)]) == 0
    assert (out / "summary.json").read_text() == (fresh / "summary.json").read_text()


def test_ekf_results_of_a_smoother_sweep_serve_an_ekf_sweep(tmp_path):
    """A sweep with a smoother computes the EKF's NEES too; an EKF-only sweep afterwards
    reads those EKF results back (without the NEES) and equals a fresh EKF-only sweep."""
    base = _runs_arg(SMALL_1, 2)
    assert main([*base, "--estimators", "ekf,fls-white", "--out", str(tmp_path / "a")]) == 0
    assert main([*base, "--out", str(tmp_path / "a")]) == 0
    speed = json.loads((tmp_path / "a" / "speed.json").read_text())
    assert (speed["units"], speed["units_computed"]) == (2, 0)
    assert main([*base, "--out", str(tmp_path / "b")]) == 0
    for name in ("summary.json", "table1.md"):
        a, b = ((tmp_path / d / name).read_text() for d in "ab")
        if name == "table1.md":  # the command and wall-time lines differ
            a, b = (t[t.index("| motion"):] for t in (a, b))
        assert a == b
    assert "nees_mean" not in pd.read_parquet(tmp_path / "a" / "runs.parquet")


def _sleep(task):
    time.sleep(task)
    return [{"x": task}], {}


def test_progress_bar_shows_on_long_sweeps_only(tmp_path, monkeypatch, capsys):
    import legfg.bench.sweep as sweep

    st = ResultStore(tmp_path, "slip-table1")
    with LocalExecutor(1) as ex:
        sweep.run_tasks(st, ex, _sleep, [0.0, 0.0], [{"a": 1}, {"a": 2}], progress=True)
        assert capsys.readouterr().err == ""  # done before the bar's delay
        monkeypatch.setattr(sweep, "PROGRESS_DELAY_S", 0.2)
        sweep.run_tasks(st, ex, _sleep, [0.3, 0.3], [{"a": 3}, {"a": 4}], progress=True,
                        desc="long")
        err = capsys.readouterr().err
        assert "long" in err and "2/2" in err


def test_killed_sweep_resumes_without_duplicates_or_recomputation(tmp_path):
    """Kill a sweep (SIGKILL) after some tasks are stored, restart it, and compare with an
    uninterrupted sweep: same rows, none twice, only the unfinished tasks recomputed."""
    out = tmp_path / "killed"
    tasks = out / "store" / "tasks"
    env = dict(os.environ, PYTHONHASHSEED="0")
    proc = subprocess.Popen([sys.executable, "-m", "legfg.cli", *SMALL_1, "--out", str(out)],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if tasks.exists() and len(list(tasks.glob("*.json"))) >= 2:
            break
        time.sleep(0.05)
    assert proc.poll() is None, proc.stderr.read().decode()
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    finished = len(list(tasks.glob("*.json")))
    assert 2 <= finished < 6
    assert main([*SMALL_1, "--out", str(out)]) == 0
    speed = json.loads((out / "speed.json").read_text())
    assert speed["tasks_computed"] == 6 - finished and speed["tasks_reused"] == finished
    assert main([*SMALL_1, "--out", str(tmp_path / "whole")]) == 0
    a = pd.read_parquet(out / "runs.parquet")
    b = pd.read_parquet(tmp_path / "whole" / "runs.parquet")
    assert not a.duplicated(["run", "motion", "sensor", "estimator"]).any()
    assert sorted(a.run) == list(range(6))
    pd.testing.assert_frame_equal(a, b)
    assert (out / "summary.json").read_text() == (tmp_path / "whole" / "summary.json").read_text()


def test_dask_local_cluster_gives_the_local_numbers(tmp_path):
    pytest.importorskip("distributed")
    assert main([*SMALL, "--workers", "2", "--out", str(tmp_path / "local")]) == 0
    assert main([*SMALL, "--workers", "2", "--executor", "dask",
                 "--out", str(tmp_path / "dask")]) == 0
    for name in ("summary.json",):
        assert (tmp_path / "local" / name).read_text() == (tmp_path / "dask" / name).read_text()
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "local" / "runs.parquet"),
                                  pd.read_parquet(tmp_path / "dask" / "runs.parquet"))


def test_a_running_cluster_at_scheduler_gives_the_local_numbers(tmp_path):
    """``--scheduler``: a cluster started outside legfg (here a LocalCluster, as a
    scheduler and workers started by hand would be) runs the sweep; same numbers."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        assert main([*SMALL, "--executor", "dask", "--scheduler", cluster.scheduler_address,
                     "--out", str(tmp_path / "remote")]) == 0
    assert main([*SMALL, "--workers", "2", "--out", str(tmp_path / "local")]) == 0
    assert ((tmp_path / "local" / "summary.json").read_text()
            == (tmp_path / "remote" / "summary.json").read_text())


def test_sweep_scaling_suite(tmp_path):
    pytest.importorskip("distributed")
    assert main(["bench", "sweep-scaling", "--runs", "4", "--chunk", "1", "--pairs",
                 "AAM-ESMt", "--scenario", "n_steps=3", "--repeat", "2", "--out", str(tmp_path),
                 "--quiet"]) == 0
    rows = json.loads((tmp_path / "summary.json").read_text())
    assert [(r["executor"], r["workers"]) for r in rows] == [
        ("local", 1), ("local", 2), ("dask", 1), ("dask", 2)]
    for r in rows:
        assert r["runs_per_s"] > 0 and r["per_task_overhead_ms"] > 0 and r["tasks"] == 4
        assert r["efficiency_pct"] > 0 and r["trials"] == 2
        assert len(r["wall_s_trials"]) == len(r["efficiency_pct_trials"]) == 2
        assert r["wall_s"] == pytest.approx(sorted(r["wall_s_trials"])[0] / 2
                                            + sorted(r["wall_s_trials"])[1] / 2)
    assert "efficiency" in (tmp_path / "sweep-scaling.md").read_text()
    machine = json.loads((tmp_path / "machine.json").read_text())
    assert len(machine["ceiling_efficiency_pct_trials"]) == 2
    assert machine["ceiling_efficiency_pct"] > 0


def test_keys_change_with_the_code(monkeypatch):
    """Results of other code are never reused: the key hashes the suite's sources."""
    import legfg.bench.store as store

    k = store.content_key("slip-table1", {"runs": [1]})
    v = store.code_version("slip-table1")
    assert len(v) == 16 and v == store.code_version("slip-table1")
    assert v != store.code_version(None)  # the suite's sources, not all of legfg's
    monkeypatch.setattr(store, "code_version", lambda suite=None: "0" * 16)
    assert store.content_key("slip-table1", {"runs": [1]}) != k


def test_suite_code_is_its_import_closure():
    """A suite's key covers the modules it imports (through others, and from inside
    functions) and not the other suites' problems."""
    from legfg.bench.store import source_closure

    quad = source_closure("legfg.bench.quadruped_odometry")
    for name in ("legfg", "legfg.bench.store", "legfg.problems.quadruped",
                 "legfg.smoothers.quadruped", "legfg.filters.legged_odometer",
                 "legfg.factors.stride", "legfg.metrics.trajectory"):
        assert name in quad, name
    table1 = source_closure("legfg.bench.slip_table1")
    assert "legfg.problems.slip_hopper" in table1 and "legfg.smoothers.slip" in table1
    for name in ("legfg.problems.quadruped", "legfg.problems.wheeled",
                 "legfg.bench.quadruped_odometry", "legfg.smoothers.quadruped"):
        assert name not in table1, name


def test_source_closure_follows_imports_and_ignores_the_rest(tmp_path, monkeypatch):
    """On a throw-away package: relative, absolute and function-local imports are
    followed, an unimported module is not hashed, and editing an imported one changes the
    hash while editing the unimported one does not."""
    import hashlib
    import importlib
    import sys

    from legfg.bench.store import source_closure

    pkg = tmp_path / "fakepkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from . import b\n\ndef f():\n    from fakepkg.sub.c import g\n"
                              "    return g\n")
    (pkg / "b.py").write_text("import numpy as np\nfrom .sub import c  # noqa\n")
    (pkg / "sub" / "c.py").write_text("def g():\n    return 1\n")
    (pkg / "d.py").write_text("X = 1\n")  # imported by nobody
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.invalidate_caches()
    try:
        files = source_closure("fakepkg.a", prefix="fakepkg")
        assert set(files) == {"fakepkg", "fakepkg.a", "fakepkg.b", "fakepkg.sub",
                              "fakepkg.sub.c"}

        def digest():
            fs = source_closure("fakepkg.a", prefix="fakepkg")
            return hashlib.sha256(b"".join(fs[n].read_bytes() for n in sorted(fs))).digest()

        from legfg.cache import source_hash

        a = importlib.import_module("fakepkg.a")  # a simulator's version, the same way
        h, v = digest(), source_hash(a, prefix="fakepkg")
        (pkg / "d.py").write_text("X = 2\n")
        assert digest() == h and source_hash(a, prefix="fakepkg") == v
        (pkg / "sub" / "c.py").write_text("def g():\n    return 2\n")
        assert digest() != h and source_hash(a, prefix="fakepkg") != v
    finally:
        for name in [m for m in sys.modules if m == "fakepkg" or m.startswith("fakepkg.")]:
            del sys.modules[name]
