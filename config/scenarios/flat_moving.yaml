# Level ground and a level platform; the robot drives straight ahead at 0.3 m/s. The drone
# starts 1.5 m behind and 0.3 m above the platform centre, flying along at the robot's speed.
#
# Plain YAML (not a ROS parameter file). Units SI, angles in degrees where a key ends in _deg.
# Run it:  uav-landing-sim --scenario config/scenarios/flat_moving.yaml
name: flat_moving
duration_s: 8.0          # timeout
seed: 3

ground:
  slope_deg: 0.0
  slope_heading_deg: 0.0

platform:                # replaces the model parameters' platform, for the controller too
  size_m: [1.0, 0.7]
  tilt_deg: 0.0
  tilt_axis: pitch
  offset_m: [0.0, 0.0, 0.45]
  # 0.4 m, not 0.3: seen at 11 deg from the start, a 0.3 m marker fails the detector's 1.5 px gate.
  marker: {dictionary: DICT_4X4_50, id: 0, size_m: 0.4}

robot:
  trajectory:            # straight on; the last segment's values hold after it ends
    - {v_mps: 0.3, omega_radps: 0.0, duration_s: 8.0}

quad:
  start_relative_m: [-1.5, 0.0, 0.3]     # robot-heading frame, world z up, about the platform centre
  start_velocity_mps: [0.3, 0.0, 0.0]    # steady flight at the robot's speed
  start_yaw_deg: 0.0

disturbances:
  wind_mps: [0.0, 0.0, 0.0]
