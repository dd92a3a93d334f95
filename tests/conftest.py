"""Test configuration: correctness is checked in float64, under JAX's default XLA flags (what
a library user gets).

``WMRJAX_TEST_CPU_FLAGS=1`` runs the suite under the XLA-CPU code generation flags the
programs set at start-up instead (:mod:`wmrjax.runtime.cpu_codegen`); the programs with their
flags are tested in ``tests/test_cpu_codegen.py``, and no other test depends on them.
"""

import os

if os.environ.get("WMRJAX_TEST_CPU_FLAGS", "").strip().lower() in ("1", "on", "yes", "true"):
    from wmrjax.runtime.cpu_codegen import use_cpu_codegen_flags

    use_cpu_codegen_flags()  # before any JAX computation: XLA reads its flags once

import jax

jax.config.update("jax_enable_x64", True)
