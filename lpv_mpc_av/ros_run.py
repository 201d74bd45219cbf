"""``lpv-mpc run``: the three ROS 2 nodes (plant, reference, controller) in closed loop over DDS.

    lpv-mpc run --scenario S --controller C [--mode lockstep|realtime] [--duration T]
                [--bag DIR] [--out DIR] [--domain-id N] [--namespace NS] [--weights thesis|FILE]

Each node runs as its own process (``python -m <module> --ros-args --params-file ...``) with a
hard timeout, on the loopback DDS profile and the chosen ROS domain (and namespace); the
recorder joins when ``--bag`` is given. The run's time origin is the nodes' shared start: the
plant holds the vehicle until the controller's first command, then publishes ``vehicle/start``
(t0) and runs ``duration`` from there, so however slow the start-up no step is lost; the start-up
gets its own time limit (``--start-timeout``), the run after t0 another (``--timeout``).
The run waits for the plant to finish, stops the others by PID (SIGINT), and writes into
``--out``: ``params/*.yaml`` (exactly what each node got), ``logs/*.log``, ``trajectory.csv``
(the plant's states and applied inputs), ``controller.json`` (the controller's diagnostic
counters) and ``summary.json`` (all of it plus tracking metrics and what was achieved).

Outcome (``summary.json`` ``outcome``, the printed summary and the exit status):
``completed`` (0) the run did what was asked; ``failed`` (3) the vehicle diverged or left the
model's domain (the plant's exit 3; the reason is reported); ``incomplete`` (1) it ran but short
of what was asked (duration, steps, states missing from the bag); ``error`` (1) a node failed or
a time limit passed; bad configuration exits 2.

Python API: :func:`run_closed_loop` (used by ``lpv-mpc demo``, the benchmark and the tests); what
it makes of a finished run (metrics, the bag check, the judgement, the printed summary):
:mod:`lpv_mpc_av.run_outcome`.
"""
from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import os
import pathlib
import sys
import time

import yaml

from av_foundation import params as P
from lpv_mpc_av import procs
from av_foundation.ros import topics as T
from av_foundation.msg_math import NS_PER_S
from av_foundation.ros.params import EXIT_CONFIG, EXIT_OK, EXIT_RUN_FAILED, EXIT_RUNTIME, LOCKSTEP, MODES
from lpv_mpc_av.run_outcome import add_trajectory, annotate_run_bag, check_bag, judge, print_summary

MODULES = {
    "plant": "av_plant_sim.node",
    "reference": "reference_publisher.node",
    "controller": "lpv_mpc_controller.node",
    "recorder": "lpv_mpc_av.bag.recorder_node",
}
OUTCOMES = ("completed", "failed", "incomplete", "error")
EXIT_FOR_OUTCOME = {"completed": EXIT_OK, "failed": EXIT_RUN_FAILED, "incomplete": EXIT_RUNTIME,
                    "error": EXIT_RUNTIME}
START_LINE = "started: t0 = "   # the plant's log line when it fixes the origin
DEFAULT_START_TIMEOUT_S = 300.0  # start-up: processes, DDS discovery, a first numba compile on a loaded machine


class RunError(RuntimeError):
    """The run could not start or a node failed; the message says which and why."""


def controller_params(cfg: P.ControllerConfig) -> dict:
    """The controller node's ``ros__parameters`` for a ControllerConfig (every controller.yaml key)."""
    out = {"formulation": cfg.formulation, "odometry_twist": cfg.odometry_twist}
    out.update({f.name: getattr(cfg.mpc, f.name) for f in dataclasses.fields(cfg.mpc)})
    out["q_diag"] = [float(v) for v in cfg.weights.q]
    out["r_diag"] = [float(v) for v in cfg.weights.r]
    out.update({f.name: float(getattr(cfg.constraints, f.name)) for f in dataclasses.fields(cfg.constraints)})
    out.update({f.name: float(getattr(cfg.vehicle, f.name)) for f in dataclasses.fields(cfg.vehicle)})
    out.update({f.name: getattr(cfg.path, f.name) if f.name == "stop_at_end" else float(getattr(cfg.path, f.name))
                for f in dataclasses.fields(cfg.path)})
    return out


