"""Offline bag tools behind ``lpv-mpc bag``: info, validate, repair. No ROS needed."""
from __future__ import annotations

import os
import pathlib
from dataclasses import dataclass, field

from . import metadata as md_mod
from .errors import (BagCorruptError, BagError, BagNotFoundError, BagTruncatedError,
                     MetadataError, MissingTopicsError, UnknownMessageTypeError)
from .mcapscan import McapScan, scan_mcap
from .qos import parse_profiles, profiles_version


def find_mcap(bag_dir) -> pathlib.Path:
    """The bag's MCAP file: from metadata.yaml if readable, else the only ``*.mcap`` file."""
    bag_dir = pathlib.Path(bag_dir)
    if not bag_dir.exists():
        raise BagNotFoundError(f"no bag at {bag_dir}")
    if bag_dir.is_file():
        if bag_dir.suffix == ".mcap":
            return bag_dir
        raise BagNotFoundError(f"{bag_dir} is not a bag directory")
    try:
        md = md_mod.read(bag_dir)
        files = [bag_dir / p for p in md.relative_file_paths]
        if len(files) == 1 and files[0].is_file():
            return files[0]
    except MetadataError:
        pass
    mcaps = sorted(bag_dir.glob("*.mcap"))
    if not mcaps:
        raise BagNotFoundError(f"{bag_dir} holds no .mcap file")
    if len(mcaps) > 1:
        raise BagError(f"{bag_dir} holds several .mcap files ({', '.join(p.name for p in mcaps)}); "
                       "split bags are not supported")
    return mcaps[0]


def topics_from_scan(scan: McapScan) -> list[md_mod.TopicInfo]:
    topics = []
    for cid, ch in sorted(scan.channels.items()):
        schema = scan.schemas.get(ch.schema_id)
        if schema is None or not schema.name:
            raise UnknownMessageTypeError(
                f"channel {ch.topic} has no schema: its message type is unknown", "")
        try:
            profiles = parse_profiles(ch.metadata.get("offered_qos_profiles", ""))
        except ValueError:
            profiles = []
        topics.append(md_mod.TopicInfo(name=ch.topic, type=schema.name,
                                       offered_qos_profiles=profiles,
                                       type_description_hash=ch.metadata.get("topic_type_hash", ""),
                                       serialization_format=ch.message_encoding,
                                       message_count=scan.counts.get(cid, 0)))
    return topics


def _distro(scan: McapScan, default: str) -> str:
    stored = scan.bag_metadata()
    if stored is not None and stored.ros_distro:
        return stored.ros_distro
    return scan.rosbag2_metadata().get("ROS_DISTRO", default)  # older writers' key


def guess_version(scan: McapScan) -> int:
    """The metadata version a scanned file was written for (from its QoS spelling)."""
    stored = scan.bag_metadata()
    if stored is not None and stored.version in md_mod.SUPPORTED_VERSIONS:
        return stored.version
    for ch in scan.channels.values():
        v = profiles_version(ch.metadata.get("offered_qos_profiles", ""))
        if v is not None:
            return v
    return md_mod.DEFAULT_VERSION


# --- info --------------------------------------------------------------------------------
@dataclass
class BagInfo:
    path: pathlib.Path
    mcap: pathlib.Path
    size: int
    version: int | None
    storage: str
    ros_distro: str
    message_count: int
    start_ns: int | None
    end_ns: int | None
    topics: list = field(default_factory=list)   # TopicInfo
    chunks: int = 0
    from_metadata: bool = True
    problem: str | None = None

    @property
    def duration_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    def format(self) -> str:
        lines = [f"Bag:            {self.path}",
                 f"File:           {self.mcap.name} ({self.size / 1024:.1f} KiB, {self.chunks} chunks)",
                 f"Storage:        {self.storage}   metadata version: {self.version or '-'}"
                 f"   ros_distro: {self.ros_distro or '-'}",
                 f"Duration:       {self.duration_s:.3f} s",
                 f"Start:          {self.start_ns if self.start_ns is not None else '-'} ns",
                 f"End:            {self.end_ns if self.end_ns is not None else '-'} ns",
                 f"Messages:       {self.message_count}"]
        if not self.from_metadata:
            lines.append("Note:           no usable metadata.yaml; figures scanned from the MCAP")
        if self.problem:
            lines.append(f"Problem:        {self.problem}")
        lines.append("Topics:")
        width = max([len(t.name) for t in self.topics] + [5])
        twidth = max([len(t.type) for t in self.topics] + [4])
        for t in self.topics:
            latched = any(p.latched for p in t.offered_qos_profiles)
            lines.append(f"  {t.name:<{width}}  {t.type:<{twidth}}  {t.message_count:>8}"
                         f"{'  (latched)' if latched else ''}")
        return "\n".join(lines)


