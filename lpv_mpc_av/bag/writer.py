"""Write a rosbag2 bag directory: one MCAP file (profile ros2, zstd chunks) + metadata.yaml.

Messages are stored as the CDR bytes received, with ``log_time`` (receive time on the recorder's
clock, ns) and ``publish_time`` (the publisher's send time when known, else the log time), as
rosbag2 does. The file carries rosbag2's ``rosbag2`` metadata records: one when the bag is opened
and one at close, each ``{serialized_metadata: <bare BagMetadata mapping>}`` exactly as rosbag2's
MCAP plugin writes them (custom_data included, so the MCAP alone is a complete bag).
Chunks are closed by size and by age (``flush_interval_s``, the chunk duration, default 0.25 s)
and flushed to the OS, so that after a SIGKILL every completed chunk is still readable (``lpv-mpc bag repair`` then restores
metadata.yaml and the MCAP summary). :meth:`BagWriter.close` always finishes the file; use the
writer as a context manager or call close() in a ``finally``: unlike rosbags' Writer an
exception does not throw the recording away.
"""
from __future__ import annotations

import logging
import pathlib
import threading
import time
from dataclasses import dataclass

from . import metadata as md_mod
from .errors import BagError, BagExistsError, UnknownMessageTypeError
from .msgdefs import message_definition, normalize_type
from .qos import QosProfile, dump_profiles

log = logging.getLogger(__name__)

PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
DEFAULT_CHUNK_SIZE = 256 * 1024
METADATA_NAME = "rosbag2"                # rosbag2's MCAP metadata record ...
SERIALIZED_KEY = "serialized_metadata"   # ... and its only key
DEFAULT_FLUSH_INTERVAL_S = 0.25  # chunk duration: bounds what a SIGKILL loses


def _library() -> str:
    from importlib.metadata import PackageNotFoundError, version
    try:
        mv = version("mcap")
    except PackageNotFoundError:
        mv = "?"
    return f"lpv_mpc_av-bag; mcap-python {mv}"


def mcap_file_name(bag_dir) -> str:
    """rosbag2's file naming: ``<bag dir name>_0.mcap``."""
    return f"{pathlib.Path(bag_dir).resolve().name}_0.mcap"


@dataclass
class _Topic:
    info: md_mod.TopicInfo
    channel_id: int


