# The real setup: Parrot AR.Drone 2.0 (indoor hull) landing on a platform carried by a Pioneer
# P3-DX. Pass it to every node: --ros-args --params-file config/ardrone_pioneer.yaml
# `/**: model` is the one model that the MPC, both UKFs and the simulated plant share. Units are
# SI and radians unless a name ends in _deg. Every key: docs/parameters.md; why these values and
# what else was tried: docs/tuning.md.
/**:
  ros__parameters:
    model:
      quadrotor:
        mass: 0.42                   # [kg] Parrot's figure with the indoor hull (380 g outdoor)
        Ixx: 0.0022                  # [kg m^2] published AR.Drone 2.0 identification; 2x errors change little
        Iyy: 0.0030                  # [kg m^2] as Ixx
        Izz: 0.0048                  # [kg m^2] as Ixx
        drag_linear: [0.19, 0.19, 0.25]        # [N s/m] guess: coasting at 1 m/s halves its speed in 1.5 s
        drag_angular: [0.0002, 0.0002, 0.0002] # [N m s/rad] guess; hidden by the attitude loop
        gravity: 9.81                # [m/s^2]
      low_level:
        K_zdot: 3.0                  # [1/s] vertical speed: first order, 0.33 s time constant
        K_phi: 40.0                  # [1/s^2] roll: 6.3 rad/s with K_p, damping 0.40 (underdamped on purpose)
        K_p: 5.0                     # [1/s] roll rate damping
        K_theta: 40.0                # [1/s^2] pitch: underdamped so that the 31.5 deg landing pitch is reachable
        K_q: 5.0                     # [1/s] pitch rate damping
        K_r: 4.0                     # [1/s] yaw rate: first order, 0.25 s
      input_bounds:
        zdot_B: 1.0                  # [m/s] the paper's bound, the SDK's outdoor control_vz_max
        phi_B: 0.35                  # [rad] the paper's bound, the SDK's outdoor euler_angle_max
        theta_B: 0.35                # [rad] as phi_B
        r_B: 1.5707963267948966      # [rad/s] the paper's pi/2, inside control_yaw 3.49 rad/s
        mu: 8                        # exponent of the input superellipse (14), used only with it
      camera:
        # Front camera, the ardrone_autonomy calibration (plumb_bob, distortion ignored).
        width: 640
        height: 360
        fx: 569.9
        fy: 568.0
        cx: 331.4
        cy: 135.9
        offset_m: [0.21, 0.0, 0.0]   # [m] 0.21 m ahead of the centre of mass
        rpy_deg: [-90.0, 0.0, -90.0] # [deg] optical frame from the body (FLU), as ardrone_autonomy's tf
      superellipsoid:
        # The paper's bounding superellipsoid: rotor tips at 0.25 m, hull 0.075 m deep.
        nu: 2
        a: 0.25
        b: 0.25
        c: 0.075
      platform:
        size_m: [1.0, 0.7]           # [m] length along the robot's heading, width
        tilt_deg: 18.5               # [deg] the paper's platform, front edge raised
        tilt_axis: pitch
        offset_m: [0.0, 0.0, 0.45]   # [m] platform centre above the Pioneer's origin
        marker:
          dictionary: DICT_4X4_50
          id: 0
          size_m: 0.3                # [m] side of the black square
      dt: 0.08                       # [s] control period, the paper's
      integrator: rk2                # explicit midpoint: within 4.5 mm / 0.8 deg of RK4 over 0.8 s, half its cost
      substeps: 1
      latency:
        # The drone's delays, after tum_ardrone's AR.Drone 2.0 state estimator (docs/tuning.md).
        command_s: 0.05              # [s] command to effect: 100 ms to the attitude navdata, less its way back
        imu_s: 0.025                 # [s] the navdata's 25 ms ping
        altitude_s: 0.065            # [s] navdata height: 40 ms older than its attitude, plus the ping
        velocity_s: 0.065            # [s] navdata velocity: as the height
        camera_s: 0.1                # [s] video: 50 ms behind the attitude, plus its own ping

nmpc_controller:
  ros__parameters:
    mpc:
      horizon:
        K_max: 16                    # [steps] 1.28 s, so that a plan sees the whole landing swing (paper: 10)
        K_init: 16                   # [steps] start the search at K_max
        search_radius: 1             # [steps] candidates K_mean - 1 .. K_mean + 1
        touchdown_hold_s: 0.16       # [s] the last command flies two periods past K_opt = 0, then motors off
      weights:
        Q_A: [0.64, 0.64, 0.64, 0.16, 0.16, 0.16, 0.16, 0.16, 0.16, 0.016, 0.016, 0.016]  # the prototype's x 0.32
        R_A: [0.16, 0.64, 0.64, 0.032]   # the prototype's x 0.32
        delta: 0.17
        d_aref: 0.5                  # [m]
        W_V: 2.0                     # pulls the marker to the image centre; higher slowed the approaches
        d_vref: 0.26                 # [m]
        eps_cone: 0.05               # [m]
        W_L: 0.05                    # tiny against Q_L_position, or K shortens before the braking is done
        Q_L_position: 200.0
        position_huber_m: 0.0        # [m] quadratic throughout; 0.1-0.5 m spoiled the flat landings
        Q_L_velocity: 20.0           # goes up with Q_L_alignment
        Q_L_alignment: 130.0         # 75 before the touchdown terms below, raised to keep 3 deg
        Q_L_rate: 0.9
        Q_lambda: 20000.0            # terminal clearance: without it the plan hovers 2-3 cm above the plane
        touchdown_speed_mps: 0.1     # [m/s] touch down at 0.1 m/s into the plane instead of braking to 0
        Q_L_normal_acceleration: 2.0 # little acceleration along the normal under the held command
        slack_penalty: 1000.0        # [1/m] L1 price of the collision constraint's slack
        marker_view_penalty: 200.0   # [1/m] L1 price of the marker-view constraint's slack
      constraints:
        input_constraint: box        # exact and cheaper than the superellipse (14); fatrop needs it
        approach_speed_mps: 0.25     # [m/s] funnel: the hull keeps v (K - k) dt clear of the plane
        clearance_margin_m: 0.15     # [m] the funnel's cap
        blind_landing_s: 0.4         # [s] keep the marker in view but in a plan's last 0.4 s
        marker_margin_px: 5.0        # [px] the marker's corners this far inside the image
        marker_view_until_m: 0.8     # [m] no marker-view constraint within 0.8 m of the target
      solver:
        backend: fatrop
        max_iter: 30                 # most K = 15-16 solves stop here; 20 or 15 spoil the landing
        tol: 1.0e-4
        mu_init: 1.0e-3              # small: warm starts sit near the solution (23 -> 11 iterations)
        feasibility_tol: 1.0e-3
        cold_max_iter: 500           # the cold solve while hovering, before the manoeuvre
        max_failures: 3              # periods flown on the shifted plan before hovering
        lambda_eps: 0.001
        jit: true                    # compile to C once (about 6 min, cached in ~/.cache/uav_landing)
        threads: 2                   # the period's candidates on two threads: the same plans, faster
