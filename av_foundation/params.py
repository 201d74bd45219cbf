"""Validated parameter sets: vehicle, constraints, MPC weights and settings.

One source of truth per parameter: these dataclasses define names, defaults and valid ranges;
the YAML files in ``config/`` (``/**: ros__parameters:`` format) carry the shipped values
and are loaded through :func:`load_ros_params`; the ROS nodes declare their parameters from the
same field metadata (``RANGES``), so a value refused here is refused there with the same reason.
"""
from __future__ import annotations

import array
import dataclasses
import math
import os
import pathlib
import sys
from dataclasses import dataclass, field

import numpy as np
import yaml


def config_dirs() -> list[pathlib.Path]:
    """Where the shipped config/ is looked for, in order: the source tree (an editable or
    `colcon build --symlink-install` install runs from it); the share directory of the prefix
    this module is installed in (<prefix>/lib/pythonX.Y/site-packages/lpv_mpc_av); the ament
    index (every prefix on AMENT_PREFIX_PATH with share/ament_index/resource_index/packages/
    lpv_mpc_av, as ament_index_python's get_package_share_directory finds it; read by hand
    here so that the ROS-free core imports no ROS module); this interpreter's prefix."""
    here = pathlib.Path(__file__).resolve().parent
    roots = [here.parent]
    if here.parent.name in ("site-packages", "dist-packages"):
        roots.append(here.parents[3] / "share" / "lpv_mpc_av")
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix and (pathlib.Path(prefix) / "share" / "ament_index" / "resource_index"
                       / "packages" / "lpv_mpc_av").is_file():
            roots.append(pathlib.Path(prefix) / "share" / "lpv_mpc_av")
    roots.append(pathlib.Path(sys.prefix) / "share" / "lpv_mpc_av")
    out = []
    for root in roots:
        if root / "config" not in out:
            out.append(root / "config")
    return out


CONFIG_DIRS = config_dirs()  # as found at import; config_path() looks again


class ParameterError(ValueError):
    """A parameter value is out of range or malformed; the message names it."""


def config_path(name: str) -> pathlib.Path:
    """A file shipped in config/ (source tree first, then the installed share/)."""
    dirs = config_dirs()
    for d in dirs:
        p = d / name
        if p.exists():
            return p
    raise FileNotFoundError(f"config file {name!r} not found in " + ", ".join(map(str, dirs)))


def _is_number(value) -> bool:
    """A finite real number (int or float, not bool; ints too large for a float are not)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:
        return False


def _short(value, n: int = 60) -> str:
    r = repr(value)
    return r if len(r) <= n else r[:n] + "..."


def _check_range(name: str, value: float, lo: float, hi: float, lo_open=False, hi_open=False):
    if not _is_number(value):
        raise ParameterError(f"{name} must be a finite number, got {_short(value)}")
    if (value <= lo if lo_open else value < lo) or (value >= hi if hi_open else value > hi):
        lb = "(" if lo_open else "["
        ub = ")" if hi_open else "]"
        raise ParameterError(f"{name} = {value} is outside {lb}{lo}, {hi}{ub}")


def _check_ranges(obj, ranges: dict) -> None:
    for name, (lo, hi, _d) in ranges.items():
        _check_range(name, getattr(obj, name), lo, hi)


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


Q_NAMES = ("Vx", "Vy", "psi", "psidot", "X", "Y")
R_NAMES = ("delta", "a")
WEIGHT_MAX = 1e6


def _number_list(name: str, value, names: tuple, what: str) -> tuple:
    """``value`` as a tuple of len(names) floats; ParameterError for anything else (a string, a
    scalar, null, a mapping, bytes, an element that is not a real number). Range checks (NaN
    included) are the caller's, per element."""
    n = len(names)
    if isinstance(value, (np.ndarray, array.array)):  # numpy vectors, rclpy's double[] values
        value = value.tolist()
    if not isinstance(value, (list, tuple)):
        raise ParameterError(f"{name} needs {n} values ({what}), got {type(value).__name__} {_short(value)}")
    if len(value) != n:
        raise ParameterError(f"{name} needs {n} values ({what}), got {len(value)}")
    out = []
    for label, v in zip(names, value):
        try:
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise TypeError
            out.append(float(v))
        except (TypeError, OverflowError):
            raise ParameterError(f"{name}[{label}] must be a finite number, got {_short(v)}") from None
    return tuple(out)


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

