"""One source of defaults: every YAML file shipped in config/ against what the code declares.

- config/controller.yaml: each value equals the ControllerConfig dataclass default (Weights,
  MPCSettings, Constraints, PathSettings, VehicleParams) and the default of the parameter
  (av_foundation.ros.params.controller_specs; with rclpy, every Spec of the controller node);
- config/plant.yaml: VehicleParams, the plant node's Specs; config/reference.yaml: the reference
  node's Specs; config/weights/robust.yaml: params.Weights(); the other weights files load as
  Weights; config/plants/<model>.yaml: PlantConfig fields of the right type, what
  ``plant_config(model)`` gives, Pacejka's dry surface;
- a YAML file in config/ that none of these checks reads fails, and each check reports a value
  changed in a copy of config/ (so none of them can pass whatever the files say).

Values must be equal and of the declared ROS type (a float parameter shipped as ``1575`` would be
coerced by the node, but the file would then say something other than the code).
"""
import dataclasses
import pathlib
import shutil

import pytest

from av_foundation import params as P
from av_foundation.ros import commands as K
from av_foundation.ros import params as RP
from av_plant_sim.vehicle import DEFAULT_SUBSTEPS

ROOT = pathlib.Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
NODE_FILES = {"controller.yaml": "controller", "plant.yaml": "plant", "reference.yaml": "reference"}


def shipped_yaml(config: pathlib.Path) -> list[str]:
    return sorted(str(p.relative_to(config)) for p in config.rglob("*.y*ml"))


def kind(value) -> str:
    """The ROS parameter type a YAML value is declared as (the Spec rule)."""
    return RP.Spec("value", value, "").kind


def against_specs(values: dict, specs: list, where: str) -> list[str]:
    """Differences between a file's parameters and the declared Specs: undeclared keys, other
    values, other types (also of array elements)."""
    by_name = {s.name: s for s in specs}
    out = []
    for key, value in values.items():
        spec = by_name.get(key)
        if spec is None:
            out.append(f"{where}: {key} is not a declared parameter")
        elif kind(value) != spec.kind or (spec.kind == RP.DOUBLE_ARRAY and
                                          not all(isinstance(v, float) for v in value)):
            out.append(f"{where}: {key} = {value!r} is a {kind(value)}, declared {spec.kind} ({spec.default!r})")
        elif value != spec.default:
            out.append(f"{where}: {key} = {value!r}, the declared default is {spec.default!r}")
    return out


def flat_controller_defaults(cfg: P.ControllerConfig) -> dict:
    """ControllerConfig as the flat parameter names of config/controller.yaml."""
    flat = {"formulation": cfg.formulation, "odometry_twist": cfg.odometry_twist,
            "q_diag": list(cfg.weights.q), "r_diag": list(cfg.weights.r)}
    for part in (cfg.mpc, cfg.constraints, cfg.vehicle, cfg.path):
        flat.update(dataclasses.asdict(part))
    return flat


def against_dataclass(values: dict, defaults: dict, where: str) -> list[str]:
    out = [f"{where}: {k} is missing (default {v!r})" for k, v in defaults.items() if k not in values]
    for k, v in values.items():
        if k in defaults and (v != defaults[k] or kind(v) != kind(defaults[k])):
            out.append(f"{where}: {k} = {v!r}, the dataclass default is {defaults[k]!r}")
    return out


def controller_mismatches(config: pathlib.Path) -> list[str]:
    where = "controller.yaml"
    values = P.load_ros_params(config / where, "controller")
    out = against_dataclass(values, flat_controller_defaults(P.ControllerConfig()), where)
    out += against_specs(values, RP.controller_specs() + [K.command_type_spec()], where)
    if not out and P.controller_config_from_params(values) != P.ControllerConfig():
        out.append(f"{where}: builds another ControllerConfig than ControllerConfig()")
    return out


