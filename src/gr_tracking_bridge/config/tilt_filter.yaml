# Tilt filter (ros2 run gr_tracking_bridge tilt_filter --ros-args --params-file ...).
# Every parameter, its unit and meaning: docs/tilt.md and core/tilt/params.py.
/**:
  ros__parameters:
    membrane_file: lab_spandex          # config/membranes/<name>.yaml or a path
    speed_source: cmd_vel               # cmd_vel (commanded) | odom (state/odom twist)
    compensate: true                    # subtract the kinematic acceleration f_g = f - a_kin
    frame_id: membrane
    child_frame_id: base_link
    mount_rpy_rad: [0.0, 0.0, 0.0]      # from gr-calibrate imu-mount
    imu_rate_hz: 200.0
    cmd_timeout_s: 0.5
    speed_filter_tau_s: 0.05
    max_accel_mps2: 2.0
    ahrs_gain: 0.5
    acceleration_rejection_deg: 10.0
    rejection_timeout_s: 5.0
    startup_bias_s: 1.0
    bias_tau_s: 30.0
    stationary_gyro_radps: 0.05
    sigma_gamma_rad: 0.004
    sigma_h: 0.004
    gamma_min_rad: 0.035
    q_r_mps: 0.02
    q_theta_radps: 0.02
    gate_chi2_2dof: 9.21
    gate_chi2_1dof: 6.63
    gate_reset_count: 400
    r_min_m: 0.05
    initial_r_m: -1.0
    initial_sigma_r_m: 0.3
    initial_theta_rad: -10.0        # outside [-pi, pi]: from the tilt; give the known start
    initial_sigma_theta_rad: 0.05
    gate_sigma_r_m: 0.0             # covariance gate (0 = none): no tilt/odom until sigma_r <=
    gate_sigma_theta_rad: 0.0
    gap_factor: 3.0
    gap_sigma_r_mps: 0.7
    gap_sigma_theta_radps: 2.0
    diagnostics_period_s: 1.0
    publish_every_n: 1
