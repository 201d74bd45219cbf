"""Validated parameter sets: vehicle, constraints, MPC weights and settings.

One source of truth per parameter: these dataclasses define names, defaults and valid ranges;
the YAML files in ``config/`` (``node_name: ros__parameters:`` format) carry the shipped values
and are loaded through :func:`load_ros_params`; the ROS nodes declare their parameters from the
same field metadata (``RANGES``), so a value refused here is refused there with the same reason.
"""
from __future__ import annotations

import array
import dataclasses
import math
import pathlib
import sys
from dataclasses import dataclass, field

import numpy as np
import yaml

CONFIG_DIRS = [pathlib.Path(__file__).resolve().parents[1] / "config",
               pathlib.Path(sys.prefix) / "share" / "lpv_mpc_av" / "config"]


class ParameterError(ValueError):
    """A parameter value is out of range or malformed; the message names it."""


def config_path(name: str) -> pathlib.Path:
    """A file shipped in config/ (source tree first, then the installed share/)."""
    for d in CONFIG_DIRS:
        p = d / name
        if p.exists():
            return p
    raise FileNotFoundError(f"config file {name!r} not found in " + ", ".join(map(str, CONFIG_DIRS)))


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
    """Diagonal cost weights: Q on the six state errors, R on the two input increments."""
    q: tuple = (32.74, 0.065, 0.863, 0.00417, 48.736, 26.912)
    r: tuple = (0.297, 0.846)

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


# Thesis per-scenario PSO results (SPEC.md / thesis chapter 5).
THESIS_WEIGHTS = {
    "ramp": Weights(q=(32.74, 0.065, 0.863, 0.00417, 48.736, 26.912), r=(0.297, 0.846)),
    "parabola": Weights(q=(18.491, 0.09183, 1.013, 0.0016, 57.173, 16.192), r=(0.343, 0.802)),
    "u_shape": Weights(q=(46.695, 5.496, 0.176, 0.045, 61.739, 38.528), r=(0.877, 1.918)),
}

CONTROLLERS = ("lpv", "lpv-thesis", "ltv", "lti", "nmpc")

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
    "nmpc_tol": (1e-12, 1.0, "NMPC convergence tolerance on the input plan [rad, m/s^2]"),
    "nmpc_max_iter": (1, 100, "NMPC re-linearisation cap per step"),
    "terminal_weight": (0.0, 1e4, "multiplier of Q on the last predicted state"),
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
    eps_abs: float = 1e-5
    eps_rel: float = 1e-5
    max_iter: int = 1500        # 1.5x the most any converging QP of the scenarios needed (1024): see docs/bad_input.md
    osqp_check_termination: int = 8  # OSQP's default is 25; 8 measured fastest (bench/osqp_termination.py)
    nmpc_tol: float = 1e-4
    nmpc_max_iter: int = 10
    terminal_weight: float = 1.0
    time_budget: float = 0.5

    def __post_init__(self):
        _check_ranges(self, MPC_RANGES)
        for name in ("horizon", "control_horizon", "max_iter", "nmpc_max_iter", "osqp_scaling",
                     "osqp_check_termination"):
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


@dataclass(frozen=True)
class ControllerConfig:
    """Everything a controller needs: formulation, vehicle model, constraints, weights, settings."""
    formulation: str = "lpv"
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    constraints: Constraints = field(default_factory=Constraints)
    weights: Weights = field(default_factory=Weights)
    mpc: MPCSettings = field(default_factory=MPCSettings)

    def __post_init__(self):
        if not isinstance(self.formulation, str) or self.formulation not in CONTROLLERS:
            raise ParameterError(
                f"controller {_short(self.formulation)} is not one of {', '.join(CONTROLLERS)}")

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