def plant_mismatches(config: pathlib.Path) -> list[str]:
    where = "plant.yaml"
    values = P.load_ros_params(config / where, "plant")
    vehicle = {k: values[k] for k in P.VEHICLE_KEYS if k in values}
    out = against_dataclass(vehicle, dataclasses.asdict(P.VehicleParams()), where)
    others = {"substeps": DEFAULT_SUBSTEPS, "plant_model": P.PlantConfig().model,
              "command_type": K.command_type_spec().default}
    out += against_dataclass({k: v for k, v in values.items() if k in others}, others, where)
    node_only = {"plant_params"}  # declared by the node alone: test_shipped_node_files_...
    out += [f"{where}: {k} is neither a vehicle parameter nor one of {', '.join(others | node_only)}"
            for k in values if k not in P.VEHICLE_KEYS and k not in others and k not in node_only]
    return out


def weights_mismatches(config: pathlib.Path) -> list[str]:
    out = []
    for path in sorted((config / "weights").glob("*.yaml")):
        where = f"weights/{path.name}"
        values = P.load_ros_params(path, "controller")
        if set(values) != {"q_diag", "r_diag"}:
            out.append(f"{where}: holds {sorted(values)}, not q_diag and r_diag")
            continue
        try:
            weights = P.load_weights(str(path))
        except P.ParameterError as exc:
            out.append(f"{where}: {exc}")
            continue
        if path.stem == "robust" and weights != P.Weights():
            out.append(f"{where}: {weights} is not params.Weights() {P.Weights()}")
    return out


def plants_mismatches(config: pathlib.Path) -> list[str]:
    types = {f.name: type(getattr(P.PlantConfig(), f.name)) for f in dataclasses.fields(P.PlantConfig)}
    out = []
    for path in sorted((config / "plants").glob("*.yaml")):
        where = f"plants/{path.name}"
        values = P.load_ros_params(path, "plant")
        if values.get("model") != path.stem:
            out.append(f"{where}: model {values.get('model')!r} is not the file's name")
            continue
        for k, v in values.items():
            if k not in types:
                out.append(f"{where}: {k} is not a PlantConfig field")
            elif type(v) is not types[k]:
                out.append(f"{where}: {k} = {v!r} is a {type(v).__name__}, PlantConfig has {types[k].__name__}")
        # the shipped file is what the model starts from (read from the source tree's config/)
        got = P.plant_config(path.stem) if config == CONFIG else None
        out += [f"{where}: plant_config({path.stem!r}).{k} = {getattr(got, k)!r}, the file says {v!r}"
                for k, v in values.items() if got is not None and k in types and getattr(got, k) != v]
        if path.stem == "pacejka":
            dry = tuple(values.get(k) for k in ("friction", "pacejka_c", "pacejka_e"))
            base = tuple(getattr(P.PlantConfig(), k) for k in ("friction", "pacejka_c", "pacejka_e"))
            if not dry == P.PACEJKA_SURFACES["dry"] == base:
                out.append(f"{where}: friction, C, E {dry} are not the dry surface {P.PACEJKA_SURFACES['dry']} "
                           f"and PlantConfig's {base}")
    return out


ROS_FREE = (controller_mismatches, plant_mismatches, weights_mismatches, plants_mismatches)


def node_specs() -> dict:
    """The Specs each node declares (imports the node modules, so rclpy)."""
    pytest.importorskip("rclpy")
    from av_plant_sim import node as plant_node
    from lpv_mpc_controller import node as controller_node
    from reference_publisher import node as reference_node
    return {"controller": controller_node.specs(), "plant": plant_node.specs(),
            "reference": reference_node.specs()}


def node_mismatches(config: pathlib.Path, specs: dict) -> list[str]:
    out = []
    for name, node in NODE_FILES.items():
        declared = specs[node]
        names = [s.name for s in declared]
        if len(names) != len(set(names)):
            out.append(f"{node} node: a parameter is declared twice ({sorted(names)})")
        out += against_specs(P.load_ros_params(config / name, node), declared, name)
    return out