def resolve_controller(scenario: str, controller, weights=None) -> P.ControllerConfig:
    """A ControllerConfig from a formulation name (config/controller.yaml with ``weights``:
    'thesis' = the thesis's PSO weights for the scenario, a scenario name, a YAML file, a
    params.Weights, or None = the file's) or a ready ControllerConfig (used as is)."""
    if isinstance(controller, P.ControllerConfig):
        return controller if weights is None else controller.replace(weights=_weights(weights, scenario))
    params = dict(P.load_ros_params(P.config_path("controller.yaml"), "controller"))
    params["formulation"] = str(controller)
    cfg = P.controller_config_from_params(params)
    if weights is not None:
        cfg = cfg.replace(weights=_weights(weights, scenario))
    return cfg


def _weights(weights, scenario):
    if isinstance(weights, P.Weights):
        return weights
    return P.load_weights(str(weights), scenario)  # unknown scenarios: the U-shape's, as thesis_preset


def _write_params(path: pathlib.Path, params: dict) -> pathlib.Path:
    """A parameter file for one node: ``/**`` applies whatever its name and namespace."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": params}}, sort_keys=False))
    return path


def _tail(p: procs.ManagedProcess, n: int = 15) -> str:
    lines = p.log_text().strip().splitlines()
    return "\n".join("    " + line for line in lines[-n:])


def recorder_available() -> bool:
    try:
        return importlib.util.find_spec(MODULES["recorder"]) is not None
    except (ImportError, ValueError):
        return False


def namespace_args(namespace: str | None, sim: bool) -> list[str]:
    """``--ros-args`` remappings for a run in ``namespace``: the node namespace and, in lock-step,
    the run's own /clock (``<ns>/clock``), so several lock-step runs share one domain."""
    ns = normalise_namespace(namespace)
    if ns == "/":
        return []
    out = ["-r", f"__ns:={ns}"]
    if sim:
        out += ["-r", f"{T.CLOCK}:={ns}{T.CLOCK}"]
    return out


def normalise_namespace(namespace: str | None) -> str:
    ns = "/" + (namespace or "").strip().strip("/")
    if ns != "/" and not all(part and (part[0].isalpha() or part[0] == "_") and
                             all(c.isalnum() or c == "_" for c in part) for part in ns[1:].split("/")):
        raise RunError(f"namespace {namespace!r} is not a valid ROS namespace (letters, digits, _; "
                       "tokens start with a letter or _)")
    return ns