def bag_info(bag_dir) -> BagInfo:
    """Topics, types, counts and duration. Uses metadata.yaml; scans the MCAP if it is missing."""
    bag_dir = pathlib.Path(bag_dir)
    mcap = find_mcap(bag_dir)
    scan = scan_mcap(mcap, validate_crcs=False, on_message=None)
    if not scan.profile and scan.problem:
        raise BagCorruptError(f"{mcap.name}: {scan.problem}", path=mcap)
    try:
        md = md_mod.read(bag_dir) if bag_dir.is_dir() else None
    except MetadataError:
        md = None
    problem = scan.problem if not scan.complete else None
    if md is not None:
        return BagInfo(path=bag_dir, mcap=mcap, size=scan.size, version=md.version,
                       storage=md.storage_identifier, ros_distro=md.ros_distro,
                       message_count=md.message_count,
                       start_ns=md.starting_time_ns if md.message_count else None,
                       end_ns=md.end_time_ns if md.message_count else None,
                       topics=md.topics, chunks=scan.chunks, problem=problem)
    return BagInfo(path=bag_dir, mcap=mcap, size=scan.size, version=None, storage="mcap",
                   ros_distro=_distro(scan, ""),
                   message_count=scan.message_count, start_ns=scan.start_ns, end_ns=scan.end_ns,
                   topics=topics_from_scan(scan), chunks=scan.chunks, from_metadata=False,
                   problem=problem)


# --- validate ----------------------------------------------------------------------------
@dataclass
class ValidationReport:
    path: pathlib.Path
    messages: int
    chunks: int
    counts: dict
    decoded: int

    def format(self) -> str:
        return (f"OK {self.path}: {self.messages} messages in {self.chunks} chunks, CRCs valid, "
                f"{self.decoded} messages decoded, metadata.yaml consistent")


def validate_bag(bag_dir, *, expect_topics=(), decode: bool = True) -> ValidationReport:
    """CRC-validating pass over every record and chunk, plus consistency of metadata.yaml
    with the MCAP, expected topics present, and (``decode``) every message deserialised.
    Raises a BagError subclass naming the first problem."""
    bag_dir = pathlib.Path(bag_dir)
    mcap = find_mcap(bag_dir)
    md = md_mod.read(bag_dir)
    decoders = {}
    decoded = [0]
    scan = McapScan(path=mcap)

    def on_message(channel, message):
        if not decode:
            return
        fn = decoders.get(channel.id)
        if fn is None:
            fn = decoders[channel.id] = _decoder_for(scan, channel)
        try:
            fn(message.data)
        except Exception as exc:  # noqa: BLE001 - any CDR failure is corruption
            raise BagCorruptError(f"{mcap.name}: message on {channel.topic} at log time "
                                  f"{message.log_time} does not decode as "
                                  f"{_schema_name(scan, channel)} ({exc})", path=mcap) from None
        decoded[0] += 1

    scan_mcap(mcap, validate_crcs=True, strict=True, on_message=on_message, into=scan)
    if scan.profile != "ros2":
        raise BagCorruptError(f"{mcap.name}: MCAP profile is {scan.profile!r}, not 'ros2'", path=mcap)
    _independent_crc_pass(mcap)
    # metadata.yaml against the file
    counts = scan.topic_counts()
    md_counts = md.counts()
    if md_mod.STORAGE_ID != md.storage_identifier:
        raise MetadataError(f"metadata.yaml storage_identifier is {md.storage_identifier!r}, not 'mcap'")
    if md.relative_file_paths != [mcap.name]:
        raise MetadataError(f"metadata.yaml lists files {md.relative_file_paths}, bag holds {mcap.name}")
    if md_counts != counts:
        diff = sorted(set(md_counts.items()) ^ set(counts.items()))
        raise MetadataError(f"metadata.yaml message counts disagree with the MCAP ({diff[:4]}); "
                            "run `lpv-mpc bag repair`")
    if md.message_count != scan.message_count:
        raise MetadataError(f"metadata.yaml message_count {md.message_count} != "
                            f"{scan.message_count} messages in the MCAP")
    if scan.message_count and (md.starting_time_ns != scan.start_ns or md.end_time_ns != scan.end_ns):
        raise MetadataError("metadata.yaml starting_time/duration disagree with the MCAP's messages")
    missing = [t for t in expect_topics if t not in counts]
    if missing:
        raise MissingTopicsError(f"bag {bag_dir} lacks expected topics: {', '.join(missing)}", missing)
    return ValidationReport(path=bag_dir, messages=scan.message_count, chunks=scan.chunks,
                            counts=counts, decoded=decoded[0])


