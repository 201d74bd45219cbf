# LPV-MPC controller node (lpv_mpc_controller). Loaded by `ros2 run lpv_mpc_av controller
# --ros-args --params-file config/controller.yaml` and by the ROS-free tools (lpv-mpc sim).
# `/**` applies to the node this file is given to, whatever its name or namespace
# (`-r __ns:=/car1`); pass it to the controller only.
/**:
  ros__parameters:
    formulation: lpv          # lpv | lpv-thesis | ltv | lti | nmpc
    odometry_twist: auto      # Vy / yaw rate received as exactly 0 (kinematic odometry) are estimated; measured | estimated
    ts: 0.05                  # sampling time [s] (read-only at run time)
    horizon: 30               # prediction horizon Np [steps] (read-only); 1.5 s preview, see README
    control_horizon: 15       # control horizon Nc [steps] (read-only)
    discretisation: euler     # prediction over one step: euler (thesis) | rk4 | zoh (exact); docs/prediction.md (read-only)
    qp_solver: osqp           # osqp (ADMM, to eps_abs) | daqp (dense active set, exact); docs/measurements.md (read-only)
    # cost weights: the robust PSO optimum (config/weights/robust.yaml, docs/tuning.md), tuned on an
    # ensemble of plants this model does not describe (CommonRoad cars, other mass and tyres, a
    # steering servo and delay): no chatter and within 0.5 m on every CommonRoad car with this SUV
    # model; on its own model it tracks less tightly than the thesis's weights (lane change 0.28 m
    # instead of 0.10 m: --weights ramp). Change at run time with `ros2 param set`.
    q_diag: [11.0021, 7.264, 6.4252, 8.4641, 32.9885, 35.6077]   # Vx, Vy, psi, psidot, X, Y
    r_diag: [3000.0, 7.5608]                  # d delta, d a
    terminal_weight: 1.0
    # constraints (thesis Table 4.1)
    delta_max: 0.5235987755982988     # pi/6 rad
    ddelta_max: 0.010471975511965976  # pi/300 rad per step
    accel_min: -4.0                   # net longitudinal acceleration Vx' [m/s^2]
    accel_max: 1.0
    daccel_max: 0.1                   # m/s^2 per step
    vx_min: 1.0
    vx_max: 30.0
    vy_ratio: 0.1
    # state domain: a measured state outside it is refused (ERROR, safe command) before the MPC
    domain_vx_max: 60.0               # |Vx| [m/s] (also the largest speed a reference may ask)
    domain_vy_max: 20.0               # |Vy| [m/s]
    domain_yaw_rate_max: 5.0          # |yaw rate| [rad/s]
    domain_position_max: 1.0e+07      # |X|, |Y| of states and path poses [m]
    # soft-constraint slack penalties and solver
    slack_weight: 100000.0
    osqp_scaling: 0
    eps_abs: 1.0e-04           # OSQP tolerances (OSQP's default 1e-3): 1e-4 tracks as 1e-5 did (cross-track max
    eps_rel: 1.0e-04           # equal to 4 decimals on every scenario) in 20-40 % fewer iterations: README "The step's tail"
    max_iter: 1500             # iteration cap: 1.5x the most a converging QP needed on the scenarios (1024)
    time_budget: 0.5           # real-time mode: per-step time budget, fraction of ts (OSQP time_limit; 0: none)
    osqp_check_termination: 8  # OSQP's default is 25; 8 measured fastest overall (bench/osqp_termination.py)
    osqp_rho: 0.005            # OSQP's ADMM step size rho (initial; OSQP's default 0.1): README "The step's tail"
    osqp_adaptive_rho_interval: 25  # OSQP adapts rho every this many iterations (0: rho fixed at osqp_rho)
    osqp_rho_cap: 1            # 1: a solve that adapted rho above osqp_rho hands the next QP osqp_rho
    nmpc_tol: 1.0e-04
    nmpc_max_iter: 10
    actuation_delay: 0.0       # [s] command-to-wheel delay the controller predicts across (0 = off)
    servo_tau: 0.0             # [s] first-order steering-servo lag the prediction assumes (0 = off; docs/robust.md)
    disturbance_gain: 0.0      # offset-free tracking: disturbance-estimate gain in [0, 1] (0 = off; docs/robust.md)
    # paths without usable timing (docs/paths.md): untimed nav_msgs/Path (all stamps equal) and
    # timed paths whose accelerations break accel_min/accel_max by more than feasibility_margin
    target_speed: 10.0        # m/s, planned speed on untimed paths (capped by vx_max, curvature)
    lateral_accel_max: 2.0    # m/s^2, v^2 |kappa| bound of the planned speed
    stop_at_end: true         # decelerate to 1.1 vx_min at the path's end and hold it there
    projection_window: 5.0    # m, arc-length search window around the previous projection
    feasibility_margin: 0.2   # fraction over the acceleration limits a timed path may ask for
    path_smoothing: 2.0       # m, moving cubic fit over arc length for heading and curvature
    # the controller's own prediction model (may differ from the plant's)
    mass: 1575.0
    inertia_z: 2875.0
    cornering_front: 19000.0
    cornering_rear: 33000.0
    lf: 1.2
    lr: 1.4
    mu: 0.02
    g: 9.81
    # message type on control/command: joint_state | ackermann | autoware (docs/commands.md; read-only)
    command_type: joint_state