MPC_RANGES = {
    "ts": (1e-3, 1.0, "sampling time Ts [s]"),
    "horizon": (1, 200, "prediction horizon Np [steps]"),
    "control_horizon": (1, 200, "control horizon Nc [steps] (<= Np)"),
    "slack_weight": (1.0, 1e12, "quadratic penalty of the soft-constraint slacks (Vx, Vy, Vx')"),
    "osqp_scaling": (0, 50, "OSQP Ruiz scaling iterations (0: off; decisions are pre-scaled)"),
    "eps_abs": (1e-10, 1e-1, "OSQP absolute tolerance"),
    "eps_rel": (1e-10, 1e-1, "OSQP relative tolerance"),
    "max_iter": (10, 1_000_000, "OSQP iteration cap"),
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
                    "OSQP (its time_limit; 0: none); on expiry the best iterate is used"),
}


@dataclass(frozen=True)
class MPCSettings:
    """Horizon, sampling time and solver settings shared by every formulation."""
    ts: float = 0.05
    horizon: int = 30           # the shipped default (config/controller.yaml), chosen by measurement:
    control_horizon: int = 15   # see README "Choosing the default horizon"; the thesis used 10 / 10
    slack_weight: float = 1e5
    osqp_scaling: int = 0
    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    max_iter: int = 1500        # 1.5x the most any converging QP of the scenarios needed (1024): see docs/bad_input.md
    osqp_check_termination: int = 8  # OSQP's default is 25; 8 measured fastest (bench/osqp_termination.py)
    osqp_rho: float = 0.005     # OSQP's default is 0.1; 0.005 with the cap measured best (README "The step's tail")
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

    def __post_init__(self):
        if not isinstance(self.discretisation, str) or self.discretisation not in DISCRETISATIONS:
            raise ParameterError(f"discretisation {_short(self.discretisation)} is not one of "
                                 f"{', '.join(DISCRETISATIONS)}")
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


_YAML_ERRORS = (yaml.YAMLError, ValueError, TypeError, OverflowError, RecursionError)  # what safe_load may raise


def _read_yaml(path: pathlib.Path, what: str):
    """The YAML document of a text file; ParameterError (naming the file) for anything unreadable:
    a missing file, a directory, binary or non-UTF-8 bytes, bad YAML (PyYAML also raises ValueError
    on an impossible date, RecursionError on deep nesting)."""
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ParameterError(f"cannot read {what} {path}: not a UTF-8 text file") from None
    except OSError as exc:
        raise ParameterError(f"cannot read {what} {path}: {exc.strerror or exc}") from None
    if "\x00" in text:
        raise ParameterError(f"cannot read {what} {path}: binary data (NUL bytes)")
    try:
        return yaml.safe_load(text)
    except _YAML_ERRORS as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ParameterError(f"cannot read {what} {path}: {first}") from None


def _from_mapping(cls, data: dict, where: str):
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ParameterError(f"{where}: unknown parameter(s) {', '.join(unknown)}")
    return cls(**data)


def _glob_tokens(pattern: list[str], name: list[str]) -> bool:
    """ROS parameter-file key matching: ``*`` is one token, ``**`` any number (also none)."""
    if not pattern:
        return not name
    head, rest = pattern[0], pattern[1:]
    if head == "**":
        return any(_glob_tokens(rest, name[i:]) for i in range(len(name) + 1))
    return bool(name) and head in ("*", name[0]) and _glob_tokens(rest, name[1:])


def ros_params_key_matches(key: str, node_name: str, namespace: str | None = None) -> bool:
    """Whether a parameter-file key (``/**``, ``plant``, ``/plant``, ``/car1/plant``, ``/**/plant``,
    ...) applies to node ``node_name`` in ``namespace``. As in ROS, a key without a leading slash
    is absolute (``plant`` = ``/plant``). ``namespace=None`` (a ROS-free tool that does not know
    it) accepts a key for that node name in any namespace."""
    tokens = [t for t in str(key).strip().split("/") if t]
    if namespace is None:
        return tokens == ["**"] or (bool(tokens) and tokens[-1] in (node_name, "*", "**"))
    fqn = [t for t in namespace.split("/") if t] + [node_name]
    return _glob_tokens(tokens, fqn)


