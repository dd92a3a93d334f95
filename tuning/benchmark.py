"""Benchmarks: ``python -m tuning.benchmark [--quick] [--json FILE]``.

Float32 (JAX's default). Every figure is measured in this one process, so ratios between
them are meaningful even on a shared, noisy machine; absolute numbers are not.

Rollout throughput is in rollout-steps per second: (runs x control samples) / wall time,
for a 40 s run at 1 kHz (dt = control period = 1 ms, one RK4 step per sample), after a
warm-up call (compile time is reported apart).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from typing import Any

import jax
import jax.numpy as jnp

import wmrjax as W
from wmrjax.controllers import get_controller


def _timed(fn: Any, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t0)
    return best


def rollout_throughput(ctrl: str, batch: int | None, t_final: float, repeat: int,
                       **options: Any) -> dict[str, Any]:
    """Steps/s of ``ctrl`` on the paper reference; ``batch=None`` is a single rollout."""
    controller = get_controller(ctrl, **options)
    gains = controller.default_gains()
    params = W.RobotParams()
    ref = W.paper_reference(params)
    offsets = jnp.linspace(-0.05, 0.05, batch or 1)

    def one(dx: Any, g: Any) -> Any:
        s0 = jnp.array([0.1, 0.0, 0.0, 0.0, 0.0]) + jnp.array([1.0, 0, 0, 0, 0]) * dx
        tr = W.rollout(controller, g, params, ref, t_final=t_final, dt=1e-3, state0=s0)
        # Reduce inside the jitted function, as Monte-Carlo does: we time the simulation.
        return jnp.mean(jnp.sum(tr.position_error**2, -1)), jnp.mean(tr.torque**2)

    if batch is None:
        fn = jax.jit(lambda g: one(offsets[0], g))
    else:
        fn = jax.jit(lambda g: jax.vmap(one, in_axes=(0, None))(offsets, g))
    t0 = time.perf_counter()
    compiled = fn.lower(gains).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(gains))
    run_s = _timed(lambda: compiled(gains), repeat)
    steps = (batch or 1) * round(t_final / 1e-3)
    return {"ctrl": ctrl, "options": options, "batch": batch or 1, "t_final_s": t_final,
            "compile_s": compile_s, "run_s": run_s, "steps_per_s": steps / run_s}


def machine() -> dict[str, Any]:
    return {"python": platform.python_version(), "jax": jax.__version__,
            "backend": jax.default_backend(), "devices": [str(d) for d in jax.devices()],
            "cpu_count": os.cpu_count(), "platform": platform.platform(),
            "dtype": str(jnp.result_type(float))}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tuning.benchmark", description=__doc__)
    p.add_argument("--quick", action="store_true", help="short horizons, small batches")
    p.add_argument("--json", help="also write the results to this JSON file")
    args = p.parse_args(argv)
    t_final = 4.0 if args.quick else 40.0
    batches = [None, 64] if args.quick else [None, 64, 1024]
    repeat = 2 if args.quick else 3
    results: dict[str, Any] = {"machine": machine(), "rollout": []}
    print(f"machine: {results['machine']['platform']}, {results['machine']['cpu_count']} cores, "
          f"jax {jax.__version__} ({jax.default_backend()}), {results['machine']['dtype']}")
    print(f"{'controller':<22}{'batch':>7}{'compile s':>11}{'run s':>9}{'steps/s':>12}")
    for ctrl, opts in [("fl", {})]:
        for b in batches:
            r = rollout_throughput(ctrl, b, t_final, repeat, **opts)
            results["rollout"].append(r)
            label = ctrl + "".join(f" {k}={v}" for k, v in opts.items())
            print(f"{label:<22}{r['batch']:>7}{r['compile_s']:>11.2f}{r['run_s']:>9.3f}"
                  f"{r['steps_per_s']:>12.3e}")
    if args.json:
        tmp = args.json + ".tmp"
        with open(tmp, "w") as fh:
            json.dump(results, fh, indent=2)
        os.replace(tmp, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