def run_closed_loop(scenario: str, controller="lpv", mode: str = LOCKSTEP, duration: float | None = None,
                    out_dir="out/run", bag_dir=None, domain_id: int | None = None, weights=None, *,
                    speed: float | None = None, timeout_s: float | None = None,
                    start_timeout_s: float | None = None, substeps: int | None = None,
                    namespace: str | None = None, quiet: bool = True, command_type: str | None = None,
                    plant_model: str | None = None, plant_params: str | None = None) -> dict:
    """Run plant, reference and controller as processes in closed loop and return a summary dict.

    ``controller`` is a formulation name (lpv, lpv-thesis, ltv, lti, nmpc: config/controller.yaml with
    that formulation) or a params.ControllerConfig used as is. ``weights``: None keeps the
    config's, 'thesis' the thesis's PSO weights for the scenario, or a scenario name, a YAML file
    (q_diag, r_diag) or a params.Weights. ``namespace``: run the nodes (and the recorder) there
    (``-r __ns:=NS``; in lock-step also ``/clock`` -> ``NS/clock``). ``start_timeout_s``: wall
    seconds allowed from launching the processes to the shared start (default 300);
    ``timeout_s``: wall seconds allowed from the start to the plant's end.

    Keys of the result: ok (= outcome is completed), outcome (completed | failed | incomplete |
    error), error (what went wrong, for failed/incomplete/error), failure (the plant's reason for a
    failed run), issues (list: what was not achieved), scenario, controller, mode, namespace,
    duration_s (requested), achieved_duration_s, steps_requested, steps (plant steps: lock-step
    control periods, realtime published states), start_delay_s (launch to t0), origin_ns, wall_s,
    realtime_factor, exit_codes, out_dir, logs, params_files, trajectory_csv, bag_dir,
    controller_config (the node's parameters), controller_summary (diagnostic counters), metrics
    (lpv_mpc_av.metrics.evaluate, times relative to t0), aborted. Raises RunError when the run
    cannot start (bad scenario, no recorder for ``bag_dir``); a node that fails during the run
    gives outcome error and the reason in ``error``. ``command_type`` (joint_state | ackermann |
    autoware) is given to the controller and the plant when set (av_foundation.ros.commands).
    ``plant_model``, ``plant_params``: the plant node's parameters of those names (the simulated
    vehicle, as ``lpv-mpc sim --plant --plant-params``).
    """
    from av_foundation.references import ReferenceError, make_reference

    plant_spec = plant_params
    if mode not in MODES:
        raise RunError(f"mode {mode!r} is not one of {', '.join(MODES)}")
    ns = normalise_namespace(namespace)
    try:
        reference = make_reference(scenario, speed=speed)
    except ReferenceError as exc:
        raise RunError(str(exc)) from None
    try:
        cfg = resolve_controller(scenario, controller, weights)
    except (P.ParameterError, FileNotFoundError) as exc:
        raise RunError(str(exc)) from None
    if bag_dir is not None and not recorder_available():
        raise RunError("--bag needs the recorder node (lpv_mpc_av.bag.recorder_node), which is not installed")
    duration = float(reference.sim_time if duration is None else duration)
    if not duration > 0:
        raise RunError(f"duration must be positive, got {duration}")
    out = pathlib.Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    logs, pdir = out / "logs", out / "params"
    traj = out / "trajectory.csv"
    ctl_json = out / "controller.json"
    for stale in (traj, ctl_json, out / "summary.json"):
        stale.unlink(missing_ok=True)
    if domain_id is None:
        domain_id = int(os.environ.get("ROS_DOMAIN_ID", "42"))
    env = procs.ros_env(domain_id)
    sim = mode == LOCKSTEP
    s = cfg.mpc
    ts = s.ts_ns / NS_PER_S
    ros_args = namespace_args(ns, sim)

    cparams = controller_params(cfg)
    cparams.update({"mode": mode, "summary_json": str(ctl_json), "use_sim_time": sim})
    plant_params = dict(P.load_ros_params(P.config_path("plant.yaml"), "plant"))
    plant_params.update({"mode": mode, "scenario": scenario, "duration": duration, "ts": ts,
                         "trajectory_csv": str(traj), "use_sim_time": False,
                         "min_subscribers": 2 if bag_dir is not None else 1,
                         "start_delay": 0.5 if bag_dir is not None else 0.0})
    if substeps is not None:
        plant_params["substeps"] = int(substeps)
    if plant_model is not None or plant_spec is not None:  # the plant node's plant_model / plant_params
        # refuse bad plant options before starting anything
        plant_params["plant_model"] = P.plant_config(plant_model, plant_spec).model
        spec = str(plant_spec or "")
        plant_params["plant_params"] = str(pathlib.Path(spec).resolve()) if spec and pathlib.Path(spec).exists() else spec
    ref_params = dict(P.load_ros_params(P.config_path("reference.yaml"), "reference"))
    window = max(float(ref_params.get("window", 4.0)), 2.0 * (s.horizon + 1) * ts + 2.0 / ref_params.get("rate", 10.0))
    ref_params.update({"mode": mode, "scenario": scenario, "spacing": ts, "window": window})
    if speed:
        plant_params["speed"] = ref_params["speed"] = float(speed)
    if command_type is not None:
        cparams["command_type"] = plant_params["command_type"] = str(command_type)
    files = {
        "plant": _write_params(pdir / "plant.yaml", plant_params),
        "reference": _write_params(pdir / "reference.yaml", ref_params),
        "controller": _write_params(pdir / "controller.yaml", cparams),
    }
    if timeout_s is None:
        timeout_s = (120.0 + 1.0 * duration) if sim else (30.0 + 1.5 * duration)
    if start_timeout_s is None:
        start_timeout_s = DEFAULT_START_TIMEOUT_S
    proc_timeout = start_timeout_s + timeout_s + 30.0  # the hard limit of every process
    started = []
    result = {"ok": False, "outcome": "error", "error": "", "failure": "", "issues": [], "scenario": scenario,
              "controller": cfg.formulation, "mode": mode, "namespace": ns, "duration_s": duration,
              "out_dir": str(out), "logs": {}, "params_files": {k: str(v) for k, v in files.items()},
              "trajectory_csv": str(traj), "bag_dir": str(bag_dir) if bag_dir is not None else None,
              "domain_id": domain_id, "controller_config": cparams, "exit_codes": {}}
    t0 = time.monotonic()
    t_start = None
    rc = None
    try:
        if bag_dir is not None:
            ready = logs / "recorder.ready"
            ready.unlink(missing_ok=True)
            rec_cmd = procs.python_module_cmd(MODULES["recorder"], "--output", str(pathlib.Path(bag_dir).resolve()),
                                              "--ready-file", str(ready))
            if sim:
                rec_cmd.append("--use-sim-time")
            if command_type is not None:  # subscribe control/command with its type from the start
                from av_foundation.ros.topics import COMMAND
                from av_foundation.ros.commands import MESSAGE_TYPES
                pkg, _mod, cls, _apt = MESSAGE_TYPES[command_type]
                rec_cmd += ["--type", f"{COMMAND}={pkg}/msg/{cls}"]
            if ros_args:
                rec_cmd += ["--ros-args", *ros_args]
            rec = procs.start("recorder", rec_cmd, env=env, log_dir=logs, timeout_s=proc_timeout + 30)
            started.append(rec)
            # the recorder's subscriptions exist before any node publishes (nothing is missed)
            limit = time.monotonic() + 30.0
            while not ready.exists():
                if rec.popen.poll() is not None:
                    raise RunError(f"recorder exited with code {rec.popen.returncode} at start-up:\n{_tail(rec)}")
                if time.monotonic() > limit:
                    raise RunError(f"the recorder did not get ready within 30 s:\n{_tail(rec)}")
                time.sleep(0.05)
        for name in ("reference", "controller", "plant"):
            if name == "plant" and bag_dir is not None:
                _wait_for_recorder(started[0], [T.resolve(t, ns) for t in (T.REFERENCE, T.COMMAND)]
                                   + [T.DIAGNOSTICS])
            cmd = procs.python_module_cmd(MODULES[name], "--ros-args", "--params-file", str(files[name]), *ros_args)
            started.append(procs.start(name, cmd, env=env, log_dir=logs, timeout_s=proc_timeout))
        by_name = {p.name: p for p in started}
        plant = by_name["plant"]
        t_launch = time.monotonic()
        while True:
            rc = plant.poll()
            if t_start is None and START_LINE in plant.log_text():
                t_start = time.monotonic()
            if rc is not None:
                break
            for p in started:
                if p is not plant and p.popen.poll() is not None:
                    raise RunError(f"{p.name} exited with code {p.popen.returncode} during the run:\n{_tail(p)}")
            now = time.monotonic()
            if t_start is None and now > t_launch + start_timeout_s:
                raise RunError(f"no shared start within {start_timeout_s:.0f} s: the plant never got a first "
                               f"command (plant log:\n{_tail(plant)}\ncontroller log:\n{_tail(by_name['controller'])})")
            if t_start is not None and now > t_start + timeout_s:
                raise RunError(f"the run did not finish within {timeout_s:.0f} s of its start (plant log:\n"
                               f"{_tail(plant)})")
            time.sleep(0.05)
        wall = time.monotonic() - t0
        if rc == EXIT_RUN_FAILED:
            result["outcome"] = "failed"
        elif rc != 0:
            raise RunError(f"plant exited with code {rc}:\n{_tail(plant)}")
        else:
            result["outcome"] = "completed"
        result["start_delay_s"] = (t_start - t0) if t_start is not None else None
    except RunError as exc:
        result["error"] = str(exc)
        result["outcome"] = "error"
        wall = time.monotonic() - t0
    finally:
        # controller and reference first, the recorder last (it drains what DDS delivered)
        order = [p for p in started if p.name != "recorder"] + [p for p in started if p.name == "recorder"]
        for p in order:
            result["exit_codes"][p.name] = p.stop(grace_s=10.0 if p.name == "recorder" else 5.0)
            result["logs"][p.name] = str(p.log_path)
    for name, code in result["exit_codes"].items():
        if name == "plant" and code == EXIT_RUN_FAILED and result["outcome"] == "failed":
            continue
        if code not in (0, None) and result["outcome"] != "error":
            result["outcome"] = "error"
            result["error"] = f"{name} exited with code {code} when stopped: see {result['logs'][name]}"
    result["wall_s"] = wall
    if ctl_json.exists():
        result["controller_summary"] = json.loads(ctl_json.read_text())
    if traj.exists():
        add_trajectory(result, traj, reference, cfg, sim)
    if bag_dir is not None and result["exit_codes"].get("recorder") == 0:
        check_bag(result, bag_dir, traj, ns)
        annotate_run_bag(bag_dir, scenario, {k: v for k, v in cparams.items()
                                          if k not in ("mode", "summary_json", "use_sim_time")}, result,
                         plant=_plant_label(plant_params))
    judge(result, duration, ts, sim)
    (out / "summary.json").write_text(json.dumps(result, indent=1, default=str))
    if not quiet:
        print_summary(result)
    return result


