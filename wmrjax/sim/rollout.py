"""Closed-loop rollouts: fixed-step RK4 inside one ``lax.scan``, sampled control.

Time grid: the controller runs every ``control_period`` seconds (``N = t_final /
control_period`` samples, ``t_k = k * control_period``); between samples its torque is held
(zero-order hold) while the plant is integrated by ``substeps = control_period / dt`` RK4
steps of ``dt``. Both ratios must be whole numbers.

The reference does not depend on the state, so it is sampled on the control grid before
the loop (the loop only reads it). The controller sees ``meas = state + noise``; the plant
runs with its *true* parameters ``plant`` while the controller uses ``nominal``: their
difference is the model uncertainty.

The actuators (:mod:`wmrjax.plant.actuators`, optional) stand between the two: the
controller commands a torque, the plant gets what the actuators deliver (clipped at
their current and voltage limits, lagged), evaluated in every RK4 stage where it depends
on the wheel speed. The record's ``torque`` and the cost's terms are the *applied* torque.

``rollout`` returns the whole record (:class:`~wmrjax.sim.trajectory.Trajectory`);
``rollout_terms`` runs the same loop but keeps only running sums of the tuning cost's
terms in the carry (:mod:`wmrjax.sim.running`), so its memory does not grow with the horizon
under differentiation (what the tuner uses).
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from wmrjax.controllers.base import Controller
from wmrjax.plant.actuators import Actuators
from wmrjax.plant.angles import wrap_angle
from wmrjax.plant.dynamics import PlantTerms, plant_terms, state_derivative, wheel_rates
from wmrjax.plant.params import RobotParams
from wmrjax.plant.reference import Reference, heading_nodes, model_heading, model_heading_step
from wmrjax.sensing.loop import (
    Sensing,
    SensingParams,
    check_sensing,
    hold_command,
    rms_estimate_error,
    sensing_start,
    sensing_step,
    sensor_key_halves,
)
from wmrjax.sim import running
from wmrjax.sim.running import RunTerms
from wmrjax.sim.trajectory import Trajectory
from wmrjax.uncertainty.streams import InputStream

__all__ = ["HEADING_MODELS", "DivergenceBound", "TimeGrid", "compiled_loops", "make_time_grid",
           "rk4_step", "rollout", "rollout_terms", "sqrt_segment", "stream_segment"]

Array = Any

#: How the model heading (the heading error's reference) is made: ``"plant"`` integrates
#: the zero dynamics with the simulated plant's ``a`` from the robot's initial heading (the
#: default); ``"nominal"`` with the controller's nominal ``a`` from the reference's own
#: initial heading (what every run did before robot files existed).
HEADING_MODELS = ("plant", "nominal")


@dataclasses.dataclass(frozen=True)
class DivergenceBound:
    """A run is marked diverged as soon as, at a control sample, the state or torque is
    non-finite, or ``|q - q_d| > position_error`` (m, either axis; only for controllers
    that track the reference, not for open-loop torque), or the CoM speed
    ``|qdot| > speed`` (m/s), or ``|T| > torque`` (N m, either wheel)."""

    position_error: float = 10.0
    speed: float = 50.0
    torque: float = 1.0e4


@dataclasses.dataclass(frozen=True)
class TimeGrid:
    """Validated time discretisation (all in s): ``n_samples * control_period = t_final``."""

    t_final: float
    dt: float
    control_period: float
    n_samples: int
    substeps: int


def _whole_ratio(num: float, den: float) -> int | None:
    k = round(num / den)
    return k if k >= 1 and math.isclose(k * den, num, rel_tol=1e-9, abs_tol=0.0) else None


def make_time_grid(t_final: float, dt: float, control_period: float | None = None) -> TimeGrid:
    """Check and build the time grid; raises ``ValueError`` naming the bad value."""
    for name, value in (("t_final", t_final), ("dt", dt)):
        if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
            raise ValueError(f"{name}={value!r} is not allowed; allowed: a finite number > 0 s")
    control_period = dt if control_period is None else control_period
    if (
        not isinstance(control_period, (int, float))
        or not math.isfinite(control_period)
        or control_period <= 0
    ):
        raise ValueError(
            f"control_period={control_period!r} is not allowed; allowed: a finite number > 0 s"
        )
    substeps = _whole_ratio(control_period, dt)
    if substeps is None:
        raise ValueError(
            f"control_period={control_period!r} is not a whole multiple of dt={dt!r}; allowed: "
            "control_period = k * dt with k = 1, 2, ..."
        )
    n = _whole_ratio(t_final, control_period)
    if n is None:
        raise ValueError(
            f"t_final={t_final!r} is not a whole multiple (>= 1) of control_period="
            f"{control_period!r}; allowed: t_final = N * control_period with N = 1, 2, ..."
        )
    return TimeGrid(float(t_final), float(dt), float(control_period), n, substeps)


def rk4_step(params: RobotParams | PlantTerms, state: Array, torque: Array,
             disturbance: Array | None, dt: float) -> Array:
    """One classical Runge-Kutta step of ``dt`` seconds with the torque held constant.

    ``params`` may be the plant's precomputed :class:`~wmrjax.plant.dynamics.PlantTerms`."""
    f = partial(state_derivative, params, torque=torque, disturbance=disturbance)
    k1 = f(state)
    k2 = f(state + (dt / 2) * k1)
    k3 = f(state + (dt / 2) * k2)
    k4 = f(state + dt * k3)
    return state + (dt / 6) * (k1 + 2 * k2 + 2 * k3 + k4)


