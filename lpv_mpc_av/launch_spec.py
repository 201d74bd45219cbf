"""What ``launch/sim.launch.py`` starts, as plain data (no ROS import), so that the launch file,
the tests and users without ``launch_ros`` start the three nodes with exactly the same parameters.

:func:`sim_nodes` gives, per node (reference, controller, plant, in start order), the executable,
node name, namespace, parameter files, parameter overrides and remappings the launch file hands
to ``launch_ros.actions.Node``; :func:`ros_args` turns one into the ``--ros-args`` command line
that ``launch_ros`` builds from it (``-r __node:=`` / ``-r __ns:=``, ``--params-file`` for each
file and for the overrides written to a file keyed by the node's fully qualified name, ``-r`` for
each remapping).

How the launch ends is decided here too: :func:`plant_exit` turns the plant's exit code into the
launch's end (``launch`` cannot pass an exit code through its Shutdown event: a failed run is
raised as :class:`RunFailed`, which ``ros2 launch`` logs and answers with exit code 1),
:func:`shutdown_note` names an interrupted run.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

from av_foundation.exit_codes import EXIT_CONFIG, EXIT_OK, EXIT_RUN_FAILED

PACKAGE = "lpv_mpc_av"
MODES = ("realtime", "lockstep")

# (name, default, description) of the launch arguments
LAUNCH_ARGUMENTS = (
    ("scenario", "u_shape", "ramp | parabola | u_shape | lane_change | a path CSV"),
    ("formulation", "lpv", "lpv | lpv-thesis | ltv | lti | nmpc"),
    ("mode", "realtime", "realtime (node clock; default) | lockstep (simulated time, the plant's /clock)"),
    ("duration", "0.0", "run length [s] from the shared start; 0 = the scenario's"),
    ("namespace", "", "ROS namespace of the three nodes (e.g. car1): their topics move there"),
    ("clock_topic", "", "lockstep: the run's clock topic; '' = /clock, or <namespace>/clock with a namespace "
     "(so several lock-step vehicles can share a domain)"),
    ("shutdown_when_done", "true", "end the launch when the plant has finished the run"),
)


EXIT_MEANING = {EXIT_OK: "the run completed", EXIT_CONFIG: "bad configuration (see the plant's log)",
                EXIT_RUN_FAILED: "the run FAILED: the vehicle diverged or left the model's domain (see the plant's log)"}


class RunFailed(RuntimeError):
    """The plant ended with a non-zero exit code: raised in the launch's exit handler, so that
    ``ros2 launch`` shuts everything down and exits non-zero (1: launch's code for an exception)."""


def plant_exit(code) -> str:
    """The launch's end for the plant's exit ``code``: the Shutdown reason when the run completed;
    raises :class:`RunFailed` otherwise (a signal: a negative code)."""
    if code == EXIT_OK:
        return f"plant exit 0: {EXIT_MEANING[EXIT_OK]}"
    if code is not None and code < 0:
        what = f"the plant was killed by signal {-code}: the run did not finish"
    else:
        what = EXIT_MEANING.get(code, f"the plant stopped with exit code {code} (see its log)")
    raise RunFailed(f"plant exited with code {code}: {what}")


def shutdown_note(reason: str, plant_code) -> str | None:
    """What to log when the launch shuts down: None after the plant's own end (``plant_code`` is
    its exit code), else that the run was interrupted (ros2 launch exits 0 on Ctrl-C: launch
    sets no code for a signal; the plant's trajectory says ``stopped by a signal``)."""
    if plant_code is not None:
        return None
    return f"INTERRUPTED before the plant finished the run ({reason or 'shutdown'}): the run is incomplete"


@dataclass
class NodeLaunch:
    executable: str
    name: str
    namespace: str                       # "" or "/car1"
    param_files: list[str]
    params: dict = field(default_factory=dict)
    remappings: list[tuple[str, str]] = field(default_factory=list)

    @property
    def fully_qualified_name(self) -> str:
        return (self.namespace.rstrip("/") or "") + "/" + self.name


def _namespace(ns: str) -> str:
    ns = (ns or "").strip().strip("/")
    return "/" + ns if ns else ""


def clock_topic(mode: str, namespace: str = "", clock: str = "") -> str | None:
    """The clock topic of a run ('/clock' or a per-namespace one), None in realtime."""
    if mode != "lockstep":
        return None
    if clock:
        return clock if clock.startswith("/") else "/" + clock
    ns = _namespace(namespace)
    return f"{ns}/clock" if ns else "/clock"


def sim_nodes(config_dir: str, scenario: str = "u_shape", formulation: str = "lpv", mode: str = "realtime",
              duration: float | str = 0.0, namespace: str = "", clock: str = "") -> list[NodeLaunch]:
    """The three nodes of ``sim.launch.py`` for these launch-argument values."""
    if mode not in MODES:
        raise ValueError(f"mode {mode!r} is not one of {', '.join(MODES)}")
    try:
        duration = float(duration)
    except (TypeError, ValueError):
        raise ValueError(f"duration must be a number of seconds, got {duration!r}") from None
    ns = _namespace(namespace)
    ck = clock_topic(mode, ns, clock)
    remap = [("/clock", ck)] if ck not in (None, "/clock") else []
    cfg = lambda name: os.path.join(config_dir, name)  # noqa: E731
    return [
        NodeLaunch("reference", "reference", ns, [cfg("reference.yaml")],
                   {"scenario": scenario, "mode": mode}, list(remap)),
        NodeLaunch("controller", "controller", ns, [cfg("controller.yaml")],
                   {"formulation": formulation, "mode": mode}, list(remap)),
        NodeLaunch("plant", "plant", ns, [cfg("plant.yaml")],
                   {"scenario": scenario, "mode": mode, "duration": duration}, list(remap)),
    ]


def ros_args(node: NodeLaunch, overrides_file: str) -> list[str]:
    """The ``--ros-args`` part of the command line launch_ros gives ``node``; the overrides are
    written to ``overrides_file`` (as launch_ros does with a temporary file)."""
    import yaml
    with open(overrides_file, "w") as f:
        yaml.safe_dump({node.fully_qualified_name: {"ros__parameters": dict(node.params)}}, f)
    args = ["--ros-args", "-r", f"__node:={node.name}"]
    if node.namespace:
        args += ["-r", f"__ns:={node.namespace}"]
    for p in node.param_files:
        args += ["--params-file", p]
    args += ["--params-file", overrides_file]
    for src, dst in node.remappings:
        args += ["-r", f"{src}:={dst}"]
    return args
