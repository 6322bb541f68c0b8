# The robot drives an arc (0.3 m/s, 0.15 rad/s: a 2 m radius, turning left) across a mild
# 5 deg slope that rises to the robot's left, so its roll and pitch change as it turns. The
# platform is tilted 10 deg (front edge up). The drone starts behind, flying the robot's speed,
# with a small command latency.
#
# Plain YAML (not a ROS parameter file). Units SI, angles in degrees where a key ends in _deg.
# Run it:  uav-landing-sim --scenario config/scenarios/turning.yaml
name: turning
duration_s: 10.0         # timeout
seed: 5

ground:
  slope_deg: 5.0
  slope_heading_deg: 90.0  # steepest ascent towards world +y, left of the starting heading

platform:                # replaces the model parameters' platform, for the controller too
  size_m: [1.0, 0.7]
  tilt_deg: 10.0
  tilt_axis: pitch
  offset_m: [0.0, 0.0, 0.45]
  marker: {dictionary: DICT_4X4_50, id: 0, size_m: 0.3}

robot:
  trajectory:            # the last segment's values hold after it ends
    - {v_mps: 0.3, omega_radps: 0.0, duration_s: 0.5}
    - {v_mps: 0.3, omega_radps: 0.15, duration_s: 9.5}

quad:
  start_relative_m: [-1.5, 0.0, 0.3]     # robot-heading frame, world z up, about the platform centre
  start_velocity_mps: [0.3, 0.0, 0.0]
  start_yaw_deg: 0.0

disturbances:
  wind_mps: [0.0, 0.0, 0.0]
  gust_std_mps: 0.05
  latency_s: 0.02        # WiFi link to the drone: commands act 20 ms after they are sent
