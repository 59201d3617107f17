# How the lab's robot and membrane plausibly differ from config/robots/lab_vehicle.yaml and
# config/membranes/lab_spandex.yaml: the tolerances of parts that were made and measured by
# hand, set at about their 1σ-2σ, one sign each. Read by the simulated world only (the plant
# node's `truth` parameter, `gr-bringup sim --truth`, `gr-demo --truth`, `gr-vehicle-emulator
# --truth`); the controller, the tilt filter and the state estimate keep believing the files.
# What each key does: docs/truth.md. Every key is optional (absent: as the files say).
truth:
  # The 32 mm wheels (wheel_radius_m 0.016): a printed hub with an O-ring tire is ±0.2–0.3 mm
  # in diameter from tire wear, stretch and print tolerance, i.e. ~1 % of the radius, and the
  # two wheels differ (each its own tire): left +0.8 %, right −0.5 %. A 1.3 % left/right
  # difference bends a commanded straight line at κ ≈ 0.013 / 0.08 m ≈ 0.16 /m.
  wheel_radius_scale: [1.008, 0.995]
  # The track (wheel_separation_m 0.08) is measured between the tire centres; the effective
  # contact points on a soft tire and on sagging spandex sit ±1.5 mm away: 1.6 mm of 80 mm.
  wheel_separation_scale: 1.02
  # C of k_mem = C g |z'| (lab_spandex: 0.7, assumed) is a fit (gr-calibrate k) to a few
  # passes, good to ~10 %; the spandex's friction also changes with humidity and wear.
  k_coefficient_scale: 0.93
  # A hand-tensioned membrane: its sag z(r) differs from the designed/computed one by a few %
  # (tension set by hand on a 2.4 m hoop, sag measured at a few points).
  membrane_depth_scale: 1.04
  # The IMU is placed by hand on the chassis: ~0.5° of roll and pitch (0.01 rad = 0.57°),
  # yaw aligned to the body by the board edge (gr-calibrate imu-mount measures roll/pitch).
  imu_mount_rpy_rad: [0.01, -0.008, 0.0]
  # OptiTrack Motive → NatNet → ROS: camera exposure, Motive's solve and the network add a few
  # ms that Motive's own latency figure does not report (unmodelled: the bridge cannot
  # compensate them).
  mocap_latency_s: 0.004
  # The small gear motors' time constant changes with the battery's voltage (4.2 → 3.5 V),
  # the gearbox's friction and temperature: ±30 % about the robot file's 0.03 s.
  motor_time_constant_scale: 1.3
