"""Real robot: NatNet bridge → state → controller (+ tilt filter, recorder) on real Jazzy.

    ros2 launch gr_robot_control hardware.launch.py spacetime:=schwarzschild_isotropic \
        robot:=lab_vehicle membrane:=lab_spandex namespace:=gr state_source:=mocap record:=true

The IMU driver (imu/data) and the motor driver (cmd_vel or wheel_speeds) are the robot's own,
or, with vehicle_link:=true, the vehicle_link node talking to the vehicle's firmware
(firmware/vehicle, docs/vehicle_link.md; addresses in config/vehicle_link.yaml).
The node list comes from gr_robot_control.core.graph.describe, the same description
`gr-bringup hardware` runs in one process.
"""


def generate_launch_description():
    from gr_robot_control.core.graph import launch_description
    return launch_description('hardware')
