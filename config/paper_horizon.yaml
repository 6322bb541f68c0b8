# The paper's horizon, K_max = 10 (0.8 s), with the settings tuned for it (the defaults up to
# 2026-12-18), over ardrone_pioneer.yaml:
#   uav-landing-sim --scenario config/scenarios/paper.yaml \
#       --params config/ardrone_pioneer.yaml config/paper_horizon.yaml
# A plan that cannot see the touchdown from far away dashes nose-down and low first, so the
# marker leaves the top of the image 1.05 s before touchdown on paper.yaml; no constraint keeps
# it there. Measured without ROS: paper.yaml lands in 1.37 s at 0.15 m/s and 2.6 deg (docs/user_guide.md,
# "The horizon"). Its periods cost a third of the default's (fatrop 3.6 against ~10 ms median on
# two cores): the setting for a machine too slow for K_max = 16. Through the graph it lands
# harder on most noise seeds (docs/user_guide.md, "The horizon").
nmpc_controller:
  ros__parameters:
    mpc:
      horizon:
        K_max: 10
        K_init: 10
        touchdown_hold_s: 0.0
      weights:
        W_V: 5.0
        Q_L_velocity: 41.0
        Q_L_alignment: 63.0
        Q_L_rate: 0.9
        Q_lambda: 10000.0
        touchdown_speed_mps: 0.0
        Q_L_normal_acceleration: 0.0
      constraints:
        # at K_max dt: no marker-view constraint
        blind_landing_s: 0.8
        marker_view_until_m: 0.0