def load_ros_params(path, node_name: str | None = None, namespace: str | None = None) -> dict:
    """The ``ros__parameters`` of ``node_name`` in a ROS 2 parameter file, merged in file order from
    every section that applies to it (``/**``, ``node_name``, a namespaced ``/ns/node_name``,
    wildcards; see :func:`ros_params_key_matches`), later sections overriding earlier ones as in
    ROS. Without ``node_name`` the file must have exactly one section."""
    path = pathlib.Path(path)
    data = _read_yaml(path, "parameter file")
    if not isinstance(data, dict) or not data:
        raise ParameterError(f"{path}: expected '/**: ros__parameters: ...' or 'node_name: ros__parameters: ...'")
    if node_name is None:
        if len(data) != 1:
            raise ParameterError(f"{path}: several nodes ({', '.join(map(str, data))}); name one")
        keys = list(data)
    else:
        keys = [k for k in data if ros_params_key_matches(k, node_name, namespace)]
        if namespace is None:
            spaces = {tuple(t for t in str(k).split("/") if t)[:-1] for k in keys}
            spaces = {ns for ns in spaces if not any("*" in t for t in ns)}
            if len(spaces) > 1:
                raise ParameterError(f"{path}: sections for {node_name!r} in several namespaces "
                                     f"({', '.join(map(str, keys))}); name the namespace")
    if not keys:
        raise ParameterError(f"{path}: no section for node {node_name!r} (keys: {', '.join(map(str, data))})")
    params: dict = {}
    for key in keys:
        section = data[key] or {}
        p = section.get("ros__parameters") if isinstance(section, dict) else None
        if not isinstance(p, dict):
            raise ParameterError(f"{path}: '{key}' has no ros__parameters mapping")
        params.update(p)
    bad = [k for k in params if not isinstance(k, str)]
    if bad:
        raise ParameterError(f"{path}: parameter names must be strings, got {_short(bad[0])}")
    return params


def weights_from_params(params: dict, where: str = "weights") -> Weights:
    if "q_diag" not in params or "r_diag" not in params:
        raise ParameterError(f"{where}: needs q_diag (6 values) and r_diag (2 values)")
    return Weights(q=params["q_diag"], r=params["r_diag"])


def shipped_weights() -> list[str]:
    """Names of the weight files shipped in config/weights/ (``robust``, ``pso_u_shape_lpv``, ...)."""
    names = set()
    for d in config_dirs():
        names.update(f.stem for f in (d / "weights").glob("*.yaml"))
    return sorted(names)


def load_weights(spec: str, scenario: str | None = None) -> Weights:
    """``thesis`` (per-scenario thesis weights), a scenario name, a controller YAML file, or the
    name of a file shipped in config/weights/ (``robust``: config/weights/robust.yaml)."""
    if spec in ("thesis", None):
        return THESIS_WEIGHTS.get(scenario or "ramp", THESIS_WEIGHTS["u_shape"])
    if spec in THESIS_WEIGHTS:
        return THESIS_WEIGHTS[spec]
    p = pathlib.Path(spec)
    if not p.exists() and "/" not in spec and not spec.endswith((".yaml", ".yml")) and spec in shipped_weights():
        p = config_path(f"weights/{spec}.yaml")
    if not p.exists():
        raise ParameterError(f"weights {spec!r}: not 'thesis', a scenario name, an existing YAML file or a shipped "
                             f"weights name ({', '.join(shipped_weights())})")
    data = _read_yaml(p, "weights file") or {}
    named = isinstance(data, dict) and any(ros_params_key_matches(k, "controller") for k in data)
    params = load_ros_params(p, "controller" if named else None)
    return weights_from_params(params, where=str(p))


