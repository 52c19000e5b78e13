"""A small on-disk cache of simulated datasets, outside git.

Files live under ``$LEGFG_CACHE`` (default ``~/.cache/legfg``), one pickle per key; the key
hashes whatever determines the result (config, seed, legfg's version, the data classes'
format, the simulator's source), so a changed simulator never reads a stale file.  Writes
are atomic (a temporary file renamed into place) and a corrupt file is regenerated.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import os
import pickle
from collections.abc import Callable
from pathlib import Path
from typing import Any


def cache_dir() -> Path:
    return Path(os.environ.get("LEGFG_CACHE", Path.home() / ".cache" / "legfg"))


def source_hash(module) -> str:
    """Hash of a module's source (a simulator's version)."""
    return hashlib.sha256(inspect.getsource(module).encode()).hexdigest()[:16]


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
