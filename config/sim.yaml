# The simulated plant (sim_plant), used with ardrone_pioneer.yaml for the model values:
#   --ros-args --params-file config/ardrone_pioneer.yaml --params-file config/sim.yaml
sim_plant:
  ros__parameters:
    sim:
      rate_hz: 500.0                 # [Hz] RK4: 40 steps per control period
      mismatch:
        # The plant is not the controller's model: every closed-loop result includes model error.
        mass_scale: 1.05
        inertia_scale: 1.15
        drag_scale: 1.3
        gain_scale: [0.9, 1.08, 0.95, 0.92, 1.05, 0.9]
      touchdown:
        # How a touchdown is judged (docs/design.md section 8).
        rect_margin_m: 0.05
        max_speed_mps: 0.75
        max_tilt_deg: 10.0
      latency:
        # [s] spread of each model.latency delay in free run: uniform, centred on it.
        imu_jitter_s: 0.005
        altitude_jitter_s: 0.01
        velocity_jitter_s: 0.01
        camera_jitter_s: 0.03
        command_jitter_s: 0.01
