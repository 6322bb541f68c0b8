# The paper's experiment (Section IV): the Pioneer climbs a 13 deg slope carrying the platform
# tilted 18.5 deg (front edge up), so the platform leans back by 13 + 18.5 = 31.5 deg towards
# the drone, which starts behind it and has to land nose-up (docs/design.md sections 1 and 8).
#
# Plain YAML (not a ROS parameter file). Units SI, angles in degrees where a key ends in _deg.
# Run it:  uav-landing-sim --scenario config/scenarios/paper.yaml --plot paper.png
name: paper
duration_s: 8.0          # timeout; the paper's landing took about 2.5 s
seed: 1

ground:
  slope_deg: 13.0        # the paper's ramp
  slope_heading_deg: 0.0 # uphill along world +x, the robot's starting heading

platform:                # replaces the model parameters' platform, for the controller too
  size_m: [1.0, 0.7]     # length along the robot's heading, width
  tilt_deg: 18.5
  tilt_axis: pitch       # pitch raises the front edge, roll the left edge
  offset_m: [0.0, 0.0, 0.45]   # platform centre in the robot frame
  marker: {dictionary: DICT_4X4_50, id: 0, size_m: 0.3}

robot:
  # Piecewise-constant [v, omega]; the last segment's values hold after it ends.
  trajectory:
    - {v_mps: 0.25, omega_radps: 0.0, duration_s: 8.0}

quad:
  # In a frame with the robot's heading and world z up, relative to the platform centre.
  start_relative_m: [-1.5, 0.0, 0.3]     # 1.5 m behind, 0.3 m above: the whole marker in view (docs/design.md section 8)
  start_velocity_mps: [0.25, 0.0, 0.0]   # steady level flight at about the robot's speed
  start_yaw_deg: 0.0     # relative to the robot's heading

disturbances:
  wind_mps: [0.0, 0.0, 0.0]   # indoors
  gust_std_mps: 0.0
  # The next two are ignored by uav-landing-sim, which feeds the controller the true states.
  sensor_noise: nominal
  marker_dropout_prob: 0.0
  latency_s: 0.0
