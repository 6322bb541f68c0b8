# The two UKFs (quad_estimator, platform_estimator) and the simulated sensors (sim_plant), used
# with ardrone_pioneer.yaml for the model values:
#   --ros-args --params-file config/ardrone_pioneer.yaml --params-file config/estimators.yaml
# Units SI and radians; every number is a float so that rclpy declares it as a double.
quad_estimator:
  ros__parameters:
    ukf:
      sigma_points:
        # alpha = 1, kappa = 0: all weights positive (W0 = 0 for the mean, 2 for the
        # covariance), so P stays positive definite; the points lie sqrt(12) sigma out.
        alpha: 1.0
        beta: 2.0
        kappa: 0.0
      # Late messages are fused at their stamps within replay_window_s; this is only how far
      # before the oldest state the filter can go back to (its start, the window's edge) one is
      # still fused, at that state: one IMU period plus DDS jitter, doubled (2 cm at 1 m/s).
      late_tolerance_s: 0.02
      # Navdata arrives 25-65 ms after capture and out of step between its streams: 0.3 s covers it 4 times over.
      replay_window_s: 0.3
      # The attitude loop's natural frequency is 6.3 rad/s; RK2 steps of 10 ms keep the
      # prediction through a long dropout as accurate as at the IMU rate.
      max_step_s: 0.01
      # Process noise covers the plant's model error (sim.yaml: 5 % mass, 15 % inertia, 30 %
      # drag, 5-10 % gains) and gusts. Position: only what the velocity leaves out, which is
      # little with the accelerometer driving it. Replayed on 24 recorded paper flights, 0.005
      # instead of 0.02 puts the clearance along the platform's normal at the last four ticks
      # 0.74-0.75 cm RMS from the truth against 0.78-0.81; flown, 23 of 34 paper flights touched
      # down within 0.3 m/s against 15 of 34, 18 of 34 met every figure of issue 4 against 13,
      # and on noise seeds 11-18 3 of 8 against 1 of 8 (docs/known_limitations.md).
      process_noise_position: [0.005, 0.005, 0.005]
      # Velocity: the drag acts on the airspeed, and the model knows no wind: 1 m/s of wind is
      # 0.45 m/s^2 unmodelled; with 0.1 the velocity then lags by 8 cm/s (3.8 sigma), with 0.3
      # it stays within 2.1 sigma.
      process_noise_velocity: [0.3, 0.3, 0.3]
      # The IMU's specific force drives V_q and P_q instead (quad_ukf.py says why): the model's
      # 5 % thrust error alone is 0.5 m/s^2. What is left: 0.1 m/s^2 of noise per 100 Hz sample
      # (0.01 m/s/sqrt(s)) and the attitude error times g (0.3 deg: 0.05 m/s^2, short-lived). On
      # test_quad_ukf's flight: velocity RMS 1.5 cm/s (4 with the model), 3 sigma holds at 0.01-0.05.
      use_accelerometer: true
      # Two IMU periods at 100 Hz and a little: one lost sample does not switch the model in.
      accelerometer_max_age_s: 0.025
      process_noise_velocity_accelerometer: [0.02, 0.02, 0.02]
      # Attitude: the model integrates the rates; this only covers the integration error.
      process_noise_attitude: [0.02, 0.02, 0.02]
      # 5-10 % gain errors on K_phi = 40 against attitude errors up to 0.35 rad: about 1 rad/s^2
      # for a few tenths of a second. The gyro at 100 Hz dominates the rates anyway.
      process_noise_rate: [0.5, 0.5, 0.2]
      # Measurement noise: the nominal sensor noise below (sim_plant.sensors), a little more
      # where the filter leaves something out.
      attitude_std_rad: [0.0087, 0.0087, 0.0175]
      rate_std_radps: 0.003          # white 0.002 rad/s plus room for the bias walk
      altitude_std_m: 0.025          # 0.02 m, plus surface roughness and the platform's edge
      # Over the platform the sonar sees its surface, 0.3-0.5 m above the ground: far outside
      # 4 sigma once the filter has settled (sigma_z is a few cm), so those ranges are gated
      # out, as the paper ignores the altimeter there; a wrong start (sigma 1 m) is not.
      altitude_gate_sigma: 4.0
      # A landing's last second over the platform is gated out; longer than 2 s of nothing but
      # gated ranges means the height estimate drifted (or the drone hovers over the platform):
      # the next range is fused as if ungated, with sigma_z widened to the innovation.
      altitude_gate_reset_s: 2.0
      velocity_std_mps: [0.06, 0.06, 0.12]
      # Start: a level hover guess, 1 m in position, 1 m/s, 0.2 rad (0.5 rad in yaw), 0.5 rad/s.
      initial_std: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2, 0.5, 0.5, 0.5, 0.5]

