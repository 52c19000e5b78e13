"""A small on-disk cache of simulated datasets, outside git.

Files live under ``$LEGFG_CACHE`` (default ``~/.cache/legfg``), one pickle per key; the key
hashes whatever determines the result (config, seed, legfg's version, the data classes'
format, the simulator's code: its source and that of every legfg module it imports,
:func:`source_closure`), so a changed simulator never reads a stale file.  Writes
are atomic (a temporary file renamed into place) and a corrupt file is regenerated.
"""

from __future__ import annotations

import ast
import hashlib
import importlib.util
import inspect
import json
import os
import pickle
from collections.abc import Callable
from functools import cache
from pathlib import Path
from typing import Any


def cache_dir() -> Path:
    return Path(os.environ.get("LEGFG_CACHE", Path.home() / ".cache" / "legfg"))


def _imports(name: str, path: Path, prefix: str) -> set[str]:
    """Names of the modules (or of attributes of modules) under ``prefix`` that the module
    ``name`` at ``path`` imports anywhere in its source, relative imports resolved."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_bytes(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                root = ".".join(parts[: len(parts) - node.level + 1])
                base = f"{root}.{base}" if base else root
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names if a.name != "*")
    return {n for n in out if n == prefix or n.startswith(prefix + ".")}


def source_closure(module: str, prefix: str = "legfg") -> dict[str, Path]:
    """The source files of ``module`` and of every module under ``prefix`` it imports,
    directly or through the others, with the ``__init__`` of each one's packages: what the
    module's behaviour can depend on among ``prefix``'s sources.  Imports are found in the
    source (``ast``), those inside functions included; names that are attributes rather
    than modules are skipped.  Returns {module name: path}."""
    found: dict[str, Path] = {}
    todo, seen = [module], set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        try:
            spec = importlib.util.find_spec(name)
        except (ImportError, ValueError, AttributeError):  # an attribute, not a module
            spec = None
        if spec is None or not spec.origin or not spec.origin.endswith(".py"):
            continue
        path = Path(spec.origin)
        found[name] = path
        parts = name.split(".")
        todo.extend(".".join(parts[:i]) for i in range(1, len(parts)))
        todo.extend(_imports(name, path, prefix))
    return found


@cache
def _closure_of(module: str, prefix: str) -> dict[str, Path]:
    """:func:`source_closure`, once per process (a dataset load asks for it every time; the
    files' bytes are still read at each :func:`source_hash`)."""
    try:
        return source_closure(module, prefix)
    except Exception:  # noqa: BLE001 -- a module that fails to import: no closure
        return {}


def hash_sources(files: dict[str, Path], h=None):
    """``h`` (a new sha256 by default) updated with each module's name and source bytes, in
    name order."""
    h = hashlib.sha256() if h is None else h
    for name in sorted(files):
        h.update(name.encode())
        h.update(files[name].read_bytes())
    return h


def source_hash(module, prefix: str = "legfg") -> str:
    """Hash of a module's code (a simulator's version): its source and the sources of the
    modules under ``prefix`` it imports, directly or through others
    (:func:`source_closure`)."""
    files = _closure_of(module.__name__, prefix)
    h = hashlib.sha256()
    if module.__name__ not in files:  # fall back to the module's own source
        h.update(inspect.getsource(module).encode())
    return hash_sources(files, h).hexdigest()[:16]


def cached(namespace: str, key_parts: Any, make: Callable[[], Any], use_cache: bool = True):
    """``make()``, read from ``cache_dir()/namespace/<hash of key_parts>.pkl`` when present.

    ``key_parts`` must be JSON-serialisable (dicts are hashed with sorted keys)."""
    if not use_cache:
        return make()
    key = hashlib.sha256(json.dumps(key_parts, sort_keys=True, default=str).encode()
                         ).hexdigest()[:24]
    path = cache_dir() / namespace / f"{key}.pkl"
    if path.exists():
        try:
            with open(path, "rb") as fh:
                return pickle.load(fh)
        except Exception:  # a corrupt or partial cache file is regenerated
            pass
    value = make()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    with open(tmp, "wb") as fh:
        pickle.dump(value, fh, protocol=pickle.HIGHEST_PROTOCOL)
    os.replace(tmp, path)
    return value