def _plant_label(plant_params: dict) -> str | None:
    """The label of the plant the plant node simulates (its plant_model / plant_params), None if unknown."""
    try:
        return P.plant_config(plant_params.get("plant_model") or None, plant_params.get("plant_params") or None).label()
    except Exception:  # noqa: BLE001 - a label for the report only; the plant node checked its options
        return None


def _wait_for_recorder(rec: procs.ManagedProcess, topics, timeout_s: float = 15.0) -> None:
    """Wait until the recorder has seen the publishers of ``topics`` (its "recording TOPIC [" log
    lines), so the plant's first step is recorded with the controller's answer; DDS discovery
    between two processes can take a few seconds when an announcement is missed."""
    limit = time.monotonic() + timeout_s
    while time.monotonic() < limit:
        text = rec.log_text()
        if all(f"recording {t} [" in text for t in topics):
            return
        if rec.popen.poll() is not None:
            raise RunError(f"recorder exited with code {rec.popen.returncode}:\n{_tail(rec)}")
        time.sleep(0.05)
    print(f"lpv-mpc run: warning: the recorder has not seen every publisher after {timeout_s:.0f} s; "
          "starting anyway", file=sys.stderr)


def configure_parser(parser: argparse.ArgumentParser) -> None:
    from lpv_mpc_av.sim_cli import add_config_arguments, add_plant_arguments
    # the same controller options as lpv-mpc sim: --scenario, --speed, --preset, --ts, --horizon,
    # --control-horizon, --weights (so a ROS run and an offline run of one command line agree)
    add_config_arguments(parser)
    add_plant_arguments(parser)
    parser.add_argument("--controller", default="lpv", choices=P.CONTROLLERS, help="MPC formulation (default lpv)")
    parser.add_argument("--mode", default=LOCKSTEP, choices=MODES,
                        help="lockstep: simulated time, deterministic (default); realtime: wall clock")
    parser.add_argument("--duration", type=float, default=None,
                        help="seconds to run from the shared start (default: the scenario's)")
    parser.add_argument("--bag", default=None, metavar="DIR", help="record the run into this bag directory")
    parser.add_argument("--out", default="out/run", metavar="DIR", help="outputs and logs (default out/run)")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID or 42)")
    parser.add_argument("--namespace", default=None, metavar="NS",
                        help="run the nodes in this ROS namespace (lock-step: with their own NS/clock)")
    parser.add_argument("--timeout", type=float, default=None,
                        help="give up this many wall seconds after the shared start (default: lockstep "
                             "120 + duration, realtime 30 + 1.5 x duration)")
    parser.add_argument("--start-timeout", type=float, default=None,
                        help=f"give up when the nodes have not started the run after this many wall seconds "
                             f"(default {DEFAULT_START_TIMEOUT_S:g})")
    from av_foundation.ros.commands import COMMAND_TYPES
    parser.add_argument("--command-type", default=None, choices=COMMAND_TYPES,
                        help="message type on control/command, for controller and plant (default: the YAML's, "
                        "joint_state; see docs/commands.md)")


