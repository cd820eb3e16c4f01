"""rclpy QoS profiles <-> the bag's QosProfile records (the recorder and player's only link)."""

from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

from uwr_bag.metadata import INFINITE_NS, QosProfile

__all__ = ['to_record', 'to_rclpy', 'recording_profile']

_POLICIES = {'history': HistoryPolicy, 'reliability': ReliabilityPolicy,
             'durability': DurabilityPolicy, 'liveliness': LivelinessPolicy}


def _name(policy) -> str:
    return policy.name.lower()


def _ns(duration) -> int:
    return min(INFINITE_NS, int(duration.nanoseconds))


def to_record(profile: QoSProfile) -> QosProfile:
    """An rclpy profile (as offered by a publisher in the graph) as a bag record."""
    return QosProfile(
        history=_name(profile.history), depth=int(profile.depth),
        reliability=_name(profile.reliability), durability=_name(profile.durability),
        deadline_ns=_ns(profile.deadline), lifespan_ns=_ns(profile.lifespan),
        liveliness=_name(profile.liveliness),
        liveliness_lease_duration_ns=_ns(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


def _duration(ns: int):
    return Duration() if ns >= INFINITE_NS else Duration(nanoseconds=ns)


def to_rclpy(record: QosProfile, depth: int = 1000) -> QoSProfile:
    """A publisher profile that offers what the recorded one offered (unknown -> default).

    History is keep-last with at least `depth` (graph-reported profiles carry no depth).
    """
    def policy(kind: str, value: str, default):
        try:
            chosen = _POLICIES[kind][value.upper()]
        except KeyError:
            return default
        return default if chosen.name in ('UNKNOWN', 'SYSTEM_DEFAULT', 'BEST_AVAILABLE') \
            else chosen
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=max(depth, record.depth),
        reliability=policy('reliability', record.reliability, ReliabilityPolicy.RELIABLE),
        durability=policy('durability', record.durability, DurabilityPolicy.VOLATILE),
        liveliness=policy('liveliness', record.liveliness, LivelinessPolicy.AUTOMATIC),
        deadline=_duration(record.deadline_ns), lifespan=_duration(record.lifespan_ns),
        liveliness_lease_duration=_duration(record.liveliness_lease_duration_ns))


def recording_profile(offered, depth: int) -> QoSProfile:
    """What a recorder asks for to match every offered profile, as rosbag2 does.

    Reliable only if every publisher is, transient_local only if every publisher is.
    """
    reliable = bool(offered) and all(p.reliability == ReliabilityPolicy.RELIABLE
                                     for p in offered)
    latched = bool(offered) and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                    for p in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
