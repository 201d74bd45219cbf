"""Repair keeps every recoverable message: bags corrupted at many offsets (hypothesis + fixed
cases) are compared with what their intact chunks hold; custom_data survives repair; every
reader/repair entry point given outside bytes either succeeds or raises a one-line BagError."""
from __future__ import annotations

import random
import shutil
import struct
import tempfile
from collections import Counter
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lpv_mpc_av.bag import BagCorruptError, BagError
from lpv_mpc_av.bag import metadata as md_mod
from lpv_mpc_av.bag.mcapscan import _read_chunk, scan_mcap
from lpv_mpc_av.bag.qos import QosProfile
from lpv_mpc_av.bag.tools import bag_info, repair_bag, update_custom_data, validate_bag
from lpv_mpc_av.bag.writer import BagWriter

TOPICS = ("/a", "/b", "/c")
N = 2400
CUSTOM = {"lpv_mpc_av.scenario": "parabola", "lpv_mpc_av.controller_params": "ts: 0.05\nq: [1, 2]\n"}
SETTINGS = settings(max_examples=40, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])


def _cdr_string(text: str) -> bytes:
    raw = text.encode() + b"\x00"
    return b"\x00\x01\x00\x00" + struct.pack("<I", len(raw)) + raw


def _write_source(d: Path) -> None:
    rnd = random.Random(7)
    with BagWriter(d, chunk_size=3000, custom_data=None) as w:
        for t in TOPICS:
            w.add_topic(t, "std_msgs/msg/String", [QosProfile()])
        for k in range(N):
            text = f"{k}:" + "".join(rnd.choice("abcdefghij0123456789") for _ in range(rnd.randint(5, 60)))
            w.write(TOPICS[k % 3], 1_700_000_000 * 10**9 + 1_000_000 * k, _cdr_string(text),
                    publish_time_ns=1_700_000_000 * 10**9 + 1_000_000 * k - 1000)
    update_custom_data(d, CUSTOM)


def _messages(mcap: Path) -> Counter:
    out: Counter = Counter()
    scan_mcap(mcap, strict=True, on_message=lambda ch, m: out.update(
        [(ch.topic, m.log_time, m.publish_time, bytes(m.data))]))
    return out


def _chunk_contents(mcap: Path) -> list[tuple[int, int, Counter]]:
    """(start, end, messages) of every chunk of an intact file, from its summary's index."""
    from mcap.reader import make_reader
    data = mcap.read_bytes()
    with open(mcap, "rb") as f:
        summary = make_reader(f).get_summary()
    topics = {c.id: c.topic for c in summary.channels.values()}
    out = []
    for ci in summary.chunk_indexes:
        ch = _read_chunk(data, ci.chunk_start_offset, len(data), True, None)
        msgs = Counter((topics[r.channel_id], r.log_time, r.publish_time, bytes(r.data))
                       for op, r in ch.records if op == 0x05)
        out.append((ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length, msgs))
    return out


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    d = tmp_path_factory.mktemp("repair") / "src"
    _write_source(d)
    mcap = next(d.glob("*.mcap"))
    chunks = _chunk_contents(mcap)
    assert len(chunks) >= 30
    return _Source((d, mcap.read_bytes(), chunks, _messages(mcap)))


class _Source(tuple):
    def __repr__(self):  # keep hypothesis' reports short
        return f"<source bag {self[0]}>"


def _repair_damaged(source, damage) -> tuple[Counter, tuple[int, int], object]:
    """Apply ``damage(data) -> (data, (lo, hi))`` to a copy, repair it; (recovered, range, report)."""
    d, data, _chunks, _all = source
    work = Path(tempfile.mkdtemp(prefix="repair-"))
    try:
        bag = work / "src"
        shutil.copytree(d, bag)
        mcap = next(bag.glob("*.mcap"))
        bad, where = damage(bytearray(data))
        mcap.write_bytes(bytes(bad))
        (bag / "metadata.yaml").unlink()
        try:
            rep = repair_bag(bag)
        except BagCorruptError as exc:
            assert "nothing to recover" in str(exc)
            return Counter(), where, None
        got = _messages(mcap)
        md = md_mod.read(bag)
        assert md.message_count == sum(got.values()) == rep.messages
        return got, where, md
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _check(source, got: Counter, where: tuple[int, int]) -> None:
    _d, _data, chunks, everything = source
    lo, hi = where
    assert not got - everything, "repair produced messages that were never recorded"
    for start, end, msgs in chunks:
        if end <= lo or start >= hi:  # the chunk's bytes are untouched
            missing = msgs - got
            assert not missing, f"lost {sum(missing.values())} messages of the intact chunk at {start}"


