"""``lpv-mpc run``: the three ROS 2 nodes (plant, reference, controller) in closed loop over DDS.

    lpv-mpc run --scenario S --controller C [--mode lockstep|realtime] [--duration T]
                [--bag DIR] [--out DIR] [--domain-id N] [--weights thesis|FILE]

Each node runs as its own process (``python -m <module> --ros-args --params-file ...``) with a
hard timeout, on the loopback DDS profile and the chosen ROS domain; the recorder joins when
``--bag`` is given. The run waits for the plant to finish the scenario, stops the others by PID
(SIGINT), and writes into ``--out``: ``params/*.yaml`` (exactly what each node got),
``logs/*.log``, ``trajectory.csv`` (the plant's states and applied inputs), ``controller.json``
(the controller's diagnostic counters) and ``summary.json`` (all of it plus tracking metrics).

Python API: :func:`run_closed_loop` (used by ``lpv-mpc demo``, the benchmark and the tests).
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

from lpv_mpc_av import metrics as M
from lpv_mpc_av import params as P
from lpv_mpc_av import procs
from lpv_mpc_av.msg_math import NS_PER_S

MODULES = {
    "plant": "av_plant_sim.node",
    "reference": "reference_publisher.node",
    "controller": "lpv_mpc_controller.node",
    "recorder": "lpv_mpc_av.bag.recorder_node",
}
MODES = ("lockstep", "realtime")
REALTIME_START_DELAY_S = 4.0   # wall seconds between starting the processes and t = 0 in realtime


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


def _write_params(path: pathlib.Path, node: str, params: dict) -> pathlib.Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump({node: {"ros__parameters": params}}, sort_keys=False))
    return path


def _tail(p: procs.ManagedProcess, n: int = 15) -> str:
    lines = p.log_text().strip().splitlines()
    return "\n".join("    " + line for line in lines[-n:])


def recorder_available() -> bool:
    try:
        return importlib.util.find_spec(MODULES["recorder"]) is not None
    except (ImportError, ValueError):
        return False


def run_closed_loop(scenario: str, controller="lpv", mode: str = "lockstep", duration: float | None = None,
                    out_dir="out/run", bag_dir=None, domain_id: int | None = None, weights=None, *,
                    speed: float | None = None, timeout_s: float | None = None, substeps: int | None = None,
                    quiet: bool = True, command_type: str | None = None, plant_model: str | None = None,
                    plant_params: str | None = None) -> dict:
    """Run plant, reference and controller as processes in closed loop and return a summary dict.

    ``controller`` is a formulation name (lpv, lpv-thesis, ltv, lti, nmpc: config/controller.yaml with
    that formulation) or a params.ControllerConfig used as is. ``weights``: None keeps the
    config's, 'thesis' the thesis's PSO weights for the scenario, or a scenario name, a YAML file
    (q_diag, r_diag) or a params.Weights. ``command_type`` (joint_state | ackermann | autoware) is
    given to the controller and the plant when set (lpv_mpc_av.commands).
    Keys of the result: ok, error, scenario, controller, mode, duration_s, wall_s, realtime_factor,
    exit_codes, out_dir, logs, params_files, trajectory_csv, bag_dir, controller_config (the node's
    parameters), controller_summary (diagnostic counters), metrics (lpv_mpc_av.metrics.evaluate),
    aborted. Raises RunError when the run cannot start (bad scenario, no recorder for ``bag_dir``);
    a node that fails during the run gives ok = False and the reason in ``error``.
    ``plant_model``, ``plant_params``: the plant node's parameters of those names (the simulated
    vehicle, as ``lpv-mpc sim --plant --plant-params``).
    """
    from reference_publisher.references import ReferenceError, make_reference

    plant_spec = plant_params
    if mode not in MODES:
        raise RunError(f"mode {mode!r} is not one of {', '.join(MODES)}")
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
    sim = mode == "lockstep"
    s = cfg.mpc
    ts = s.ts_ns / NS_PER_S
    start_ns = 0 if sim else time.time_ns() + int(REALTIME_START_DELAY_S * NS_PER_S)

    cparams = controller_params(cfg)
    cparams.update({"mode": mode, "summary_json": str(ctl_json), "use_sim_time": sim})
    plant_params = dict(P.load_ros_params(P.config_path("plant.yaml"), "plant"))
    plant_params.update({"mode": mode, "scenario": scenario, "duration": duration, "ts": ts,
                         "trajectory_csv": str(traj), "use_sim_time": False, "start_time_ns": start_ns,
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
    ref_params.update({"scenario": scenario, "spacing": ts, "window": window, "use_sim_time": sim,
                       "start_time_ns": start_ns})
    if speed:
        plant_params["speed"] = ref_params["speed"] = float(speed)
    if command_type is not None:
        cparams["command_type"] = plant_params["command_type"] = str(command_type)
    files = {
        "plant": _write_params(pdir / "plant.yaml", "plant", plant_params),
        "reference": _write_params(pdir / "reference.yaml", "reference", ref_params),
        "controller": _write_params(pdir / "controller.yaml", "controller", cparams),
    }
    if timeout_s is None:
        timeout_s = (120.0 + 1.0 * duration) if sim else (60.0 + 1.5 * duration)
    started = []
    result = {"ok": False, "error": "", "scenario": scenario, "controller": cfg.formulation, "mode": mode,
              "duration_s": duration, "out_dir": str(out), "logs": {}, "params_files": {k: str(v) for k, v in
                                                                                        files.items()},
              "trajectory_csv": str(traj), "bag_dir": str(bag_dir) if bag_dir is not None else None,
              "domain_id": domain_id, "controller_config": cparams, "exit_codes": {}}
    t0 = time.monotonic()
    try:
        if bag_dir is not None:
            ready = logs / "recorder.ready"
            ready.unlink(missing_ok=True)
            rec_cmd = procs.python_module_cmd(MODULES["recorder"], "--output", str(pathlib.Path(bag_dir).resolve()),
                                              "--ready-file", str(ready))
            if sim:
                rec_cmd.append("--use-sim-time")
            if command_type is not None:  # subscribe control/command with its type from the start
                from lpv_mpc_av.bag.topics import COMMAND
                from lpv_mpc_av.commands import MESSAGE_TYPES
                pkg, _mod, cls, _apt = MESSAGE_TYPES[command_type]
                rec_cmd += ["--type", f"{COMMAND}={pkg}/msg/{cls}"]
            rec = procs.start("recorder", rec_cmd, env=env, log_dir=logs, timeout_s=timeout_s + 30)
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
                _wait_for_recorder(started[0], ("/reference/path", "/control/command", "/diagnostics"))
            cmd = procs.python_module_cmd(MODULES[name], "--ros-args", "--params-file", str(files[name]))
            started.append(procs.start(name, cmd, env=env, log_dir=logs, timeout_s=timeout_s + 20))
        by_name = {p.name: p for p in started}
        plant = by_name["plant"]
        deadline = time.monotonic() + timeout_s
        while True:
            rc = plant.poll()
            if rc is not None:
                break
            for p in started:
                if p is not plant and p.popen.poll() is not None:
                    raise RunError(f"{p.name} exited with code {p.popen.returncode} during the run:\n{_tail(p)}")
            if time.monotonic() > deadline:
                raise RunError(f"the run did not finish within {timeout_s:.0f} s (plant log:\n{_tail(plant)})")
            time.sleep(0.05)
        wall = time.monotonic() - t0
        if rc != 0:
            raise RunError(f"plant exited with code {rc}:\n{_tail(plant)}")
        result["ok"] = True
    except RunError as exc:
        result["error"] = str(exc)
        wall = time.monotonic() - t0
    finally:
        # controller and reference first, the recorder last (it drains what DDS delivered)
        order = [p for p in started if p.name != "recorder"] + [p for p in started if p.name == "recorder"]
        for p in order:
            result["exit_codes"][p.name] = p.stop(grace_s=10.0 if p.name == "recorder" else 5.0)
            result["logs"][p.name] = str(p.log_path)
    for name, code in result["exit_codes"].items():
        if code not in (0, None) and result["ok"]:
            result["ok"] = False
            result["error"] = f"{name} exited with code {code} when stopped: see {result['logs'][name]}"
    result["wall_s"] = wall
    if ctl_json.exists():
        result["controller_summary"] = json.loads(ctl_json.read_text())
    if traj.exists():
        from av_plant_sim.node import read_trajectory, trajectory_info
        t_ns, states, inputs, aborted = read_trajectory(traj)
        result["aborted"] = aborted
        info = trajectory_info(traj)
        if len(t_ns) > 1:
            t = (t_ns - t_ns[0]) / NS_PER_S
            qp_fail = result.get("controller_summary", {}).get("qp_failures", 0)
            result["metrics"] = M.evaluate(t, states, inputs, reference, cfg.constraints, cfg.vehicle,
                                           qp_failures=qp_fail)
            result["sim_time_s"] = float(t[-1])
            if sim and "loop_wall_s" in info:
                result["loop_wall_s"] = float(info["loop_wall_s"])
                result["realtime_factor"] = float(t[-1]) / max(result["loop_wall_s"], 1e-9)
    if bag_dir is not None and result["exit_codes"].get("recorder") == 0:
        _annotate_bag(bag_dir, scenario, {k: v for k, v in cparams.items()
                                          if k not in ("mode", "summary_json", "use_sim_time")}, result)
    (out / "summary.json").write_text(json.dumps(result, indent=1, default=str))
    if not quiet:
        print_summary(result)
    return result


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


def _annotate_bag(bag_dir, scenario, params, result) -> None:
    """Store scenario and controller parameters in the bag's metadata (for lpv-mpc replay-check)."""
    try:
        from lpv_mpc_av.bag.replay_check import annotate_bag
    except ImportError:
        return
    try:
        annotate_bag(bag_dir, scenario=scenario, controller_params=params, aborted=result.get("aborted") or "")
    except Exception as exc:  # noqa: BLE001 - the bag itself is fine; say why it has no annotation
        result["bag_annotation_error"] = f"{type(exc).__name__}: {exc}"


