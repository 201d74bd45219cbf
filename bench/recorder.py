"""Recorder throughput and CPU at 1 kHz of nav_msgs/Odometry.

Starts the recorder and the synthetic publisher as two processes (loopback DDS, a bench-local
ROS domain), publishes Odometry at --rate Hz of wall time for --duration s, and measures the
recorder's CPU from /proc/<pid>/stat (utime + stime) over the publishing window.
Prints: received vs published, loss, recorder CPU as % of one core (target: no loss, < 20 %).

``--sigkill N``: instead, N times: record Odometry at --rate Hz (wall time), SIGKILL the recorder
after --duration / 2 s, ``bag repair`` the bag, and print how much of the recording before the
kill is lost (the kill time minus the last recovered state stamp, and in messages); the bound
is the chunk duration (--chunk-duration, default 0.25 s) plus one writer period (20 ms).

    .venv/bin/python bench/recorder.py [--rate 1000] [--duration 15] [--executor events]
    .venv/bin/python bench/recorder.py --sigkill 5 --rate 200 --duration 6 [--chunk-duration 0.25]

``--measurements`` also writes what it prints into docs/measurements.md (block recorder, or
recorder_sigkill with ``--sigkill``).
"""
from __future__ import annotations

import argparse
import os
import pathlib
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lpv_mpc_av import procs  # noqa: E402
from lpv_mpc_av.bag import metadata as md_mod  # noqa: E402
from lpv_mpc_av.tools.doc_blocks import bench_command, recorded  # noqa: E402

TICK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process, in seconds (fields 14 and 15 of /proc/<pid>/stat)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def rss_mib(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def wait_json(proc, key, timeout):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        for d in proc.json_lines():
            if key in d:
                return d
        if proc.poll() is not None:
            break
        time.sleep(0.005)
    raise SystemExit(f"bench: no {key!r} from {proc.name}:\n{proc.log_text()[-2000:]}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rate", type=float, default=1000.0, help="Odometry messages per second")
    p.add_argument("--duration", type=float, default=15.0, help="seconds of publishing")
    p.add_argument("--executor", choices=("events", "single", "multi"), default="events")
    p.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID") or 150 + os.getpid() % 50),
                   help="ROS domain id (default: ROS_DOMAIN_ID)")
    p.add_argument("--out", default=None, help="bag directory (default: a temporary one)")
    p.add_argument("--sigkill", type=int, default=0, metavar="N",
                   help="measure the loss after SIGKILL N times instead")
    p.add_argument("--chunk-duration", type=float, default=0.25)
    p.add_argument("--measurements", action="store_true", help="also write the figures into docs/measurements.md")
    args = p.parse_args(argv)
    argv = sys.argv[1:] if argv is None else list(argv)
    command = bench_command("bench/recorder.py", argv, drop_with_value=("--domain", "--out"))
    with recorded("recorder_sigkill" if args.sigkill else "recorder", command, args.measurements):
        return sigkill_loss(args) if args.sigkill else throughput(args)


