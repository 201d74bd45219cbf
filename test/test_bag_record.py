"""Recorder with real processes over DDS on loopback: nothing lost, clean stops, SIGKILL+repair."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from lpv_mpc_av import procs
from lpv_mpc_av.bag import metadata as md_mod
from lpv_mpc_av.bag.mcapscan import scan_mcap
from lpv_mpc_av.bag.reader import load_run, read_bag
from lpv_mpc_av.bag.synthetic import command_values, odom_values
from lpv_mpc_av.bag.tools import validate_bag
from av_foundation.msg_math import wire_yaw

import domains
from test_bag_support import ROOT, last_json_with, start, udp_only_profile, udp_socket_lines, wait_for_text

pytestmark = pytest.mark.ros

RATE = 200.0


def _recorder(out, log_dir, *extra, name="recorder", profile=None, domain_id=None):
    p = start(name, "lpv_mpc_av.bag.recorder_node", "--output", out, *extra, log_dir=log_dir, profile=profile,
              domain_id=domain_id)
    assert wait_for_text(p, "recording to", 20), p.log_text()
    return p


def _publisher(log_dir, *extra, name="synthetic", profile=None, domain_id=None):
    return start(name, "lpv_mpc_av.bag.synthetic", *extra, log_dir=log_dir, profile=profile, domain_id=domain_id)


@pytest.mark.slow
def test_sixty_sim_seconds_at_200hz_nothing_lost(tmp_path):
    """12000 Odometry + 12000 /clock (+ the slow topics) over 60 s of sim time, 10x wall speed."""
    bag = tmp_path / "run"
    rec = _recorder(bag, tmp_path, "--use-sim-time")
    pub = _publisher(tmp_path, "--rate", RATE, "--sim-duration", 60, "--speed", 10, "--clock")
    try:
        assert wait_for_text(pub, "", 1)
        time.sleep(2.0)  # mid-run: both processes bind UDP on loopback only
        bad = procs.udp_sockets_outside_loopback([rec.pid, pub.pid])
        assert bad == [], bad
        mine = udp_socket_lines(rec.pid)
        assert mine and all(" 127.0.0.1:" in line for line in mine), mine
        published = last_json_with(pub, "published", timeout=60)["published"]
    finally:
        pub.stop()
        assert rec.stop() == 0, rec.log_text()
    log = rec.log_text()
    assert "bag closed" in log and "stopped by SIGINT" in log
    assert published["/vehicle/state"] == 12000 and published["/clock"] == 12000

    # rosbags AnyReader: every message published is there, values unchanged
    msgs = read_bag(bag)
    counts = {k: len(v) for k, v in msgs.items()}
    assert counts == published, (counts, published)
    for k_check, (t, m) in enumerate(msgs["/vehicle/state"]):
        k = round((m.header.stamp.sec + m.header.stamp.nanosec * 1e-9) * RATE)
        assert k == k_check  # in order, none missing
        if k % 997 == 0:
            v = odom_values(k, RATE)
            assert m.pose.pose.position.x == v["x"] and m.pose.pose.position.y == v["y"]
            assert m.twist.twist.linear.x == v["vx"] and m.twist.twist.angular.z == v["yaw_rate"]
    # log times are sim (node clock = /clock) times, never behind the message's own stamp
    run = load_run(bag)
    assert run.state.log_ns.max() <= 60 * 10**9 and np.all(np.diff(run.state.log_ns) >= 0)
    assert np.all(run.state.log_ns[1:] >= run.state.stamp_ns[1:])
    assert np.array_equal(run.state.yaw[:50], [wire_yaw(odom_values(k, RATE)["yaw"]) for k in range(50)])
    c = command_values(10, RATE)
    assert run.command.delta[1] == c["delta"] and run.command.a[1] == c["a"]
    assert run.diagnostic("step", "controller")[1][:3].tolist() == [0.0, 10.0, 20.0]
    assert len(run.full_path) == 50  # the latched path published before the recorder subscribed

    # mcap reader + mcap-ros2-support decoder, CRCs validated
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    n, xs = {}, []
    with open(bag / md_mod.read(bag).relative_file_paths[0], "rb") as f:
        for _s, ch, m, dec in make_reader(f, decoder_factories=[DecoderFactory()],
                                          validate_crcs=True).iter_decoded_messages():
            n[ch.topic] = n.get(ch.topic, 0) + 1
            if ch.topic == "/vehicle/state":
                xs.append(dec.pose.pose.position.x)
    assert n == published
    assert xs == [m.pose.pose.position.x for _, m in msgs["/vehicle/state"]]
    # CRC-validating pass + metadata consistency, through the CLI as a user would
    p = subprocess.run([sys.executable, "-m", "lpv_mpc_av.cli", "bag", "validate", str(bag),
                        "--contract"], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert p.returncode == 0, p.stderr
    assert f"{sum(published.values())} messages" in p.stdout
    # metadata.yaml QoS: what the publishers offered
    md = md_mod.read(bag)
    assert md.version == 9
    assert md.topic("/reference/full_path").offered_qos_profiles[0].latched
    assert md.topic("/vehicle/state").offered_qos_profiles[0].reliability == "reliable"


@pytest.mark.jazzy
def test_sigterm_closes_bag_with_metadata_v8_all_topics(tmp_path):
    bag = tmp_path / "v8"
    rec = _recorder(bag, tmp_path, "--metadata-version", "8", "--all")
    pub = _publisher(tmp_path, "--rate", RATE, "--sim-duration", 2, "--speed", 2, "--clock")
    published = last_json_with(pub, "published", timeout=60)["published"]
    os.kill(rec.pid, signal.SIGTERM)
    assert rec.wait(timeout=20) == 0, rec.log_text()
    pub.stop()
    assert "stopped by SIGTERM" in rec.log_text()
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 8
    tm = next(t for t in info["topics_with_message_count"]
              if t["topic_metadata"]["name"] == "/reference/full_path")["topic_metadata"]
    q = yaml.safe_load(tm["offered_qos_profiles"])  # v8: a string of integer-spelled policies
    assert q[0]["durability"] == 1 and q[0]["reliability"] == 1
    # --all: every topic the publisher offered, none of the ROS infrastructure topics
    assert validate_bag(bag).counts == published
    assert {k: len(v) for k, v in read_bag(bag).items()} == published


@pytest.mark.jazzy
def test_sigkill_keeps_completed_chunks_and_repair_restores(tmp_path):
    bag = tmp_path / "killed"
    # UDP only: the killed recorder (and the publisher stopped under it) leave no shared-memory
    # segments for the tests after them
    udp = udp_only_profile(tmp_path)
    rec = _recorder(bag, tmp_path, "--flush-interval", "0.25", profile=udp)
    pub = _publisher(tmp_path, "--rate", RATE, "--sim-duration", 8, "--speed", 1, "--no-full-path",
                     "--slow-every", 0, profile=udp)
    try:
        assert wait_for_text(rec, "recording /vehicle/state", 20), rec.log_text()
        time.sleep(2.5)
        os.kill(rec.pid, signal.SIGKILL)
        assert rec.wait(timeout=10) == -signal.SIGKILL
    finally:
        pub.stop()
        rec.stop()
    assert not (bag / "metadata.yaml").exists()
    mcap = next(bag.glob("*.mcap"))
    scan = scan_mcap(mcap)
    assert scan.chunks >= 3 and not scan.footer_seen and scan.problem
    assert scan.topic_counts()["/vehicle/state"] >= 200  # >= 1 s of data in completed chunks

    p = subprocess.run([sys.executable, "-m", "lpv_mpc_av.cli", "bag", "repair", str(bag)],
                       capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert p.returncode == 0, p.stderr
    assert "metadata.yaml (version 9) written" in p.stdout
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as r:
        conns = [c for c in r.connections if c.topic == "/vehicle/state"]
        xs = [r.deserialize(raw, c.msgtype).pose.pose.position.x
              for c, _t, raw in r.messages(connections=conns)]
    assert len(xs) == scan.topic_counts()["/vehicle/state"]
    assert xs == [odom_values(k, RATE)["x"] for k in range(len(xs))]  # a gap-free prefix
    assert validate_bag(bag).messages == md_mod.read(bag).message_count


@pytest.mark.jazzy
def test_topics_parameter_selects_what_is_recorded(tmp_path):
    """Only the selected topics, and of /vehicle/state every sample the recorder received, in
    order: the bag is a gap-free suffix of what was published. (A volatile reader that matches its
    writer after the writer matched it, which happens on a loaded machine, never receives the
    samples of that moment: DDS, not the recorder. The recorder's own log says how many it
    received.)"""
    bag = tmp_path / "some"
    # UDP only: twice in CI (after the SIGKILL test, in the same domain) these two never discovered
    # each other over the shared-memory transport; the selection is what this test is about
    # and a domain of its own: UDP-only, once more (Jazzy, loaded) they did not discover each other
    # in the session's domain, where the SIGKILL test's participant had died
    udp, dom = udp_only_profile(tmp_path), domains.domain(19)
    rec = _recorder(bag, tmp_path, "--topics", "/vehicle/state", "/reference/full_path",
                    "/not/published", profile=udp, domain_id=dom)
    go = tmp_path / "go"
    try:
        pub = _publisher(tmp_path, "--rate", RATE, "--sim-duration", 1, "--speed", 1, "--wait-topics", "/vehicle/state",
                         "--wait-subscribers", 120, "--start-file", str(go), profile=udp, domain_id=dom)
        # the publisher starts when the recorder has subscribed (its log says so), not when the
        # graph shows some /vehicle/state reader: the recorder must have found the publisher first
        assert wait_for_text(rec, "recording /vehicle/state", 120), ("the recorder never saw the publisher", rec.log_text())
        go.touch()
        info = last_json_with(pub, "published", timeout=120)
        assert info["acked"], "the recorder did not acknowledge every sample within the publisher's --ack-timeout"
        n_pub = info["published"]["/vehicle/state"]
        # acknowledged is not yet written: on a loaded machine the recorder may still be taking them
        # from its reader; wait (bounded) until its closed chunks hold every state or stop growing
        end, last, since = time.monotonic() + 60, -1, time.monotonic()
        while time.monotonic() < end:
            mcaps = list(bag.glob("*.mcap"))
            count = scan_mcap(mcaps[0]).topic_counts().get("/vehicle/state", 0) if mcaps else 0
            if count >= n_pub or (count > 0 and count == last and time.monotonic() - since > 3.0):
                break
            if count != last:
                last, since = count, time.monotonic()
            time.sleep(0.25)
    finally:  # stopped whatever happened above (a failed assertion once left the recorder running)
        code = rec.stop()
        if "pub" in locals():
            pub.stop()
    assert code == 0
    import re
    got = re.search(r"/vehicle/state: (\d+) received, (\d+) written", rec.log_text())
    assert got and got.group(1) == got.group(2), rec.log_text()
    n = int(got.group(1))
    md = md_mod.read(bag)
    assert md.counts() == {"/vehicle/state": n, "/reference/full_path": 1}
    assert n >= n_pub // 2, f"{n} of {n_pub} states received"
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as r:
        conns = [c for c in r.connections if c.topic == "/vehicle/state"]
        xs = [r.deserialize(raw, c.msgtype).pose.pose.position.x for c, _t, raw in r.messages(connections=conns)]
    assert xs == [odom_values(k, RATE)["x"] for k in range(n_pub - n, n_pub)]  # a gap-free suffix


@pytest.mark.jazzy
def test_latched_topics_published_before_the_recorder_are_recorded(tmp_path):
    """reference/path and vehicle/start (reliable + transient local) published before the
    recorder exists reach it; with --executor single the publisher's send time is stored."""
    pub = _publisher(tmp_path, "--rate", RATE, "--sim-duration", 0.5, "--speed", 1,
                     "--wait-subscribers", 0, "--wait-topics", "/none", "--linger", 30)
    try:
        assert wait_for_text(pub, '"finished"', 30), pub.log_text()
        published = next(d for d in reversed(pub.json_lines()) if "published" in d)["published"] \
            if wait_for_text(pub, '"published"', 30) else None
        bag = tmp_path / "late"
        rec = _recorder(bag, tmp_path, "--executor", "single")
        assert wait_for_text(rec, "recording /vehicle/start", 20), rec.log_text()
        t_end = time.monotonic() + 20
        while time.monotonic() < t_end and "recording /reference/path" not in rec.log_text():
            time.sleep(0.1)
        time.sleep(2.0)
        assert rec.stop() == 0, rec.log_text()
    finally:
        pub.stop()
    counts = md_mod.read(bag).counts()
    assert counts["/vehicle/start"] == 1 and counts["/reference/full_path"] == 1
    assert counts["/reference/path"] == published["/reference/path"] > 0
    assert "/vehicle/state" not in counts or counts["/vehicle/state"] == 0  # volatile: gone
    from mcap.reader import make_reader
    with open(bag / md_mod.read(bag).relative_file_paths[0], "rb") as f:
        times = [(m.log_time, m.publish_time) for _s, _c, m in make_reader(f).iter_messages()]
    assert times and all(0 < p < lt for lt, p in times)  # sent before it was received
    assert all(lt - p > 10**8 for lt, p in times)  # published long before the recorder started
