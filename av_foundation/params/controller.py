"""The controller's parameter sets: vehicle model, constraints, cost weights, MPC and solver
settings, path following, and :class:`ControllerConfig` that holds them; each dataclass validates
itself against its ``*_RANGES`` (which the ROS nodes declare their parameters from)."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from av_foundation.layout import INPUT_NAMES, STATE_NAMES

from .checks import ParameterError, _check_range, _check_ranges, _number_list, _short


# name -> (min, max, description); open bounds are expressed by tiny margins in the ROS ranges.
VEHICLE_RANGES = {
    "mass": (1.0, 1e5, "vehicle mass m [kg]"),
    "inertia_z": (1.0, 1e6, "yaw moment of inertia Iz [kg m^2]"),
    "cornering_front": (1.0, 1e7, "front cornering stiffness Cf [N/rad]"),
    "cornering_rear": (1.0, 1e7, "rear cornering stiffness Cr [N/rad]"),
    "lf": (0.01, 10.0, "distance CG to front axle lf [m]"),
    "lr": (0.01, 10.0, "distance CG to rear axle lr [m]"),
    "mu": (0.0, 1.0, "rolling resistance coefficient mu [-]"),
    "g": (0.1, 100.0, "gravitational acceleration g [m/s^2]"),
}


@dataclass(frozen=True)
class VehicleParams:
    """Dynamic bicycle model parameters (thesis Table 3.1, Chevrolet SUV)."""
    mass: float = 1575.0
    inertia_z: float = 2875.0
    cornering_front: float = 19000.0
    cornering_rear: float = 33000.0
    lf: float = 1.2
    lr: float = 1.4
    mu: float = 0.02
    g: float = 9.81

    def __post_init__(self):
        _check_ranges(self, VEHICLE_RANGES)


CONSTRAINT_RANGES = {
    "delta_max": (1e-3, math.pi / 2, "steering limit |delta| [rad]"),
    "ddelta_max": (1e-5, 1.0, "steering change per step |d delta| [rad]"),
    "accel_min": (-20.0, 0.0, "lower bound of net longitudinal acceleration Vx' [m/s^2]"),
    "accel_max": (0.0, 20.0, "upper bound of net longitudinal acceleration Vx' [m/s^2]"),
    "daccel_max": (1e-4, 10.0, "acceleration command change per step |d a| [m/s^2]"),
    "vx_min": (0.1, 100.0, "minimum longitudinal speed Vx [m/s]"),
    "vx_max": (0.2, 200.0, "maximum longitudinal speed Vx [m/s]"),
    "vy_ratio": (0.0, 1.0, "lateral speed bound |Vy| <= vy_ratio * Vx [-]"),
    # the state domain: a measured state (or a reference) outside it is refused (ERROR, safe
    # command) before it reaches the MPC; these are plausibility bounds, not control limits
    "domain_vx_max": (0.2, 1000.0, "largest |Vx| accepted in a measured state or asked by a reference [m/s]"),
    "domain_vy_max": (0.01, 1000.0, "largest |Vy| accepted in a measured state [m/s]"),
    "domain_yaw_rate_max": (0.01, 100.0, "largest |yaw rate| accepted in a measured state or asked by a "
                            "reference [rad/s]"),
    "domain_position_max": (1.0, 1e9, "largest |X|, |Y| accepted in a measured state or a path pose [m]"),
}


@dataclass(frozen=True)
class Constraints:
    """MPC constraints (thesis Table 4.1). Input constraints are hard, state constraints soft."""
    delta_max: float = math.pi / 6
    ddelta_max: float = math.pi / 300
    accel_min: float = -4.0
    accel_max: float = 1.0
    daccel_max: float = 0.1
    vx_min: float = 1.0
    vx_max: float = 30.0
    vy_ratio: float = 0.1
    domain_vx_max: float = 60.0
    domain_vy_max: float = 20.0
    domain_yaw_rate_max: float = 5.0
    domain_position_max: float = 1e7

    def __post_init__(self):
        _check_ranges(self, CONSTRAINT_RANGES)
        if self.vx_min >= self.vx_max:
            raise ParameterError(f"vx_min ({self.vx_min}) must be below vx_max ({self.vx_max})")
        if self.domain_vx_max <= self.vx_min:
            raise ParameterError(f"domain_vx_max ({self.domain_vx_max}) must be above vx_min ({self.vx_min})")


Q_NAMES = STATE_NAMES  # one weight per state and input, in the model's order
R_NAMES = INPUT_NAMES
WEIGHT_MAX = 1e6


@dataclass(frozen=True)
class Weights:
    """Diagonal cost weights: Q on the six state errors, R on the two input increments. The default
    is config/controller.yaml's: the robust PSO weights (config/weights/robust.yaml rounded to 4
    decimals; docs/tuning.md); the thesis's weights: THESIS_WEIGHTS."""
    q: tuple = (11.0021, 7.264, 6.4252, 8.4641, 32.9885, 35.6077)
    r: tuple = (3000.0, 7.5608)

    def __post_init__(self):
        q = _number_list("q_diag", self.q, Q_NAMES, "Vx, Vy, psi, psidot, X, Y")
        r = _number_list("r_diag", self.r, R_NAMES, "delta, a")
        for n, v in zip(Q_NAMES, q):
            _check_range(f"q_diag[{n}]", v, 0.0, WEIGHT_MAX)
        for n, v in zip(R_NAMES, r):
            _check_range(f"r_diag[{n}]", v, 0.0, WEIGHT_MAX)
        if not any(v > 0 for v in q):
            raise ParameterError("q_diag must have at least one positive weight")
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "r", r)

    @classmethod
    def from_vector(cls, v) -> "Weights":
        v = _number_list("weight vector", v, Q_NAMES + R_NAMES, "6 Q, 2 R")
        return cls(q=tuple(v[:6]), r=tuple(v[6:]))

    def vector(self) -> np.ndarray:
        return np.array(self.q + self.r, dtype=float)