MPC_KEYS = {f.name for f in dataclasses.fields(MPCSettings)}
CONSTRAINT_KEYS = {f.name for f in dataclasses.fields(Constraints)}
VEHICLE_KEYS = {f.name for f in dataclasses.fields(VehicleParams)}
PATH_KEYS = {f.name for f in dataclasses.fields(PathSettings)}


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


def default_controller_config() -> ControllerConfig:
    """The shipped default: config/controller.yaml."""
    return controller_config_from_params(load_ros_params(config_path("controller.yaml"), "controller"))


def thesis_preset(scenario: str, formulation: str = "lpv") -> ControllerConfig:
    """The thesis setting: Np = Nc = 10, Ts = 0.05 s, Euler prediction, the thesis's weights for
    the scenario."""
    return ControllerConfig(formulation=formulation, weights=THESIS_WEIGHTS.get(scenario, THESIS_WEIGHTS["u_shape"]),
                            mpc=MPCSettings(ts=0.05, horizon=10, control_horizon=10, discretisation="euler"))


def vehicle_from_file(path=None) -> VehicleParams:
    """Vehicle parameters of the plant node's YAML (config/plant.yaml by default)."""
    params = load_ros_params(path or config_path("plant.yaml"), "plant")
    return VehicleParams(**{k: params[k] for k in VEHICLE_KEYS if k in params})


# ------------------------------------------------------------------ plants
PLANT_MODELS = ("linear", "pacejka", "cr-st", "cr-std", "cr-mb")
COMMONROAD_MODELS = ("cr-st", "cr-std", "cr-mb")
# CommonRoad vehicle parameter sets (Althoff & Wuersching, "CommonRoad: Vehicle Models", 2020)
COMMONROAD_SETS = {1: "Ford Escort", 2: "BMW 320i", 3: "VW Vanagon"}
COMMONROAD_SET_NAMES = {"ford_escort": 1, "bmw_320i": 2, "vw_vanagon": 3}
# Pacejka's simplified magic formula, typical lateral coefficients per surface: (friction D/Fz, C, E)
PACEJKA_SURFACES = {"dry": (1.0, 1.9, 0.97), "wet": (0.82, 2.3, 1.0), "snow": (0.3, 2.0, 1.0), "ice": (0.1, 2.0, 1.0)}

PLANT_RANGES = {
    "vehicle_set": (1, 3, "CommonRoad parameter set: 1 Ford Escort, 2 BMW 320i, 3 VW Vanagon"),
    "servo_tau": (0.0, 10.0, "steering servo time constant [s] (0 = no servo: the steering angle is the command; "
                             "the CommonRoad models need > 0)"),
    "servo_rate": (0.0, 100.0, "steering servo rate limit [rad/s] (0 = none; CommonRoad: also the model's own "
                               "steering-velocity limits)"),
    "delay": (0.0, 10.0, "actuation delay [s]: a command acts this long after it was given"),
    "substeps": (0, 10000, "RK4 substeps per 0.05 s (0 = the model's default; the compiled linear plant: per "
                           "integration step, as the plant node's substeps)"),
    "initial_steering": (-1.0, 1.0, "initial steering angle of a servo-driven plant [rad]"),
    "friction": (0.01, 3.0, "tyre friction: pacejka: peak coefficient, D = friction * axle load; cr-std, cr-mb: "
                            "multiplies the set's Pacejka friction coefficients p_dx1, p_dy1 (1 = the set's own); "
                            "linear and cr-st (linear tyres) have none: must stay 1"),
    "mass_scale": (0.1, 10.0, "multiplies the plant's mass (not its yaw inertia, tyres or geometry; the controller "
                              "keeps its own model); not for cr-mb"),
    "inertia_scale": (0.1, 10.0, "multiplies the plant's yaw moment of inertia Iz; not for cr-mb"),
    "cornering_scale": (0.1, 10.0, "multiplies the plant's cornering stiffness, both axles (bicycles: Cf, Cr; "
                                   "CommonRoad: the tyres' p_ky1)"),
    "pacejka_c": (0.1, 5.0, "pacejka: shape factor C"),
    "pacejka_e": (-10.0, 1.0, "pacejka: curvature factor E"),
    "pacejka_b_front": (0.0, 1000.0, "pacejka: stiffness factor B front [1/rad] (0 = cornering_front / (C D))"),
    "pacejka_b_rear": (0.0, 1000.0, "pacejka: stiffness factor B rear [1/rad] (0 = cornering_rear / (C D))"),
}


