# A steeper platform than the paper's: tilted 25 deg (front edge up) on a mild 5 deg uphill, so
# the platform leans back 30 deg, close to the paper's 31.5 deg total but with more of it on
# the robot. The robot climbs at 0.25 m/s; a light breeze blows from ahead, with gusts.
#
# Plain YAML (not a ROS parameter file). Units SI, angles in degrees where a key ends in _deg.
# Run it:  uav-landing-sim --scenario config/scenarios/steep.yaml
name: steep
duration_s: 8.0          # timeout
seed: 4

ground:
  slope_deg: 5.0
  slope_heading_deg: 0.0 # uphill along the robot's starting heading

platform:                # replaces the model parameters' platform, for the controller too
  size_m: [1.0, 0.7]
  tilt_deg: 25.0
  tilt_axis: pitch       # front edge raised: the normal leans back towards the drone
  offset_m: [0.0, 0.0, 0.45]
  marker: {dictionary: DICT_4X4_50, id: 0, size_m: 0.3}

robot:
  trajectory:
    - {v_mps: 0.25, omega_radps: 0.0, duration_s: 8.0}

quad:
  start_relative_m: [-1.5, 0.0, 0.3]     # robot-heading frame, world z up, about the platform centre
  start_velocity_mps: [0.25, 0.0, 0.0]   # steady flight at about the robot's speed
  start_yaw_deg: 0.0

disturbances:
  wind_mps: [-0.3, 0.0, 0.0]   # 0.3 m/s headwind (world frame); the start is trimmed against it
  gust_std_mps: 0.1            # first-order Gauss-Markov, 1 s time constant, per axis
  latency_s: 0.0
