# Keep the whole marker in the front camera's image until 0.4 s before each plan's touchdown
# (a soft constraint on every corner, 5 px inside the edges), and retune the landing for it.
# Over ardrone_pioneer.yaml:
#   uav-landing-sim --scenario config/scenarios/paper.yaml \
#       --params config/ardrone_pioneer.yaml config/marker_in_view.yaml
# Measured without ROS (uav-landing-sim, the shipped scenarios): paper.yaml loses the marker
# 0.50 s before touchdown instead of 1.05 s, at 0.20 m/s and 3.6 deg instead of 0.15 m/s and
# 2.6 deg (README, "Keeping the marker in view"). Chosen by a random search of 60 settings over
# the five scenarios (weights, margin, the distance at which the constraint fades out).
nmpc_controller:
  ros__parameters:
    mpc:
      weights:
        marker_view_penalty: 200.0
        Q_L_velocity: 20.0
        Q_L_alignment: 75.0
        Q_L_rate: 0.9
        Q_lambda: 20000.0
        W_V: 2.0
      constraints:
        blind_landing_s: 0.4
        marker_margin_px: 5.0
        # near the platform the marker ends up under the drone anyway; fading the constraint
        # out from 1.0 to 0.8 m lets the flat landings approach as they would without it
        marker_view_until_m: 0.8
        approach_speed_mps: 0.25
