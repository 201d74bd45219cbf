"""rosbag2 ``metadata.yaml``: build, write atomically, read back.

Layout and key order follow rosbag2's own writer (rosbag2_storage/yaml.hpp): version,
storage_identifier, duration, starting_time, message_count, topics_with_message_count,
compression_format, compression_mode, relative_file_paths, files, custom_data, ros_distro.
Version 9 stores offered_qos_profiles as a YAML sequence of name-spelled policies; version 8
(readable by Humble/Iron) as a YAML string of integer-spelled policies.
"""
from __future__ import annotations

import os
import pathlib
from dataclasses import dataclass, field

import yaml

from .errors import MetadataError
from .qos import QosProfile, dump_profiles, parse_profiles, yaml_dump

METADATA_FILE = "metadata.yaml"
SUPPORTED_VERSIONS = (8, 9)
DEFAULT_VERSION = 9
STORAGE_ID = "mcap"
NO_MESSAGES_START = 2**63 - 1  # rosbag2's starting_time of a bag without messages
DEFAULT_DISTRO = "kilted"


@dataclass
class TopicInfo:
    name: str
    type: str
    offered_qos_profiles: list[QosProfile] = field(default_factory=list)
    type_description_hash: str = ""
    serialization_format: str = "cdr"
    message_count: int = 0


@dataclass
class BagMetadata:
    version: int
    topics: list[TopicInfo]
    relative_file_paths: list[str]
    starting_time_ns: int
    duration_ns: int
    message_count: int
    storage_identifier: str = STORAGE_ID
    compression_format: str = ""
    compression_mode: str = ""
    custom_data: dict | None = None
    ros_distro: str = DEFAULT_DISTRO

    @property
    def end_time_ns(self) -> int:
        return self.starting_time_ns + self.duration_ns if self.message_count else 0

    def topic(self, name: str) -> TopicInfo | None:
        return next((t for t in self.topics if t.name == name), None)

    def counts(self) -> dict[str, int]:
        return {t.name: t.message_count for t in self.topics}


def check_version(version: int) -> int:
    version = int(version)
    if version not in SUPPORTED_VERSIONS:
        raise MetadataError(f"unsupported metadata version {version} (choose 8 or 9)")
    return version


def build(version: int, file_name: str, topics: list[TopicInfo], start_ns: int | None,
          end_ns: int | None, *, ros_distro: str = DEFAULT_DISTRO,
          custom_data: dict | None = None) -> BagMetadata:
    count = sum(t.message_count for t in topics)
    if count == 0 or start_ns is None:
        start, duration = NO_MESSAGES_START, 0
    else:
        start, duration = int(start_ns), max(0, int(end_ns) - int(start_ns))
    return BagMetadata(version=check_version(version), topics=list(topics),
                       relative_file_paths=[file_name], starting_time_ns=start,
                       duration_ns=duration, message_count=count, ros_distro=ros_distro,
                       custom_data=custom_data or None)


def to_yaml(md: BagMetadata) -> str:
    """metadata.yaml: the bag information under ``rosbag2_bagfile_information``."""
    return yaml_dump({"rosbag2_bagfile_information": to_mapping(md)})


def to_serialized(md: BagMetadata) -> str:
    """The MCAP ``rosbag2`` metadata record's ``serialized_metadata``: the bare mapping, as
    rosbag2's MCAP plugin writes it (``YAML::Dump(convert<BagMetadata>::encode(md))``) and
    decodes it on reading (a wrapped mapping fails there: ``invalid node; first invalid key:
    "version"``)."""
    return yaml_dump(to_mapping(md))


def initial(version: int, file_name: str, *, ros_distro: str = DEFAULT_DISTRO,
            custom_data: dict | None = None) -> BagMetadata:
    """What rosbag2's SequentialWriter stores when it opens a bag: no topics, no messages,
    starting_time = the largest time point."""
    return build(version, file_name, [], None, None, ros_distro=ros_distro,
                 custom_data=custom_data)


