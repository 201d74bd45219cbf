"""Validated parameter sets: vehicle, constraints, MPC weights and settings, the plant.

One source of truth per parameter: these dataclasses define names, defaults and valid ranges;
the YAML files in ``config/`` (``/**: ros__parameters:`` format) carry the shipped values
and are loaded through :func:`load_ros_params`; the ROS nodes declare their parameters from the
same field metadata (``RANGES``), so a value refused here is refused there with the same reason.

The package: :mod:`.checks` (ParameterError, range and vector checks), :mod:`.controller` (the
controller's sets and ControllerConfig), :mod:`.plant` (PlantConfig); this module finds the shipped
``config/`` files, reads YAML and ROS parameter files and builds the sets from them. Every public
name is importable from here (``from av_foundation.params import X``, ``P.X``).
"""
from __future__ import annotations

import os
import pathlib
import sys

import yaml

from .checks import ParameterError, _short
from .controller import (CONSTRAINT_KEYS, CONSTRAINT_RANGES, CONTROLLERS, DISCRETISATION_DOC, DISCRETISATIONS,
                         MPC_KEYS, MPC_RANGES, ODOMETRY_TWIST, PATH_KEYS, PATH_RANGES, Q_NAMES, QP_SOLVER_DOC,
                         QP_SOLVERS, R_NAMES,
                         THESIS_WEIGHTS, VEHICLE_KEYS, VEHICLE_RANGES, WEIGHT_MAX, Constraints, ControllerConfig,
                         MPCSettings, PathSettings, VehicleParams, Weights, controller_config_from_params,
                         thesis_preset, weights_from_params)
from .plant import (COMMONROAD_MODELS, COMMONROAD_SET_NAMES, COMMONROAD_SETS, PACEJKA_SURFACES, PLANT_KEYS,
                    PLANT_MODELS, PLANT_RANGES, PlantConfig)

__all__ = [
    "CONFIG_DIRS", "CONSTRAINT_KEYS", "CONSTRAINT_RANGES", "CONTROLLERS", "COMMONROAD_MODELS", "COMMONROAD_SETS",
    "COMMONROAD_SET_NAMES", "DISCRETISATIONS", "DISCRETISATION_DOC", "MPC_KEYS", "MPC_RANGES", "ODOMETRY_TWIST",
    "PACEJKA_SURFACES", "PATH_KEYS", "PATH_RANGES", "PLANT_KEYS", "PLANT_MODELS", "PLANT_RANGES", "Q_NAMES",
    "QP_SOLVERS", "QP_SOLVER_DOC",
    "R_NAMES", "THESIS_WEIGHTS", "VEHICLE_KEYS", "VEHICLE_RANGES", "WEIGHT_MAX", "Constraints", "ControllerConfig",
    "MPCSettings", "ParameterError", "PathSettings", "PlantConfig", "VehicleParams", "Weights", "config_dirs",
    "config_path", "controller_config_from_params", "default_controller_config", "load_ros_params",
    "load_weights", "plant_config", "ros_params_key_matches", "shipped_weights", "thesis_preset",
    "vehicle_from_file", "weights_from_params",
]


def config_dirs() -> list[pathlib.Path]:
    """Where the shipped config/ is looked for, in order: the source tree (an editable or
    `colcon build --symlink-install` install runs from it); the share directory of the prefix
    this module is installed in (<prefix>/lib/pythonX.Y/site-packages/lpv_mpc_av); the ament
    index (every prefix on AMENT_PREFIX_PATH with share/ament_index/resource_index/packages/
    lpv_mpc_av, as ament_index_python's get_package_share_directory finds it; read by hand
    here so that the ROS-free core imports no ROS module); this interpreter's prefix."""
    here = pathlib.Path(__file__).resolve().parents[1]  # av_foundation/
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


def config_path(name: str) -> pathlib.Path:
    """A file shipped in config/ (source tree first, then the installed share/)."""
    dirs = config_dirs()
    for d in dirs:
        p = d / name
        if p.exists():
            return p
    raise FileNotFoundError(f"config file {name!r} not found in " + ", ".join(map(str, dirs)))


_YAML_ERRORS = (yaml.YAMLError, ValueError, TypeError, OverflowError, RecursionError)  # what safe_load may raise


def _read_yaml(path: pathlib.Path, what: str):
    """The YAML document of a text file; ParameterError (naming the file) for anything unreadable:
    a missing file, a directory, binary or non-UTF-8 bytes, bad YAML (PyYAML also raises ValueError
    on an impossible date, RecursionError on deep nesting)."""
    from av_foundation.files import read_text
    text = read_text(path, what, ParameterError)
    try:
        return yaml.safe_load(text)
    except _YAML_ERRORS as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ParameterError(f"cannot read {what} {path}: {first}") from None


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


def default_controller_config() -> ControllerConfig:
    """The shipped default: config/controller.yaml."""
    return controller_config_from_params(load_ros_params(config_path("controller.yaml"), "controller"))


def vehicle_from_file(path=None) -> VehicleParams:
    """Vehicle parameters of the plant node's YAML (config/plant.yaml by default)."""
    params = load_ros_params(path or config_path("plant.yaml"), "plant")
    return VehicleParams(**{k: params[k] for k in VEHICLE_KEYS if k in params})


def _plant_file_params(path: pathlib.Path) -> dict:
    """The plant parameters of a YAML file: ``plant: ros__parameters: {...}`` or a flat mapping."""
    data = _read_yaml(path, "plant parameter file")  # binary, non-UTF-8, deeply nested: one clear error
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

