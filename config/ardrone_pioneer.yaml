# The real setup: Parrot AR.Drone 2.0 (indoor hull) landing on a platform carried by a
# Pioneer P3-DX, with the paper's controller settings (Section IV).
#
# The `model` group is shared by every node (`/**`): the MPC's prediction, both UKFs and the
# simulated plant read the same values, so they cannot drift apart. Units are SI and radians
# unless a name ends in _deg; `ros2 param describe` shows each parameter's unit and range.
/**:
  ros__parameters:
    model:
      quadrotor:
        # Parrot's specification: 420 g with the indoor hull (380 g with the outdoor one).
        mass: 0.42
        # Estimates from published AR.Drone 2.0 system identification. The low-level
        # controller (2) scales its torques by these, so the closed loop depends on them only
        # through the rotational drag; 2x errors change little.
        Ixx: 0.0022
        Iyy: 0.0030
        Izz: 0.0048
        # Guesses: a 0.42 kg drone coasting at 1 m/s loses about half its speed in 1.5 s
        # (d/m ~ 0.45 1/s); vertical drag is mostly hidden by the vertical-speed loop.
        drag_linear: [0.19, 0.19, 0.25]
        drag_angular: [0.0002, 0.0002, 0.0002]
        gravity: 9.81
      low_level:
        # Vertical speed: first order with a 0.33 s time constant.
        K_zdot: 3.0
        # Roll and pitch: natural frequency sqrt(40) = 6.3 rad/s with damping
        # K/(2 sqrt(K_angle)) = 5 / 12.6 = 0.40. Underdamped on purpose: the paper's landing
        # pitch (~30 deg, here 13 + 18.5 = 31.5 deg) exceeds the 20 deg input bound, and only an
        # attitude loop that overshoots reaches it; at damping >= 0.9 the pitch stalls near
        # 20 deg and leaves ~11 deg of tilt at touchdown (docs/design.md section 5).
        K_phi: 40.0
        K_p: 5.0
        K_theta: 40.0
        K_q: 5.0
        # Yaw rate: first order, 0.25 s.
        K_r: 4.0
      input_bounds:
        # The paper's bounds; they match the SDK's outdoor limits (euler_angle_max 0.35 rad,
        # control_vz_max 1 m/s); r_B = pi/2 lies inside control_yaw 3.49 rad/s.
        zdot_B: 1.0
        phi_B: 0.35
        theta_B: 0.35
        r_B: 1.5707963267948966
        mu: 8
      camera:
        # Front camera, the ardrone_autonomy calibration (plumb_bob, distortion ignored).
        width: 640
        height: 360
        fx: 569.9
        fy: 568.0
        cx: 331.4
        cy: 135.9
        # 0.21 m ahead of the centre of mass, optical frame (z forward, x right, y down)
        # rotated RPY (-90, 0, -90) deg from the body (FLU), as ardrone_autonomy's tf.
        offset_m: [0.21, 0.0, 0.0]
        rpy_deg: [-90.0, 0.0, -90.0]
      superellipsoid:
        # The paper's bounding superellipsoid: rotor tips at 0.25 m, hull 0.075 m deep.
        nu: 2
        a: 0.25
        b: 0.25
        c: 0.075
      platform:
        size_m: [1.0, 0.7]
        # The paper's platform: 18.5 deg, front edge raised.
        tilt_deg: 18.5
        tilt_axis: pitch
        # Platform centre above the Pioneer's origin (between the wheels, at ground level).
        offset_m: [0.0, 0.0, 0.45]
        marker:
          dictionary: DICT_4X4_50
          id: 0
          size_m: 0.3
      # Controller period and the discrete model (4). RK2 (explicit midpoint), one step per
      # period: over a 0.8 s horizon it is within 4.5 mm / 0.8 deg of a fine RK4 (18 mm / 2.3 deg
      # under full bang-bang inputs) where the paper's forward Euler is off by 10-13 cm and
      # 8-14 deg, at half RK4's cost per solver iteration
      # (test/test_quadrotor.py::test_rk2_is_the_accurate_cheap_choice).
      dt: 0.08
      integrator: rk2
      substeps: 1
      # The drone's delays, from the AR.Drone state estimator of tum_ardrone (Engel et al.,
      # src/stateestimation/DroneKalmanFilter.cpp). A measurement is stamped with its capture
      # time and arrives this much later; sim_plant in free run delays each stream so (plus
      # sim.latency's jitter), and the NMPC plans from the state its command will act on. A
      # command latency the NMPC does not know makes the flare late (10 ms: 0.43 m/s at contact
      # instead of 0.15 on paper.yaml; 30 ms: a crash). sim_plant in lockstep flies each tick's
      # command at once: command_s 0 there (uav-landing-stack sets it). uav-landing-sim compensates
      # its scenario's disturbances.latency_s instead (--latency-error to get it wrong).
      latency:
        # 100 ms from a command to the attitude navdata, less its 25 ms back and the attitude loop's own lag.
        command_s: 0.05
        # the navdata's 25 ms ping.
        imu_s: 0.025
        # navdata height: 40 ms older than the attitude in the same packet, plus the ping.
        altitude_s: 0.065
        # navdata velocity: 40 ms older than the attitude in the same packet, plus the ping.
        velocity_s: 0.065
        # video: 50 ms behind the attitude, plus its ping's difference to the navdata's.
        camera_s: 0.1

nmpc_controller:
  ros__parameters:
    mpc:
      horizon:
        # 1.28 s at dt = 0.08 s, where the paper has K_max = 10 (0.8 s): the nose-up landing swing
        # (nose down to the 20 deg bound, then the underdamped overshoot to ~30 deg nose-up) takes
        # about 1.1 s, and a plan that cannot see its end dashes nose-down, low, and pitches the
        # marker out of the image a second before touchdown. With 16 every plan of paper.yaml
        # ends at the touchdown from the first period on; 12-15 and 18 land at 3.1-3.2 deg,
        # 16, 17 and 20 at 2.7-2.9 (uav-landing-sim; config/paper_horizon.yaml flies the paper's 10).
        # Start the search at K_max and look one step either side (r = 1).
        K_max: 16
        K_init: 16
        search_radius: 1
        # The drone keeps flying its last command for two periods after K_opt = 0 before the
        # motors stop (the paper stops them at once). An estimate that puts the hull on the plane
        # while it is still millimetres above then meets it under power at the planned approach
        # speed (weights.touchdown_speed_mps) instead of in free fall: uav-landing-sim on
        # paper.yaml with the clearance believed 1 cm too low lands at 0.26 m/s instead of 0.45
        # (benchmarks/bench_sensitivity.py; docs/user_guide.md, "The touchdown").
        touchdown_hold_s: 0.16
      weights:
        # Started from the prototype's weights (docs/design.md section 5) and tuned in the closed loop
        # with the mismatched plant (~150 variants). Q_A over [P_q - P_target (3), V_q (3), euler_q (3),
        # omega_q (3)] and R_A are the prototype's x 0.32: J_A pulls the attitude to zero along the
        # horizon, and the weaker it is the closer the nose-up swing gets to the paper's 31.5 deg
        # (x10 spoils the alignment; x0.32 with the J_L below: 2.6 deg error on paper.yaml).
        Q_A: [0.64, 0.64, 0.64, 0.16, 0.16, 0.16, 0.16, 0.16, 0.16, 0.016, 0.016, 0.016]
        R_A: [0.16, 0.64, 0.64, 0.032]
        delta: 0.17
        d_aref: 0.5
        # J_V pulls the marker towards the image centre; the marker-view constraint below keeps
        # it inside. Without that constraint (K_max 10) higher W_V slowed the flat approaches,
        # lost the marker for longer and raised paper.yaml's contact speed (0.15 m/s at 5,
        # 0.3-0.4 m/s at 20-100); W_V >= 200 raised contact speeds in a prototype.
        W_V: 2.0
        d_vref: 0.26
        eps_cone: 0.05
        # Tiny against Q_L_position: a larger W_L shortens K before the braking is done.
        W_L: 0.05
        Q_L_position: 200.0
        # 0.1-0.5 m made the flat landings worse (6-9 deg attitude error at 0.1-0.3 m).
        position_huber_m: 0.0
        # Alignment and velocity go up together: alignment alone (20 -> 50 -> 200 with velocity
        # 5) cut the attitude error but raised the contact speed to 0.3-0.7 m/s; with velocity
        # 41 it lands at 0.1-0.2 m/s and <= 3 deg on paper.yaml and the flat scenarios.
        # (41 and 63 with the paper's horizon and no marker constraint, config/paper_horizon.yaml.)
        Q_L_velocity: 20.0
        Q_L_alignment: 130.0
        Q_L_rate: 0.9
        # Without it the plan ends hovering 2-3 cm above the plane (each cm costs ~0.4 m/s at
        # contact once the motors stop).
        Q_lambda: 20000.0
        # A touchdown that does not brake into the plane: 0.1 m/s along -n_p, with little
        # acceleration along n_p under the last command, which horizon.touchdown_hold_s keeps
        # flying. The paper's J_L (both 0) brakes the normal speed to zero at the planned
        # contact, so 5 mm of clearance error either way cost 0.15 m/s there. Q_L_alignment
        # rose from 75 with them to keep the attitude error within 3 deg.
        touchdown_speed_mps: 0.1
        Q_L_normal_acceleration: 2.0
        slack_penalty: 1000.0
        # The marker-view constraint's exact (L1) penalty, see constraints.blind_landing_s.
        marker_view_penalty: 200.0
      constraints:
        # The box (3) is exact and cheaper for solvers that take bounds natively; the
        # superellipse (14) was the paper's way to cut constraints for its AL solver.
        input_constraint: box
        # The plane constraint alone lets a plan skim the platform with a rotor tip for several
        # steps before the last one; with a little model error contact then comes early, pitched
        # and fast. A funnel instead: at step k the hull stays approach_speed (K - k) dt clear of
        # the plane (capped at clearance_margin), so the first contact is planned at k = K and
        # the plan closes the last gap at about approach_speed.
        approach_speed_mps: 0.25
        clearance_margin_m: 0.15
        # Every marker corner marker_margin_px inside the image at each step of a plan but its
        # last blind_landing_s (a soft constraint, see weights.marker_view_penalty): the marker
        # then leaves the image during the flare, 0.49 s before touchdown on paper.yaml, where
        # the UKF's platform estimate starts to coast. At K_max dt or more nothing is asked.
        blind_landing_s: 0.4
        marker_margin_px: 5.0
        # Near the platform the marker ends up under the drone anyway; fading the constraint
        # out from 1.0 to 0.8 m lets the flat landings approach as they would without it.
        marker_view_until_m: 0.8
      solver:
        backend: fatrop
        max_iter: 30
        tol: 1.0e-4
        # Warm starts sit near the solution: a small initial barrier halves fatrop's
        # iterations (23 -> 11 on a typical period) for a 0.1 % cost difference.
        mu_init: 1.0e-3
        feasibility_tol: 1.0e-3
        cold_max_iter: 500
        max_failures: 3
        lambda_eps: 0.001
        # Compile the solvers to C once (5.5 min for K = 2..16 on two cores, cached under
        # ~/.cache/uav_landing, keyed by the formulation): 2-3x faster periods.
        jit: true
        # The period's candidates (K_mean - 1 .. K_mean + 1) solved on two threads at once: the
        # same plans; replayed on paper.yaml, period median 9.2-12 against 12-14 ms on one thread
        # on this 2-core machine.
        threads: 2
