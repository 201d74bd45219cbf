"""Helpers for the bag tests (no tests here): child processes on the test's ROS domain, a
source bag written offline, JSON lines from process logs."""
from __future__ import annotations

import os
import pathlib
import time

from lpv_mpc_av import procs
from waits import patient

ROOT = pathlib.Path(__file__).resolve().parents[1]


def env(domain_id: int | None = None) -> dict:
    """Loopback DDS profile + the session's ROS domain (from conftest), or ``domain_id``."""
    e = procs.ros_env(int(os.environ["ROS_DOMAIN_ID"]) if domain_id is None else domain_id)
    e["PYTHONPATH"] = str(ROOT) + (os.pathsep + e["PYTHONPATH"] if e.get("PYTHONPATH") else "")
    assert e["FASTDDS_DEFAULT_PROFILES_FILE"].endswith("fastdds_loopback.xml")
    assert e["RMW_IMPLEMENTATION"] == "rmw_fastrtps_cpp"
    return e


def udp_only_profile(directory) -> pathlib.Path:
    """The package's loopback profile without its shared-memory transport, for a process a test
    kills with SIGKILL: a killed participant leaves its shared-memory segments behind in
    /dev/shm, and later participants of the same domain can then fail to discover each other."""
    text = (ROOT / "config" / "fastdds_loopback.xml").read_text()
    out = text.replace("<transport_id>lpv_shm</transport_id>\n          <transport_id>lpv_udp_loopback</transport_id>",
                       "<transport_id>lpv_udp_loopback</transport_id>")
    assert out != text and "127.0.0.1" in out
    path = pathlib.Path(directory) / "fastdds_loopback_udp.xml"
    path.write_text(out)
    return path


def start(name: str, module: str, *args, log_dir, timeout_s: float = 90.0, profile=None,
          domain_id: int | None = None) -> procs.ManagedProcess:
    e = env(domain_id)
    if profile is not None:
        procs.dds_profile_env(e, profile)
    return procs.start(name, procs.python_module_cmd(module, *args), env=e, log_dir=log_dir,
                       timeout_s=timeout_s, cwd=str(ROOT))


def wait_for_text(proc: procs.ManagedProcess, text: str, timeout: float = 20.0) -> bool:
    t_end = time.monotonic() + patient(timeout)
    while time.monotonic() < t_end:
        if text in proc.log_text():
            return True
        if proc.poll() is not None:
            return text in proc.log_text()
        time.sleep(0.05)
    return False


def last_json_with(proc, key: str, timeout: float = 30.0) -> dict:
    proc.wait(timeout=patient(timeout))
    for d in reversed(proc.json_lines()):
        if key in d:
            return d
    raise AssertionError(f"no JSON with {key!r} in {proc.name} log:\n{proc.log_text()[-3000:]}")


def make_source_bag(path, *, seconds: float = 2.0, rate: float = 100.0) -> dict:
    """An offline-written bag: /vehicle/state at ``rate`` (log time = stamp), a latched
    /reference/full_path at t=0 and /clock at ``rate``. Returns the counts."""
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry, Path
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock

    from lpv_mpc_av.bag.qos import QosProfile
    from lpv_mpc_av.bag.writer import BagWriter
    from av_foundation.msg_math import split_ns

    t0 = 1_000_000_000  # bag starts at 1 s
    with BagWriter(path) as w:
        w.add_topic("/vehicle/state", "nav_msgs/msg/Odometry", [QosProfile(history="unknown", depth=0)])
        w.add_topic("/reference/full_path", "nav_msgs/msg/Path",
                    [QosProfile(history="unknown", depth=0, durability="transient_local")])
        w.add_topic("/clock", "rosgraph_msgs/msg/Clock", [QosProfile(history="unknown", depth=0)])
        p = Path()
        p.header.frame_id = "map"
        for i in range(50):
            ps = PoseStamped()
            ps.pose.position.x = float(i)
            ps.pose.orientation.w = 1.0
            p.poses.append(ps)
        w.write("/reference/full_path", t0, serialize_message(p))
        n = int(round(seconds * rate))
        for k in range(n):
            ns = t0 + int(round(k * 1e9 / rate))
            c = Clock()
            c.clock.sec, c.clock.nanosec = split_ns(ns)
            w.write("/clock", ns, serialize_message(c))
            o = Odometry()
            o.header.stamp.sec, o.header.stamp.nanosec = split_ns(ns)
            o.pose.pose.position.x = 0.1 * k
            o.pose.pose.orientation.w = 1.0
            w.write("/vehicle/state", ns, serialize_message(o))
    return {"/vehicle/state": n, "/clock": n, "/reference/full_path": 1}


def udp_socket_lines(pid: int) -> list[str]:
    """`ss -uanp` lines owned by ``pid`` (to show the loopback check is not vacuous)."""
    import subprocess
    out = subprocess.run(["ss", "-uanp"], capture_output=True, text=True, timeout=10).stdout
    return [line for line in out.splitlines() if f"pid={pid}," in line]
