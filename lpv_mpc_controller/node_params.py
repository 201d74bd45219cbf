"""The controller node's own parameters (on top of config/controller.yaml's) and their run-time
updates: validated in the on-set-parameters callback (:func:`validate`), applied after the set
(:func:`apply`). docs/controller_node.md has the table.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from rcl_interfaces.msg import SetParametersResult

from av_foundation.ros.commands import command_type_spec
from av_foundation.ros.params import (FRAME_ID, LOCKSTEP, MODE, MODES, REALTIME, ConfigError, Spec,  # noqa: F401
                                      controller_config, controller_specs, weights_from_parameters)


def node_specs() -> list[Spec]:
    return [
        MODE,
        Spec("state_timeout", 0.5, "realtime, after the first command: a state older than this [s, node clock] gets "
             "the safe command", 1e-3, 3600.0),
        Spec("lockstep_wait", 5.0, "lockstep: wall seconds, from the FIRST receive of a state, to wait for a "
             "reference covering its horizon; then the safe command (ERROR; before the first command: ERROR, "
             "no command)", 0.01, 3600.0),
        Spec("start_timeout", 10.0, "realtime: wall seconds from the first received state without a usable "
             "state and reference before the start-up WARN becomes an ERROR", 0.01, 3600.0),
        Spec("future_tolerance", 0.5, "a state stamped more than this [s] ahead of the node clock is refused "
             "alone (WARN; lockstep: at least 2 ts)", 0.0, 3600.0),
        Spec("safe_decel", -1.0, "acceleration the safe command ramps to [m/s^2]", -20.0, 0.0),
        Spec("publish_prediction", True, "publish controller/predicted_path"),
        Spec("diagnostic_period", 1.0, "node-clock seconds between /diagnostics statuses (also sent at once "
             "on every level change)", 0.05, 3600.0),
        Spec("summary_json", "", "write the run's diagnostic counters here on shutdown ('' = no)", read_only=True),
        FRAME_ID,
        Spec("path_frame", "", "required frame_id of reference/path ('' = accept the path's frame)",
             read_only=True),
        Spec("state_frame", "", "required header.frame_id of vehicle/state ('' = the reference path's frame); "
             "no tf2 here: a mismatch is an ERROR, not a transform", read_only=True),
        command_type_spec(),
    ]


def specs() -> list[Spec]:
    """Every parameter the node declares: the controller's and its own."""
    return controller_specs() + node_specs()


def config_from(values: dict):
    """The ControllerConfig of the declared values (the node's own parameters left out)."""
    own = {s.name for s in node_specs()}
    return controller_config({k: v for k, v in values.items() if k not in own})


@dataclass
class RuntimeParams:
    """The node parameters that may change at run time (their current values)."""
    state_timeout: float
    lockstep_wait: float
    start_timeout: float
    future_tolerance: float
    safe_decel: float
    publish_prediction: bool
    diagnostic_period: float

    @classmethod
    def from_values(cls, values: dict) -> RuntimeParams:
        return cls(**{f.name: values[f.name] for f in dataclasses.fields(cls)})


RUNTIME_PARAMS = tuple(f.name for f in dataclasses.fields(RuntimeParams))


@dataclass
class Update:
    """What a successful parameter set changes beyond :class:`RuntimeParams`."""
    safe_decel: float | None = None  # the safe command's new target acceleration
    sim_time: bool | None = None     # use_sim_time's new value
    weights: object = None           # the new av_foundation.params.Weights


def validate(params, mode: str, weights, logger) -> SetParametersResult:
    """The on-set-parameters check: use_sim_time stays true in lock-step; q_diag / r_diag must
    make valid weights (the other parameters are checked by their descriptors)."""
    for p in params:
        if p.name == "use_sim_time" and mode == LOCKSTEP and p.value is not True:
            reason = ("use_sim_time must stay true in lockstep mode (the steps follow the plant's /clock); "
                      "restart with mode:=realtime for the wall clock")
            logger.warning(f"refused use_sim_time = {p.value!r}: {reason}")
            return SetParametersResult(successful=False, reason=reason)
    try:
        weights_from_parameters(params, weights)
    except ConfigError as exc:
        logger.warning(f"refused weights: {exc}")
        return SetParametersResult(successful=False, reason=str(exc))
    return SetParametersResult(successful=True)


def apply(params, runtime: RuntimeParams, weights) -> Update:
    """The post-set step: the run-time values written into ``runtime``, the rest returned."""
    up = Update()
    for p in params:
        if p.name in RUNTIME_PARAMS:
            setattr(runtime, p.name, p.value)
            if p.name == "safe_decel":
                up.safe_decel = float(p.value)
        elif p.name == "use_sim_time":
            up.sim_time = bool(p.value)
    up.weights = weights_from_parameters(params, weights)
    return up