def throughput(args) -> int:

    env = procs.ros_env(args.domain)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    tmp = tempfile.TemporaryDirectory(prefix="bench_recorder_")
    bag = pathlib.Path(args.out) if args.out else pathlib.Path(tmp.name) / "bench"
    logs = pathlib.Path(tmp.name) / "logs"
    limit = args.duration + 60
    rec = procs.start("recorder", procs.python_module_cmd(
        "lpv_mpc_av.bag.recorder_node", "--output", bag, "--topics", "/vehicle/state",
        "--executor", args.executor), env=env, log_dir=logs, timeout_s=limit, cwd=str(ROOT))
    pub = None
    try:
        t_end = time.monotonic() + 20
        while "recording to" not in rec.log_text() and time.monotonic() < t_end:
            time.sleep(0.05)
        pub = procs.start("publisher", procs.python_module_cmd(
            "lpv_mpc_av.bag.synthetic", "--rate", args.rate, "--sim-duration", args.duration,
            "--speed", 1, "--slow-every", 0, "--no-full-path"),
            env=env, log_dir=logs, timeout_s=limit, cwd=str(ROOT))
        wait_json(pub, "started", 30)
        c0, p0, w0 = cpu_seconds(rec.pid), cpu_seconds(pub.pid), time.monotonic()
        wait_json(pub, "finished", args.duration + 30)
        c1, p1, w1 = cpu_seconds(rec.pid), cpu_seconds(pub.pid), time.monotonic()
        done = wait_json(pub, "published", 30)
        rss = rss_mib(rec.pid)
        bad = procs.udp_sockets_outside_loopback([rec.pid, pub.pid])
    finally:
        if pub is not None:
            pub.stop()
        rc = rec.stop()
    published = done["published"]["/vehicle/state"]
    md = md_mod.read(bag)
    received = md.counts().get("/vehicle/state", 0)
    window = w1 - w0
    cpu = 100.0 * (c1 - c0) / window
    print(f"recorder bench: Odometry at {args.rate:.0f} Hz for {args.duration:.0f} s "
          f"(executor {args.executor}, recorder exit {rc})")
    print(f"  published          {published}")
    print(f"  recorded           {received}")
    print(f"  lost               {published - received} ({100.0 * (published - received) / max(1, published):.3f} %)")
    print(f"  publish window     {window:.2f} s (achieved {published / window:.0f} msg/s)")
    print(f"  recorder CPU       {cpu:.1f} % of one core (target < 20 %)")
    print(f"  publisher CPU      {100.0 * (p1 - p0) / window:.1f} % of one core")
    print(f"  recorder RSS       {rss:.0f} MiB; bag {sum(f.stat().st_size for f in bag.iterdir()) / 2**20:.1f} MiB")
    print(f"  UDP sockets off loopback: {len(bad)}")
    ok = received == published and cpu < 20.0 and not bad and rc == 0
    print("  result             " + ("OK" if ok else "NOT MET"))
    tmp.cleanup() if not args.out else None
    return 0 if ok else 1


def sigkill_loss(args) -> int:
    import signal
    import statistics

    from lpv_mpc_av.bag.reader import read_bag
    from lpv_mpc_av.bag.tools import repair_bag
    env = procs.ros_env(args.domain)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    lost_s, lost_n = [], []
    for i in range(args.sigkill):
        with tempfile.TemporaryDirectory(prefix="bench_sigkill_") as tmp:
            bag, logs = pathlib.Path(tmp) / "killed", pathlib.Path(tmp) / "logs"
            rec = procs.start("recorder", procs.python_module_cmd(
                "lpv_mpc_av.bag.recorder_node", "--output", bag, "--topics", "/vehicle/state",
                "--executor", args.executor, "--chunk-duration", args.chunk_duration),
                env=env, log_dir=logs, timeout_s=args.duration + 60, cwd=str(ROOT))
            pub = None
            try:
                t_end = time.monotonic() + 20
                while "recording to" not in rec.log_text() and time.monotonic() < t_end:
                    time.sleep(0.05)
                pub = procs.start("publisher", procs.python_module_cmd(
                    "lpv_mpc_av.bag.synthetic", "--rate", args.rate, "--sim-duration", args.duration,
                    "--speed", 1, "--slow-every", 0, "--no-full-path", "--no-start"),
                    env=env, log_dir=logs, timeout_s=args.duration + 60, cwd=str(ROOT))
                wait_json(pub, "started", 30)
                w0 = time.monotonic()
                time.sleep(args.duration / 2)
                os.kill(rec.pid, signal.SIGKILL)
                t_kill = time.monotonic() - w0  # sim time of the publisher (speed 1) at the kill
                rec.wait(timeout=10)
            finally:
                if pub is not None:
                    pub.stop()
                rec.stop()
            repair_bag(bag)
            states = read_bag(bag, ["/vehicle/state"])["/vehicle/state"]
            last = states[-1][1].header.stamp
            last_s = last.sec + last.nanosec * 1e-9
            lost_s.append(t_kill - last_s)
            lost_n.append(int(t_kill * args.rate) + 1 - len(states))
            print(f"  run {i + 1}: killed at {t_kill:.3f} s, last state recovered {last_s:.3f} s: "
                  f"lost {t_kill - last_s:.3f} s ({lost_n[-1]} of {int(t_kill * args.rate) + 1} messages)")
    print(f"recorder SIGKILL bench: Odometry at {args.rate:.0f} Hz, chunk duration "
          f"{args.chunk_duration:g} s, executor {args.executor}, {args.sigkill} kills")
    print(f"  lost after SIGKILL: median {statistics.median(lost_s):.3f} s, max {max(lost_s):.3f} s "
          f"(max {max(lost_n)} messages); bound chunk duration + 0.02 s = {args.chunk_duration + 0.02:.2f} s "
          "(+ the time from the publisher's send to the recorder's receive)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
