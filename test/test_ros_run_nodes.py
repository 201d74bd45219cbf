"""The three nodes as users start them: ``ros2 run`` with no arguments, the launch file's
arguments, two vehicles in two namespaces on one domain, a failed run.

- ``ros2 run lpv_mpc_av plant|reference|controller`` with no arguments at all (through the
  lib/lpv_mpc_av launchers ``make venv`` installs) closes the loop in real time; started in the
  worst order (plant, reference, then the controller seconds later) nothing of the scenario is
  lost: the plant holds the initial state until the first command and only then fixes t0
  (``vehicle/start``), from which the reference anchors its windows.
- The launch file's node arguments (``lpv_mpc_av.launch_spec``, what ``sim.launch.py`` hands
  launch_ros) in both modes: the run is ``duration`` long from t0; lock-step stamps are
  t0 + k Ts with t0 a whole second of the wall clock. (``ros2 launch`` itself cannot run here:
  there is no launch_ros wheel.)
- Two complete lock-step loops in /car1 and /car2 at once on one domain, each with its own clock
  (/car1/clock, /car2/clock): both equal the offline simulate() of their own scenario to 1e-9 and
  nothing reaches the root-namespace topics.
- A diverging run makes the plant exit 3 and ``lpv-mpc run`` report it (exit 3, outcome failed).
"""
import json
import os
import re
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import domains
from waits import patient

rclpy = pytest.importorskip("rclpy")
from ros_support import SpinningNode  # noqa: E402

from av_plant_sim.node import read_trajectory  # noqa: E402
from lpv_mpc_av import launch_spec, procs  # noqa: E402
from av_foundation import params as P  # noqa: E402
from av_foundation.ros import topics as T  # noqa: E402
from av_foundation.msg_math import NS_PER_S  # noqa: E402
from lpv_mpc_av.ros_run import run_closed_loop  # noqa: E402
from lpv_mpc_av.sim import simulate  # noqa: E402
from av_foundation.references import make_reference  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.jazzy]

LIB = os.path.join(sys.prefix, "lib", "lpv_mpc_av")
SHARE_CONFIG = os.path.join(sys.prefix, "share", "lpv_mpc_av", "config")
START_TIMEOUT = 240.0  # a first numba compile on a loaded machine


def domain(offset: int) -> int:
    """A test-local ROS domain from the suite's block (test/domains.py: offsets 30-39, shared by
    the files that run one after another)."""
    return domains.domain(30 + offset % 10)


def wait_for(pred, timeout, period=0.05):
    end = time.monotonic() + patient(timeout)
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(period)
    return pred()


def launcher(name, args, dom, log_dir, timeout_s=600.0):
    exe = os.path.join(LIB, name)
    assert os.access(exe, os.X_OK), f"{exe} missing: run `make venv`"
    return procs.start(name, [exe, *args], env=procs.ros_env(dom), log_dir=log_dir, timeout_s=timeout_s)


class Watch(SpinningNode):
    """Test-side node: records vehicle/state, vehicle/start, control/command, reference/path and
    /clock of one namespace."""

    def __init__(self, domain_id: int, namespace: str = "/"):
        self.ns = namespace
        super().__init__("watch", domain_id, period=0.02)

    def setup(self):
        from nav_msgs.msg import Odometry, Path
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Header

        from av_foundation.ros import conv as C
        self.C = C
        deep = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.lock = threading.Lock()
        self.states, self.starts, self.commands, self.paths, self.clocks = [], [], [], [], []
        name = lambda t: T.resolve(t, self.ns)  # noqa: E731
        self.node.create_subscription(Odometry, name(T.STATE), self._on_state, deep)
        self.node.create_subscription(Header, name(T.START), self._on_start, latched)
        self.node.create_subscription(JointState, name(T.COMMAND), self._on_command, deep)
        self.node.create_subscription(Path, name(T.REFERENCE), self._on_path, latched, raw=True)
        self.node.create_subscription(Clock, T.resolve(T.CLOCK, self.ns), self._on_clock, deep)

    def _on_state(self, m):
        with self.lock:
            self.states.append(self.C.state_from_msg(m))

    def _on_start(self, m):
        with self.lock:
            self.starts.append(self.C.stamp_ns(m.stamp))

    def _on_command(self, m):
        with self.lock:
            self.commands.append((self.C.stamp_ns(m.header.stamp), list(m.name), list(m.position)))

    def _on_path(self, raw):
        with self.lock:
            self.paths.append(self.C.decode_path(raw))

    def _on_clock(self, m):
        with self.lock:
            self.clocks.append(self.C.stamp_ns(m.clock))

    def t0(self):
        with self.lock:
            return self.starts[-1] if self.starts else None

    def snapshot(self):
        with self.lock:
            return list(self.states), list(self.starts), list(self.commands), list(self.paths), list(self.clocks)


