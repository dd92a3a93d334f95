"""The README's table of the default FSMC on each built-in robot (run from the repository
root: ``python docs/robot_table.py``; about two minutes on 2 cores).

For each robot (:data:`wmrjax.robots.BUILTIN_ROBOTS`) and each of the built-in circle and
figure-eight (scaled to the robot, :func:`wmrjax.robots.robot_reference`), 32 runs of the
``paper`` scenario with the default FSMC gains scaled to the robot
(:func:`wmrjax.robots.robot_gains`), the robot's actuators and control period, 40 s,
float32: the RMS position error after 5 s (median and 95th percentile over the runs), the
peak applied torque against the robot's limit, the fraction of samples at a limit, the
chattering index and the diverged runs; each robot with its own sensing chain (the robot
file's ``[sensing]``: encoders, gyro, position fix, EKF) and, where that is not the ideal
sensor, with the ideal sensor too (the full state plus the scenario's noise), and the
estimate's RMS position error. Prints a Markdown table.
"""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from wmrjax.montecarlo import evaluate
from wmrjax.robots import BUILTIN_ROBOTS, load_robot, path_scale
from wmrjax.sensing import Sensing

N = 32


def main() -> None:
    print("| robot | sensing | path scale | reference | RMS error after 5 s, median (m) "
          "| p95 (m) | estimate error (m) | chattering (N m/s) | peak torque (N m) "
          "| limit (N m) | saturated | diverged |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name in BUILTIN_ROBOTS:
        robot = load_robot(name)
        chains = [robot.sensing] + ([] if robot.sensing.ideal else [Sensing()])
        for sensing in chains:
            for ref in ("circle", "figure8"):
                m = evaluate("fsmc", None, "paper", n=N, seed=0, robot=robot, reference=ref,
                             horizon=40.0, sensing=sensing).metrics
                ok = ~m["diverged"]
                rms = m["rms_pos_settled"][ok]
                peak = np.maximum(m["peak_torque_R"], m["peak_torque_L"])[ok]
                limit = robot.actuators.torque_limit
                est = ("-" if "rms_estimate_pos" not in m
                       else f"{np.median(m['rms_estimate_pos'][ok]):.2e}")
                print(f"| {name} | {sensing.describe()} | {path_scale(robot):.3f} | {ref} | "
                      f"{np.median(rms):.2e} | {np.percentile(rms, 95):.2e} | {est} | "
                      f"{np.median(m['chattering_index'][ok]):.3g} | {peak.max():.3f} | "
                      f"{'none' if limit is None else limit} | "
                      f"{m['saturated'][ok].mean():.3f} | {int(m['diverged'].sum())}/{N} |",
                      flush=True)


if __name__ == "__main__":
    main()