def rollout(
    controller: Controller,
    gains: Any,
    plant: RobotParams,
    reference: Reference,
    nominal: RobotParams | None = None,
    *,
    t_final: float = 40.0,
    dt: float = 1e-3,
    control_period: float | None = None,
    state0: Array | None = None,
    disturbance: Array | None = None,
    measurement_noise: Array | None = None,
    bound: DivergenceBound = DivergenceBound(),
    checkpoint_every: int | None = None,
    actuators: Actuators | None = None,
    heading_model: str = "plant",
    sensing: Sensing | None = None,
    sensing_params: SensingParams | None = None,
    sensor_key: Array | None = None,
) -> Trajectory:
    """Simulate the closed loop and return its :class:`~wmrjax.sim.trajectory.Trajectory`.

    Args:
        controller: static structure (see :mod:`wmrjax.controllers`).
        gains: the controller's gains pytree (traced: new values do not recompile).
        plant: the true plant parameters.
        reference: the reference trajectory (a pytree).
        nominal: the controller's model of the plant (default: ``plant``, a perfect model).
        t_final: horizon, s (a whole multiple of ``control_period``).
        dt: RK4 integration step, s.
        control_period: controller sample period, s (a whole multiple of ``dt``; default dt).
        state0: (5,) initial state; default at rest on ``q_d(0)`` with the reference heading.
        disturbance: (N, 2) torque disturbance ``D`` per control sample, N m (default 0).
        measurement_noise: (N, 5) additive noise on the measured state (default 0).
        bound: when a run counts as diverged (static).
        checkpoint_every: for reverse-mode gradients through long runs: split the time loop
            into segments of this many control samples and rematerialise each segment on
            the backward pass (``jax.checkpoint``), so the stored residuals are one carry
            per segment plus one segment's steps: O(sqrt(N)) memory with
            :func:`sqrt_segment`. Must divide ``N``. Results equal the plain loop to
            rounding (a different compilation may fuse differently).
        actuators: the wheel actuators' limits (:class:`~wmrjax.plant.actuators.Actuators`,
            static); ``None`` or an ideal one: the plant gets the commanded torque. The
            trajectory's ``torque`` is then the *applied* torque at each sample,
            ``torque_cmd`` the commanded one, ``saturated`` whether a limit bound.
        heading_model: ``"plant"`` or ``"nominal"`` (see :data:`HEADING_MODELS`): which
            ``a`` and initial heading the recorded ``heading_model`` is integrated with.
        sensing: what the controller sees (:class:`~wmrjax.sensing.Sensing`, static):
            sensors, an estimator, a measurement delay, a held command. ``None`` or
            ``Sensing()``: the full state plus ``measurement_noise``, the loop as it
            always was. Otherwise the controller gets the estimate, the trajectory's
            ``estimate`` records it (the metrics use the true state).
        sensing_params: the chain's traced magnitudes (noise levels, the estimator's
            covariances; :meth:`~wmrjax.sensing.Sensing.params`, the default).
        sensor_key: the PRNG key of the sensors' noise (default ``PRNGKey(0)``; the
            ensembles derive one per run, :func:`wmrjax.sensing.sensor_key`).

    The static arguments (controller, time grid, bound) are checked here, before any
    compilation; the rest is one jitted ``lax.scan``.
    """
    grid = _check(controller, plant, nominal, reference, t_final, dt, control_period, state0,
                  disturbance, measurement_noise, checkpoint_every, bound, actuators,
                  heading_model)
    nominal = plant if nominal is None else nominal
    chain, sparams, skey = _sensing_args(sensing, sensing_params, sensor_key, nominal, grid)
    return _rollout(controller, gains, plant, reference, nominal,
                    state0, disturbance, measurement_noise, grid, bound, checkpoint_every, True,
                    None, _actuators(actuators), heading_model, chain, sparams, skey)