@dataclass(frozen=True)
class PlantConfig:
    """Which plant the closed loop drives, and its options (config/plants/*.yaml).

    ``model``: ``linear`` (the controller's own bicycle model with linear tyres), ``pacejka`` (the
    same bicycle with magic-formula tyres), ``cr-st`` / ``cr-std`` / ``cr-mb`` (the CommonRoad
    single-track, single-track drift and multi-body models, PyPI ``commonroad-vehicle-models``,
    with parameter set ``vehicle_set``). Any of them with an optional steering servo (first-order
    lag ``servo_tau``, rate limit ``servo_rate``) and actuation ``delay``."""
    model: str = "linear"
    vehicle_set: int = 2
    servo_tau: float = 0.0
    servo_rate: float = 0.0
    delay: float = 0.0
    substeps: int = 0
    initial_steering: float = 0.0
    friction: float = 1.0
    mass_scale: float = 1.0
    inertia_scale: float = 1.0
    cornering_scale: float = 1.0
    pacejka_c: float = 1.9
    pacejka_e: float = 0.97
    pacejka_b_front: float = 0.0
    pacejka_b_rear: float = 0.0

    def __post_init__(self):
        if self.model not in PLANT_MODELS:
            raise ParameterError(f"plant model {self.model!r} is not one of {', '.join(PLANT_MODELS)}")
        _check_ranges(self, PLANT_RANGES)
        for name in ("vehicle_set", "substeps"):
            v = getattr(self, name)
            if int(v) != v:
                raise ParameterError(f"{name} must be an integer, got {v!r}")
            object.__setattr__(self, name, int(v))
        for name in PLANT_RANGES:
            if name not in ("vehicle_set", "substeps"):
                object.__setattr__(self, name, float(getattr(self, name)))
        if self.model in COMMONROAD_MODELS and self.servo_tau <= 0.0:
            raise ParameterError(f"{self.model} takes the steering velocity as input: it needs a steering servo, "
                                 f"servo_tau > 0 (e.g. 0.05 s), got {self.servo_tau}")
        if self.servo_rate > 0.0 and self.servo_tau <= 0.0:
            raise ParameterError("servo_rate needs a servo: set servo_tau > 0 too")
        if self.friction != 1.0 and self.model in ("linear", "cr-st"):
            raise ParameterError(f"friction = {self.friction:g}: the {self.model} plant's tyres are linear (no friction "
                                 f"limit); friction applies to pacejka, cr-std and cr-mb")
        if self.model == "cr-mb" and (self.mass_scale != 1.0 or self.inertia_scale != 1.0):
            raise ParameterError("mass_scale / inertia_scale are not available for cr-mb (its sprung and unsprung "
                                 "masses and inertias are coupled parameters); use cr-st or cr-std")

    @property
    def servo(self) -> bool:
        return self.servo_tau > 0.0

    @property
    def is_default(self) -> bool:
        """The linear plant without servo or delay: the controller's own model (the fast RK4)."""
        return self.model == "linear" and not self.servo and self.delay == 0.0 and not self.scaled

    @property
    def scaled(self) -> bool:
        """Mass, inertia or cornering stiffness scaled away from the vehicle's own."""
        return (self.mass_scale, self.inertia_scale, self.cornering_scale) != (1.0, 1.0, 1.0)

    def label(self) -> str:
        name = self.model
        if self.model in COMMONROAD_MODELS:
            name += f" {self.vehicle_set} ({COMMONROAD_SETS[self.vehicle_set]})"
        elif self.model == "pacejka":
            name += f" (friction {self.friction:g}, C {self.pacejka_c:g}, E {self.pacejka_e:g})"
        extra = []
        if self.model in COMMONROAD_MODELS and self.friction != 1.0:
            extra.append(f"friction x{self.friction:g}")
        for key, what in (("mass_scale", "mass"), ("inertia_scale", "Iz"), ("cornering_scale", "cornering")):
            if getattr(self, key) != 1.0:
                extra.append(f"{what} x{getattr(self, key):g}")
        if self.servo:
            extra.append(f"servo {self.servo_tau:g} s" + (f", {self.servo_rate:g} rad/s" if self.servo_rate else ""))
        if self.delay:
            extra.append(f"delay {self.delay:g} s")
        return name + (f" [{'; '.join(extra)}]" if extra else "")

    def replace(self, **kw) -> "PlantConfig":
        return dataclasses.replace(self, **kw)


