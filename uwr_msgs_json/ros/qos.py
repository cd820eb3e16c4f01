"""rclpy QoS profiles of the contract topics, per role."""


from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from uwr_msgs_json.contract import QosSpec, TopicSpec

__all__ = ['ROLES', 'qos_profile']


ROLES = ('publisher', 'consumer', 'observer')



def qos_profile(spec, role: str = 'publisher') -> QoSProfile:
    """The rclpy QoSProfile of a contract QosSpec (or TopicSpec) for a role in ROLES."""
    if isinstance(spec, TopicSpec):
        spec = spec.qos
    assert isinstance(spec, QosSpec) and role in ROLES
    history = spec.transient_local and (role != 'consumer' or spec.consumer_history)
    depth = spec.consumer_depth if role == 'consumer' and spec.consumer_depth else spec.depth
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if spec.reliable
        else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if history else DurabilityPolicy.VOLATILE)
