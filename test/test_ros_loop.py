"""The closed loop over DDS: plant, reference and controller as separate processes (lpv-mpc run).

Lock-step runs must reproduce the ROS-free closed loop (lpv_mpc_av.sim.simulate) to 1e-9 in every
state and input, relative to the run's time origin (the wall clock at the plant's start rounded to
a whole second: stamps are t0 + k Ts, simulate() starts at 0), and track like the thesis (LPV-MPC
with the thesis's weights): cross-track below 0.01 m on the ramp and the parabola, below 0.15 m on
the U-shape, over the full runs.
A real-time run of 20 s at 20 Hz completes with a step per tick (deadline misses are reported, not asserted:
they depend on the machine's load; per-step figures on controller/debug).
"""
import time

import numpy as np
import pytest

import domains

rclpy = pytest.importorskip("rclpy")
from ros_support import SpinningNode  # noqa: E402

from av_plant_sim.node import read_trajectory, trajectory_info  # noqa: E402
from av_foundation import params as P  # noqa: E402
from lpv_mpc_av.ros_run import controller_params, run_closed_loop  # noqa: E402
from lpv_mpc_av.sim import simulate  # noqa: E402
from av_foundation.references import make_reference  # noqa: E402

pytestmark = pytest.mark.ros

SCENARIOS = ("ramp", "parabola", "u_shape")
CROSS_TRACK_LIMIT = {"ramp": 0.01, "parabola": 0.01, "u_shape": 0.15}
NODE_KEYS = {"mode", "summary_json", "use_sim_time"}


def domain(offset: int) -> int:
    """A test-local ROS domain (test/domains.py: offsets 10-20)."""
    return domains.domain(10 + offset)


@pytest.fixture(scope="module")
def lockstep_runs(tmp_path_factory):
    runs = {}
    for i, scenario in enumerate(SCENARIOS):
        cfg = P.thesis_preset(scenario, "lpv")
        out = tmp_path_factory.mktemp(f"lockstep_{scenario}")
        runs[scenario] = (cfg, run_closed_loop(scenario, cfg, "lockstep", None, out, domain_id=domain(i),
                                               weights=None))
    return runs


@pytest.mark.jazzy
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_lockstep_equals_simulate(lockstep_runs, scenario):
    cfg, r = lockstep_runs[scenario]
    assert r["ok"], r["error"]
    assert all(code == 0 for code in r["exit_codes"].values()), r["exit_codes"]
    # both worlds from the same parameters: what the node was given builds the offline config
    given = P.load_ros_params(r["params_files"]["controller"], "controller")
    node_params = {k: v for k, v in given.items() if k not in NODE_KEYS}
    offline_cfg = P.controller_config_from_params(node_params)
    assert offline_cfg == cfg
    assert controller_params(offline_cfg) == node_params
    t_ns, states, inputs, aborted = read_trajectory(r["trajectory_csv"])
    ref = make_reference(scenario)
    sim = simulate(ref, offline_cfg, duration=ref.sim_time)
    assert not aborted and not sim.aborted
    assert states.shape == sim.states.shape and inputs.shape == sim.inputs.shape
    ts_ns = cfg.mpc.ts_ns
    origin = int(trajectory_info(r["trajectory_csv"])["origin_ns"])
    assert origin == r["origin_ns"] and origin % 10**9 == 0  # a whole second of the wall clock ...
    assert abs(origin - time.time_ns()) < 3600 * 10**9       # ... of today, not 1970
    assert np.array_equal(t_ns - origin, np.arange(len(t_ns), dtype=np.int64) * ts_ns)
    err_x = float(np.max(np.abs(states - sim.states)))
    err_u = float(np.max(np.abs(inputs - sim.inputs)))
    print(f"{scenario}: {len(t_ns) - 1} steps, max |state - simulate| = {err_x:.3g}, "
          f"max |input - simulate| = {err_u:.3g}, {r.get('realtime_factor', 0):.1f}x real time")
    assert err_x <= 1e-9 and err_u <= 1e-9
    summary = r["controller_summary"]
    assert summary["error"] == 0 and summary["safe"] == 0 and summary["wait_timeouts"] == 0