def check_args(args) -> None:
    """ParameterError for a value `lpv-mpc run` cannot start with (before any process starts)."""
    import math
    from lpv_mpc_av.sim_cli import check_duration
    check_duration(args.duration)
    if args.domain_id is not None and not 0 <= args.domain_id <= 232:
        raise P.ParameterError(f"--domain-id must be a ROS domain in 0..232, got {args.domain_id}")
    for name in ("timeout", "start_timeout"):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and v > 0):
            raise P.ParameterError(f"--{name.replace('_', '-')} must be a positive number of seconds, got {v}")


def run(args) -> int:
    """Exit status: 0 completed, 3 the run failed (diverged / left the model's domain), 1 incomplete
    or a node error, 2 bad configuration."""
    from lpv_mpc_av.sim_cli import build_config, build_plant
    try:
        check_args(args)
        cfg, _preset = build_config(args, args.controller)
        _plant, cfg, _vehicle = build_plant(args, cfg)
        r = run_closed_loop(args.scenario, cfg, args.mode, args.duration, args.out, args.bag,
                            args.domain_id, None, speed=args.speed, timeout_s=args.timeout,
                            start_timeout_s=args.start_timeout, namespace=args.namespace, quiet=False,
                            command_type=args.command_type, plant_model=args.plant,
                            plant_params=args.plant_params)
    except (RunError, P.ParameterError, FileNotFoundError) as exc:
        print(f"lpv-mpc run: error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    return EXIT_FOR_OUTCOME[r["outcome"]]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="lpv-mpc run", description=__doc__.splitlines()[0])
    configure_parser(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