class BagWriter:
    """A rosbag2/MCAP bag being written. Thread-safe; one file, no splitting."""

    def __init__(self, bag_dir, *, version: int = md_mod.DEFAULT_VERSION,
                 chunk_size: int = DEFAULT_CHUNK_SIZE,
                 flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
                 ros_distro: str = md_mod.DEFAULT_DISTRO, custom_data: dict | None = None,
                 overwrite: bool = False):
        from mcap.writer import CompressionType, Writer

        self.version = md_mod.check_version(version)
        self.bag_dir = pathlib.Path(bag_dir)
        if self.bag_dir.exists():
            if not self.bag_dir.is_dir():
                raise BagExistsError(f"{self.bag_dir} exists and is not a directory")
            if any(self.bag_dir.iterdir()):
                if not overwrite:
                    raise BagExistsError(f"bag directory {self.bag_dir} already exists and is not empty")
                for p in self.bag_dir.iterdir():
                    if p.is_file():
                        p.unlink()
        self.bag_dir.mkdir(parents=True, exist_ok=True)
        self.file_name = mcap_file_name(self.bag_dir)
        self.path = self.bag_dir / self.file_name
        self.ros_distro = ros_distro
        self.custom_data = dict(custom_data or {})
        self.flush_interval_s = float(flush_interval_s)
        self._lock = threading.RLock()
        self._stream = open(self.path, "wb")
        self._mcap = Writer(self._stream, chunk_size=int(chunk_size),
                            compression=CompressionType.ZSTD, enable_crcs=True,
                            enable_data_crcs=True)
        self._mcap.start(profile=PROFILE, library=_library())
        self._mcap.add_metadata(METADATA_NAME, {SERIALIZED_KEY: md_mod.to_serialized(md_mod.initial(
            self.version, self.file_name, ros_distro=ros_distro, custom_data=self.custom_data))})
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, _Topic] = {}
        self._start: int | None = None
        self._end: int | None = None
        self._last_flush = time.monotonic()
        self._closed = False
        self.metadata: md_mod.BagMetadata | None = None

    # --- topics --------------------------------------------------------------------------
    def add_topic(self, name: str, msgtype: str, offered_qos_profiles=(), *,
                  type_hash: str | None = None, msgdef: str | None = None) -> None:
        """Register a topic (MCAP schema + channel). ``msgdef`` defaults to the generated full
        definition; UnknownMessageTypeError when no definition is known for ``msgtype``."""
        msgtype = normalize_type(msgtype)
        profiles = [p if isinstance(p, QosProfile) else QosProfile.from_dict(p)
                    for p in offered_qos_profiles]
        if msgdef is None:
            msgdef, digest = message_definition(msgtype)
            if type_hash and str(type_hash) != digest:
                log.warning("type hash of %s from the publisher (%s) differs from the stored "
                            "definition's (%s); keeping the definition's", msgtype, type_hash, digest)
            type_hash = digest
        elif not msgdef.strip():
            raise UnknownMessageTypeError(f"empty message definition for {msgtype}", msgtype)
        with self._lock:
            self._check_open()
            if name in self._topics:
                old = self._topics[name].info
                if old.type != msgtype:
                    raise BagError(f"topic {name} already registered with type {old.type}, not {msgtype}")
                return
            schema_id = self._schemas.get(msgtype)
            if schema_id is None:
                schema_id = self._mcap.register_schema(msgtype, SCHEMA_ENCODING, msgdef.encode())
                self._schemas[msgtype] = schema_id
            channel_id = self._mcap.register_channel(
                name, MESSAGE_ENCODING, schema_id,
                {"offered_qos_profiles": dump_profiles(profiles, self.version),
                 "topic_type_hash": type_hash or ""})
            self._topics[name] = _Topic(md_mod.TopicInfo(name=name, type=msgtype,
                                                         offered_qos_profiles=profiles,
                                                         type_description_hash=type_hash or ""),
                                        channel_id)

    def has_topic(self, name: str) -> bool:
        return name in self._topics

    @property
    def topics(self) -> dict[str, md_mod.TopicInfo]:
        return {k: v.info for k, v in self._topics.items()}

    def counts(self) -> dict[str, int]:
        return {k: v.info.message_count for k, v in self._topics.items()}

    # --- messages ------------------------------------------------------------------------
    def set_custom_data(self, key: str, value: str) -> None:
        """A custom_data entry (stored in metadata.yaml and the MCAP's closing record)."""
        with self._lock:
            self._check_open()
            self.custom_data[str(key)] = str(value)

    def write(self, topic: str, log_time_ns: int, data, publish_time_ns: int | None = None) -> None:
        """Append one serialized message (bytes as received) stamped ``log_time_ns``;
        ``publish_time_ns``: the publisher's send time (default: the log time)."""
        t = int(log_time_ns)
        pt = t if not publish_time_ns or publish_time_ns < 0 else int(publish_time_ns)
        with self._lock:
            self._check_open()
            entry = self._topics.get(topic)
            if entry is None:
                raise BagError(f"topic {topic} was not added to the bag")
            self._mcap.add_message(entry.channel_id, log_time=t, data=bytes(data),
                                   publish_time=pt)
            entry.info.message_count += 1
            if self._start is None or t < self._start:
                self._start = t
            if self._end is None or t > self._end:
                self._end = t
            if time.monotonic() - self._last_flush >= self.flush_interval_s:
                self.flush()

    def maybe_flush(self) -> bool:
        """Close the open chunk if it is older than ``flush_interval_s``."""
        with self._lock:
            if not self._closed and time.monotonic() - self._last_flush >= self.flush_interval_s:
                self.flush()
                return True
        return False

    def flush(self) -> None:
        """Close the open chunk (if it has messages) and hand everything to the OS."""
        with self._lock:
            if self._closed:
                return
            self._mcap.flush()
            self._last_flush = time.monotonic()

    # --- end -----------------------------------------------------------------------------
    def close(self) -> md_mod.BagMetadata:
        """Finish the MCAP (last chunk, summary, footer) and write metadata.yaml."""
        with self._lock:
            if self._closed:
                return self.metadata
            self._closed = True
            try:
                self.metadata = md_mod.build(
                    self.version, self.file_name, [t.info for t in self._topics.values()],
                    self._start, self._end, ros_distro=self.ros_distro,
                    custom_data=self.custom_data)
                self._mcap.add_metadata(METADATA_NAME,
                                        {SERIALIZED_KEY: md_mod.to_serialized(self.metadata)})
                self._mcap.finish()
            finally:
                self._stream.close()
            md_mod.write(self.bag_dir, self.metadata)
            return self.metadata

    @property
    def closed(self) -> bool:
        return self._closed

    def _check_open(self):
        if self._closed:
            raise BagError(f"bag {self.bag_dir} is already closed")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
