# The paper's vehicle: a 150 g differential-drive robot with a 3D-printed cylindrical chassis
# (about 10 cm across), driven at 0.05–0.3 m/s on the 2.4 m spandex membrane.
# Read by the controller (limits, v_min) and the simulated plant (geometry, motor lag).
/**:
  ros__parameters:
    robot:
      name: lab_vehicle
      wheel_separation_m: 0.08        # contact points 8 cm apart
      wheel_radius_m: 0.016           # 32 mm wheels
      max_wheel_speed_radps: 30.0     # ≈ 290 rpm gear motor: 0.48 m/s at the wheel
      max_accel_mps2: 0.5             # well below wheel slip on spandex (μ ≈ 0.5 → 4.9 m/s²)
      max_jerk_mps3: 5.0
      max_omega_radps: 6.0
      v_min_mps: 0.02                 # below this ω = a_n / v_min (no blow-up at rest)
      motor_time_constant_s: 0.03     # first-order motor + driver lag
      slope_turn_max_radps: 6.0       # assumed: most the slope can yaw it (docs/membrane.md)
