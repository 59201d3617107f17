# natnet_emulator: serve NatNet from a pose topic so hardware mode can be rehearsed in simulation.
# Parameters: docs/natnet.md. Loopback by default; never point bind_address at a lab network
# unless you mean to stream there.
/**:
  ros__parameters:
    bind_address: '127.0.0.1'
    command_port: 1510
    transport: unicast                   # unicast | multicast
    multicast_group: '239.255.42.99'
    data_port: 1511
    version: '4.1'                       # 3.0 | 3.1 | 4.0 | 4.1
    rate_hz: 120.0
    source: ground_truth                 # ground_truth (nav_msgs/Odometry) | pose (PoseStamped)
    input_topic: sim/ground_truth
    body_name: robot
    body_id: 1
    up_axis: 'y'                         # axis convention of the stream it serves
    latency_s: 0.004
    input_timeout_s: 0.5                 # no input for this long: the body is streamed as lost