def position_errors(states, t0, reference):
    """|position - reference(t - t0)| of the states stamped at or after t0."""
    after = [(t, x) for t, x in states if t >= t0]
    t = np.array([(t - t0) / NS_PER_S for t, _ in after])
    xy = np.array([[x[4], x[5]] for _, x in after])
    s = reference.sample(t)
    return t, np.hypot(xy[:, 0] - s.x, xy[:, 1] - s.y)


def set_parameter(watch, node_fqn, name, value):
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    client = watch.node.create_client(SetParameters, f"{node_fqn}/set_parameters")
    assert client.wait_for_service(timeout_sec=30.0), f"{node_fqn}/set_parameters not available"
    fut = client.call_async(SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()]))
    assert wait_for(fut.done, 10.0), f"no answer from {node_fqn}"
    watch.node.destroy_client(client)
    return fut.result().results[0]


def stop_all_clean(nodes):
    codes = {p.name: p.stop() for p in nodes}
    for p in nodes:
        text = p.log_text()
        assert codes[p.name] == 0, (p.name, codes[p.name], text[-3000:])
        assert "Traceback" not in text, text
    return codes


def test_ros2_run_without_arguments_closes_the_loop_and_loses_nothing_to_a_slow_start(tmp_path):
    dom = domain(1)
    watch = Watch(dom)
    nodes = []
    reference = make_reference("u_shape")  # the nodes' default scenario
    try:
        # the worst order: the plant first, the controller last and late
        nodes.append(launcher("plant", [], dom, tmp_path))
        nodes.append(launcher("reference", [], dom, tmp_path))
        assert wait_for(lambda: len(watch.snapshot()[0]) >= 50, 120.0), nodes[0].log_text()
        time.sleep(3.0)
        held, starts, commands, paths, _ = watch.snapshot()
        # holding: the initial state, stamped with the current time, no start, no integration
        assert not starts and not commands
        x0 = list(reference.initial_state())
        assert all(np.allclose(x, x0, atol=1e-9) for _t, x in held)
        stamps = [t for t, _ in held]
        assert stamps == sorted(stamps) and stamps[-1] - stamps[0] > 2 * NS_PER_S
        assert abs(stamps[-1] - time.time_ns()) < 5 * NS_PER_S  # the wall clock, not 0
        # before t0 the reference anchors each window at its own now: every window is the start
        assert paths and all(np.allclose([w.x[0], w.y[0]], x0[4:6], atol=1e-9) for w in paths)
        assert "holding at the initial state" in nodes[0].log_text()
        t_controller = time.time_ns()
        nodes.append(launcher("controller", [], dom, tmp_path))
        t0 = wait_for(watch.t0, START_TIMEOUT)
        assert t0, "no vehicle/start:\n" + "\n".join(p.log_text()[-2000:] for p in nodes)
        assert t0 > t_controller  # the run starts when the controller answers, not before
        assert wait_for(lambda: any(t >= t0 + 4 * NS_PER_S for t, _ in watch.snapshot()[0]), 60.0), \
            nodes[0].log_text()
        # run-time changes of use_sim_time would break the mode: refused with the reason
        for fqn in ("/plant", "/reference"):
            res = set_parameter(watch, fqn, "use_sim_time", True)
            assert not res.successful and "use_sim_time cannot change" in res.reason, (fqn, res.reason)
        states, starts, commands, paths, _ = watch.snapshot()
        assert starts == [t0]
        # from t0 the vehicle follows the scenario from its start (nothing lost to the late controller)
        t, err = position_errors(states, t0, reference)
        assert t[0] < 0.05 and t[-1] >= 4.0
        assert err.max() < 1.0, f"max position error {err.max():.3f} m in real time"
        after = [x for ts, x in states if ts >= t0 + 4 * NS_PER_S]
        assert after[0][4] - x0[4] > 0.9 * 15.0 * 4.0  # 15 m/s along the first straight
        # commands: names and finite values, none before the controller had a reference
        assert commands and all(c[1] == ["steering_angle", "acceleration"] for c in commands)
        assert all(np.all(np.isfinite(c[2])) for c in commands)
        # after t0 the windows are anchored at t0: stamps t0 + k * spacing, values of the scenario
        late = [w for w in paths if int(w.t_ns[0]) >= t0 + NS_PER_S]
        assert late
        for w in late[-3:]:
            k = (w.t_ns - t0)
            assert np.all(k % 50_000_000 == 0)
            s = reference.sample(k / NS_PER_S)
            assert np.array_equal(w.x, np.asarray(s.x)) and np.array_equal(w.y, np.asarray(s.y))
        plant_log = nodes[0].log_text()
        assert "started: t0 = " in plant_log and "published on /vehicle/start" in plant_log
    finally:
        watch.close()
        stop_all_clean(nodes)


