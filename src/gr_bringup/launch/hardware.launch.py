"""Real robot: NatNet bridge → state → controller (+ tilt filter, recorder) on real Jazzy.

    ros2 launch gr_bringup hardware.launch.py spacetime:=schwarzschild_isotropic \
        robot:=lab_vehicle membrane:=lab_spandex namespace:=gr state_source:=mocap record:=true

Rehearsal on loopback (the NatNet emulator serving on 127.0.0.1; no file edited):

    ros2 launch gr_bringup hardware.launch.py server_address:=127.0.0.1 \
        local_interface:=127.0.0.1 transport:=unicast command_port:=1510

server_address, local_interface, transport, multicast_group, command_port and data_port
default to '' = natnet_bridge.yaml (the lab's addresses).
The IMU driver (imu/data) and the motor driver (cmd_vel or wheel_speeds) are the robot's own,
or, with vehicle_link:=true, the vehicle_link node talking to the vehicle's firmware
(firmware/vehicle, docs/vehicle_link.md; addresses in
src/gr_robot_control/config/vehicle_link.yaml).
The node list comes from gr_bringup.core.graph.describe, the same description
`gr-bringup hardware` runs in one process.
"""


def generate_launch_description():
    from gr_bringup.core.graph import launch_description
    return launch_description('hardware')