def print_summary(r: dict) -> None:
    status = "ok" if r["ok"] else "FAILED"
    loop = (f"; closed loop {r['loop_wall_s']:.2f} s, {r['realtime_factor']:.1f}x real time"
            if r.get("realtime_factor") else "")
    print(f"lpv-mpc run: {r['scenario']} / {r['controller']} / {r['mode']}: {status} "
          f"({r.get('sim_time_s', 0.0):.2f} s simulated, {r['wall_s']:.2f} s wall with start-up{loop})")
    if r.get("error"):
        print(f"error: {r['error']}")
    m = r.get("metrics")
    if m:
        print(f"  cross-track max {m['cross_track_max_m']:.4f} m, rms {m['cross_track_rms_m']:.4f} m; "
              f"position max {m['position_max_m']:.4f} m; fitness {m['fitness']:.3f}")
    c = r.get("controller_summary")
    if c:
        print(f"  controller: {c['steps']} steps ({c['warn']} warn, {c['error']} error, {c['safe']} safe), "
              f"{c['qp_failures']} QP failures, {c['deadline_misses']} deadline misses, max step "
              f"{c['step_ms_max']:.2f} ms, max latency {c['latency_max_ms']:.2f} ms")
    if r.get("aborted"):
        print(f"  aborted: {r['aborted']}")
    print(f"  outputs: {r['out_dir']} (summary.json, trajectory.csv, controller.json, params/)")
    print(f"  logs:    {', '.join(f'{k}: {v}' for k, v in r['logs'].items())}")
    if r.get("bag_dir"):
        print(f"  bag:     {r['bag_dir']}")