def launch_commands(tmp_path, dom, extra=None, **launch_args):
    """The three nodes started as sim.launch.py starts them for these arguments (launch_spec);
    ``extra``: executable -> further ``-p`` overrides of the test's own."""
    nodes = launch_spec.sim_nodes(SHARE_CONFIG, **launch_args)
    assert [n.executable for n in nodes] == ["reference", "controller", "plant"]
    procs_ = []
    for n in nodes:
        args = launch_spec.ros_args(n, str(tmp_path / f"{n.name}_launch_params.yaml"))
        for kv in (extra or {}).get(n.executable, []):
            args += ["-p", kv]
        procs_.append(launcher(n.executable, args, dom, tmp_path))
    return nodes, procs_


@pytest.mark.parametrize("mode", ["realtime", "lockstep"])
def test_the_launch_file_arguments_run_the_duration_from_the_shared_start(tmp_path, mode):
    dom = domain(2 if mode == "realtime" else 3)
    duration = 4.0
    watch = Watch(dom)
    started = []
    try:
        # lock-step: the run is over in 0.2 s of wall time, so the plant also waits for the watch's
        # vehicle/state reader (2 subscribers), or a watch that matched late sees nothing of it
        extra = {"plant": ["min_subscribers:=2"]} if mode == "lockstep" else None
        _nodes, started = launch_commands(tmp_path, dom, extra=extra, scenario="parabola", mode=mode,
                                          duration=duration)
        plant = started[-1]
        code = plant.wait(timeout=START_TIMEOUT + 120.0)
        assert code == 0, plant.log_text()
        m = re.search(r"started: t0 = (\d+)\.(\d{9}) s", plant.log_text())
        assert m, plant.log_text()
        logged_t0 = int(m.group(1)) * NS_PER_S + int(m.group(2))
        if not wait_for(lambda: watch.t0() is not None, 10.0):
            # a lock-step run is over in 0.2 s of wall time: on a loaded machine the watch's
            # latched reader may not have matched the plant's vehicle/start writer before the plant
            # exited (DDS discovery, not the nodes); the plant's log has the same t0
            print("the watch never received vehicle/start; t0 from the plant's log")
        time.sleep(0.5)
        states, starts, commands, _paths, clocks = watch.snapshot()
        assert all(t == logged_t0 for t in starts)
        t0 = logged_t0
        reference = make_reference("parabola")
        t, err = position_errors(states, t0, reference)
        assert t[-1] == pytest.approx(duration, abs=0.02)  # the whole duration, counted from t0
        late = re.search(r"was acknowledged ([0-9.]+) s after t0", plant.log_text())
        if mode == "realtime" and late:
            # a loaded machine kept the reference from hearing t0 in time (the plant logs it and
            # `lpv-mpc run` reports it: docs/running_nodes.md); tracking is then not the
            # controller's to answer for, and what this test can hold is that it was reported
            print(f"vehicle/start reached the reference {late.group(1)} s after t0; max position error "
                  f"{err.max():.3f} m (not judged)")
        else:
            # real time on a loaded machine: a stalled period leaves an along-track offset that the
            # robust default weights take seconds to win back (0.74 m once in CI, 0.028 m quiet);
            # 1 m as in the no-arguments test. Lock-step is deterministic (0.027 m offline).
            limit = 1.0 if mode == "realtime" else 0.1
            assert err.max() < limit, f"max position error {err.max():.3f} m"
        if mode == "lockstep":
            assert t0 % NS_PER_S == 0 and abs(t0 - time.time_ns()) < 3600 * NS_PER_S
            stamps = sorted({s for s, _ in states})
            assert stamps == [t0 + k * 50_000_000 for k in range(int(duration / 0.05) + 1)]
            assert min(clocks) == t0 and max(clocks) == t0 + int(duration * NS_PER_S)
            # the plant advanced through every stamp, and in lock-step it advances only on the
            # command for its current state: one command per state. The watch may match the
            # controller's publisher late on a loaded machine (the run takes 0.2 s), so of the
            # commands it saw it checks only that each answers a state, once.
            seen = [c[0] for c in commands]
            assert set(seen) <= set(stamps) and len(seen) == len(set(seen))
        else:
            assert not clocks  # no /clock in real time
        assert "run over at t = 4.0" in plant.log_text() and "of 4 s" in plant.log_text()
    finally:
        watch.close()
        if started:
            stop_all_clean(started[:-1])


