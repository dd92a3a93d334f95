"""The programs with robots, actuators and paths from files: ``--robot``, ``--reference
FILE.csv``, the CSV's applied and commanded torques, infeasible paths said before
simulating, gains tuned for another robot refused, and bad files exiting 2 with one line
naming the file, the key and what is allowed."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from tuning import montecarlo
from wmrjax import simulate
from wmrjax.controllers import get_controller
from wmrjax.io.gains import save_gains
from wmrjax.robots import builtin_robot


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


BAD_ROBOTS = {
    "wrong_table": ('name = "x"\n[actuators]\nM = 3.0\n', "M belongs in [params]"),
    "negative_mass": ('name = "x"\n[params]\nM = -1.0\n', "M"),
    "unknown_key": ('name = "x"\n[params]\nmass = 3.0\n', "mass"),
    "string_number": ('name = "x"\n[params]\nR = "0.05"\n', "R"),
    "torque_limit": ('name = "x"\n[actuators]\ntorque_limit = 0.0\n', "torque_limit"),
    "not_toml": ("name = = x\n[params\n", "TOML"),
}


@pytest.mark.parametrize("case", sorted(BAD_ROBOTS))
def test_a_bad_robot_file_exits_2_with_one_line_naming_file_and_key(case, tmp_path, capsys):
    text, key = BAD_ROBOTS[case]
    path = tmp_path / f"{case}.toml"
    path.write_text(text)
    assert simulate.cli(["--robot", str(path), "--t-final", "0.01"]) == 2
    line = _one_error_line(capsys)
    assert str(path) in line and key in line and "allowed" in line, line


BAD_PATHS = {
    "non_monotone": ("t,X,Y\n0,0,0\n1,1,0\n0.5,2,0\n", "increas"),
    "nan": ("t,X,Y\n0,0,0\n1,nan,0\n2,2,0\n", "line 3"),
    "one_row": ("t,X,Y\n0,0,0\n", "2"),
    "header": ("time,x,y\n0,0,0\n1,1,0\n", "t,X,Y"),
}


@pytest.mark.parametrize("case", sorted(BAD_PATHS))
def test_a_bad_path_file_exits_2_with_one_line(case, tmp_path, capsys):
    text, what = BAD_PATHS[case]
    path = tmp_path / f"{case}.csv"
    path.write_text(text)
    assert simulate.cli(["--reference", str(path), "--t-final", "0.01"]) == 2
    line = _one_error_line(capsys)
    assert str(path) in line and what in line, line


def test_simulate_a_real_robot_records_applied_and_commanded_torques(tmp_path, capsys):
    out = tmp_path / "run.csv"
    assert simulate.cli(["--ctrl", "fsmc", "--robot", "turtlebot3_burger", "--reference",
                         "figure8", "--t-final", "1", "--offset", "0.05,0", "--csv",
                         str(out)]) == 0
    assert "fsmc: 100 samples" in capsys.readouterr().out  # the robot's 10 ms period
    rows = list(csv.DictReader(out.open()))
    header = list(rows[0])
    assert header[:11] == ["t", "X", "Y", "theta", "Xdot", "Ydot", "T_R", "T_L", "T_R_cmd",
                           "T_L_cmd", "saturated"]
    applied = np.array([[float(r["T_R"]), float(r["T_L"])] for r in rows])
    limit = builtin_robot("turtlebot3_burger").actuators.torque_limit
    assert np.all(np.abs(applied) <= limit)


def test_a_waypoint_file_too_fast_for_the_robot_is_refused_before_simulating(tmp_path,
                                                                          capsys):
    path = tmp_path / "route.csv"
    path.write_text("X,Y\n0,0\n0,2\n1,3\n")
    args = ["--ctrl", "fl", "--robot", "turtlebot3_burger", "--reference", str(path),
            "--path-speed", "1.0", "--path-accel", "1.0", "--t-final", "0.5"]
    assert simulate.cli(args) == 2
    line = _one_error_line(capsys)
    assert "wheel speed" in line and "available" in line and "--allow-infeasible" in line
    assert simulate.cli([*args, "--allow-infeasible"]) == 0
    assert "warning" in capsys.readouterr().err
    # slow enough, it runs
    assert simulate.cli([*args[:-6], "--path-speed", "0.1", "--path-accel", "0.2",
                         "--t-final", "0.5"]) == 0


def test_gains_tuned_for_another_robot_are_refused_unless_any_robot(tmp_path, capsys):
    gains_path = tmp_path / "gains.json"
    c = get_controller("fl")
    save_gains(gains_path, {"fl": (c, c.default_gains())},
               robot=builtin_robot("paper").as_dict())
    base = ["--ctrl", "fl", "--gains", str(gains_path), "--n", "2", "--t-final", "0.2",
            "--settle-time", "0", "--no-figures", "--robot", "pioneer3dx"]
    assert montecarlo.cli([*base, "--out", str(tmp_path / "a")]) == 2
    line = _one_error_line(capsys)
    assert "tuned for robot 'paper'" in line and "--any-robot" in line
    assert montecarlo.cli([*base, "--any-robot", "--out", str(tmp_path / "b")]) == 0
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert summary["config"]["robot"]["name"] == "pioneer3dx"
    # the paper's robot takes them, and old files without a robot record too
    assert montecarlo.cli([*base[:-2], "--out", str(tmp_path / "c")]) == 0


@pytest.mark.parametrize("name", ["paper", "turtlebot3_burger", "pioneer3dx"])
def test_each_builtin_robot_tracks_its_circle_and_figure_eight_within_its_limits(name):
    """The default FSMC (gains scaled to the robot) on its scaled references under the
    ``paper`` scenario: no run diverges, the motors are hardly ever at a limit, and the
    error after settling is a small fraction of the path's size."""
    from wmrjax.montecarlo import evaluate
    from wmrjax.robots import path_scale
    from wmrjax.sensing import Sensing

    robot = builtin_robot(name)
    for ref, size in (("circle", 2.5), ("figure8", 2.0)):
        # with ideal sensing (the full state plus the scenario's noise): the controller's
        # own tracking under the robot's limits
        m = evaluate("fsmc", None, "paper", n=2, seed=1, robot=robot, reference=ref,
                     horizon=12.0, sensing=Sensing()).metrics
        assert not np.any(m["diverged"]), (name, ref)
        assert float(np.max(m["saturated"])) < 0.01, (name, ref)
        assert float(np.max(m["rms_pos_settled"])) < 0.01 * size * path_scale(robot), (
            name, ref, m["rms_pos_settled"])
    if robot.sensing.ideal:
        return
    # with the robot's own sensors and EKF: the controller tracks what it estimates, so
    # the error is the estimate's (the fixes' few mm to cm) plus the ideal tracking error
    m = evaluate("fsmc", None, "paper", n=2, seed=1, robot=robot, reference="circle",
                 horizon=12.0).metrics
    assert not np.any(m["diverged"]) and float(np.max(m["saturated"])) < 0.01
    bound = 0.01 * 2.5 * path_scale(robot) + 2 * m["rms_estimate_pos"]
    assert np.all(m["rms_pos_settled"] < bound), (m["rms_pos_settled"], bound)
    assert np.all(m["rms_estimate_pos"] < 3 * max(robot.sensing.sensors.fix.std[:2]))


