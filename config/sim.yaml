# The simulated plant (sim_plant), used with ardrone_pioneer.yaml for the model values:
#   --ros-args --params-file config/ardrone_pioneer.yaml --params-file config/sim.yaml
sim_plant:
  ros__parameters:
    sim:
      # RK4 at 500 Hz: 40 substeps per control period.
      rate_hz: 500.0
      # The plant is deliberately not the controller's model: heavier, draggier, and with
      # low-level gains that differ, so every closed-loop result includes model error.
      mismatch:
        mass_scale: 1.05
        inertia_scale: 1.15
        drag_scale: 1.3
        gain_scale: [0.9, 1.08, 0.95, 0.92, 1.05, 0.9]
      touchdown:
        # docs/design.md section 8.
        rect_margin_m: 0.05
        max_speed_mps: 0.75
        max_tilt_deg: 10.0
      # How much each of model.latency's delays (their means) varies in free run: per message,
      # uniform over this width around it, so the streams interleave out of order as Wi-Fi makes them.
      latency:
        imu_jitter_s: 0.005
        altitude_jitter_s: 0.01
        velocity_jitter_s: 0.01
        camera_jitter_s: 0.03
        command_jitter_s: 0.01
