# natnet_bridge lab defaults (OptiTrack Motive). Parameters: docs/natnet.md.
# Motive: Edit > Settings > Streaming: Broadcast Frame Data on, Local Interface = the NIC on the
# mocap network, Transmission Type = Multicast, Up Axis = Y (default; or Z and up_axis: z),
# Rigid Bodies on. Tests override the addresses to 127.0.0.1.
/**:
  ros__parameters:
    server_address: '192.168.1.10'       # the Motive PC
    local_interface: '192.168.1.20'      # this host's NIC on the mocap network
    transport: multicast                 # multicast | unicast (must match Motive)
    multicast_group: '239.255.42.99'     # Motive default
    command_port: 1510                   # Motive default
    data_port: 1511                      # Motive default
    version_override: ''                 # '' = from SERVERINFO
    up_axis: 'y'                         # Motive default Up Axis
    membrane_origin_x_m: 0.0
    membrane_origin_y_m: 0.0
    membrane_origin_z_m: 0.0
    membrane_yaw_rad: 0.0
    calibration_body: ''                 # e.g. 'membrane_centre' to calibrate from a body
    calibration_samples: 30
    vehicle_body: robot
    publish_other_bodies: true
    frame_id: membrane
    stamp_source: receipt                # receipt | receipt_minus_latency | capture
    staleness_timeout_s: 0.5
    server_timeout_s: 2.0
    keepalive_s: 0.5
    echo_period_s: 0.5
    diagnostics_period_s: 1.0
