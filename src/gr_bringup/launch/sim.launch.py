"""Simulated robot: plant → state → controller (+ tilt filter, recorder) on real Jazzy.

    ros2 launch gr_bringup sim.launch.py spacetime:=schwarzschild_isotropic \
        robot:=lab_vehicle membrane:=flat_floor namespace:=gr state_source:=mocap record:=false

The node list comes from gr_bringup.core.graph.describe, the same description
`gr-bringup sim` runs in one process.
"""


def generate_launch_description():
    from gr_bringup.core.graph import launch_description
    return launch_description('sim')
