"""rosbag2-compatible MCAP bags for runs: write, record, play, read, repair, validate.

Offline parts (writer, reader, tools) need no ROS; the recorder and player nodes import rclpy.
"""
from .errors import (BagCorruptError, BagError, BagExistsError, BagNotFoundError,
                     BagTruncatedError, MetadataError, MissingTopicsError,
                     UnknownMessageTypeError)
from .qos import QosProfile
from av_foundation.ros.topics import DEFAULT_TOPICS, LATCHED, TOPIC_TYPES

__all__ = [
    "BagCorruptError", "BagError", "BagExistsError", "BagNotFoundError", "BagTruncatedError",
    "MetadataError", "MissingTopicsError", "UnknownMessageTypeError", "QosProfile",
    "DEFAULT_TOPICS", "LATCHED", "TOPIC_TYPES",
    "BagWriter", "read_bag", "load_run", "open_bag", "bag_info", "validate_bag", "repair_bag",
]


def __getattr__(name):  # lazy: keep `import lpv_mpc_av.bag` cheap
    if name == "BagWriter":
        from .writer import BagWriter
        return BagWriter
    if name in ("read_bag", "load_run", "open_bag"):
        from . import reader
        return getattr(reader, name)
    if name in ("bag_info", "validate_bag", "repair_bag"):
        from . import tools
        return getattr(tools, name)
    raise AttributeError(name)