def test_two_vehicles_in_two_namespaces_on_one_domain(tmp_path):
    """Lock-step with /clock remapped per namespace: deterministic, so any cross-talk (a command
    or clock of the other car) would change the numbers compared with simulate()."""
    dom = domain(4)
    cars = {"car1": ("ramp", 12.0), "car2": ("parabola", 12.0)}
    root = Watch(dom, "/")  # nothing may reach the root-namespace topics
    results = {}

    def run(ns, scenario, duration):
        results[ns] = run_closed_loop(scenario, P.thesis_preset(scenario, "lpv"), "lockstep", duration,
                                      tmp_path / ns, domain_id=dom, namespace=ns,
                                      start_timeout_s=START_TIMEOUT)
    try:
        threads = [threading.Thread(target=run, args=(ns, *spec)) for ns, spec in cars.items()]
        for th in threads:
            th.start()
        for th in threads:
            th.join(timeout=START_TIMEOUT + 300.0)
        time.sleep(0.3)
        states, starts, commands, paths, clocks = root.snapshot()
    finally:
        root.close()
    assert not (states or starts or commands or paths or clocks), "a namespaced run published in the root namespace"
    for ns, (scenario, duration) in cars.items():
        r = results[ns]
        assert r["ok"], (ns, r["error"])
        assert r["namespace"] == f"/{ns}" and r["outcome"] == "completed"
        t_ns, x, u, aborted = read_trajectory(r["trajectory_csv"])
        cfg = P.thesis_preset(scenario, "lpv")
        sim = simulate(make_reference(scenario), cfg, duration=duration)
        assert x.shape == sim.states.shape and not aborted
        assert np.array_equal(t_ns - r["origin_ns"], np.arange(len(t_ns)) * cfg.mpc.ts_ns)
        assert float(np.max(np.abs(x - sim.states))) <= 1e-9 and float(np.max(np.abs(u - sim.inputs))) <= 1e-9
        # one controller step per state of its own car (the final state gets one too), none twice
        # (a state the plant re-sent under load is answered again, not stepped again)
        assert r["controller_summary"]["steps"] == len(t_ns)
        plant_log = (tmp_path / ns / "logs" / "plant.log").read_text()
        assert f"published on /{ns}/vehicle/start" in plant_log and f"/{ns}/control/command" in plant_log


