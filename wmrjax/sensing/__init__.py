"""What the robot measures and what the controller sees: sensors, state estimators, a
measurement delay and a held command, in the closed loop.

==================================  ========================================================
:mod:`wmrjax.sensing.sensors`       wheel encoders (quantised, speeds by differencing or
                                    timing), a rate gyro (white noise, bias random walk),
                                    an external pose fix (its own rate, latency, noise);
                                    ``IdealSensors`` (the full state plus the scenario's
                                    noise, the paper's)
:mod:`wmrjax.sensing.estimators`    ``PassThrough``, ``AlphaBeta`` (alpha-beta tracking
                                    filter), ``EKF`` (the robot's own kinematics: odometry
                                    and gyro prediction, position-fix update, latency
                                    compensated); the Kalman predict/update core
:mod:`wmrjax.sensing.loop`          ``Sensing`` (the static choice of all of them, with
                                    ``delay`` and ``hold``) and the functions the rollout
                                    calls per sample
==================================  ========================================================

Use::

    from wmrjax.sensing import EKF, Encoders, Gyro, PositionFix, Sensing, SensorSuite
    sensing = Sensing(SensorSuite(Encoders(4096), Gyro(2.6e-4), PositionFix(20, 0.05)), EKF())
    traj = wmrjax.rollout(ctrl, gains, params, ref, sensing=sensing)   # traj.estimate
    wmrjax.evaluate("fsmc", robot="turtlebot3_burger")   # its robot file names its sensing

A robot file's ``[sensing]`` table (:mod:`wmrjax.robots.files`) or a sensing file
(:func:`load_sensing`) gives the same object; ``Sensing()`` is the loop as it always was.
"""

from wmrjax.sensing.estimators import (
    EKF,
    ESTIMATORS,
    AlphaBeta,
    PassThrough,
    alpha_beta_gains,
    alpha_beta_variance,
    kf_predict,
    kf_update,
)
from wmrjax.sensing.loop import (
    PAPER_REALISTIC,
    SENSING_PRESETS,
    Sensing,
    SensingParams,
    load_sensing,
    sensor_key,
)
from wmrjax.sensing.sensors import (
    SPEED_METHODS,
    Encoders,
    Gyro,
    IdealSensors,
    PositionFix,
    Reading,
    SensorParams,
    SensorSuite,
)

__all__ = [
    "EKF",
    "ESTIMATORS",
    "PAPER_REALISTIC",
    "SENSING_PRESETS",
    "SPEED_METHODS",
    "AlphaBeta",
    "Encoders",
    "Gyro",
    "IdealSensors",
    "PassThrough",
    "PositionFix",
    "Reading",
    "Sensing",
    "SensingParams",
    "SensorParams",
    "SensorSuite",
    "alpha_beta_gains",
    "alpha_beta_variance",
    "kf_predict",
    "kf_update",
    "load_sensing",
    "sensor_key",
]
