"""rclpy QoS profiles from the topic contract (:data:`av_foundation.ros.topics.OFFERED` and
:data:`~av_foundation.ros.topics.REQUESTED`): every node of the package builds its publishers and
subscriptions from here, so a topic's QoS is stated once."""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import QoSPolicyKind

from av_foundation.ros import topics as T

# the policies a user may override on the controller's subscriptions (ROS QoS overrides)
OVERRIDABLE = (QoSPolicyKind.HISTORY, QoSPolicyKind.DEPTH, QoSPolicyKind.RELIABILITY, QoSPolicyKind.DURABILITY)


def profile(q: T.Qos) -> QoSProfile:
    """A new rclpy profile for ``q`` (new each call: rclpy's QoS overriding writes into it)."""
    return QoSProfile(depth=q.depth, history=HistoryPolicy.KEEP_LAST,
                      reliability=ReliabilityPolicy.RELIABLE if q.reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if q.latched else DurabilityPolicy.VOLATILE)


def offered(topic: str) -> QoSProfile:
    """What the package's publisher of ``topic`` offers (a contract topic name, e.g. ``T.STATE``)."""
    return profile(T.OFFERED[topic])


def requested(topic: str) -> QoSProfile:
    """What the package's subscriber of ``topic`` requests."""
    return profile(T.REQUESTED[topic])