# Thesis per-scenario PSO results (thesis chapter 5).
THESIS_WEIGHTS = {
    "ramp": Weights(q=(32.74, 0.065, 0.863, 0.00417, 48.736, 26.912), r=(0.297, 0.846)),
    "parabola": Weights(q=(18.491, 0.09183, 1.013, 0.0016, 57.173, 16.192), r=(0.343, 0.802)),
    "u_shape": Weights(q=(46.695, 5.496, 0.176, 0.045, 61.739, 38.528), r=(0.877, 1.918)),
}

CONTROLLERS = ("lpv", "lpv-thesis", "ltv", "lti", "nmpc")
ODOMETRY_TWIST = ("auto", "measured", "estimated")  # lpv_mpc_controller/odometry.py
# the prediction's discretisation of each step's frozen model (av_foundation.model.discretise,
# docs/prediction.md); euler is the thesis's
DISCRETISATIONS = ("euler", "rk4", "zoh")
DISCRETISATION_DOC = ("discretisation of the prediction over one step: euler (Ad = I + Ts A, the thesis's) | rk4 "
                      "(one RK4 step of the frozen model) | zoh (exact zero-order hold, matrix exponential)")

# the QP solver (lpv_mpc_controller.qp_solver / qp_daqp): osqp (ADMM, to eps_abs / eps_rel) | daqp (dense
# dual active set, exact; max_iter is its iteration cap)
QP_SOLVERS = ("osqp", "daqp")
QP_SOLVER_DOC = ("QP solver: osqp (ADMM, to eps_abs / eps_rel; the default) | daqp (dense dual active-set "
                 "solver: the exact optimum; max_iter caps its iterations, time_budget its time)")

MPC_RANGES = {
    "ts": (1e-3, 1.0, "sampling time Ts [s]"),
    "horizon": (1, 200, "prediction horizon Np [steps]"),
    "control_horizon": (1, 200, "control horizon Nc [steps] (<= Np)"),
    "slack_weight": (1.0, 1e12, "quadratic penalty of the soft-constraint slacks (Vx, Vy, Vx')"),
    "osqp_scaling": (0, 50, "OSQP Ruiz scaling iterations (0: off; decisions are pre-scaled)"),
    "eps_abs": (1e-10, 1e-1, "OSQP absolute tolerance"),
    "eps_rel": (1e-10, 1e-1, "OSQP relative tolerance"),
    "max_iter": (10, 1_000_000, "QP solver's iteration cap (OSQP: ADMM iterations; DAQP: active-set changes)"),
    "osqp_check_termination": (1, 1000, "OSQP checks convergence every this many iterations"),
    "osqp_rho": (1e-6, 1e6, "OSQP's ADMM step size rho (initial value when adapted)"),
    "osqp_adaptive_rho_interval": (0, 10000, "OSQP adapts rho every this many iterations (0: rho fixed)"),
    "osqp_rho_cap": (0, 1, "1: a QP whose solve adapted rho above osqp_rho hands the next QP osqp_rho "
                     "(rho adapted downwards, or with a soft constraint active, is kept); 0: the next QP "
                     "starts where the last one ended"),
    "nmpc_tol": (1e-12, 1.0, "NMPC convergence tolerance on the input plan [rad, m/s^2]"),
    "nmpc_max_iter": (1, 100, "NMPC re-linearisation cap per step"),
    "terminal_weight": (0.0, 1e4, "multiplier of Q on the last predicted state"),
    "actuation_delay": (0.0, 2.0, "actuation delay the controller compensates [s]: it predicts the state "
                        "over the delay with the commands already sent, then plans from there (0 = off)"),
    "servo_tau": (0.0, 2.0, "time constant [s] of the first-order steering servo the controller assumes: the "
                  "prediction uses the road-wheel angle the servo makes of the commands (0 = off)"),
    "disturbance_gain": (0.0, 1.0, "offset-free tracking: gain of the disturbance estimate on Vx', Vy', "
                         "yaw rate' from the one-step prediction error (0 = off, 1 = dead-beat)"),
    "time_budget": (0.0, 100.0, "real-time mode: per-step time budget as a fraction of Ts, enforced inside "
                    "the QP solver (its time_limit; 0: none); on expiry OSQP's best iterate is used, with DAQP "
                    "the shifted previous plan"),
}