def load_ros_params(path, node_name: str | None = None) -> dict:
    """The ``ros__parameters`` mapping of ``node_name`` (or the only node) in a ROS 2 YAML file."""
    path = pathlib.Path(path)
    data = _read_yaml(path, "parameter file")
    if not isinstance(data, dict) or not data:
        raise ParameterError(f"{path}: expected 'node_name: ros__parameters: ...'")
    if node_name is None:
        if len(data) != 1:
            raise ParameterError(f"{path}: several nodes ({', '.join(map(str, data))}); name one")
        node_name = next(iter(data))
    key = node_name if node_name in data else ("/**" if "/**" in data else None)
    if key is None:
        raise ParameterError(f"{path}: no section for node {node_name!r}")
    section = data[key] or {}
    params = section.get("ros__parameters") if isinstance(section, dict) else None
    if not isinstance(params, dict):
        raise ParameterError(f"{path}: '{key}' has no ros__parameters mapping")
    bad = [k for k in params if not isinstance(k, str)]
    if bad:
        raise ParameterError(f"{path}: parameter names must be strings, got {_short(bad[0])}")
    return params


def weights_from_params(params: dict, where: str = "weights") -> Weights:
    if "q_diag" not in params or "r_diag" not in params:
        raise ParameterError(f"{where}: needs q_diag (6 values) and r_diag (2 values)")
    return Weights(q=params["q_diag"], r=params["r_diag"])


def load_weights(spec: str, scenario: str | None = None) -> Weights:
    """``thesis`` (per-scenario thesis weights), a scenario name, or a controller YAML file."""
    if spec in ("thesis", None):
        return THESIS_WEIGHTS.get(scenario or "ramp", THESIS_WEIGHTS["u_shape"])
    if spec in THESIS_WEIGHTS:
        return THESIS_WEIGHTS[spec]
    p = pathlib.Path(spec)
    if not p.exists():
        raise ParameterError(f"weights {spec!r}: not 'thesis', a scenario name, or an existing YAML file")
    data = _read_yaml(p, "weights file") or {}
    params = load_ros_params(p, "controller" if isinstance(data, dict) and "controller" in data else None)
    return weights_from_params(params, where=str(p))


MPC_KEYS = {f.name for f in dataclasses.fields(MPCSettings)}
CONSTRAINT_KEYS = {f.name for f in dataclasses.fields(Constraints)}
VEHICLE_KEYS = {f.name for f in dataclasses.fields(VehicleParams)}


def controller_config_from_params(params: dict, where: str = "controller") -> ControllerConfig:
    """Build a ControllerConfig from a flat ``ros__parameters`` mapping (as in config/controller.yaml)."""
    if not isinstance(params, dict):
        raise ParameterError(f"{where}: expected a mapping of parameters, got {type(params).__name__}")
    known = MPC_KEYS | CONSTRAINT_KEYS | VEHICLE_KEYS | {"formulation", "q_diag", "r_diag"}
    extra = {k for k in params if k not in known}
    params = {k: v for k, v in params.items() if k in known}
    del extra  # node-only parameters (rates, topics, timeouts) are handled by the node
    kw = {}
    if "formulation" in params:
        kw["formulation"] = params["formulation"]
    if "q_diag" in params or "r_diag" in params:
        kw["weights"] = weights_from_params(params, where)
    kw["mpc"] = MPCSettings(**{k: params[k] for k in MPC_KEYS if k in params})
    kw["constraints"] = Constraints(**{k: params[k] for k in CONSTRAINT_KEYS if k in params})
    kw["vehicle"] = VehicleParams(**{k: params[k] for k in VEHICLE_KEYS if k in params})
    return ControllerConfig(**kw)


def default_controller_config() -> ControllerConfig:
    """The shipped default: config/controller.yaml."""
    return controller_config_from_params(load_ros_params(config_path("controller.yaml"), "controller"))


def thesis_preset(scenario: str, formulation: str = "lpv") -> ControllerConfig:
    """The thesis setting: Np = Nc = 10, Ts = 0.05 s, the thesis's weights for the scenario."""
    return ControllerConfig(formulation=formulation, weights=THESIS_WEIGHTS.get(scenario, THESIS_WEIGHTS["u_shape"]),
                            mpc=MPCSettings(ts=0.05, horizon=10, control_horizon=10))


def vehicle_from_file(path=None) -> VehicleParams:
    """Vehicle parameters of the plant node's YAML (config/plant.yaml by default)."""
    params = load_ros_params(path or config_path("plant.yaml"), "plant")
    return VehicleParams(**{k: params[k] for k in VEHICLE_KEYS if k in params})