def rollout_terms(
    controller: Controller,
    gains: Any,
    plant: RobotParams,
    reference: Reference,
    nominal: RobotParams | None = None,
    *,
    t_final: float = 40.0,
    dt: float = 1e-3,
    control_period: float | None = None,
    state0: Array | None = None,
    disturbance: Array | None = None,
    measurement_noise: Array | None = None,
    bound: DivergenceBound = DivergenceBound(),
    checkpoint_every: int | None = None,
    stream: InputStream | None = None,
    actuators: Actuators | None = None,
    heading_model: str = "plant",
    sensing: Sensing | None = None,
    sensing_params: SensingParams | None = None,
    sensor_key: Array | None = None,
) -> RunTerms:
    """The same closed loop as :func:`rollout` (same arguments), returning only the tuning
    cost's terms (:class:`~wmrjax.sim.running.RunTerms`), accumulated inside the loop.

    Nothing per sample is recorded; with ``checkpoint_every`` the reverse pass stores one
    carry per segment plus one segment's steps. The terms equal
    ``wmrjax.tune.cost.run_terms(rollout(...))`` to rounding (tested in float64).

    ``stream``: the realisation's noise and disturbance as an
    :class:`~wmrjax.uncertainty.streams.InputStream`
    (:meth:`wmrjax.uncertainty.scenarios.Scenario.stream`), made in the loop a segment at
    a time (``checkpoint_every`` samples, else :func:`stream_segment`) instead of read from
    ``(N, ...)`` arrays, and the reference sampled per segment too: then nothing of length
    N exists, and without ``checkpoint_every`` (e.g. under ``jax.jacfwd``) memory does not
    depend on the horizon at all (tested). Not together with ``disturbance`` /
    ``measurement_noise``.
    """
    if stream is not None and (disturbance is not None or measurement_noise is not None):
        raise ValueError("rollout_terms: pass either stream= (an InputStream) or the "
                         "disturbance / measurement_noise arrays, not both")
    if stream is not None and not isinstance(stream, InputStream):
        raise TypeError(f"stream must be a wmrjax.uncertainty.streams.InputStream, got "
                        f"{type(stream).__name__}")
    grid = _check(controller, plant, nominal, reference, t_final, dt, control_period, state0,
                  disturbance, measurement_noise, checkpoint_every, bound, actuators,
                  heading_model)
    nominal = plant if nominal is None else nominal
    chain, sparams, skey = _sensing_args(sensing, sensing_params, sensor_key, nominal, grid)
    return _rollout(controller, gains, plant, reference, nominal,
                    state0, disturbance, measurement_noise, grid, bound, checkpoint_every, False,
                    stream, _actuators(actuators), heading_model, chain, sparams, skey)


def _sensing_args(sensing: Sensing | None, sensing_params: SensingParams | None,
                  sensor_key: Array | None, nominal: RobotParams, grid: TimeGrid
                  ) -> tuple[Sensing | None, SensingParams | None, Array | None]:
    """The sensing chain (``None`` when ideal) and, for a real one, its traced magnitudes
    (the defaults made here, so a call with and one without them compile the same
    program) and key."""
    chain = check_sensing(sensing, grid.control_period)
    if chain is None:
        return None, None, None
    if sensing_params is None:
        sensing_params = chain.params(nominal, grid.control_period)
    return chain, sensing_params, jax.random.PRNGKey(0) if sensor_key is None else sensor_key