@dataclass(frozen=True)
class MPCSettings:
    """Horizon, sampling time and solver settings shared by every formulation."""
    ts: float = 0.05
    horizon: int = 30           # the shipped default (config/controller.yaml), chosen by measurement:
    control_horizon: int = 15   # see docs/measurements.md (horizon study); the thesis used 10 / 10
    slack_weight: float = 1e5
    osqp_scaling: int = 0
    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    max_iter: int = 1500        # 1.5x the most any converging QP of the scenarios needed (1024): see docs/bad_input.md
    osqp_check_termination: int = 8  # OSQP's default is 25; 8 measured fastest (bench/osqp_termination.py)
    osqp_rho: float = 0.005     # OSQP's default is 0.1; 0.005 with the cap measured best (docs/performance.md, "The step's tail")
    osqp_adaptive_rho_interval: int = 25
    osqp_rho_cap: int = 1
    nmpc_tol: float = 1e-4
    nmpc_max_iter: int = 10
    terminal_weight: float = 1.0
    actuation_delay: float = 0.0  # [s]; lpv_mpc_controller/delay.py
    servo_tau: float = 0.0  # [s]; the controller's own steering-servo lag (docs/robust.md)
    disturbance_gain: float = 0.0  # offset-free disturbance estimate (docs/robust.md)
    time_budget: float = 0.5  # fraction of Ts, real-time mode only
    discretisation: str = "euler"  # DISCRETISATIONS; config/controller.yaml ships the default
    qp_solver: str = "osqp"  # QP_SOLVERS; osqp is the default golden pins (docs/measurements.md: DAQP)

    def __post_init__(self):
        if not isinstance(self.discretisation, str) or self.discretisation not in DISCRETISATIONS:
            raise ParameterError(f"discretisation {_short(self.discretisation)} is not one of "
                                 f"{', '.join(DISCRETISATIONS)}")
        if not isinstance(self.qp_solver, str) or self.qp_solver not in QP_SOLVERS:
            raise ParameterError(f"qp_solver {_short(self.qp_solver)} is not one of {', '.join(QP_SOLVERS)}")
        _check_ranges(self, MPC_RANGES)
        for name in ("horizon", "control_horizon", "max_iter", "nmpc_max_iter", "osqp_scaling",
                     "osqp_check_termination", "osqp_adaptive_rho_interval", "osqp_rho_cap"):
            v = getattr(self, name)
            if int(v) != v:
                raise ParameterError(f"{name} must be an integer, got {v!r}")
            object.__setattr__(self, name, int(v))
        if self.control_horizon > self.horizon:
            raise ParameterError(
                f"control_horizon ({self.control_horizon}) must not exceed horizon ({self.horizon})")
        ts_ns = round(self.ts * 1e9)
        if abs(ts_ns - self.ts * 1e9) > 1e-3:
            raise ParameterError(f"ts = {self.ts} must be a whole number of nanoseconds")

    @property
    def ts_ns(self) -> int:
        return int(round(self.ts * 1e9))


PATH_RANGES = {
    "target_speed": (0.1, 200.0, "untimed paths: target speed [m/s] of the planned speed profile "
                     "(capped by vx_max and the curvature limit)"),
    "lateral_accel_max": (0.01, 50.0, "untimed paths: lateral acceleration bound v^2 |kappa| of the "
                          "planned speed profile [m/s^2]"),
    "projection_window": (0.1, 1e4, "arc-length window [m] around the previous projection searched "
                          "for the vehicle's nearest path point; radius around the vehicle for "
                          "re-projecting onto a new path"),
    "feasibility_margin": (0.0, 10.0, "a timed path whose accelerations (from its stamps) exceed "
                           "accel_min / accel_max by more than this fraction is followed in space "
                           "at a re-planned speed [-]"),
    "path_smoothing": (0.0, 100.0, "length [m] of the moving cubic fit over arc length that smooths "
                       "the path's heading and curvature (0: none)"),
}


