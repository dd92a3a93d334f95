"""The sensing chain in the closed loop (wmrjax.sensing.loop + the rollout).

* ideal sensing is the loop as it always was, bit for bit (``paper`` keeps its numbers);
* measurement delay and a held command against a second, plain-Python implementation of
  the loop's timing (a deque of estimates, a held torque);
* the accumulated estimate error equals the recorded estimate's, the ensemble's sensor
  noise is the same in arrays and streamed modes, the same key gives the same numbers;
* gradients of the tuning cost through an EKF (gains and the EKF's covariances) against
  central finite differences, forward and reverse mode;
* no recompilation for new noise levels; bad configurations are errors before compiling;
* robot files and the programs' flags name the sensing.
"""

from __future__ import annotations

import collections
import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wmrjax as W
from wmrjax.controllers import get_controller
from wmrjax.montecarlo.ensemble import ensemble_rollout, ensemble_terms
from wmrjax.plant.params import RobotParams
from wmrjax.robots.files import Robot, RobotFileError
from wmrjax.sensing.estimators import EKF, AlphaBeta, PassThrough
from wmrjax.sensing.loop import Sensing, load_sensing
from wmrjax.sensing.sensors import Encoders, Gyro, IdealSensors, PositionFix, SensorSuite
from wmrjax.sim.rollout import compiled_loops, rk4_step, rollout, rollout_terms
from wmrjax.uncertainty.inputs import Drawn, Streamed
from wmrjax.uncertainty.scenarios import get_scenario

PARAMS = RobotParams()
REF = W.paper_reference()
TC = 0.01
SUITE = SensorSuite(encoders=Encoders(None), gyro=Gyro(noise_density=1e-3, bias_walk=1e-4,
                                                       bias_std=1e-3),
                    fix=PositionFix(rate=20.0, latency=0.02, std=(0.003, 0.003, 0.01)))
REAL = Sensing(SUITE, EKF())


def test_ideal_sensing_is_the_original_loop_bit_for_bit():
    c = get_controller("fsmc")
    g = c.default_gains()
    noise = 0.01 * jax.random.normal(jax.random.PRNGKey(3), (400, 5))
    base = rollout(c, g, PARAMS, REF, t_final=4.0, control_period=TC, measurement_noise=noise)
    for s in (None, Sensing(), Sensing(IdealSensors(), "passthrough", delay=0, hold=1)):
        tr = rollout(c, g, PARAMS, REF, t_final=4.0, control_period=TC,
                     measurement_noise=noise, sensing=s)
        np.testing.assert_array_equal(np.asarray(tr.state), np.asarray(base.state))
        np.testing.assert_array_equal(np.asarray(tr.torque), np.asarray(base.torque))
        assert tr.estimate is None


def _plain_loop(controller, gains, n, delay, hold, noise):
    """The loop's timing written again, eagerly: the controller at sample k sees the
    measurement of sample k - delay; the command is refreshed every ``hold`` samples."""
    t = np.arange(n) * TC
    ref = REF.sample(jnp.asarray(t))
    ref_k = lambda k: jax.tree_util.tree_map(lambda x: x[k], ref)  # noqa: E731
    x = jnp.concatenate([ref.q[0], ref.heading[:1], ref.qd[0]])
    meas0 = x + noise[0]
    cstate = controller.init(gains, PARAMS, meas0, ref_k(0), TC)
    buffer = collections.deque([meas0] * delay)
    held, states, torques = None, [], []
    for k in range(n):
        meas = x + noise[k]
        if delay:
            buffer.append(meas)
            seen = buffer.popleft()
        else:
            seen = meas
        torque, cstate, _ = controller.step(gains, cstate, PARAMS, seen, ref_k(k), TC)
        if k % hold == 0:
            held = torque
        states.append(x)
        torques.append(held)
        for _ in range(10):
            x = rk4_step(PARAMS, x, held, None, TC / 10)
    return np.asarray(states), np.asarray(torques)


@pytest.mark.parametrize("delay,hold", [(2, 1), (0, 3), (1, 2)])
def test_delay_and_hold_match_a_plain_loop(delay, hold):
    c = get_controller("smc", switch="tanh")
    g = c.default_gains()
    n = 60
    noise = 0.002 * np.asarray(jax.random.normal(jax.random.PRNGKey(1), (n, 5)))
    tr = rollout(c, g, PARAMS, REF, t_final=n * TC, dt=TC / 10, control_period=TC,
                 measurement_noise=jnp.asarray(noise),
                 sensing=Sensing(IdealSensors(), "passthrough", delay=delay, hold=hold))
    states, torques = _plain_loop(c, g, n, delay, hold, noise)
    np.testing.assert_allclose(np.asarray(tr.state), states, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(tr.torque), torques, rtol=1e-11, atol=1e-12)
    # what the estimator made (pass-through: the measurement) is recorded undelayed
    np.testing.assert_allclose(np.asarray(tr.estimate), states + noise, atol=1e-12)