def _flip(offset: int, mask: int):
    def damage(data):
        i = offset % len(data)
        data[i] ^= mask
        return data, (i, i + 1)
    return damage


def _overwrite(offset: int, junk: bytes):
    def damage(data):
        i = offset % len(data)
        data[i:i + len(junk)] = junk
        return data, (i, i + len(junk))
    return damage


def _truncate(offset: int):
    def damage(data):
        i = 8 + offset % (len(data) - 8)
        return data[:i], (i, len(data))
    return damage


@SETTINGS
@given(offset=st.integers(min_value=0, max_value=10**9), mask=st.integers(min_value=1, max_value=255))
def test_one_flipped_byte_anywhere_loses_no_intact_chunk(source, offset, mask):
    got, where, _md = _repair_damaged(source, _flip(offset, mask))
    _check(source, got, where)


@SETTINGS
@given(offset=st.integers(min_value=0, max_value=10**9), junk=st.binary(min_size=1, max_size=600))
def test_overwritten_range_loses_no_intact_chunk(source, offset, junk):
    got, where, _md = _repair_damaged(source, _overwrite(offset, junk))
    _check(source, got, where)


@SETTINGS
@given(offset=st.integers(min_value=0, max_value=10**9))
def test_truncation_anywhere_keeps_every_complete_chunk(source, offset):
    got, where, _md = _repair_damaged(source, _truncate(offset))
    _check(source, got, where)


