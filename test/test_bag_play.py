"""Player with real processes over DDS on loopback: timing by --rate, filters, remaps,
re-latching for late subscribers, /clock from bag time, clear errors."""
from __future__ import annotations

import subprocess
import sys
import time

import pytest

from lpv_mpc_av import procs

from test_bag_support import (ROOT, env, last_json_with, make_source_bag, start,
                              udp_socket_lines, wait_for_text)

pytestmark = [pytest.mark.ros, pytest.mark.jazzy]

SECONDS, RATE = 2.0, 100.0
N = int(SECONDS * RATE)


@pytest.fixture(scope="module")
def source_bag(tmp_path_factory):
    d = tmp_path_factory.mktemp("play") / "source"
    counts = make_source_bag(d, seconds=SECONDS, rate=RATE)
    return d, counts


def _listen(log_dir, *args, name="listener"):
    p = start(name, "lpv_mpc_av.bag.listener", *args, log_dir=log_dir)
    assert wait_for_text(p, '"ready"', 20), p.log_text()
    return p


def _play(log_dir, bag, *args, name="player"):
    return start(name, "lpv_mpc_av.bag.player_node", bag, "--no-progress", *args, log_dir=log_dir)


def _span(stats, topic):
    s = stats[topic]
    return s["last"] - s["first"]


def test_rate_two_takes_half_the_time(tmp_path, source_bag):
    bag, counts = source_bag
    spans = {}
    for rate in (1.0, 2.0):
        lis = _listen(tmp_path, "/vehicle/state", "--duration", 20, "--expect", N,
                      name=f"listener_{rate}")
        ply = _play(tmp_path, bag, "--rate", rate, "--topics", "/vehicle/state",
                    "--wait-for-subscribers", 10, name=f"player_{rate}")
        stats = last_json_with(lis, "/vehicle/state", timeout=30)
        assert ply.wait(timeout=30) == 0, ply.log_text()
        assert stats["/vehicle/state"]["stamps"] == [10**9 + round(k * 1e9 / RATE) for k in range(N)]
        spans[rate] = _span(stats, "/vehicle/state")
        assert f"played {N} messages" in ply.log_text()
    assert spans[1.0] == pytest.approx(SECONDS * (N - 1) / N, rel=0.25)
    assert 0.35 < spans[2.0] / spans[1.0] < 0.65, spans


def test_topics_filter_remap_and_start_offset(tmp_path, source_bag):
    bag, counts = source_bag
    lis = _listen(tmp_path, "/vehicle/state", "/replay/state=nav_msgs/msg/Odometry", "/clock",
                  "--latched", "/reference/full_path", "--duration", 8)
    ply = _play(tmp_path, bag, "--rate", 4, "--topics", "/vehicle/state", "/reference/full_path",
                "--remap", "/vehicle/state:=/replay/state", "--start-offset", 1.0,
                "--wait-for-subscribers", 10)
    assert ply.wait(timeout=30) == 0, ply.log_text()
    lis.stop()
    stats = last_json_with(lis, "/replay/state", timeout=10)
    # the bag's stamps (1 s + k / RATE); by stamps, so that a stray publisher elsewhere on the
    # machine that shares the domain cannot fake or spoil the result
    bag_stamps = {10**9 + round(k * 1e9 / RATE) for k in range(N)}
    second_half = sorted(s for s in bag_stamps if s >= 2 * 10**9)
    assert not bag_stamps & set(stats["/vehicle/state"]["stamps"])  # remapped away
    assert not bag_stamps & set(stats["/clock"]["stamps"])          # filtered out by --topics
    assert stats["/replay/state"]["stamps"] == second_half          # offset 1 s of 2 s, in order
    assert stats["/replay/state"]["last_stamp"] == pytest.approx(1.0 + SECONDS - 1 / RATE)
    # the latched path (at t=0, before the offset) was still published, for the late joiner
    assert stats["/reference/full_path"]["count"] == 1 and stats["/reference/full_path"]["poses"] == 50


def test_latched_topic_relatched_for_late_subscriber_and_clock(tmp_path, source_bag):
    bag, counts = source_bag
    # --hold: DDS discovery of a newcomer can take one announcement period (~3 s) here, so
    # the player stays up after the last message; the test stops it once the path arrived.
    ply = _play(tmp_path, bag, "--rate", 1, "--clock", "100", "--delay", 0.5, "--hold", 15)
    try:
        assert wait_for_text(ply, "publishing /reference/full_path", 20), ply.log_text()
        time.sleep(1.0)  # the path went out at bag start; now a subscriber comes late
        bad = procs.udp_sockets_outside_loopback([ply.pid])
        assert bad == [], bad
        mine = udp_socket_lines(ply.pid)
        assert mine and all(" 127.0.0.1:" in line for line in mine), mine
        lis = _listen(tmp_path, "--latched", "/reference/full_path", "--use-sim-time",
                      "--duration", 12, "--expect", 1, name="late")
        # --expect 1 ends the listener as soon as the latched message is in
        stats = last_json_with(lis, "/reference/full_path", timeout=20)
    finally:
        assert ply.stop() == 0, ply.log_text()
    assert stats["/reference/full_path"]["count"] == 1
    assert stats["/reference/full_path"]["poses"] == 50
    # /clock from bag time: the listener's sim clock is inside the bag's time range
    assert 1.0e9 <= stats["_clock_ns"] <= (1.0 + SECONDS + 0.5) * 1e9
    log = ply.log_text()
    assert "reliable/transient_local" in log and "publishing /clock" not in log  # recorded /clock skipped