def configure_parser(parser: argparse.ArgumentParser) -> None:
    from lpv_mpc_av.sim_cli import add_config_arguments, add_plant_arguments
    # the same controller options as lpv-mpc sim: --scenario, --speed, --preset, --ts, --horizon,
    # --control-horizon, --weights (so a ROS run and an offline run of one command line agree)
    add_config_arguments(parser)
    add_plant_arguments(parser)
    parser.add_argument("--controller", default="lpv", choices=P.CONTROLLERS, help="MPC formulation (default lpv)")
    parser.add_argument("--mode", default="lockstep", choices=MODES,
                        help="lockstep: simulated time, deterministic (default); realtime: wall clock")
    parser.add_argument("--duration", type=float, default=None, help="seconds to run (default: the scenario's)")
    parser.add_argument("--bag", default=None, metavar="DIR", help="record the run into this bag directory")
    parser.add_argument("--out", default="out/run", metavar="DIR", help="outputs and logs (default out/run)")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID or 42)")
    parser.add_argument("--timeout", type=float, default=None, help="give up after this many wall seconds")
    from lpv_mpc_av.commands import COMMAND_TYPES
    parser.add_argument("--command-type", default=None, choices=COMMAND_TYPES,
                        help="message type on control/command, for controller and plant (default: the YAML's, "
                        "joint_state; see docs/commands.md)")


def run(args) -> int:
    from lpv_mpc_av.sim_cli import build_config, build_plant
    try:
        cfg, _preset = build_config(args, args.controller)
        _plant, cfg, _vehicle = build_plant(args, cfg)
        r = run_closed_loop(args.scenario, cfg, args.mode, args.duration, args.out, args.bag,
                            args.domain_id, None, speed=args.speed, timeout_s=args.timeout, quiet=False,
                            command_type=args.command_type, plant_model=args.plant,
                            plant_params=args.plant_params)
    except (RunError, P.ParameterError, FileNotFoundError) as exc:
        print(f"lpv-mpc run: error: {exc}", file=sys.stderr)
        return 2
    return 0 if r["ok"] else 1


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="lpv-mpc run", description=__doc__.splitlines()[0])
    configure_parser(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