PLANT_KEYS = {f.name for f in dataclasses.fields(PlantConfig)}


def _plant_file_params(path: pathlib.Path) -> dict:
    """The plant parameters of a YAML file: ``plant: ros__parameters: {...}`` or a flat mapping."""
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ParameterError(f"cannot read plant parameter file {path}: {exc}") from None
    if isinstance(data, dict) and any(isinstance(v, dict) and "ros__parameters" in v for v in data.values()):
        data = load_ros_params(path, "plant")
    if not isinstance(data, dict):
        raise ParameterError(f"{path}: expected a mapping of plant parameters")
    unknown = sorted(set(data) - PLANT_KEYS)
    if unknown:
        raise ParameterError(f"{path}: unknown plant parameter(s) {', '.join(map(str, unknown))} "
                             f"(known: {', '.join(sorted(PLANT_KEYS))})")
    return {k: v for k, v in data.items() if k in PLANT_KEYS}


def plant_config(model: str | None = None, params: str | None = None) -> PlantConfig:
    """The plant of ``--plant MODEL --plant-params SPEC`` (and of the plant node's ``plant_model``,
    ``plant_params``).

    The shipped file ``config/plants/MODEL.yaml`` gives the model's defaults (servo, substeps,
    ...). ``params`` then overrides: a YAML file (flat mapping or ``plant: ros__parameters:``;
    it may name the model itself), a CommonRoad parameter set (``1``, ``2``, ``3``, or
    ``ford_escort``, ``bmw_320i``, ``vw_vanagon``) or a Pacejka surface (``dry``, ``wet``,
    ``snow``, ``ice``: friction, C and E of Pacejka's table; B from the cornering stiffness)."""
    over: dict = {}
    surface = False
    if params not in (None, ""):
        spec = str(params).strip()
        key = spec.lower().replace(" ", "_").replace("-", "_")
        if key in ("1", "2", "3") or key in COMMONROAD_SET_NAMES:
            over["vehicle_set"] = int(key) if key.isdigit() else COMMONROAD_SET_NAMES[key]
        elif key in PACEJKA_SURFACES:
            surface = True
            f, c, e = PACEJKA_SURFACES[key]
            over.update(friction=f, pacejka_c=c, pacejka_e=e)
        else:
            p = pathlib.Path(spec)
            if not p.exists():
                raise ParameterError(
                    f"plant parameters {spec!r}: not a YAML file, a CommonRoad set (1, 2, 3, "
                    f"{', '.join(COMMONROAD_SET_NAMES)}) or a Pacejka surface ({', '.join(PACEJKA_SURFACES)})")
            over = _plant_file_params(p)
    name = model or over.get("model") or "linear"
    if model and over.get("model") not in (None, model):
        raise ParameterError(f"--plant {model} but the plant parameter file names model {over['model']!r}")
    if name not in PLANT_MODELS:
        raise ParameterError(f"plant model {name!r} is not one of {', '.join(PLANT_MODELS)}")
    if "vehicle_set" in over and name not in COMMONROAD_MODELS:
        raise ParameterError(f"a CommonRoad parameter set needs a CommonRoad model ({', '.join(COMMONROAD_MODELS)}), "
                             f"not {name!r}")
    if surface and name != "pacejka":
        raise ParameterError(f"a Pacejka surface needs --plant pacejka, not {name!r}")
    base: dict = {}
    try:
        base = _plant_file_params(config_path(f"plants/{name}.yaml"))
    except FileNotFoundError:
        pass
    merged = {**base, **over, "model": name}
    try:
        return PlantConfig(**merged)
    except TypeError as exc:
        raise ParameterError(f"plant parameters: {exc}") from None
