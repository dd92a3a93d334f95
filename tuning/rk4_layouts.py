"""Microbenchmark: one RK4 step of the plant written in several layouts, alone in a scan.

    python -m tuning.rk4_layouts [--batch 512] [--steps 2000] [--repeat 7]

The evidence for docs/performance.md ("where the RK4 step's time goes", session 7): XLA-CPU
fuses each RK stage of the library's ``(batch, 5)`` state into one concatenation whose loop
evaluates every output element on its own, so the heading's ``cos``/``sin`` are evaluated
once per state component that needs them. Variants (all integrate the same ODE with the
same torque; :func:`variants` returns them, tests/test_rk4_layouts.py checks they agree):

* ``library``: :func:`wmrjax.sim.rollout.rk4_step` on ``(batch, 5)``;
* ``rows``: the state as ``(5, batch)`` rows;
* ``components``: five ``(batch,)`` arrays carried separately;
* ``cos_sin_states``: ``(cos theta, sin theta)`` carried through the four stages as two
  more states (no trigonometry inside the stages), the heading recovered with ``atan2``;
* ``no_trig`` (an ablation, *not* the same ODE): ``cos``/``sin`` replaced by their Taylor
  polynomials of degree 2 and 3, to time the stages without trigonometry.

Prints microseconds per step (best of ``--repeat`` interleaved repeats, one device).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from wmrjax.plant.dynamics import PlantTerms, plant_terms
from wmrjax.plant.params import RobotParams
from wmrjax.sim.rollout import rk4_step

Array = Any


def _parts(k: PlantTerms, xd: Array, yd: Array, torque: Array, c: Array, s: Array) -> tuple:
    """``(Xdot, Ydot, thetadot, Xddot, Yddot)`` from the velocity, torque and ``(c, s)``:
    :func:`wmrjax.plant.dynamics.accelerations` written on components."""
    v = -xd * s + yd * c
    omega = -(xd * c + yd * s) * k.inv_a
    common = k.spin * omega**2
    gyro = k.G * v * omega
    b_r = torque[..., 0] - common + gyro - (k.fric_v * v + k.fric_w * omega)
    b_l = torque[..., 1] - common - gyro - (k.fric_v * v - k.fric_w * omega)
    a_f, a_n = (b_r + b_l) * k.inv_2P, (b_r - b_l) * k.inv_2K
    return xd, yd, omega, -a_f * s - a_n * c, a_f * c - a_n * s


def _rk4(f: Callable[[Any], Any], y: Any, dt: float) -> Any:
    """Classical RK4 on a pytree state ``y`` with derivative ``f(y)`` (same structure)."""
    tm = jax.tree_util.tree_map
    k1 = f(y)
    k2 = f(tm(lambda a, b: a + dt / 2 * b, y, k1))
    k3 = f(tm(lambda a, b: a + dt / 2 * b, y, k2))
    k4 = f(tm(lambda a, b: a + dt * b, y, k3))
    return tm(lambda a, p, q, r, w: a + dt / 6 * (p + 2 * q + 2 * r + w), y, k1, k2, k3, k4)


def variants(k: PlantTerms, torque: Array, dt: float) -> dict[str, tuple[Callable, Callable,
                                                                        Callable]]:
    """``{name: (to_layout, step, from_layout)}``: ``to_layout`` maps a ``(batch, 5)`` state
    to the variant's carry, ``step`` advances the carry by ``dt``, ``from_layout`` maps it
    back to ``(batch, 5)``."""
    ident = lambda x: x  # noqa: E731

    def library(x: Array) -> Array:
        return rk4_step(k, x, torque, None, dt)

    def rows(x: Array) -> Array:
        def f(y: Array) -> Array:
            c, s = jnp.cos(y[2]), jnp.sin(y[2])
            return jnp.stack(_parts(k, y[3], y[4], torque, c, s), 0)
        return _rk4(f, x, dt)

    def components(x: tuple) -> tuple:
        def f(y: tuple) -> tuple:
            return _parts(k, y[3], y[4], torque, jnp.cos(y[2]), jnp.sin(y[2]))
        return _rk4(f, x, dt)

    def cos_sin_states(x: Array) -> Array:
        theta = x[:, 2]
        c0, s0 = jnp.cos(theta), jnp.sin(theta)

        def f(y: Array) -> Array:
            xd, yd, om, ax, ay = _parts(k, y[:, 4], y[:, 5], torque, y[:, 2], y[:, 3])
            return jnp.stack([xd, yd, -y[:, 3] * om, y[:, 2] * om, ax, ay], -1)

        y = _rk4(f, jnp.stack([x[:, 0], x[:, 1], c0, s0, x[:, 3], x[:, 4]], -1), dt)
        c, s = y[:, 2], y[:, 3]
        turn = jnp.arctan2(s * c0 - c * s0, c * c0 + s * s0)  # the step's rotation
        return jnp.stack([y[:, 0], y[:, 1], theta + turn, y[:, 4], y[:, 5]], -1)

    def no_trig(x: Array) -> Array:
        def f(y: Array) -> Array:
            th = y[:, 2]
            c, s = 1.0 - 0.5 * th * th, th - th**3 / 6.0
            return jnp.stack(_parts(k, y[:, 3], y[:, 4], torque, c, s), -1)
        return _rk4(f, x, dt)

    return {
        "library": (ident, library, ident),
        "rows": (lambda x: x.T, rows, lambda y: y.T),
        "components": (lambda x: tuple(x.T), components, lambda y: jnp.stack(y, -1)),
        "cos_sin_states": (ident, cos_sin_states, ident),
        "no_trig": (ident, no_trig, ident),
    }


def rollouts(x0: Array, torque: Array, n_steps: int, dt: float = 1e-3,
             params: RobotParams | None = None) -> dict[str, Any]:
    """``{name: jitted f(x0) -> (batch, 5) state after n_steps}`` for every variant."""
    k = plant_terms(params or RobotParams())
    out: dict[str, Any] = {}
    for name, (to, step, back) in variants(k, torque, dt).items():
        def run(x: Array, to: Callable = to, step: Callable = step,
                back: Callable = back) -> Array:
            y, _ = jax.lax.scan(lambda c, _: (step(c), None), to(x), None, length=n_steps)
            return back(y)
        out[name] = jax.jit(run)
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=512)
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--repeat", type=int, default=7)
    a = p.parse_args(argv)
    if a.batch < 1 or a.steps < 1 or a.repeat < 1:
        p.error("--batch, --steps and --repeat must be positive")
    x0 = jnp.tile(jnp.array([0.1, 0.2, 0.3, 0.4, 0.5], jnp.float32), (a.batch, 1))
    torque = jnp.linspace(0.5, 1.0, a.batch, dtype=jnp.float32)[:, None] * jnp.ones(
        2, jnp.float32)
    fns = {n: f.lower(x0).compile() for n, f in rollouts(x0, torque, a.steps).items()}
    best = dict.fromkeys(fns, float("inf"))
    for _ in range(a.repeat):  # interleaved: a noisy machine slows every variant alike
        for n, f in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(x0))
            best[n] = min(best[n], time.perf_counter() - t0)
    print(f"RK4 step alone, batch {a.batch}, {a.steps} steps, one device "
          f"(best of {a.repeat}):")
    for n, t in best.items():
        print(f"  {n:16s} {t / a.steps * 1e6:8.2f} us/step")


if __name__ == "__main__":
    from wmrjax.cli.parsing import program_start

    program_start()
    main()
