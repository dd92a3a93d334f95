"""Test configuration: correctness is checked in float64, under the XLA-CPU code
generation flags the programs use (wmrjax.runtime.cpu_codegen; ``WMRJAX_CPU_FLAGS=off`` for XLA's
defaults)."""

from wmrjax.runtime.cpu_codegen import use_cpu_codegen_flags

use_cpu_codegen_flags()  # before any JAX computation: XLA reads its flags once

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