@pytest.mark.jazzy
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_lockstep_tracking(lockstep_runs, scenario):
    _cfg, r = lockstep_runs[scenario]
    assert r["ok"], r["error"]
    assert r["outcome"] == "completed" and r["steps"] == r["steps_requested"] and not r["issues"]
    m = r["metrics"]
    assert m["duration_s"] == pytest.approx(make_reference(scenario).sim_time)
    print(f"{scenario}: cross-track max {m['cross_track_max_m']:.4f} m, rms {m['cross_track_rms_m']:.4f} m")
    assert m["cross_track_max_m"] < CROSS_TRACK_LIMIT[scenario]
    assert m["qp_failures"] == 0


class DiagnosticsListener(SpinningNode):
    """A test-side node (own context, the run's domain) collecting /diagnostics in a thread."""

    def __init__(self, domain_id: int):
        super().__init__("diagnostics_listener", domain_id, period=0.1)

    def setup(self):
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from av_foundation.ros.conv import diagnostic_values
        self.values = []
        self.node.create_subscription(
            DiagnosticArray, "/controller/debug", lambda m: self.values.extend(diagnostic_values(m)),
            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))


@pytest.mark.slow
def test_realtime_20s_at_20hz_steps_every_tick(tmp_path):
    dom = domain(10)
    listener = DiagnosticsListener(dom)
    try:
        cfg = P.thesis_preset("ramp", "lpv")  # Ts = 0.05 s: 20 Hz
        assert cfg.mpc.ts == pytest.approx(0.05)
        r = run_closed_loop("ramp", cfg, "realtime", 20.0, tmp_path, domain_id=dom, weights=None)
        time.sleep(0.5)
    finally:
        listener.close()
    # on a loaded machine the reference may hear vehicle/start late (the run reports it: its only
    # admissible issue here); the run's tracking is then not the controller's to answer for
    late_start = [i for i in r["issues"] if "learned the run's start" in i]
    others = [i for i in r["issues"] if i not in late_start]
    assert not others, r["error"]
    assert r["outcome"] == ("incomplete" if late_start else "completed"), r.get("error")
    assert r["achieved_duration_s"] == pytest.approx(20.0, abs=0.05)  # from the shared start
    s = r["controller_summary"]
    print(f"realtime: {s['steps']} steps, {s['deadline_misses']} deadline misses, max step "
          f"{s['step_ms_max']:.2f} ms, max state-to-command latency {s['latency_max_ms']:.2f} ms")
    # a step per tick; a stalled machine skips ticks (counted as deadline misses, reported in the
    # summary and on /diagnostics): deadlines are a property of the machine's load, measured by the
    # benchmarks and the run summary, not asserted here
    assert s["steps"] >= 0.5 * 20.0 / 0.05
    assert s["steps"] + s["deadline_misses"] >= 0.9 * 20.0 / 0.05
    # what went over the wire says the same
    diags = [v for _lvl, _msg, v in listener.values if v.get("mode") == "realtime"]
    assert len(diags) >= 0.9 * s["steps"]
    assert max(int(v["deadline_misses"]) for v in diags) <= s["deadline_misses"]
    assert sum(v["deadline_missed"] == "true" for v in diags) <= s["deadline_misses"]
    latency = [float(v["latency_ms"]) for v in diags]
    assert all(np.isfinite(latency)) and min(latency) >= 0.0
    print(f"state-to-command latency median {np.median(latency):.2f} ms (a figure, not judged)")
    # a real-time run tracks, too (a little behind the lock-step figures), when the machine kept
    # up: commands that reach the vehicle 0.1-0.5 s late (a machine overloaded by other jobs) are an
    # actuation delay the thesis setting cannot stand (docs/delay.md), which no controller answers
    late = sum(x > 0.5 * 1000.0 * cfg.mpc.ts for x in latency)
    if late_start or late > 0.02 * len(latency):
        print(f"{late_start[0] if late_start else ''} {late} of {len(latency)} commands more than half a "
              f"period late; cross-track max {r['metrics']['cross_track_max_m']:.3f} m (not judged)")
    else:
        assert r["metrics"]["cross_track_max_m"] < 0.05