def test_a_delay_makes_a_difference_and_the_command_is_held():
    c = get_controller("smc")
    g = c.default_gains()
    plain = rollout(c, g, PARAMS, REF, t_final=2.0, control_period=TC)
    held = rollout(c, g, PARAMS, REF, t_final=2.0, control_period=TC,
                   sensing=Sensing(hold=4))
    tq = np.asarray(held.torque)
    assert np.all(tq[1:4] == tq[0]) and np.all(tq[5:8] == tq[4])
    assert not np.array_equal(np.asarray(plain.state), np.asarray(held.state))


def test_accumulated_estimate_error_equals_the_recorded_one():
    c = get_controller("smc")
    g = c.default_gains()
    key = jax.random.PRNGKey(5)
    kw = dict(t_final=3.0, control_period=TC, sensing=REAL, sensor_key=key)
    tr = rollout(c, g, PARAMS, REF, **kw)
    rt = rollout_terms(c, g, PARAMS, REF, **kw)
    rec = W.analysis.metrics.summarise(tr)
    assert float(rt.estimate_error) == pytest.approx(float(rec["rms_estimate_pos"]), rel=1e-10)
    for k in rt.terms:
        assert float(rt.terms[k]) == pytest.approx(float(W.tune.cost.run_terms(tr)[k]),
                                                   rel=1e-9)
    # the estimate tracks the truth to the fix's noise, not better and not far worse
    assert 1e-4 < float(rec["rms_estimate_pos"]) < 0.01
    # the same key: the same numbers; another key: others
    again = rollout(c, g, PARAMS, REF, **kw)
    np.testing.assert_array_equal(np.asarray(again.estimate), np.asarray(tr.estimate))
    other = rollout(c, g, PARAMS, REF, **{**kw, "sensor_key": jax.random.PRNGKey(6)})
    assert not np.array_equal(np.asarray(other.estimate), np.asarray(tr.estimate))


def test_ensemble_sensor_noise_is_the_same_drawn_or_streamed():
    c = get_controller("fl")
    g = c.default_gains()
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    kw = dict(t_final=2.56, dt=1e-3, control_period=TC, sensing=REAL)
    scen = get_scenario("paper")
    a = ensemble_terms(c, g, scen, keys, PARAMS, REF, inputs=Drawn(), **kw)
    b = ensemble_terms(c, g, scen, keys, PARAMS, REF, inputs=Streamed(), **kw)
    np.testing.assert_allclose(np.asarray(a.estimate_error), np.asarray(b.estimate_error),
                               rtol=1e-8)
    for k in a.terms:
        np.testing.assert_allclose(np.asarray(a.terms[k]), np.asarray(b.terms[k]), rtol=1e-8)
    tr = ensemble_rollout(c, g, scen, keys, PARAMS, REF, **kw)
    assert tr.estimate.shape == (3, 256, 5)
    # runs differ from each other (each run's sensors draw their own noise)
    assert not np.allclose(np.asarray(tr.estimate[0] - tr.state[0]),
                           np.asarray(tr.estimate[1] - tr.state[1]))


def _cost_fn(sensing, controller):
    g0 = controller.default_gains()
    key = jax.random.PRNGKey(2)

    def cost(rho, fix_std):
        g = g0.replace(rho=jnp.stack([rho, rho]))
        sp = sensing.params(PARAMS, TC)
        sp = dataclasses.replace(sp, estimator=dataclasses.replace(sp.estimator,
                                                                    fix_std=fix_std))
        rt = rollout_terms(controller, g, PARAMS, REF, t_final=0.6, control_period=TC,
                           sensing=sensing, sensing_params=sp, sensor_key=key)
        return rt.terms["track"] + 0.1 * rt.terms["chatter"] + rt.estimate_error

    return cost


def test_gradient_through_the_ekf_matches_central_differences():
    c = get_controller("smc", switch="tanh")
    cost = _cost_fn(REAL, c)
    kf = jnp.asarray(float(c.default_gains().rho[0]))
    fs = REAL.params(PARAMS, TC).estimator.fix_std
    g_kf, g_fs = jax.grad(cost, argnums=(0, 1))(kf, fs)
    h = 1e-6
    fd_kf = (cost(kf + h, fs) - cost(kf - h, fs)) / (2 * h)
    assert float(g_kf) == pytest.approx(float(fd_kf), rel=1e-5)
    direction = jnp.asarray([1.0, -0.5, 2.0]) * fs
    fd_fs = (cost(kf, fs + h * direction) - cost(kf, fs - h * direction)) / (2 * h)
    assert float(g_fs @ direction) == pytest.approx(float(fd_fs), rel=1e-5)
    _, tangent = jax.jvp(lambda a, b: cost(a, b), (kf, fs), (jnp.asarray(1.0), direction))
    assert float(tangent) == pytest.approx(float(fd_kf + fd_fs), rel=1e-5)


