"""JAX's persistent compilation cache, so a second process starts fast.

The command-line tools call :func:`enable_compilation_cache` first. The cache lives in
``$WMRJAX_CACHE_DIR`` (default ``~/.cache/wmrjax/jax``); ``WMRJAX_CACHE_DIR=off``
disables it. Compiled programs depend only on shapes, dtypes and static structure, never
on gain values, so the cache stays valid across tuning runs.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax

__all__ = ["caching_off", "enable_compilation_cache"]


def caching_off() -> bool:
    """Whether ``WMRJAX_CACHE_DIR`` turns caching off (``off``, ``0``, ``none`` or empty)."""
    env = os.environ.get("WMRJAX_CACHE_DIR")
    return env is not None and env.strip().lower() in ("off", "0", "none", "")


def enable_compilation_cache(path: str | os.PathLike[str] | None = None) -> Path | None:
    """Turn the cache on (idempotent); returns its directory, or None if disabled."""
    env = os.environ.get("WMRJAX_CACHE_DIR")
    if path is None and caching_off():
        return None
    directory = Path(path or env or Path.home() / ".cache" / "wmrjax" / "jax")
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None  # a read-only home: run without the cache rather than fail
    jax.config.update("jax_compilation_cache_dir", str(directory))
    # Cache everything that took noticeable time to compile (the default threshold of 1 s
    # would skip the many small programs a run also compiles).
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return directory