def _actuators(actuators: Actuators | None) -> Actuators | None:
    """``None`` for an ideal actuator: one compiled program for 'no limits'."""
    return None if actuators is None or actuators.ideal else actuators


def compiled_loops() -> int:
    """How many programs the rollout's jitted loop (:func:`rollout` and
    :func:`rollout_terms`) has compiled in this process: for checks that new gains, plant
    parameters or seeds (traced values) compile nothing new."""
    return int(_rollout._cache_size())  # type: ignore[attr-defined]


def _check(controller: Any, plant: Any, nominal: Any, reference: Any, t_final: float,
           dt: float, control_period: float | None, state0: Any, disturbance: Any,
           measurement_noise: Any, checkpoint_every: Any, bound: Any,
           actuators: Any = None, heading_model: Any = "plant") -> TimeGrid:
    """Validate the static structure and shapes of a rollout's arguments (before any
    compilation) and return the time grid."""
    grid = make_time_grid(t_final, dt, control_period)
    if not isinstance(controller, Controller):
        raise TypeError(f"controller={controller!r} is not a wmrjax Controller")
    if not isinstance(plant, RobotParams):
        raise TypeError(f"plant must be a RobotParams, got {type(plant).__name__}")
    if nominal is not None and not isinstance(nominal, RobotParams):
        raise TypeError(f"nominal must be a RobotParams, got {type(nominal).__name__}")
    if not isinstance(reference, Reference):
        raise TypeError(f"reference must be a wmrjax Reference, got {type(reference).__name__}")
    if not isinstance(bound, DivergenceBound):
        raise TypeError(f"bound must be a wmrjax.sim.rollout.DivergenceBound, got "
                        f"{type(bound).__name__}")
    if actuators is not None and not isinstance(actuators, Actuators):
        raise TypeError(f"actuators must be a wmrjax.plant.actuators.Actuators or None, got "
                        f"{type(actuators).__name__}")
    anti_windup = getattr(controller, "anti_windup", "none")
    if anti_windup != "none" and getattr(controller, "limits", None) is None:
        raise ValueError(
            f"{type(controller).__name__}.anti_windup={anti_windup!r} needs the "
            "actuator limits it clamps against; allowed: set limits= (e.g. "
            "controller.replace(limits=robot.actuators)) or anti_windup='none'")
    if heading_model not in HEADING_MODELS:
        raise ValueError(f"heading_model={heading_model!r} is not allowed; allowed: "
                         f"{', '.join(HEADING_MODELS)}")
    for name, arr, width in (("disturbance", disturbance, 2), ("measurement_noise",
                                                              measurement_noise, 5)):
        if arr is not None and tuple(np.shape(arr))[-2:] != (grid.n_samples, width):
            raise ValueError(
                f"{name} has shape {np.shape(arr)}; allowed: (N, {width}) with N = "
                f"{grid.n_samples} control samples"
            )
    if state0 is not None and tuple(np.shape(state0))[-1:] != (5,):
        raise ValueError(f"state0 has shape {np.shape(state0)}; allowed: (5,)")
    if checkpoint_every is not None and (
        not isinstance(checkpoint_every, int) or checkpoint_every < 1
        or grid.n_samples % checkpoint_every
    ):
        raise ValueError(
            f"checkpoint_every={checkpoint_every!r} is not allowed; allowed: a whole number of "
            f"control samples dividing N = {grid.n_samples} (e.g. {sqrt_segment(grid.n_samples)})"
        )
    return grid


def sqrt_segment(n: int) -> int:
    """The divisor of ``n`` closest to ``sqrt(n)``: the checkpoint segment length that
    balances stored carries (``n / L``) against one segment's residuals (``L``)."""
    return min(_divisors(n), key=lambda d: (abs(d - math.sqrt(n)), d))


def stream_segment(n: int, target: int = 256) -> int:
    """The divisor of ``n`` closest to ``target`` (on a log scale): the segment length of a
    streamed loop that is not checkpointed. Fixed rather than ~sqrt(n), so the loop's
    memory does not depend on the horizon at all; long enough that each segment's draws
    are vectorised and its fixed per-segment cost amortised."""
    return min(_divisors(n), key=lambda d: (abs(math.log(d / target)), d))


