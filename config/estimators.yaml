# The two UKFs (quad_estimator, platform_estimator) and the simulated sensors (sim_plant), used
# with ardrone_pioneer.yaml for the model values:
#   --ros-args --params-file config/ardrone_pioneer.yaml --params-file config/estimators.yaml
# Units SI and radians; every number is a float so that rclpy declares it as a double.
# Every key: docs/parameters.md; why these values and what else was tried: docs/tuning.md.
quad_estimator:
  ros__parameters:
    ukf:
      sigma_points:
        # alpha 1, kappa 0: all weights positive, so P stays positive definite.
        alpha: 1.0
        beta: 2.0
        kappa: 0.0
      late_tolerance_s: 0.02         # [s] one IMU period plus DDS jitter, doubled
      replay_window_s: 0.3           # [s] navdata arrives 25-65 ms late: four times over
      max_step_s: 0.01               # [s] RK2 steps of 10 ms through a dropout
      process_noise_position: [0.005, 0.005, 0.005]   # [m/sqrt(s)] little: the accelerometer drives the velocity
      process_noise_velocity: [0.3, 0.3, 0.3]         # [m/s/sqrt(s)] model-driven: covers 1 m/s of unmodelled wind
      use_accelerometer: true        # the specific force drives V and P: the model's thrust is 5 % off
      accelerometer_max_age_s: 0.025 # [s] two IMU periods: one lost sample does not switch the model in
      process_noise_velocity_accelerometer: [0.02, 0.02, 0.02]  # [m/s/sqrt(s)] 0.1 m/s^2 a sample at 100 Hz
      process_noise_attitude: [0.02, 0.02, 0.02]     # [rad/sqrt(s)] the integration error only
      process_noise_rate: [0.5, 0.5, 0.2]            # [rad/s/sqrt(s)] 5-10 % gain errors, about 1 rad/s^2
      attitude_std_rad: [0.0087, 0.0087, 0.0175]     # [rad] the sensors' nominal noise below
      rate_std_radps: 0.003          # [rad/s] white 0.002 rad/s plus room for the bias walk
      altitude_std_m: 0.025          # [m] 0.02 m, plus surface roughness and the platform's edge
      altitude_gate_sigma: 4.0       # ranges over the platform (0.3-0.5 m short) fail it, as in the paper
      altitude_gate_reset_s: 2.0     # [s] this long with every range gated: trust the ranges again
      velocity_std_mps: [0.06, 0.06, 0.12]           # [m/s] the optical flow's noise, a little more
      initial_std: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2, 0.5, 0.5, 0.5, 0.5]  # a level hover guess

platform_estimator:
  ros__parameters:
    ukf:
      sigma_points:
        # As for the quadrotor: positive weights.
        alpha: 1.0
        beta: 2.0
        kappa: 0.0
      late_tolerance_s: 0.02         # [s] as UKF 1's; at the robot's 0.3 m/s, 6 mm
      replay_window_s: 0.3           # [s] camera frames arrive 100-150 ms late: twice over
      process_noise_position: 0.02   # [m/sqrt(s)] the Pioneer's wheel slip
      process_noise_attitude: [0.02, 0.02, 0.01]     # [rad/sqrt(s)] the ground's roll and pitch change slowly
      process_noise_speed: 0.03      # [m/s/sqrt(s)] 0.1 before: steadier through the blind approach
      process_noise_turn_rate: 0.1   # [rad/s/sqrt(s)] follows a 0.15 rad/s step in omega within 1 s
      marker_position_std_m: [0.01, 0.01, 0.03]      # [m] the detector's noise, z is depth
      marker_rotation_std_rad: 0.03  # [rad]
      initial_std: [0.3, 0.3, 0.3, 0.1, 0.1, 0.3, 0.5, 0.3]  # from a first detection; v and omega unknown
      altitude_std_m: 0.025          # [m] the sonar to the platform, in the last tenths of a second
      altitude_gate_sigma: 3.0       # keeps out the ground, 0.3 m or more lower
      altitude_edge_margin_m: 0.05   # [m] keeps out a sonar cone half on the platform
      altitude_ground_gate_sigma: 4.0  # ranges to the ground off the platform tie the robot's height to the drone's
      marker_gate_chi2: 50.0         # a consistent filter exceeds it once in 2e8 poses; a mirrored pose far more
      marker_gate_reset_s: 0.5       # [s] this long with every pose gated: restart from the next one

sim_plant:
  ros__parameters:
    sensors:
      imu_rate_hz: 100.0             # [Hz] the graph asks >= 100 Hz; navdata's full mode gives 200
      altitude_rate_hz: 25.0         # [Hz] a sonar echo from 6 m takes 35 ms
      velocity_rate_hz: 15.0         # [Hz] optical flow in navdata's demo mode
      attitude_std_rad: [0.0087, 0.0087, 0.0175]     # [rad] assumed 0.5 deg, yaw twice that
      gyro_std_radps: 0.002          # [rad/s] a consumer MEMS gyro at 100 Hz, with motor vibration
      gyro_bias_walk: 0.0001         # 0.3 mrad/s after 10 s: the flat trim at take-off holds
      accel_std_mps2: 0.1            # [m/s^2] a consumer MEMS accelerometer, with motor vibration
      accel_bias_walk: 0.001
      altitude_std_m: 0.02           # [m] ultrasound ranging, assumed
      velocity_std_mps: [0.05, 0.05, 0.1]            # [m/s] optical flow over textured ground; z from the sonar