def _play_cli(*args):
    p = subprocess.run([sys.executable, "-m", "lpv_mpc_av.cli", "play", *map(str, args)],
                       capture_output=True, text=True, cwd=ROOT, timeout=60, env=env())
    return p.returncode, p.stdout, p.stderr


def test_play_errors_are_one_line(tmp_path, source_bag):
    bag, _ = source_bag
    rc, out, err = _play_cli(bag, "--topics", "/nope", "--no-progress")
    assert rc != 0 and "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith("player: error: bag ")
    assert "has no topic /nope" in err
    rc, out, err = _play_cli(tmp_path / "missing")
    assert rc != 0 and "no bag at" in err and "Traceback" not in err
    # a type with a definition in the bag but no Python message package
    from lpv_mpc_av.bag.writer import BagWriter
    d = tmp_path / "custom"
    with BagWriter(d) as w:
        w.add_topic("/custom", "foo_msgs/msg/Bar", msgdef="int32 a\n")
        w.write("/custom", 1, b"\x00\x01\x00\x00\x07\x00\x00\x00")
    rc, out, err = _play_cli(d)
    assert rc != 0 and "message type foo_msgs/msg/Bar is not installed" in err and "Traceback" not in err


def _damage_middle_chunk(bag, dst):
    """Copy of ``bag`` with garbage inside the data of its middle chunk; its (offset, number)."""
    import shutil

    from mcap.reader import make_reader
    shutil.copytree(bag, dst)
    mcap = next(dst.glob("*.mcap"))
    with open(mcap, "rb") as f:
        idx = list(make_reader(f).get_summary().chunk_indexes)
    k = len(idx) // 2
    data = bytearray(mcap.read_bytes())
    at = idx[k].chunk_start_offset
    data[at + 80:at + 120] = b"\x00" * 40
    mcap.write_bytes(bytes(data))
    return at, k + 1, len(idx)


def test_damaged_chunk_one_line_error_or_skipped(tmp_path):
    src = tmp_path / "src"
    from lpv_mpc_av.bag.qos import QosProfile
    from lpv_mpc_av.bag.writer import BagWriter
    from av_foundation.msg_math import split_ns
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message
    with BagWriter(src, chunk_size=4000) as w:
        w.add_topic("/vehicle/state", "nav_msgs/msg/Odometry", [QosProfile()])
        for k in range(N):
            o = Odometry()
            o.header.stamp.sec, o.header.stamp.nanosec = split_ns(10**9 + k * 10**7)
            o.pose.pose.position.x = float(k)
            w.write("/vehicle/state", 10**9 + k * 10**6, serialize_message(o))
    at, number, total = _damage_middle_chunk(src, tmp_path / "bad")
    rc, out, err = _play_cli(tmp_path / "bad", "--no-progress")
    assert rc != 0 and "Traceback" not in err, err
    line = err.strip().splitlines()[-1]
    assert len(err.strip().splitlines()) == 1, err
    assert f"damaged chunk {number} at byte {at}" in line and "--skip-damaged" in line
    assert "nothing published" in line
    # --skip-damaged: every message of the intact chunks goes out, in order
    from lpv_mpc_av.bag.mcapscan import scan_mcap
    scan = scan_mcap(next((tmp_path / "bad").glob("*.mcap")))
    kept = scan.message_count
    assert 0 < kept < N and len(scan.bad_chunks) == 1
    lis = _listen(tmp_path, "/vehicle/state", "--duration", 30, "--expect", kept)
    ply = _play(tmp_path, tmp_path / "bad", "--skip-damaged", "--rate", 4,
                "--wait-for-subscribers", 10)
    stats = last_json_with(lis, "/vehicle/state", timeout=40)
    assert ply.wait(timeout=30) == 0, ply.log_text()
    assert f"damaged chunk {number} at byte {at}" in ply.log_text()
    assert f"played {kept} messages" in ply.log_text()
    stamps = stats["/vehicle/state"]["stamps"]
    assert len(stamps) == kept and stamps == sorted(stamps)
