# A hidden truth for the calibration tests (tests/test_calibration_run.py): like
# config/truth/lab_tolerances.yaml but with other values and signs, so a calibration that
# merely returned the lab tolerances (or the files) would fail.
truth:
  wheel_radius_scale: [0.993, 1.006]
  wheel_separation_scale: 0.985
  k_coefficient_scale: 1.07
  membrane_depth_scale: 0.97
  imu_mount_rpy_rad: [-0.006, 0.009, 0.0]
  mocap_latency_s: 0.003
  motor_time_constant_scale: 1.2
