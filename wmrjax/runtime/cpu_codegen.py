"""XLA-CPU code generation flags for the closed loop, set by the programs at start-up.

``use_cpu_codegen_flags()`` adds :func:`recommended_flags` to ``XLA_FLAGS`` before JAX
starts its backends. The command-line programs call it through
:func:`wmrjax.cli.program_start`; a notebook may too, before its first JAX computation; a
library user who does nothing gets XLA's defaults (so does the test suite, unless
``WMRJAX_TEST_CPU_FLAGS=1``). It changes how XLA compiles for the CPU, not the arithmetic
(results agree to rounding):

* ``--xla_cpu_use_fusion_emitters=false``: XLA-CPU's elemental loop emitter instead of its
  newer fusion emitters. The loop body of a rollout is a handful of fusions with small
  minor dimensions (a ``(batch, 5)`` state, ``(batch, 2)`` torques) that share their
  ``cos``/``sin``; the newer emitters recompute such shared values per output element.
* ``--xla_cpu_prefer_vector_width=512`` (only where the CPU has AVX-512): LLVM otherwise
  vectorises with 256-bit registers.

What they gain is measured in ``docs/performance.md``.

A flag is only added when the user has not set it already (their ``XLA_FLAGS`` win), when
the backends are not running yet (a process keeps the flags it started with), and when
this jaxlib knows it: XLA aborts the process on an unknown flag, so each combination is
tried once in a child process and the answer kept, per jaxlib version, in
``~/.cache/wmrjax/xla_cpu_flags.json`` (not kept with ``WMRJAX_CACHE_DIR=off``, see
:mod:`wmrjax.runtime.cache`). ``WMRJAX_CPU_FLAGS=off`` turns it all off.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

__all__ = ["recommended_flags", "use_cpu_codegen_flags"]

_OFF = ("off", "0", "no", "false", "none")
_PROBE = "import jax, jax.numpy as jnp; jnp.zeros(1).block_until_ready()"


def _cpu_has_avx512() -> bool:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:  # not Linux: stay with LLVM's default width
        return False
    return " avx512f" in text


def recommended_flags() -> list[str]:
    """The flags for this machine (see the module docstring), without checking jaxlib."""
    flags = ["--xla_cpu_use_fusion_emitters=false"]
    if _cpu_has_avx512():
        flags.append("--xla_cpu_prefer_vector_width=512")
    return flags


def _flag_name(flag: str) -> str:
    return flag.lstrip("-").split("=", 1)[0]


def _backends_started() -> bool:
    if "jax" not in sys.modules:
        return False
    try:
        # JAX has no public way to ask this without starting the backends
        # (jax.extend.backend.backends() starts them).
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):  # pragma: no cover - JAX internals moved
        return True  # cannot tell: do not touch a running process


def _cache_file() -> Path | None:
    from wmrjax.runtime.cache import caching_off

    if caching_off():
        return None  # ask every time
    return Path.home() / ".cache" / "wmrjax" / "xla_cpu_flags.json"


def _jaxlib_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("jaxlib")
    except PackageNotFoundError:  # pragma: no cover - jaxlib from a source tree
        return "unknown"


def _supported(flags: list[str]) -> bool:
    """Whether this jaxlib starts with ``flags`` (asked once per version, then cached)."""
    key = f"{_jaxlib_version()} {' '.join(flags)}"
    path = _cache_file()
    try:
        known = json.loads(path.read_text()) if path is not None else {}
    except (OSError, ValueError):
        known = {}
    if isinstance(known, dict) and isinstance(known.get(key), bool):
        return known[key]
    env = dict(os.environ, XLA_FLAGS=" ".join(flags), JAX_PLATFORMS="cpu",
               WMRJAX_CPU_FLAGS="off")
    try:
        ok = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True,
                            timeout=120).returncode == 0
    except (OSError, subprocess.SubprocessError):
        return False  # cannot ask: leave XLA's defaults
    if not isinstance(known, dict):
        known = {}
    known[key] = ok
    if path is None:
        return ok
    try:
        from wmrjax.io.atomic import atomic_write_json

        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(path, known)
    except OSError:
        pass  # a read-only home: ask again next time
    return ok


def use_cpu_codegen_flags(flags: list[str] | None = None) -> list[str]:
    """Add ``flags`` (default :func:`recommended_flags`) to ``XLA_FLAGS``; returns those
    added (``[]`` when none could or needed to be: see the module docstring)."""
    if os.environ.get("WMRJAX_CPU_FLAGS", "").strip().lower() in _OFF:
        return []
    if _backends_started():
        return []
    current = os.environ.get("XLA_FLAGS", "")
    chosen = {_flag_name(f) for f in current.split()}
    todo = [f for f in (recommended_flags() if flags is None else list(flags))
            if _flag_name(f) not in chosen]
    if not todo or not _supported(todo):
        return []
    os.environ["XLA_FLAGS"] = " ".join([*current.split(), *todo])
    return todo