platform_estimator:
  ros__parameters:
    ukf:
      sigma_points:
        # As for the quadrotor: positive weights, points sqrt(8) sigma out.
        alpha: 1.0
        beta: 2.0
        kappa: 0.0
      # As for the quadrotor: how far before the oldest state the filter can go back to (its
      # start, the replay window's edge) a pose or range is still fused, at that state; at the
      # robot's 0.3 m/s, 6 mm.
      late_tolerance_s: 0.02
      # Camera frames arrive 100-150 ms after capture, after ranges up to 0.1 s newer: 0.3 s covers both twice over.
      replay_window_s: 0.3
      # Wheel slip on the Pioneer: a few cm per second.
      process_noise_position: 0.02
      # The ground's roll and pitch change slowly (entering a ramp); the yaw follows omega.
      process_noise_attitude: [0.02, 0.02, 0.01]
      # The robot's own trajectory changes v and omega without warning: a Pioneer accelerates
      # at about 0.3 m/s^2 and turns up to 100 deg/s; these random walks let the filter follow
      # a step of 0.15 rad/s in omega within about a second. v changes less often than the
      # heading (every shipped scenario drives at one speed): 0.03 holds it steadier through the
      # blind approach, where the platform is predicted from it (the along-track error replayed
      # on 13 recorded paper flights: 1.1-1.3 cm RMS against 1.6-1.9 with 0.1); it follows a
      # step of 0.1 m/s to 63 % in 0.8-1.0 s (0.1-0.6 s with 0.1; 30 Hz poses, five seeds).
      process_noise_speed: 0.03
      process_noise_turn_rate: 0.1
      # The marker detector's noise (a 0.3 m marker at 1-2 m, IPPE square with sub-pixel
      # corners, docs/design.md section 2: about 1 cm across the image, 2-3 cm in depth, a few
      # degrees in rotation). To be revised against the detector's measured figures.
      marker_position_std_m: [0.01, 0.01, 0.03]
      marker_rotation_std_rad: 0.03
      # Start: from a first detection (robot_pose_from_marker) the pose is good to a few cm and
      # degrees; v and omega are unknown: the robot's range, 0.5 m/s and 0.3 rad/s.
      initial_std: [0.3, 0.3, 0.3, 0.1, 0.1, 0.3, 0.5, 0.3]
      # Over the platform the altimeter measures the drone's height above the landing surface
      # itself (25 Hz, 2 cm in sim.yaml's sensors), in the last few tenths of a second, after
      # the marker has left the image: it is what motors-off hinges on. 3 sigma keeps out the
      # ground, 0.3 m or more lower; 5 cm from the edges keeps out a sonar cone half on it.
      altitude_std_m: 0.025
      altitude_gate_sigma: 3.0
      altitude_edge_margin_m: 0.05
      # Off the platform, once the marker is out of view, a range is the drone's height above
      # the ground the robot stands on (one plane under both, as quad_estimator's ground model
      # assumes too): it ties the robot's height to the drone's through the blind approach. The
      # clearance along the platform's normal at the four ticks before the last, the estimators
      # replayed on 13 recorded paper flights: 0.96 cm RMS without, 0.82 with; with
      # process_noise_speed 0.03 too, 0.70. 4 sigma keeps out the robot's body and the
      # platform's edge (tens of cm shorter); 0 turns it off (a ground that is not one plane).
      altitude_ground_gate_sigma: 4.0
      # A marker pose is fused only if its innovation's squared Mahalanobis distance d2 (6 dof)
      # is within 50: a consistent filter goes beyond that once in 2e8 poses (chi-square), and
      # on test_platform_ukf's stream (mean d2 5.6-5.8, as chi-square's 6) at most 26.7; in
      # four recorded paper flights (about 100 poses) d2 never exceeded 6.1. IPPE's mirrored
      # pose or a 10 cm misdetection lies far beyond: unfused, the mirrored pose alone tilts the
      # platform estimate by 12 deg. Half a second of nothing but gated poses means the filter
      # is wrong (a start from a bad pose): it restarts from the next one.
      marker_gate_chi2: 50.0
      marker_gate_reset_s: 0.5

sim_plant:
  ros__parameters:
    sensors:
      # docs/design.md section 3 asks for IMU >= 100 Hz; the drone's raw navdata gives 200 Hz. 100 Hz
      # halves the estimator's load (one prediction, ~1.5 ms, per IMU message).
      imu_rate_hz: 100.0
      # The sonar: an echo from 6 m takes 35 ms, so it cannot ping much faster than 25 Hz.
      altitude_rate_hz: 25.0
      # Optical flow as navdata's demo mode (ardrone_autonomy's default) delivers it: 15 Hz,
      # the slowest stream the estimator has to live with.
      velocity_rate_hz: 15.0
      # navdata reports the on-board attitude estimate as Euler angles: assumed 0.5 deg white
      # noise in roll and pitch, twice that in yaw (gyro and magnetometer only).
      attitude_std_rad: [0.0087, 0.0087, 0.0175]
      # A consumer MEMS IMU (MPU-6000 class datasheet: 0.005 deg/s/sqrt(Hz) gyro, 400 ug/sqrt(Hz)
      # accelerometer) gives 0.0006 rad/s and 0.03 m/s^2 per sample at 100 Hz; the running
      # motors' vibration raises both about threefold.
      gyro_std_radps: 0.002
      gyro_bias_walk: 0.0001         # 0.3 mrad/s after 10 s: the flat trim at take-off holds
      accel_std_mps2: 0.1
      accel_bias_walk: 0.001
      # Ultrasound ranging: assumed 2 cm (echo timing, 8.6 mm wavelength at 40 kHz).
      altitude_std_m: 0.02
      # Optical flow over textured ground at 1-2 m: assumed 5 cm/s; the vertical component
      # comes from the differentiated sonar and is noisier.
      velocity_std_mps: [0.05, 0.05, 0.1]
