# The paper's horizon, K_max = 10 (0.8 s), with the settings tuned for it, over ardrone_pioneer.yaml:
#   uav-landing-sim --scenario config/scenarios/paper.yaml \
#       --params config/ardrone_pioneer.yaml config/paper_horizon.yaml
# Cheaper periods for a machine too slow for K_max = 16, but the marker leaves the image about
# 1 s before touchdown (docs/tuning.md, "The horizon").
nmpc_controller:
  ros__parameters:
    mpc:
      horizon:
        K_max: 10
        K_init: 10
        touchdown_hold_s: 0.0        # the paper's motors off at K_opt = 0
      weights:
        W_V: 5.0
        Q_L_velocity: 41.0
        Q_L_alignment: 63.0
        Q_L_rate: 0.9
        Q_lambda: 10000.0
        touchdown_speed_mps: 0.0     # the paper's J_L
        Q_L_normal_acceleration: 0.0 # the paper's J_L
      constraints:
        blind_landing_s: 0.8         # at K_max dt: no marker-view constraint
        marker_view_until_m: 0.0