def test_a_diverging_run_exits_3_and_lpv_mpc_run_reports_it(tmp_path):
    """The thesis's printed LPV form diverges on the ramp (docs/measurements.md): the plant ends the
    run with exit 3 and says why, at the moment and in the words of the offline loop; lpv-mpc run
    reports the failed run and exits 3."""
    out = tmp_path / "run"
    dom = domain(5)
    r = subprocess.run([sys.executable, "-m", "lpv_mpc_av.cli", "run", "--scenario", "ramp", "--controller",
                        "lpv-thesis", "--preset", "thesis", "--duration", "30", "--out", str(out),
                        "--domain-id", str(dom)], capture_output=True, text=True, timeout=600,
                       env=procs.ros_env(dom))
    offline = simulate(make_reference("ramp"), P.thesis_preset("ramp", "lpv-thesis"), duration=30.0)
    assert offline.aborted.startswith("diverged: more than 100.0 m from the reference at t = ")
    t_fail = float(offline.aborted.rsplit("t = ", 1)[1].split(" s")[0])
    assert r.returncode == 3, r.stdout + r.stderr
    assert "ramp / lpv-thesis / lockstep: FAILED (the run failed)" in r.stdout
    assert f"the run failed: {offline.aborted}" in r.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "failed" and summary["ok"] is False
    assert summary["exit_codes"]["plant"] == 3 and summary["exit_codes"]["controller"] == 0
    assert summary["achieved_duration_s"] == pytest.approx(t_fail) and summary["duration_s"] == 30.0
    assert summary["failure"] == offline.aborted  # the same words as the offline loop
    plant_log = (out / "logs" / "plant.log").read_text()
    assert "run FAILED" in plant_log and "diverged" in plant_log and "(exit 3)" in plant_log


def test_a_realtime_run_with_a_bag_holds_every_state_from_the_shared_start(tmp_path):
    """Item 15 of the hardening issue: a 20 s real-time bag held 13.9 s and the run said ok. Now
    the run starts when the nodes are up, and lpv-mpc run checks the bag against the plant's own
    record of the run (it would be incomplete, exit 1, if a state were missing)."""
    dom = domain(6)
    r = run_closed_loop("ramp", P.thesis_preset("ramp", "lpv"), "realtime", 5.0, tmp_path, bag_dir=tmp_path / "bag",
                        domain_id=dom, start_timeout_s=START_TIMEOUT)
    # the one issue a loaded machine may cause: the reference heard vehicle/start late (reported;
    # test_the_launch_file_arguments_... says why it is not the controller's to answer for)
    issues = [i for i in r["issues"] if "learned the run's start" not in i]
    assert r["outcome"] == ("completed" if len(issues) == len(r["issues"]) else "incomplete"), r["error"]
    assert not issues, r["error"]
    assert r["achieved_duration_s"] == pytest.approx(5.0, abs=0.05) and r["duration_s"] == 5.0
    assert r["bag_states"] == r["steps"] + 1  # every state of the run is in the bag
    assert r["start_delay_s"] > 0 and r["start_acked_s"] is not None
    from lpv_mpc_av.bag.reader import read_bag
    starts = read_bag(tmp_path / "bag", [T.resolve(T.START)])[T.resolve(T.START)]
    assert [m.stamp.sec * NS_PER_S + m.stamp.nanosec for _t, m in starts] == [r["origin_ns"]]


def test_a_realtime_plant_publishes_nothing_until_min_subscribers_have_matched_its_state(tmp_path):
    """The flake of a real-time bag missing its first states: the recorder matched the state's
    writer after the controller had started the run. The plant now holds back even the held state
    until ``min_subscribers`` vehicle/state readers have matched (``lpv-mpc run --bag`` sets 2)."""
    dom = domain(7)
    watch = Watch(dom)
    nodes = []
    try:
        nodes.append(launcher("plant", ["--ros-args", "-p", "min_subscribers:=2", "-p", "start_subscribers:=0"],
                              dom, tmp_path))
        plant = nodes[0]
        want = "waiting for /vehicle/state to have 2 subscriber(s) (1 now)"
        assert wait_for(lambda: want in plant.log_text(), 120.0), plant.log_text()
        time.sleep(1.0)
        assert not watch.snapshot()[0], "the plant published with one of its two state readers"
        # a second reader: the held state comes
        from nav_msgs.msg import Odometry
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        second = []
        watch.node.create_subscription(Odometry, T.resolve(T.STATE), second.append,
                                       QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        assert wait_for(lambda: len(watch.snapshot()[0]) >= 5 and second, 120.0), plant.log_text()
        assert not watch.snapshot()[1] and not watch.snapshot()[2]  # still holding: no start, no command
    finally:
        watch.close()
        stop_all_clean(nodes)
