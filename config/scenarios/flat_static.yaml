# The simplest landing: level ground, level platform, the robot standing still. The drone
# starts hovering 1.5 m behind the platform centre and 0.3 m above it, marker in view.
#
# Plain YAML (not a ROS parameter file). Units SI, angles in degrees where a key ends in _deg.
# Run it:  uav-landing-sim --scenario config/scenarios/flat_static.yaml
name: flat_static
duration_s: 8.0          # timeout
seed: 2

ground:
  slope_deg: 0.0
  slope_heading_deg: 0.0 # direction of steepest ascent (irrelevant when flat)

platform:                # replaces the model parameters' platform, for the controller too
  size_m: [1.0, 0.7]     # length along the robot's heading, width
  tilt_deg: 0.0
  tilt_axis: pitch
  offset_m: [0.0, 0.0, 0.45]   # platform centre in the robot frame
  # 0.4 m, not 0.3: seen at 11 deg from the start, a 0.3 m marker fails the detector's 1.5 px gate.
  marker: {dictionary: DICT_4X4_50, id: 0, size_m: 0.4}

robot:
  trajectory:            # one segment of zero speed; its values hold for ever
    - {v_mps: 0.0, omega_radps: 0.0, duration_s: 1.0}

quad:
  # In a frame with the robot's heading and world z up, relative to the platform centre.
  start_relative_m: [-1.5, 0.0, 0.3]
  start_velocity_mps: [0.0, 0.0, 0.0]   # hovering
  start_yaw_deg: 0.0

disturbances:
  wind_mps: [0.0, 0.0, 0.0]
  # gust_std_mps, sensor_noise, marker_dropout_prob and latency_s default to none / 0.