def _divisors(n: int) -> list[int]:
    """Every divisor of ``n`` (the candidate segment lengths)."""
    small = [d for d in range(1, math.isqrt(n) + 1) if n % d == 0]
    return small + [n // d for d in small]


@partial(jax.jit, static_argnums=(0, 8, 9, 10, 11, 13, 14, 15))
def _rollout(controller: Controller, gains: Any, plant: RobotParams, reference: Reference,
             nominal: RobotParams, state0: Array | None, disturbance: Array | None,
             measurement_noise: Array | None, grid: TimeGrid,
             bound: DivergenceBound, checkpoint_every: int | None,
             record: bool, inputs: InputStream | None = None,
             actuators: Actuators | None = None,
             heading_model: str = "plant", sensing: Sensing | None = None,
             sensing_params: SensingParams | None = None,
             sensor_key: Array | None = None) -> Trajectory | RunTerms:
    """The loop of :func:`rollout` (``record``: the per-sample Trajectory) and of
    :func:`rollout_terms` (not ``record``: running sums in the carry, no per-sample output).
    ``actuators`` is ``None`` for an ideal actuator and ``sensing`` for the ideal sensing
    chain (then the loop is the one it always was)."""
    dtype = jnp.result_type(float)
    n, tc = grid.n_samples, grid.control_period
    t = jnp.arange(n, dtype=dtype) * jnp.asarray(tc, dtype)
    if inputs is None:
        ref = reference.sample(t)
        ref0 = jax.tree_util.tree_map(lambda x: x[0], ref)
    else:
        # Streamed: nothing of length N, the reference included. Each segment samples
        # its stretch of the reference (and its velocities at the heading's RK4 nodes),
        # and the loop carries the model heading, advancing it one RK4 step per sample
        # (model_heading_step: the whole-grid integration's operations, the same numbers).
        assert not record, "streamed inputs are for rollout_terms"
        ref0 = jax.tree_util.tree_map(lambda x: x[0], reference.sample(t[:1]))
    if state0 is None:
        state0 = jnp.concatenate([ref0.q, ref0.heading[None], ref0.qd])
    state0 = jnp.asarray(state0, dtype)
    if heading_model == "plant":  # the simulated plant's zero dynamics, from its own heading
        heading_a, heading_start = plant.a, state0[2]
    else:
        heading_a, heading_start = nominal.a, None
    if inputs is None:
        heading_model_k = model_heading(reference, t, heading_a, heading_start)
    else:
        heading0 = jnp.asarray(reference.heading(t[0]) if heading_start is None
                               else heading_start, dtype)
    if inputs is None:
        if disturbance is None:
            disturbance = jnp.zeros((n, 2), dtype)
        if measurement_noise is None:
            measurement_noise = jnp.zeros((n, 5), dtype)
        noise0 = measurement_noise[0]
    else:  # made in the loop from the stream: the loop reads the sample index instead
        noise0 = inputs.noise_at(0)

    if sensing is None:
        cstate0 = controller.init(gains, nominal, state0 + noise0, ref0, tc)
        sense0 = None
    else:
        assert sensing_params is not None and sensor_key is not None
        sparams = sensing_params
        start_key, skey = sensor_key_halves(sensor_key)  # once, not in every sample
        seen0, sense0 = sensing_start(sensing, sparams, state0, noise0, plant, nominal, tc,
                                      start_key)
        cstate0 = controller.init(gains, nominal, seen0, ref0, tc)

    # The plant's constants once, not in every RK stage (see PlantTerms: why).
    terms = plant_terms(plant)
    act = actuators
    lag = act is not None and act.torque_lag is not None
    # The RK4 steps carry the lag's delivered torque beside the state when the applied
    # torque changes within a step (a lag, or bounds that follow the wheel speed).
    augmented = act is not None and (lag or act.speed_dependent)

    def wheel_speed(x: Array) -> Array | None:
        """The plant's wheel speeds (rad/s), where the torque-speed line needs them."""
        if act is None or not act.speed_dependent:
            return None
        return wheel_rates(plant, x[2], x[3:5])

    def substep_fn(target: Array, dist_k: Array) -> Any:
        """One RK4 step of ``dt`` of the plant (and of the lag's delivered torque), with
        ``target`` the command after the current limit (the command itself if ideal)."""
        if not augmented:  # one torque in every stage: the loop as it always was
            return lambda _, x: rk4_step(terms, x, target, dist_k, grid.dt)
        assert act is not None

        def f(y: Any) -> Any:
            x, t_a = y
            applied = act.apply(t_a if lag else target, wheel_speed(x))
            dx = state_derivative(terms, x, applied, dist_k)
            # without a lag the second component is an unused passenger (held)
            return dx, ((target - t_a) / act.torque_lag if lag else jnp.zeros_like(t_a))

        def step(_: Any, y: Any) -> Any:
            h = grid.dt
            add = lambda a, b, c: jax.tree_util.tree_map(lambda u, v: u + c * v, a, b)  # noqa: E731
            k1 = f(y)
            k2 = f(add(y, k1, h / 2))
            k3 = f(add(y, k2, h / 2))
            k4 = f(add(y, k3, h))
            dx = (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            new_x = y[0] + (h / 6) * dx
            if not lag:
                return new_x, y[1]
            return new_x, y[1] + (h / 6) * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])

        return step

    def sample_step(carry, xs):
        state, cstate, alive, diverged_at, sums, t_lag, n_sat, sense = carry
        ref_k, noise_k, dist_k, heading_k = xs
        if sensing is None:
            meas, sense_new, x_hat = state + noise_k, None, None
        else:
            meas, x_hat, sense_new = sensing_step(sensing, sparams, sense, state, noise_k,
                                                  plant, nominal, tc, skey)
        torque, cstate_new, signals = controller.step(gains, cstate, nominal, meas, ref_k, tc)
        torque = jnp.asarray(torque, dtype)
        if sensing is not None:  # the command sent: sampled every `hold` samples
            assert sense_new is not None
            torque, sense_new = hold_command(sensing, sense_new, torque, sense.k)
        if act is None:
            target = applied = torque
            saturated = jnp.asarray(False)
        else:
            target = act.current_limited(torque)
            delivered = t_lag if lag else target
            applied = act.apply(delivered, wheel_speed(state))
            saturated = jnp.any(target != torque) | jnp.any(applied != delivered)
        substep = substep_fn(target, dist_k)
        y0 = (state, t_lag) if augmented else state

        if grid.substeps == 1:
            y1 = substep(0, y0)
        else:
            y1 = jax.lax.fori_loop(0, grid.substeps, substep, y0)
        new_state, new_lag = y1 if augmented else (y1, t_lag)

        ok = (
            jnp.all(jnp.isfinite(new_state))
            & jnp.all(jnp.isfinite(torque))
            & (jnp.all(jnp.abs(ref_k.q - state[0:2]) <= bound.position_error)
               | (not controller.tracks_reference))
            & (jnp.sum(state[3:5] ** 2) <= bound.speed**2)
            & jnp.all(jnp.abs(torque) <= bound.torque)
        )
        if lag:
            ok = ok & jnp.all(jnp.isfinite(new_lag))
        still = alive & ok
        diverged_at = jnp.where(alive & ~ok, ref_k.t, diverged_at)
        # Freeze everything once diverged: no NaN or runaway value leaves the loop.
        out_torque = jnp.where(still, applied, 0.0)
        out_cmd = jnp.where(still, torque, 0.0)
        out_sat = still & saturated
        next_state = jnp.where(still, new_state, state)
        next_lag = jnp.where(still, new_lag, t_lag)
        cstate_next = jax.tree_util.tree_map(lambda a, b: jnp.where(still, a, b), cstate_new,
                                             cstate)
        signals = {k: jnp.where(still, v, 0.0) for k, v in signals.items()}
        n_sat = n_sat + out_sat.astype(dtype)
        # The sample counter always advances (the same for every run of a batch, so it
        # stays unbatched under vmap: the chain's branches on it stay branches).
        next_sense = None
        if sensing is not None:
            assert sense_new is not None
            next_sense = dataclasses.replace(jax.tree_util.tree_map(
                lambda a, b: jnp.where(still, a, b), sense_new, sense), k=sense_new.k)
        if record:
            carry_next = (next_state, cstate_next, still, diverged_at, sums, next_lag, n_sat,
                          next_sense)
            out_hat = None if x_hat is None else jnp.where(still, x_hat, 0.0)
            return carry_next, (state, out_torque, out_cmd, out_sat, signals, out_hat)
        sums = running.update(sums, ref_k.q - state[0:2],
                              wrap_angle(heading_k - state[2]), out_torque)
        return (next_state, cstate_next, still, diverged_at, sums, next_lag, n_sat,
                next_sense), None

    sums0 = None if record else running.start(dtype)
    # The lag's delivered torque starts at 0: the motors are off before the first sample.
    carry0 = (state0, cstate0, jnp.asarray(True), jnp.asarray(jnp.inf, dtype), sums0,
              jnp.zeros(2, dtype), jnp.zeros((), dtype), sense0)
    if inputs is not None:
        # Segments of the loop, each drawing its own inputs first (a block of samples at a
        # time: vectorised, and O(segment) memory), checkpointed if asked.
        seg = checkpoint_every or stream_segment(n)
        tc_ = jnp.asarray(tc, dtype)

        def streamed(c, _):
            inner, heading, stream_x, b = c
            stream_x, z_seg, d_seg = inputs.draw_block(stream_x, b, seg)
            k_seg = b.astype(jnp.int32) * seg + jnp.arange(seg, dtype=jnp.int32)
            t_seg = k_seg.astype(dtype) * tc_
            ref_seg = reference.sample(t_seg)
            # the reference at the heading's RK4 nodes, for the whole segment at once
            nodes = heading_nodes(reference, t_seg, (k_seg + 1).astype(dtype) * tc_,
                                  qd0=ref_seg.qd)

            # The segment's inputs are read by index, not scanned over: as scan inputs
            # they would be transposed to time-major under vmap, and XLA fuses the draw
            # into that transpose, which it emits element by element (unvectorised).
            def indexed_step(c, xs_j):
                inner, heading = c
                ref_k, node, j = xs_j
                noise_k, dist_k = inputs.read(z_seg, d_seg, j)
                inner, _ = sample_step(inner, (ref_k, noise_k, dist_k, heading))
                return (inner, model_heading_step(heading, node, heading_a)), None

            (inner, heading), _ = jax.lax.scan(
                indexed_step, (inner, heading), (ref_seg, nodes, jnp.arange(seg)))
            return (inner, heading, stream_x, b + jnp.uint32(1)), None

        if checkpoint_every is not None:
            streamed = jax.checkpoint(streamed)
        # The segment index rides in the carry (not an arange to scan over), so nothing
        # in the program grows with N.
        (carry, _, _, _), _ = jax.lax.scan(
            streamed, (carry0, heading0, inputs.start(), jnp.uint32(0)), None,
            length=n // seg)
        return _finish(carry, n, tc, dtype)
    # The model heading is only read in the loop when the terms are accumulated there.
    xs = (ref, measurement_noise, disturbance, None if record else heading_model_k)
    if checkpoint_every is None:
        carry, ys = jax.lax.scan(sample_step, carry0, xs)
    else:
        seg = checkpoint_every

        @jax.checkpoint
        def segment(c, xs_seg):
            return jax.lax.scan(sample_step, c, xs_seg)

        split = jax.tree_util.tree_map(lambda x: x.reshape(n // seg, seg, *x.shape[1:]), xs)
        carry, ys = jax.lax.scan(segment, carry0, split)
        ys = jax.tree_util.tree_map(lambda y: y.reshape(n, *y.shape[2:]), ys)
    if not record:
        return _finish(carry, n, tc, dtype)
    final, _, alive, diverged_at, _, _, _, _ = carry
    states, torques, commands, saturated, signals, estimates = ys
    return Trajectory(
        t=t, state=states, reference=ref, heading_model=heading_model_k, torque=torques,
        signals=signals, final_state=final, diverged=~alive, diverged_at=diverged_at,
        torque_cmd=commands, saturated=saturated, estimate=estimates,
    )


def _finish(carry: Any, n: int, tc: float, dtype: Any) -> RunTerms:
    """The :class:`RunTerms` of a loop that accumulated its terms (not ``record``)."""
    final, _, alive, diverged_at, sums, _, n_sat, sense = carry
    return RunTerms(terms=running.finish(sums.total, n, jnp.asarray(tc, dtype)),
                    final_state=final, diverged=~alive, diverged_at=diverged_at,
                    saturated=n_sat / n,
                    estimate_error=None if sense is None else rms_estimate_error(sense, n))