def to_mapping(md: BagMetadata) -> dict:
    v = md.version

    def qos(t: TopicInfo):
        return [p.to_dict(v) for p in t.offered_qos_profiles] if v >= 9 \
            else dump_profiles(t.offered_qos_profiles, v)

    info = {
        "version": v,
        "storage_identifier": md.storage_identifier,
        "duration": {"nanoseconds": md.duration_ns},
        "starting_time": {"nanoseconds_since_epoch": md.starting_time_ns},
        "message_count": md.message_count,
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.type,
                                "serialization_format": t.serialization_format,
                                "offered_qos_profiles": qos(t),
                                "type_description_hash": t.type_description_hash},
             "message_count": t.message_count}
            for t in md.topics],
        "compression_format": md.compression_format,
        "compression_mode": md.compression_mode,
        "relative_file_paths": list(md.relative_file_paths),
        "files": [{"path": p,
                   "starting_time": {"nanoseconds_since_epoch": md.starting_time_ns},
                   "duration": {"nanoseconds": md.duration_ns},
                   "message_count": md.message_count}
                  for p in md.relative_file_paths],
        "custom_data": {str(k): str(val) for k, val in md.custom_data.items()} if md.custom_data else None,
        "ros_distro": md.ros_distro,
    }
    return info


def write(bag_dir, md: BagMetadata) -> pathlib.Path:
    """Write ``metadata.yaml`` atomically (temp file, fsync, rename)."""
    path = pathlib.Path(bag_dir) / METADATA_FILE
    tmp = path.with_name(METADATA_FILE + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(to_yaml(md))
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def read(bag_dir) -> BagMetadata:
    """Parse ``metadata.yaml``; MetadataError naming the problem if it is missing or broken."""
    path = pathlib.Path(bag_dir) / METADATA_FILE
    if not path.is_file():
        raise MetadataError(f"{path} is missing (run `lpv-mpc bag repair {bag_dir}`)")
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise MetadataError(f"{path} is not valid YAML ({first}); run `lpv-mpc bag repair`") from None
    try:
        return from_mapping(doc["rosbag2_bagfile_information"])
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise MetadataError(f"{path} is not rosbag2 metadata (bad or missing field {exc}); "
                            "run `lpv-mpc bag repair`") from None


def from_serialized(text: str) -> BagMetadata:
    """Parse an MCAP record's ``serialized_metadata`` (bare mapping; a wrapped one, as written
    by earlier versions of this package, is accepted too). MetadataError if it is not one."""
    try:
        doc = yaml.safe_load(text)
        if isinstance(doc, dict) and "rosbag2_bagfile_information" in doc:
            doc = doc["rosbag2_bagfile_information"]
        return from_mapping(doc)
    except (yaml.YAMLError, KeyError, TypeError, ValueError, AttributeError) as exc:
        first = (str(exc).splitlines() or [type(exc).__name__])[0]
        raise MetadataError(f"serialized_metadata in the MCAP is not rosbag2 metadata ({first})") from None


def from_mapping(info) -> BagMetadata:
    """A BagMetadata from the parsed mapping (KeyError/TypeError/ValueError when malformed)."""
    if not isinstance(info, dict):
        raise TypeError("not a mapping")
    version = int(info["version"])
    topics = []
    for item in info.get("topics_with_message_count") or []:
        tm = item["topic_metadata"]
        try:
            profiles = parse_profiles(tm.get("offered_qos_profiles", ""))
        except ValueError:
            profiles = []
        topics.append(TopicInfo(name=str(tm["name"]), type=str(tm["type"]),
                                offered_qos_profiles=profiles,
                                type_description_hash=str(tm.get("type_description_hash") or ""),
                                serialization_format=str(tm.get("serialization_format") or "cdr"),
                                message_count=int(item.get("message_count", 0))))
    return BagMetadata(
        version=version, topics=topics,
        relative_file_paths=[str(p) for p in info["relative_file_paths"]],
        starting_time_ns=int(info["starting_time"]["nanoseconds_since_epoch"]),
        duration_ns=int(info["duration"]["nanoseconds"]),
        message_count=int(info["message_count"]),
        storage_identifier=str(info.get("storage_identifier", "")),
        compression_format=str(info.get("compression_format") or ""),
        compression_mode=str(info.get("compression_mode") or ""),
        custom_data=_custom(info.get("custom_data")),
        ros_distro=str(info.get("ros_distro") or ""))


def _custom(data) -> dict | None:
    if not data:
        return None
    if not isinstance(data, dict):
        raise TypeError("custom_data is not a mapping")
    return {str(k): "" if v is None else str(v) for k, v in data.items()}