def expected_contract(bag_dir, mode: str = "auto", namespace: str | None = None) -> list[str]:
    """The contract topics a bag of ``mode`` (auto: detected) must hold, in its namespace."""
    from . import contract as C
    md = md_mod.read(bag_dir)
    names = [t.name for t in md.topics]
    if mode == "auto":
        mode = C.detect_mode(names, md.custom_data)
    ns = C.find_namespace(names) if namespace is None else namespace
    return C.contract_topics(mode, ns)


def _schema_name(scan, channel) -> str:
    s = scan.schemas.get(channel.schema_id) if scan else None
    return s.name if s else "?"


def _decoder_for(scan, channel):
    """A CDR decoder for the channel's schema (rosbags typestore from the schema text)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    schema = scan.schemas.get(channel.schema_id)
    if schema is None or not schema.name:
        raise UnknownMessageTypeError(f"channel {channel.topic} has no schema: unknown message type")
    if channel.message_encoding != "cdr":
        raise BagCorruptError(f"channel {channel.topic} has message encoding "
                              f"{channel.message_encoding!r}, not 'cdr'")
    store = get_typestore(Stores.EMPTY)
    text = schema.data.decode("utf-8", errors="replace")
    if schema.encoding != "ros2msg" or not text.strip():
        from .msgdefs import message_definition
        text, _ = message_definition(schema.name)
    try:
        store.register(get_types_from_msg(text, schema.name))
    except Exception as exc:  # noqa: BLE001
        raise UnknownMessageTypeError(f"schema of {schema.name} on {channel.topic} does not parse "
                                      f"({exc})", schema.name) from None
    return lambda data: store.deserialize_cdr(data, schema.name)


def _independent_crc_pass(mcap: pathlib.Path) -> None:
    """Second opinion: the mcap library's own CRC-validating stream reader."""
    from mcap.exceptions import McapError
    from mcap.stream_reader import CRCValidationError, StreamReader
    try:
        with open(mcap, "rb") as f:
            for _ in StreamReader(f, validate_crcs=True).records:
                pass
    except CRCValidationError as exc:
        raise BagCorruptError(f"{mcap.name}: {exc}", path=mcap) from None
    except (McapError, ValueError, EOFError) as exc:
        raise BagCorruptError(f"{mcap.name}: mcap reader failed: {exc or type(exc).__name__}",
                              path=mcap) from None


# --- repair ------------------------------------------------------------------------------
@dataclass
class RepairReport:
    path: pathlib.Path
    mcap: pathlib.Path
    messages: int
    counts: dict
    version: int
    rewrote_mcap: bool
    problem: str | None
    skipped_chunks: int
    original: pathlib.Path | None

    def format(self) -> str:
        lines = [f"repaired {self.path}: metadata.yaml (version {self.version}) written, "
                 f"{self.messages} messages on {len(self.counts)} topics"]
        if self.problem:
            lines.append(f"  the MCAP was damaged: {self.problem}")
        if self.skipped_chunks:
            lines.append(f"  skipped {self.skipped_chunks} damaged chunks")
        if self.rewrote_mcap:
            lines.append(f"  rewrote {self.mcap.name} with a summary and footer"
                         + (f" (original kept as {self.original.name})" if self.original else ""))
        return "\n".join(lines)


def repair_bag(bag_dir, *, version: int | None = None, rewrite: str = "auto",
               keep_original: bool = True) -> RepairReport:
    """Rebuild metadata.yaml from the MCAP: every message of every intact chunk, also after
    damage in the middle of the file (the scan resynchronises) and after a SIGKILL.

    ``rewrite``: ``auto`` rewrites the MCAP when it has no footer/summary or had damage (so that
    summary-based readers such as rosbags and rosbag2 open it), ``always`` / ``never`` force
    the choice. The damaged original is kept as ``<name>.mcap.orig`` unless ``keep_original``
    is False. custom_data (scenario, controller parameters) is kept: from metadata.yaml when it
    is readable, else from the MCAP's last rosbag2 metadata record.
    """
    if rewrite not in ("auto", "always", "never"):
        raise ValueError("rewrite must be auto, always or never")
    bag_dir = pathlib.Path(bag_dir)
    if not bag_dir.is_dir():
        raise BagNotFoundError(f"no bag directory at {bag_dir}")
    mcap = find_mcap(bag_dir)
    scan = scan_mcap(mcap, validate_crcs=True, strict=False)
    if not scan.profile and not scan.message_count:
        raise BagCorruptError(f"{mcap.name}: {scan.problem or 'no MCAP header'}; nothing to recover",
                              path=mcap)
    version = md_mod.check_version(version if version is not None else guess_version(scan))
    distro = _distro(scan, md_mod.DEFAULT_DISTRO)
    custom = _custom_data(bag_dir, scan)
    do_rewrite = rewrite == "always" or (rewrite == "auto" and not scan.complete)
    topics = topics_from_scan(scan)
    md = md_mod.build(version, mcap.name, topics, scan.start_ns, scan.end_ns, ros_distro=distro,
                      custom_data=custom)
    original = None
    if do_rewrite:
        original = _rewrite_mcap(mcap, scan, md, keep_original=keep_original)
        check = scan_mcap(mcap, validate_crcs=True, strict=True)
        if check.message_count != md.message_count:  # cannot happen: say so loudly if it does
            raise BagCorruptError(f"{mcap.name}: the rewritten file holds {check.message_count} "
                                  f"messages, not {md.message_count}", path=mcap)
    md_mod.write(bag_dir, md)
    return RepairReport(path=bag_dir, mcap=mcap, messages=md.message_count,
                        counts=md.counts(), version=version, rewrote_mcap=do_rewrite,
                        problem=scan.problem, skipped_chunks=len(scan.bad_chunks),
                        original=original)