def test_new_noise_levels_and_keys_do_not_recompile():
    c = get_controller("fl")
    g = c.default_gains()
    kw = dict(t_final=0.5, control_period=TC, sensing=REAL)
    rollout_terms(c, g, PARAMS, REF, sensor_key=jax.random.PRNGKey(0), **kw)
    before = compiled_loops()
    sp = REAL.params(PARAMS, TC)
    sp = dataclasses.replace(sp, sensors=dataclasses.replace(sp.sensors,
                                                              fix_std=sp.sensors.fix_std * 2))
    rollout_terms(c, g, PARAMS, REF, sensor_key=jax.random.PRNGKey(1), sensing_params=sp, **kw)
    assert compiled_loops() == before


def test_bad_sensing_is_an_error_before_compiling():
    with pytest.raises(ValueError, match="delay"):
        Sensing(delay=-1)
    with pytest.raises(ValueError, match="hold"):
        Sensing(hold=0)
    with pytest.raises(ValueError, match="estimator"):
        Sensing(estimator="kalman")
    with pytest.raises(ValueError, match="fix"):
        Sensing(SensorSuite(fix=None), EKF())
    bad_rate = Sensing(SensorSuite(fix=PositionFix(rate=30.0)), AlphaBeta())
    c = get_controller("fl")
    before = compiled_loops()
    with pytest.raises(ValueError, match="rate"):
        rollout(c, c.default_gains(), PARAMS, REF, t_final=1.0, control_period=TC,
                sensing=bad_rate)
    with pytest.raises(TypeError, match="Sensing"):
        rollout(c, c.default_gains(), PARAMS, REF, t_final=1.0, sensing="ekf")
    assert compiled_loops() == before


def test_robot_files_name_their_sensing(tmp_path):
    for name in ("turtlebot3_burger", "pioneer3dx"):
        robot = W.load_robot(name)
        assert isinstance(robot.sensing.estimator, EKF)
        assert robot.sensing.sensors.encoders.counts_per_rev > 1000
        back = Robot.from_dict(json.loads(json.dumps(robot.as_dict())))
        assert back.sensing == robot.sensing
    assert W.load_robot("paper").sensing.ideal
    assert "sensing" not in W.load_robot("paper").as_dict()
    text = W.load_robot("pioneer3dx").as_dict()
    text["sensing"]["fix"]["rate"] = 7.0  # not a whole number of 10 ms periods
    with pytest.raises(RobotFileError, match=r"\[sensing\].*rate"):
        Robot.from_dict(text, where="mine.toml")
    text["sensing"]["fix"]["rate"] = 10.0
    text["sensing"]["gps"] = {}
    with pytest.raises(RobotFileError, match="gps"):
        Robot.from_dict(text, where="mine.toml")
    f = tmp_path / "s.toml"
    f.write_text('estimator = "alpha-beta"\ndelay = 1\n[fix]\nrate = 50\nstd = [0.01, 0.01, '
                 '0.02]\n[encoders]\ncounts_per_rev = 2048\n')
    s = load_sensing(f)
    assert isinstance(s.estimator, AlphaBeta) and s.delay == 1
    assert s.sensors.fix.std == (0.01, 0.01, 0.02)
    assert load_sensing(f) == Sensing.from_dict(s.as_dict())
    f.write_text("estimator = 3\n")
    with pytest.raises(ValueError, match=str(f).replace("\\", "\\\\")):
        load_sensing(f)


def test_sensing_flags_change_the_robots_sensing(tmp_path):
    from tuning import optimise
    from wmrjax.cli.flags import robot_from_flags

    p = optimise.build_parser()
    r = robot_from_flags(p.parse_args(["--ctrl", "fl", "--robot", "turtlebot3_burger"]))
    assert isinstance(r.sensing.estimator, EKF)
    r = robot_from_flags(p.parse_args(["--ctrl", "fl", "--robot", "turtlebot3_burger",
                                       "--estimator", "passthrough", "--delay", "2"]))
    assert isinstance(r.sensing.estimator, PassThrough) and r.sensing.delay == 2
    r = robot_from_flags(p.parse_args(["--ctrl", "fl", "--robot", "turtlebot3_burger",
                                       "--sensors", "ideal"]))
    assert r.sensing.ideal
    with pytest.raises(ValueError, match="--estimator"):
        robot_from_flags(p.parse_args(["--ctrl", "fl", "--estimator", "ekf"]))  # paper: ideal
    assert optimise.cli(["--ctrl", "fl", "--sensors", str(tmp_path / "none.toml"),
                         "--out", str(tmp_path / "o")]) == 2