# ------------------------------------------------------------------ the shipped files
def test_every_shipped_yaml_is_checked():
    checked = set(NODE_FILES) | {f"{d}/{p.name}" for d in ("weights", "plants") for p in (CONFIG / d).glob("*.yaml")}
    assert shipped_yaml(CONFIG) and set(shipped_yaml(CONFIG)) == checked
    for name in NODE_FILES:
        assert P.load_ros_params(CONFIG / name), name


def test_the_loaders_of_the_shipped_files_give_the_defaults():
    """What the tools load (config_path: the source tree, else the installed share/)."""
    assert P.default_controller_config() == P.ControllerConfig()
    assert P.vehicle_from_file() == P.VehicleParams()
    assert P.load_weights("robust") == P.Weights()


@pytest.mark.parametrize("check", ROS_FREE, ids=lambda f: f.__name__)
def test_shipped_files_equal_the_dataclass_defaults(check):
    assert check(CONFIG) == []


@pytest.mark.ros
@pytest.mark.jazzy
def test_shipped_node_files_equal_the_declared_spec_defaults():
    assert node_mismatches(CONFIG, node_specs()) == []


# ------------------------------------------------------------------ the checks see a change
EDITS = [  # file, text, replacement, what the report names
    ("controller.yaml", "    horizon: 30 ", "    horizon: 31 ", "horizon"),
    ("controller.yaml", "    vy_ratio: 0.1\n", "    vy_rato: 0.1\n", "vy_ratio"),
    ("controller.yaml", "    mass: 1575.0\n", "    mass: 1575\n", "mass"),
    ("controller.yaml", "r_diag: [3000.0, 7.5608]", "r_diag: [3000.0, 7.5607]", "r_diag"),
    ("plant.yaml", "    lr: 1.4\n", "    lr: 1.41\n", "lr"),
    ("plant.yaml", "    substeps: 4 ", "    substeps: 5 ", "substeps"),
    ("weights/robust.yaml", "    - 7.5608\n", "    - 7.5609\n", "robust.yaml"),
    ("weights/pso_ramp_lpv.yaml", "    r_diag:\n", "    s_diag:\n", "pso_ramp_lpv.yaml"),
    ("plants/pacejka.yaml", "    pacejka_c: 1.9\n", "    pacejka_c: 1.8\n", "pacejka"),
    ("plants/cr-st.yaml", "    substeps: 8\n", "    substeps: 8.0\n", "substeps"),
]


def edited_copy(tmp_path, name, old, new) -> pathlib.Path:
    config = tmp_path / "config"
    shutil.copytree(CONFIG, config)
    text = (config / name).read_text()
    assert text.count(old) == 1, f"the edit of {name} no longer applies: {old!r} is not in it exactly once"
    (config / name).write_text(text.replace(old, new))
    return config


@pytest.mark.parametrize("name, old, new, named", EDITS)
def test_a_changed_value_is_reported(tmp_path, name, old, new, named):
    config = edited_copy(tmp_path, name, old, new)
    found = [m for check in ROS_FREE for m in check(config)]
    assert any(named in m for m in found), found


@pytest.mark.ros
@pytest.mark.jazzy
@pytest.mark.parametrize("name, old, new, named", [
    ("reference.yaml", "    window: 4.0 ", "    window: 4.5 ", "window"),
    ("reference.yaml", "    rate: 10.0 ", "    history: 0.3\n    rate: 10.0 ", "history"),
    ("plant.yaml", "    plant_params: \"\" ", "    plant_params: \"2\" ", "plant_params"),
    ("controller.yaml", "    command_type: joint_state\n", "    command_type: joint_state\n    mode: lockstep\n",
     "mode"),
])
def test_a_changed_node_value_is_reported(tmp_path, name, old, new, named):
    specs = node_specs()
    config = edited_copy(tmp_path, name, old, new)
    assert any(named in m for m in node_mismatches(config, specs)), node_mismatches(config, specs)