def _custom_data(bag_dir: pathlib.Path, scan: McapScan) -> dict | None:
    try:
        md = md_mod.read(bag_dir)
        if md.custom_data:
            return dict(md.custom_data)
    except MetadataError:
        pass
    stored = scan.bag_metadata()
    return dict(stored.custom_data) if stored is not None and stored.custom_data else None


def update_custom_data(bag_dir, entries: dict) -> md_mod.BagMetadata:
    """Add ``entries`` to the bag's custom_data, in metadata.yaml and in the MCAP (whose closing
    rosbag2 record is rewritten, so the MCAP alone still carries them). The bag must be intact."""
    bag_dir = pathlib.Path(bag_dir)
    md = md_mod.read(bag_dir)
    md.custom_data = {**(md.custom_data or {}), **{str(k): str(v) for k, v in entries.items()}}
    mcap = find_mcap(bag_dir)
    scan = scan_mcap(mcap, validate_crcs=True, strict=False)
    if not scan.complete:
        raise BagCorruptError(f"{mcap.name}: {scan.problem or 'incomplete'}; run "
                              f"`lpv-mpc bag repair {bag_dir}` first", path=mcap)
    _rewrite_mcap(mcap, scan, md, keep_original=False)
    md_mod.write(bag_dir, md)
    return md


def _rewrite_mcap(mcap: pathlib.Path, scan: McapScan, md: md_mod.BagMetadata,
                  keep_original: bool) -> pathlib.Path | None:
    """Copy every readable message into a fresh, finished MCAP (same schemas, channels, log and
    publish times), with rosbag2's opening and closing metadata records (``md``)."""
    from mcap.writer import CompressionType, Writer

    from .writer import DEFAULT_CHUNK_SIZE, METADATA_NAME, SERIALIZED_KEY

    tmp = mcap.with_name(mcap.name + ".tmp")
    ids: dict[int, int] = {}
    schema_ids: dict[int, int] = {}
    with open(tmp, "wb") as out:
        # chunks of about the original size (the recorder closes them by time)
        size = scan.chunk_bytes // scan.chunks if scan.chunks else DEFAULT_CHUNK_SIZE
        w = Writer(out, chunk_size=max(1024, min(size, DEFAULT_CHUNK_SIZE)), compression=CompressionType.ZSTD,
                   enable_crcs=True, enable_data_crcs=True)
        w.start(profile=scan.profile or "ros2", library=scan.library or "lpv_mpc_av-bag repair")
        first = md_mod.initial(md.version, md.relative_file_paths[0], ros_distro=md.ros_distro,
                               custom_data=md.custom_data)
        w.add_metadata(METADATA_NAME, {SERIALIZED_KEY: md_mod.to_serialized(first)})

        def channel_id(ch):
            if ch.id not in ids:
                sid = 0
                if ch.schema_id and ch.schema_id in scan.schemas:
                    if ch.schema_id not in schema_ids:
                        s = scan.schemas[ch.schema_id]
                        schema_ids[ch.schema_id] = w.register_schema(s.name, s.encoding, s.data)
                    sid = schema_ids[ch.schema_id]
                ids[ch.id] = w.register_channel(ch.topic, ch.message_encoding, sid, dict(ch.metadata))
            return ids[ch.id]

        for cid in sorted(scan.channels):
            channel_id(scan.channels[cid])
        scan_mcap(mcap, validate_crcs=True, strict=False,
                  on_message=lambda ch, m: w.add_message(channel_id(ch), m.log_time, m.data,
                                                         m.publish_time, m.sequence))
        w.add_metadata(METADATA_NAME, {SERIALIZED_KEY: md_mod.to_serialized(md)})
        w.finish()
        out.flush()
        os.fsync(out.fileno())
    original = None
    if keep_original:
        original = mcap.with_name(mcap.name + ".orig")
        os.replace(mcap, original)
    os.replace(tmp, mcap)
    return original


__all__ = ["BagInfo", "RepairReport", "ValidationReport", "bag_info", "find_mcap",
           "repair_bag", "validate_bag", "BagTruncatedError"]
