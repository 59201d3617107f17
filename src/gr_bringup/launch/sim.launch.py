"""Simulated robot: plant → state → controller (+ tilt filter, recorder) on real Jazzy.

    ros2 launch gr_bringup sim.launch.py spacetime:=schwarzschild_isotropic \
        robot:=lab_vehicle membrane:=flat_floor namespace:=gr state_source:=mocap record:=false

truth:=lab_tolerances (a bare name in config/truth/ or a path; default '' = none) makes the
simulated robot and membrane differ from the files the graph reads (docs/truth.md).

The node list comes from gr_bringup.core.graph.describe, the same description
`gr-bringup sim` runs in one process.
"""


def generate_launch_description():
    from gr_bringup.core.graph import launch_description
    return launch_description('sim')
