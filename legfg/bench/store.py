"""The result store of a sweep: every finished task written once, so a sweep that is
interrupted (Ctrl-C, a killed process, a lost worker) resumes where it stopped.

Layout under ``OUT/store/``::

    manifest.json        store format, suite, the legfg version that created it
    tasks/KEY.parquet    the task's result rows
    tasks/KEY.json       the task's metadata (timings); written last, it marks the task done
    last_run.json        the task keys and report settings of the newest completed command

``KEY`` is a content hash of (suite, legfg version, a hash of the suite's code, the task's
payload: scenario configs, estimator settings, seeds, run indices; for a suite that stores
results finer than a task, the sorted keys of the units it computes: see
:meth:`ResultStore.units`), so re-running a command
skips finished tasks, a changed config recomputes only the tasks it changes, and changed
code recomputes the suites that use it.  The suite's code is its module and every legfg
module it imports, directly or through others, found statically (every ``import`` statement
of a module, those inside functions included; :func:`source_closure`): suites import their
code by name, never through ``importlib`` (only the suite registry does).  Files are written
to a temporary name and renamed, so a task is either whole or absent.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

import legfg
from legfg.cache import hash_sources, source_closure
from legfg.errors import StoreError

__all__ = ["ResultStore", "code_version", "content_key", "source_closure"]

STORE_FORMAT = 1


@cache
def code_version(suite: str | None = None) -> str:
    """Hash of the code a suite's results depend on: the sources of :func:`source_closure`
    of its module (from the suite registry).  ``None``, a name outside the registry, or a
    suite whose module's source cannot be read: all of legfg's own Python sources
    (``legfg``, ``legfg.factors``, ``legfg.problems``).
    Results computed by other code are never reused, even within one release."""
    from legfg.bench import SUITES

    if suite in SUITES:
        module = SUITES[suite].split(":")[0]
        try:
            files = source_closure(module)
        except Exception:  # noqa: BLE001 -- a module that fails to import: hash everything
            files = {}
        if module in files:
            return hash_sources(files).hexdigest()[:16]
        # the suite's module has no source file here (a .pyc-only install): all sources
    h = hashlib.sha256()
    import legfg.factors
    import legfg.problems

    for pkg in (legfg, legfg.factors, legfg.problems):
        root = Path(pkg.__file__).parent
        for path in sorted(root.rglob("*.py")):
            if pkg is legfg and path.relative_to(root).parts[0] in ("factors", "problems"):
                continue  # an editable checkout may nest them; hashed with their package
            h.update(str(path.relative_to(root)).encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


def summary_json(obj: Any, **kwargs) -> str:
    """``json.dumps`` of a suite's summary, strict JSON (RFC 8259: no ``NaN`` or
    ``Infinity`` tokens, which JavaScript's and jq's parsers reject).

    NaN marks an undefined figure (a spread of one run, a mean over no sample) and is
    written as ``null``.  An infinity means "never" (a run that never converged) and is
    written as the number ``1e999``: valid JSON, read back as ``inf`` by Python's
    ``json.loads`` and as ``Infinity`` by JavaScript's ``JSON.parse`` (jq reads the largest
    double)."""
    text = json.dumps(_json_safe(obj), allow_nan=False, **kwargs)
    return text.replace(f'"{_POS_INF}"', "1e999").replace(f'"{_NEG_INF}"', "-1e999")


# Placeholders json.dumps writes as strings, replaced by the numbers afterwards.
_POS_INF = "legfg-json-placeholder:+inf"
_NEG_INF = "legfg-json-placeholder:-inf"


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, float):
        if obj != obj:
            return None
        if obj in (math.inf, -math.inf):
            return _POS_INF if obj > 0 else _NEG_INF
        return obj
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if hasattr(obj, "dtype") and getattr(obj, "shape", None) == ():  # a numpy scalar
        return _json_safe(obj.item())
    return obj


def content_key(suite: str, payload: Any) -> str:
    """Hash of a task's identity: the suite, legfg's version, the hash of the suite's code
    (:func:`code_version`) and the task's payload."""
    text = json.dumps([suite, legfg.__version__, code_version(suite), payload],
                      sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def _atomic_write(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    write(tmp)
    os.replace(tmp, path)


class ResultStore:
    """Task results of one suite under ``root/store`` (created on first use)."""

    def __init__(self, root: str | os.PathLike, suite: str):
        self.root = Path(root)
        self.dir = self.root / "store"
        self.tasks = self.dir / "tasks"
        self.suite = suite
        manifest = self.dir / "manifest.json"
        if manifest.exists():
            try:
                m = json.loads(manifest.read_text())
            except (OSError, ValueError) as e:
                raise StoreError(f"{manifest} is unreadable ({e}); use a new --out directory "
                                 "or delete this one") from None
            if m.get("store_format") != STORE_FORMAT:
                raise StoreError(
                    f"{self.dir} was written by legfg {m.get('legfg', '?')} (store format "
                    f"{m.get('store_format', '?')}); this legfg {legfg.__version__} reads "
                    f"format {STORE_FORMAT}: use a new --out directory or delete {self.dir}")
            if m.get("suite") != suite:
                raise StoreError(f"{self.dir} holds suite {m.get('suite')!r}, not {suite!r}: "
                                 "use a new --out directory")
        else:
            self.tasks.mkdir(parents=True, exist_ok=True)
            text = json.dumps({"store_format": STORE_FORMAT, "suite": suite,
                               "legfg": legfg.__version__}, indent=2)
            _atomic_write(manifest, lambda p: p.write_text(text))
        self.tasks.mkdir(parents=True, exist_ok=True)

    @classmethod
    def open_existing(cls, root: str | os.PathLike) -> ResultStore:
        """The store under ``root`` whatever its suite; :class:`StoreError` if none."""
        manifest = Path(root) / "store" / "manifest.json"
        try:
            suite = json.loads(manifest.read_text())["suite"]
        except (OSError, ValueError, KeyError):
            raise StoreError(f"no result store in {root} (expected {manifest}); run "
                             f"`legfg bench SUITE --out {root}` first") from None
        return cls(root, suite)

    def key(self, payload: Any) -> str:
        return content_key(self.suite, payload)

    def has(self, key: str) -> bool:
        return (self.tasks / f"{key}.json").exists() and (self.tasks / f"{key}.parquet").exists()

    def put(self, key: str, rows: list[dict], meta: dict) -> None:
        """Write a finished task (rows first, then the metadata that marks it done)."""
        df = pd.DataFrame(rows)
        _atomic_write(self.tasks / f"{key}.parquet", lambda p: df.to_parquet(p, index=False))
        text = json.dumps(meta, default=float)
        _atomic_write(self.tasks / f"{key}.json", lambda p: p.write_text(text))

    def get(self, key: str) -> tuple[pd.DataFrame, dict]:
        try:
            df = pd.read_parquet(self.tasks / f"{key}.parquet")
        except (OSError, ValueError) as e:
            raise self._unreadable(key, e) from None
        return df, self.meta(key)

    def meta(self, key: str) -> dict:
        """A finished task's metadata alone (not its rows)."""
        try:
            return json.loads((self.tasks / f"{key}.json").read_text())
        except (OSError, ValueError) as e:
            raise self._unreadable(key, e) from None

    def _unreadable(self, key: str, e: Exception) -> StoreError:
        return StoreError(f"task {key} in {self.tasks} is unreadable ({e}); delete its two "
                          "files and re-run the command to recompute it")

    def finished(self) -> set[str]:
        return {p.stem for p in self.tasks.glob("*.json")} & \
            {p.stem for p in self.tasks.glob("*.parquet")}

    def record_run(self, info: dict) -> None:
        """Remember the newest completed command (its task keys and report settings) for
        ``legfg table`` and ``legfg plot``."""
        text = json.dumps(info, indent=2, default=str)
        _atomic_write(self.dir / "last_run.json", lambda p: p.write_text(text))

    def last_run(self) -> dict:
        path = self.dir / "last_run.json"
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError):
            raise StoreError(f"{self.dir} has no completed command yet (no {path.name}); "
                             "re-run the sweep to finish it") from None

    def frame(self, keys: list[str]) -> pd.DataFrame:
        """The rows of ``keys`` in that order, as one table."""
        return pd.concat([self.get(k)[0] for k in keys], ignore_index=True)

    # -- results finer than a task ----------------------------------------------------------
    # A suite whose task computes many independent results (slip-table1: runs x pairs x
    # estimators) keys each result, a *unit*, on its own: its rows carry the unit's key in
    # a ``unit`` column and the task's metadata lists the keys under ``units``.  A sweep
    # then plans tasks over the units not yet stored, however it chunks them, so adding a
    # pair, an estimator or runs computes only those.

    def units(self) -> dict[str, str]:
        """``{unit key: task key}`` of every unit in a finished task (the newest task where
        two hold the same unit)."""
        out: dict[str, str] = {}
        done = self.finished()
        metas = sorted(self.tasks.glob("*.json"), key=lambda p: p.stat().st_mtime_ns)
        for path in metas:
            if path.stem in done:
                out.update(dict.fromkeys(self.meta(path.stem).get("units", []), path.stem))
        return out

    def frame_units(self, units: list[str], index: dict[str, str] | None = None
                    ) -> pd.DataFrame:
        """The rows of ``units`` (each unit once, from the task :meth:`units` names), as one
        table without the ``unit`` column; :class:`StoreError` if one is not stored."""
        index = self.units() if index is None else index
        missing = [u for u in units if u not in index]
        if missing:
            raise StoreError(f"{len(missing)} result(s) of the newest command are not in "
                             f"{self.tasks} (e.g. {missing[0]}); re-run the command to "
                             "recompute them")
        by_task: dict[str, set[str]] = {}
        for u in units:
            by_task.setdefault(index[u], set()).add(u)
        parts = []
        for key, wanted in by_task.items():
            df = self.get(key)[0]
            parts.append(df[df["unit"].isin(wanted)])
        df = pd.concat(parts, ignore_index=True)
        return df.drop(columns="unit")


# ------------------------------------------------------------------------------------------
# Rows of runs the simulator could not run
# ------------------------------------------------------------------------------------------
def infeasible_row(message: str, **fields) -> dict:
    """A result row for a run the simulator could not produce (``message`` names the run
    and its scenario; ``fields`` identify it): stored like any result, so that a resumed
    sweep does not simulate it again, and left out of every table (:func:`split_infeasible`)."""
    return {**fields, "infeasible": True, "infeasible_error": str(message)[:400]}


def split_infeasible(df: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``(rows of feasible runs, rows of infeasible ones)``; the first without the two
    columns :func:`infeasible_row` adds (absent from stores older than them)."""
    bad = infeasible_mask(df)
    # infer_objects: beside an infeasible row's missing fields a bool column reads back as
    # object, and ~ on Python bools is -1 / -2
    return (df[~bad].drop(columns=["infeasible", "infeasible_error"], errors="ignore")
            .reset_index(drop=True).infer_objects(), df[bad].reset_index(drop=True))


def infeasible_mask(df: pd.DataFrame) -> np.ndarray:
    """Which rows are of infeasible runs (:func:`infeasible_row`)."""
    if "infeasible" not in df:
        return np.zeros(len(df), dtype=bool)
    return df["infeasible"].astype("boolean").fillna(False).to_numpy(dtype=bool)


def with_infeasible_columns(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` with ``infeasible`` a plain bool and ``infeasible_error`` a string column
    (empty for feasible runs), when it has them: what ``runs.parquet`` stores."""
    if "infeasible" not in df:
        return df
    return df.assign(infeasible=infeasible_mask(df),
                     infeasible_error=df.get("infeasible_error", pd.Series(dtype=object))
                     .fillna("").astype(str))


def infeasible_note(bad: pd.DataFrame, total: int, show: int = 5, keys=("run",),
                    what: str = "the simulator found no gait for their scenario"
                    ) -> list[str]:
    """Markdown lines naming the runs left out as infeasible (none: no lines), a run being
    one value of the columns ``keys`` among ``total``.  Raises
    :class:`~legfg.errors.SimulationError` if every run of the sweep is."""
    from legfg.errors import SimulationError

    if not len(bad):
        return []
    keys = list(keys)
    first = bad.drop_duplicates(keys).sort_values(keys)
    n = len(first)
    if n >= total:
        raise SimulationError(f"every run of the sweep ({total}) is infeasible; e.g. "
                              f"{first.infeasible_error.iloc[0]}")
    lines = [f"**{n} of {total} runs left out**: {what} (infeasible: counted in "
             "summary.json, their rows in runs.parquet with `infeasible` true):", ""]
    lines += [f"- {e}" for e in first.infeasible_error.iloc[:show]]
    if n > show:
        rest = ", ".join(" ".join(map(str, r)) for r in first[keys].iloc[show:].to_numpy())
        lines.append(f"- ... and {n - show} more ({rest})")
    return lines + [""]