def test_a_tuning_configuration_records_its_robot_and_reads_back(tmp_path):
    from wmrjax.tune import ConfigError, TuneConfig

    path = tmp_path / "route.csv"
    path.write_text("X,Y\n0,0\n0,1\n0.5,1.5\n")
    cfg = TuneConfig(ctrl="fsmc", robot="pioneer3dx", reference=str(path), path_speed=0.3,
                     path_accel=0.5, options={"anti_windup": "clamp"}, horizon=2.0)
    again = TuneConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg and again.robot == builtin_robot("pioneer3dx")
    assert cfg.control_period == 0.01  # the robot's
    assert cfg.controller().limits == builtin_robot("pioneer3dx").actuators
    with pytest.raises(ConfigError, match=r"TuneConfig.robot"):
        TuneConfig(ctrl="fl", robot="no_such_robot")
    with pytest.raises(ConfigError, match=r"TuneConfig.reference"):
        TuneConfig(ctrl="fl", reference=str(tmp_path / "missing.csv"))
    # waypoints without their limits: said when the tuner reads the file, before compiling
    from wmrjax.tune import Tuner

    with pytest.raises(ValueError, match=r"speed"):
        Tuner(TuneConfig(ctrl="fl", reference=str(path)))


def test_the_reproduction_runs_on_another_robot():
    """``reproduce(robot=...)``: the robot's parameters and actuators, the paper's path and
    the default gains scaled to it (the claims then speak of that robot)."""
    from wmrjax.analysis.reproduction import reproduce
    from wmrjax.robots import robot_gains

    robot = builtin_robot("turtlebot3_burger")
    r = reproduce(2, 0, horizon=2.0, settle_time=1.0, representatives=False, bounded=None,
                  sensed=None, robot="turtlebot3_burger")
    assert r.config()["robot"]["name"] == "turtlebot3_burger"
    assert r.robot == robot.params
    want = robot_gains(r.controllers["fsmc"][0], robot)
    for field, value in vars(want).items():
        np.testing.assert_array_equal(getattr(r.controllers["fsmc"][1], field), value)
    for c in ("fl", "smc", "fsmc"):
        assert np.max(r.nominal[c]["peak_torque_R"]) <= robot.actuators.torque_limit
        assert not np.any(r.paper[c].diverged)