@dataclass(frozen=True)
class PathSettings:
    """How the controller follows paths without usable timing (see docs/paths.md): untimed paths
    (all stamps equal) and timed paths whose speeds break the acceleration limits."""
    target_speed: float = 10.0
    lateral_accel_max: float = 2.0
    stop_at_end: bool = True   # decelerate to just above vx_min (1.1 vx_min) at the end and hold it
    projection_window: float = 5.0
    feasibility_margin: float = 0.2
    path_smoothing: float = 2.0

    def __post_init__(self):
        _check_ranges(self, PATH_RANGES)
        if not isinstance(self.stop_at_end, bool):
            raise ParameterError(f"stop_at_end must be true or false, got {self.stop_at_end!r}")


@dataclass(frozen=True)
class ControllerConfig:
    """Everything a controller needs: formulation, vehicle model, constraints, weights, settings."""
    formulation: str = "lpv"
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    constraints: Constraints = field(default_factory=Constraints)
    weights: Weights = field(default_factory=Weights)
    mpc: MPCSettings = field(default_factory=MPCSettings)
    path: PathSettings = field(default_factory=PathSettings)
    odometry_twist: str = "auto"  # Vy / yaw rate of the odometry: auto | measured | estimated

    def __post_init__(self):
        if not isinstance(self.formulation, str) or self.formulation not in CONTROLLERS:
            raise ParameterError(
                f"controller {_short(self.formulation)} is not one of {', '.join(CONTROLLERS)}")
        if self.odometry_twist not in ODOMETRY_TWIST:
            raise ParameterError(
                f"odometry_twist {self.odometry_twist!r} is not one of {', '.join(ODOMETRY_TWIST)}")

    def replace(self, **kw) -> "ControllerConfig":
        return dataclasses.replace(self, **kw)


MPC_KEYS = {f.name for f in dataclasses.fields(MPCSettings)}
CONSTRAINT_KEYS = {f.name for f in dataclasses.fields(Constraints)}
VEHICLE_KEYS = {f.name for f in dataclasses.fields(VehicleParams)}
PATH_KEYS = {f.name for f in dataclasses.fields(PathSettings)}


def weights_from_params(params: dict, where: str = "weights") -> Weights:
    if "q_diag" not in params or "r_diag" not in params:
        raise ParameterError(f"{where}: needs q_diag (6 values) and r_diag (2 values)")
    return Weights(q=params["q_diag"], r=params["r_diag"])


def controller_config_from_params(params: dict, where: str = "controller") -> ControllerConfig:
    """Build a ControllerConfig from a flat ``ros__parameters`` mapping (as in config/controller.yaml)."""
    if not isinstance(params, dict):
        raise ParameterError(f"{where}: expected a mapping of parameters, got {type(params).__name__}")
    known = MPC_KEYS | CONSTRAINT_KEYS | VEHICLE_KEYS | PATH_KEYS | {"formulation", "q_diag", "r_diag",
                                                                   "odometry_twist"}
    extra = {k for k in params if k not in known}
    params = {k: v for k, v in params.items() if k in known}
    del extra  # node-only parameters (rates, topics, timeouts) are handled by the node
    kw = {}
    if "formulation" in params:
        kw["formulation"] = params["formulation"]
    if "odometry_twist" in params:
        kw["odometry_twist"] = params["odometry_twist"]
    if "q_diag" in params or "r_diag" in params:
        kw["weights"] = weights_from_params(params, where)
    kw["mpc"] = MPCSettings(**{k: params[k] for k in MPC_KEYS if k in params})
    kw["constraints"] = Constraints(**{k: params[k] for k in CONSTRAINT_KEYS if k in params})
    kw["vehicle"] = VehicleParams(**{k: params[k] for k in VEHICLE_KEYS if k in params})
    kw["path"] = PathSettings(**{k: params[k] for k in PATH_KEYS if k in params})
    return ControllerConfig(**kw)


def thesis_preset(scenario: str, formulation: str = "lpv") -> ControllerConfig:
    """The thesis setting: Np = Nc = 10, Ts = 0.05 s, Euler prediction, the thesis's weights for
    the scenario."""
    return ControllerConfig(formulation=formulation, weights=THESIS_WEIGHTS.get(scenario, THESIS_WEIGHTS["u_shape"]),
                            mpc=MPCSettings(ts=0.05, horizon=10, control_horizon=10, discretisation="euler"))
