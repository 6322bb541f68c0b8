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
        # 20 deg and leaves ~11 deg of tilt at touchdown (DESIGN.md section 5).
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

nmpc_controller:
  ros__parameters:
    mpc:
      horizon:
        # The paper's K_max = 10 (0.8 s at dt = 0.08 s); start the search at K_max, since the
        # manoeuvre starts far from the platform, and look one step either side (r = 1).
        K_max: 10
        K_init: 10
        search_radius: 1