def test_fixed_cases_recover_everything_outside_the_damage(source):
    _d, data, chunks, everything = source
    mid_start, mid_end, mid_msgs = chunks[len(chunks) // 2]
    # 1. a chunk's length field (the issue: 5,705 of 15,320 recovered): nothing is lost
    def length_field(buf):
        buf[mid_start + 1:mid_start + 9] = b"\xff" * 8
        return buf, (mid_start + 1, mid_start + 9)
    got, _, _ = _repair_damaged(source, length_field)
    assert got == everything
    # 2. the leading magic (the issue: 0 of 15,395): nothing is lost
    got, _, md = _repair_damaged(source, _flip(0, 0x01))
    assert got == everything and md.custom_data == CUSTOM
    # 3. garbage over the middle chunk's data: exactly that chunk is lost
    got, where, _ = _repair_damaged(source, _overwrite(mid_start + 60, b"\x00" * 40))
    assert everything - got == mid_msgs
    # 4. the summary and footer gone (SIGKILL-like): everything in the data section is kept
    got, _, md = _repair_damaged(source, _truncate(chunks[-1][1] - 8 + 200))
    assert got == everything and md.custom_data == CUSTOM


def test_repair_of_a_healthy_bag_keeps_custom_data_and_the_rosbag2_records(tmp_path, source):
    d = tmp_path / "ok"
    shutil.copytree(source[0], d)
    before = md_mod.read(d)
    assert before.custom_data == CUSTOM
    rep = repair_bag(d, rewrite="always")
    after = md_mod.read(d)
    assert after.custom_data == CUSTOM and after.counts() == before.counts()
    # the MCAP alone carries them too: its closing rosbag2 record
    (d / "metadata.yaml").unlink()
    repair_bag(d)
    assert md_mod.read(d).custom_data == CUSTOM
    scan = scan_mcap(rep.mcap)
    assert scan.bag_metadata().custom_data == CUSTOM
    assert [list(r) for r in scan.rosbag2_records()] == [["serialized_metadata"]] * 2
    assert validate_bag(d).messages == N


# --- outside bytes: a valid result or one clear BagError, nothing else ------------------------
def _bag_from(tmp: Path, mcap_bytes: bytes, metadata: str | None = None) -> Path:
    d = tmp / "bag"
    d.mkdir()
    (d / "bag_0.mcap").write_bytes(mcap_bytes)
    if metadata is not None:
        (d / "metadata.yaml").write_text(metadata)
    return d


def _entry_points(d: Path):
    from lpv_mpc_av.bag.player_node import open_source
    from lpv_mpc_av.bag.reader import load_run, read_bag
    from lpv_mpc_av.bag.tools import expected_contract

    def play_source(skip):
        src = open_source(d, skip)
        src.close()
    from lpv_mpc_av.bag.replay_check import recorded_commands, replay_schedule
    from av_foundation.params import config_path, load_ros_params
    params = dict(load_ros_params(config_path("controller.yaml"), "controller"))
    yield lambda: recorded_commands(d)
    yield lambda: replay_schedule(d, params)
    yield lambda: play_source(False)
    yield lambda: play_source(True)
    yield lambda: expected_contract(d)
    yield lambda: bag_info(d)
    yield lambda: validate_bag(d)
    yield lambda: read_bag(d)
    yield lambda: load_run(d, require=())
    yield lambda: scan_mcap(next(d.glob("*.mcap")))
    yield lambda: repair_bag(d)
    yield lambda: update_custom_data(d, {"k": "v"})


def _only_bag_errors(d: Path) -> None:
    for call in _entry_points(d):
        try:
            call()
        except BagError as exc:
            text = str(exc)
            assert text and "\n" not in text.strip(), repr(text)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(junk=st.binary(max_size=400))
def test_random_bytes_give_bag_errors_only(junk):
    with tempfile.TemporaryDirectory() as tmp:
        _only_bag_errors(_bag_from(Path(tmp), junk))
    with tempfile.TemporaryDirectory() as tmp:  # with the MCAP magic in front
        _only_bag_errors(_bag_from(Path(tmp), b"\x89MCAP0\r\n" + junk))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(offset=st.integers(min_value=0, max_value=10**9), junk=st.binary(min_size=1, max_size=64),
       cut=st.integers(min_value=0, max_value=10**9))
def test_damaged_real_bags_give_bag_errors_only(source, offset, junk, cut):
    _d, data, _chunks, _all = source
    buf = bytearray(data)
    i = offset % len(buf)
    buf[i:i + len(junk)] = junk
    buf = buf[:max(1, cut % (len(buf) + 1))]
    meta = (source[0] / "metadata.yaml").read_text()
    with tempfile.TemporaryDirectory() as tmp:
        _only_bag_errors(_bag_from(Path(tmp), bytes(buf), meta))


@settings(max_examples=60, deadline=None)
@given(text=st.text(max_size=300) | st.sampled_from([
    "rosbag2_bagfile_information: 3", "rosbag2_bagfile_information: {version: x}",
    "rosbag2_bagfile_information:\n  version: 9\n  relative_file_paths: 5\n", "- a\n- b", "{"]))
def test_random_metadata_yaml_gives_bag_errors_only(source, text):
    _d, data, _chunks, _all = source
    with tempfile.TemporaryDirectory() as tmp:
        d = _bag_from(Path(tmp), data, text)
        try:
            md_mod.read(d)
        except BagError as exc:
            assert "\n" not in str(exc).strip()
        _only_bag_errors(d)


def test_unchunked_file_resynchronises_on_the_next_message(tmp_path):
    """rosbag2's `fastwrite` preset writes no chunks: damage to one message record loses that
    message only."""
    from mcap.writer import Writer
    d = tmp_path / "flat"
    d.mkdir()
    mcap = d / "flat_0.mcap"
    with open(mcap, "wb") as f:
        w = Writer(f, use_chunking=False)
        w.start(profile="ros2", library="test")
        from lpv_mpc_av.bag.msgdefs import message_definition
        sid = w.register_schema("std_msgs/msg/String", "ros2msg",
                                message_definition("std_msgs/msg/String")[0].encode())
        cid = w.register_channel("/s", "cdr", sid, {"offered_qos_profiles": ""})
        offsets = []
        for k in range(200):
            offsets.append(f.tell())
            w.add_message(cid, 10 + k, _cdr_string(f"message {k}"), 10 + k)
        w.finish()
    data = bytearray(mcap.read_bytes())
    at = offsets[100]
    data[at + 1:at + 9] = b"\x00\x00\x00\x00\x00\x00\x00\x7f"  # its length field
    mcap.write_bytes(bytes(data))
    rep = repair_bag(d)
    got = _messages(mcap)
    assert rep.messages == 199 and sum(got.values()) == 199
    assert {m[1] for m in got} == {10 + k for k in range(200)} - {110}
