"""ROS parameters of the nodes, declared from the validated dataclasses in :mod:`av_foundation.params`,
the parameters every node shares (:data:`MODE`, :data:`FRAME_ID`, :data:`EXECUTOR`: one declaration
each) and :func:`node_main`, the nodes' entry to the package's one life cycle
(:func:`av_foundation.ros.runtime.run_node`).

Each parameter gets a ParameterDescriptor whose description and FloatingPointRange/IntegerRange
come from the ``*_RANGES`` dicts, so ``ros2 param describe`` shows the same limits that the
dataclasses enforce. Values that need more than a range (vectors, cross-field rules such as
``control_horizon <= horizon``) are validated by building the dataclass: the refusal reason is the
dataclass's own message. A bad configuration at start-up is a :class:`ConfigError`: the node logs
one clear line and exits with :data:`EXIT_CONFIG`.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass

from av_foundation import params as P
from av_foundation.ros.runtime import (EXECUTORS, EXIT_CONFIG, EXIT_OK, EXIT_RUN_FAILED, EXIT_RUNTIME,  # noqa: F401
                                       ConfigError, run_node)

# ``-h``/``--help`` text lists these; nodes fill it from their specs.
DOUBLE, INTEGER, STRING, BOOL, DOUBLE_ARRAY = "double", "integer", "string", "bool", "double[]"


@dataclass(frozen=True)
class Spec:
    """One declared parameter: name, default, description, optional range, read-only."""
    name: str
    default: object
    description: str
    lo: float | None = None
    hi: float | None = None
    read_only: bool = False
    choices: tuple = ()

    @property
    def kind(self) -> str:
        d = self.default
        if isinstance(d, bool):
            return BOOL
        if isinstance(d, int):
            return INTEGER
        if isinstance(d, float):
            return DOUBLE
        if isinstance(d, str):
            return STRING
        return DOUBLE_ARRAY


def specs_from_ranges(ranges: dict, defaults, read_only: bool = False) -> list[Spec]:
    """Specs for every entry of a RANGES dict, defaults from a dataclass instance."""
    out = []
    for name, (lo, hi, desc) in ranges.items():
        d = getattr(defaults, name)
        if isinstance(d, bool) or not isinstance(d, int):
            d = float(d)
        out.append(Spec(name, d, desc, lo, hi, read_only))
    return out


def vehicle_specs(read_only: bool = True) -> list[Spec]:
    return specs_from_ranges(P.VEHICLE_RANGES, P.VehicleParams(), read_only)


RO_NOTE = " (read-only: restart the node to change it)"

# ------------------------------------------------------------------ the parameters every node shares
REALTIME, LOCKSTEP = "realtime", "lockstep"
MODES = (REALTIME, LOCKSTEP)
MODE = Spec("mode", REALTIME, "realtime (the node clock; default) | lockstep (simulated time: the plant publishes "
            "/clock and steps once per command, the reference and the controller follow it, setting "
            "use_sim_time themselves)" + RO_NOTE, read_only=True, choices=MODES)
FRAME_ID = Spec("frame_id", "", "the world frame: header.frame_id of the poses the node publishes (the plant's "
                "vehicle/state and vehicle/start, the reference's paths, the controller's predicted path); '' = "
                "the frame of the reference path the node follows (the controller's), map where it follows none"
                + RO_NOTE, read_only=True)
EXECUTOR = Spec("executor", "single", "rclpy executor the node spins in: single (SingleThreadedExecutor) | multi "
                "(MultiThreadedExecutor, 2 threads) | events (rclpy's EventsExecutor; single where rclpy has none)"
                + RO_NOTE, read_only=True, choices=EXECUTORS)


def controller_specs() -> list[Spec]:
    """Every key of config/controller.yaml, from the dataclasses' ranges; q_diag / r_diag are
    the only ones that may change at run time."""
    d = P.ControllerConfig()
    specs = [Spec("formulation", d.formulation, "MPC formulation: " + " | ".join(P.CONTROLLERS) + RO_NOTE,
                  read_only=True, choices=P.CONTROLLERS)]
    for s in specs_from_ranges(P.MPC_RANGES, d.mpc, read_only=True):
        specs.append(Spec(s.name, s.default, s.description + RO_NOTE, s.lo, s.hi, True))
    specs.append(Spec("discretisation", d.mpc.discretisation, P.DISCRETISATION_DOC + RO_NOTE, read_only=True,
                      choices=P.DISCRETISATIONS))
    specs.append(Spec("qp_solver", d.mpc.qp_solver, P.QP_SOLVER_DOC + RO_NOTE, read_only=True, choices=P.QP_SOLVERS))
    specs.append(Spec("q_diag", list(d.weights.q),
                      f"diagonal of Q ({', '.join(P.Q_NAMES)}), each in [0, {P.WEIGHT_MAX:g}]; "
                      "settable at run time"))
    specs.append(Spec("r_diag", list(d.weights.r),
                      f"diagonal of R (d delta, d a), each in [0, {P.WEIGHT_MAX:g}]; settable at run time"))
    for s in specs_from_ranges(P.CONSTRAINT_RANGES, d.constraints) + vehicle_specs():
        specs.append(Spec(s.name, s.default, s.description + RO_NOTE, s.lo, s.hi, True))
    for s in specs_from_ranges(P.PATH_RANGES, d.path):
        specs.append(Spec(s.name, s.default, s.description + RO_NOTE, s.lo, s.hi, True))
    specs.append(Spec("odometry_twist", d.odometry_twist, "Vy and yaw rate of the odometry: auto (an exact 0 "
                      "is estimated: kinematic odometry) | measured | estimated" + RO_NOTE, read_only=True,
                      choices=P.ODOMETRY_TWIST))
    specs.append(Spec("stop_at_end", d.path.stop_at_end, "untimed paths: decelerate to 1.1 vx_min at the "
                      "path's end and hold it (false: keep the end speed along the last tangent)" + RO_NOTE,
                      read_only=True))
    return specs


def help_text(node_name: str, doc: str, specs: list[Spec]) -> str:
    lines = [doc.strip(), "", f"usage: ros2 run lpv_mpc_av {node_name} [--ros-args -p NAME:=VALUE ... "
             "--params-file FILE -r FROM:=TO]", "", "parameters:"]
    for s in specs:
        rng = f" [{s.lo:g}, {s.hi:g}]" if s.lo is not None else ""
        lines.append(f"  {s.name} ({s.kind}{rng}, default {s.default!r}): {s.description}")
    return "\n".join(lines)


# ------------------------------------------------------------------ declaration (imports rclpy)
def _descriptor(spec: Spec):
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
    d = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
    if spec.choices:
        d.additional_constraints = "one of: " + ", ".join(spec.choices)
    if spec.lo is not None and spec.kind == DOUBLE:
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.lo), to_value=float(spec.hi), step=0.0)]
    elif spec.lo is not None and spec.kind == INTEGER:
        d.integer_range = [IntegerRange(from_value=int(spec.lo), to_value=int(spec.hi), step=1)]
    return d


def _declare_coerced(node, spec: Spec):
    """Declare ``spec`` when its override has another type than its default: an integer (array)
    given for a double (array) (``mass: 1500`` in a YAML file, ``q_diag:=[1, 2, 3, 4, 5, 6]``)
    is accepted as the same value in floating point, an integer for a string as its digits
    (``plant_params:=2``); anything else is a ConfigError.

    Public rclpy API only: the override is read by declaring the name once with a dynamically
    typed, writable descriptor, then undeclared and declared for good with the coerced value
    (``ignore_override=True``) and the real descriptor (type, range, read-only)."""
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.exceptions import InvalidParameterValueException
    probe = node.declare_parameter(spec.name, None, ParameterDescriptor(dynamic_typing=True))
    value = probe.value
    node.undeclare_parameter(spec.name)
    coerced = None
    if spec.kind == DOUBLE and isinstance(value, int) and not isinstance(value, bool):
        coerced = float(value)
    elif spec.kind == DOUBLE_ARRAY and value is not None and not isinstance(value, (str, bytes)) and \
            all(isinstance(v, int) and not isinstance(v, bool) for v in value):
        coerced = [float(v) for v in value]
    elif spec.kind == STRING and isinstance(value, int) and not isinstance(value, bool):
        coerced = str(value)  # plant_params:=2 (a CommonRoad parameter set)
    if coerced is None:
        raise ConfigError(f"parameter {spec.name}: wrong type: expected {spec.kind}, got {value!r}")
    try:
        return node.declare_parameter(spec.name, coerced, _descriptor(spec), ignore_override=True)
    except InvalidParameterValueException as exc:
        raise ConfigError(f"parameter {spec.name}: {_reason(exc)}") from None


def declare(node, specs: list[Spec]) -> dict:
    """Declare ``specs`` on ``node``; returns name -> value. ConfigError (naming the parameter)
    when an override has the wrong type, is out of range or not one of the choices."""
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
    values = {}
    for spec in specs:
        try:
            p = node.declare_parameter(spec.name, spec.default, _descriptor(spec))
        except InvalidParameterValueException as exc:
            raise ConfigError(f"parameter {spec.name}: {_reason(exc)}") from None
        except InvalidParameterTypeException as exc:
            if spec.kind not in (DOUBLE, DOUBLE_ARRAY, STRING):
                raise ConfigError(f"parameter {spec.name}: {exc}") from None
            p = _declare_coerced(node, spec)
        v = p.value
        if spec.choices and v not in spec.choices:
            raise ConfigError(f"parameter {spec.name} = {v!r} is not one of {', '.join(spec.choices)}")
        if spec.kind == DOUBLE_ARRAY:
            v = [float(e) for e in v]
        values[spec.name] = v
    return values


def _reason(exc) -> str:
    text = str(exc)
    return text.split("Reason: ", 1)[-1] if "Reason: " in text else text


def controller_config(values: dict) -> P.ControllerConfig:
    """ControllerConfig of the controller node's parameter values (ConfigError with the reason)."""
    try:
        return P.controller_config_from_params(values)
    except P.ParameterError as exc:
        raise ConfigError(str(exc)) from None


