"""The uwr topic contract: names, types, QoS, units, codecs and JSON schemas (no rclpy)."""

from uwr_msgs_json.contract import TOPICS, QosSpec, TopicSpec
from uwr_msgs_json.errors import ContractError

__all__ = ['TOPICS', 'ContractError', 'QosSpec', 'TopicSpec']