def weights_from_parameters(parameters, current: P.Weights) -> P.Weights | None:
    """The Weights that setting ``parameters`` (rclpy Parameters) would put in force, or None
    when they touch neither q_diag nor r_diag. ConfigError with params.Weights' own reason when
    the new values are refused (for an on-set-parameters callback: validate, do not apply)."""
    names = {p.name: p for p in parameters}
    if "q_diag" not in names and "r_diag" not in names:
        return None
    try:
        q = list(names["q_diag"].value) if "q_diag" in names else list(current.q)
        r = list(names["r_diag"].value) if "r_diag" in names else list(current.r)
        return P.Weights(q=tuple(float(v) for v in q), r=tuple(float(v) for v in r))
    except (P.ParameterError, TypeError, ValueError) as exc:
        raise ConfigError(str(exc)) from None


# ------------------------------------------------------------------ life cycle
def node_main(node_name: str, doc: str, specs: list[Spec], factory, argv=None) -> int:
    """``main()`` of a node configured by ROS parameters: ``-h``/``--help`` prints the module's
    doc and its parameters; otherwise :func:`av_foundation.ros.runtime.run_node` runs it (the
    package's one life cycle: exit codes, SIGINT/SIGTERM, the executor). ``factory`` builds the
    node: a Node subclass or a function, called as ``factory(context, stop)``; ConfigError
    means bad configuration (EXIT_CONFIG). The node may set ``node.exit_code`` to end the spin
    loop. The executor is the node's ``executor`` parameter (:data:`EXECUTOR`, declared here
    for every node). Returns the exit code."""
    argv = list(sys.argv if argv is None else argv)
    user = argv[1:argv.index("--ros-args")] if "--ros-args" in argv else argv[1:]
    if "-h" in user or "--help" in user:
        print(help_text(node_name, doc, [*specs, EXECUTOR]))
        return EXIT_OK
    return run_node(node_name, argv, factory, executor=lambda node: declare(node, [EXECUTOR])[EXECUTOR.name])
