"""A node's /diagnostics message."""

from typing import Dict

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

__all__ = ['LEVELS', 'diagnostic_array']


LEVELS = {'OK': DiagnosticStatus.OK, 'WARN': DiagnosticStatus.WARN,
          'ERROR': DiagnosticStatus.ERROR, 'STALE': DiagnosticStatus.STALE}



def diagnostic_array(node: Node, name: str, level: str, message: str,
                     values: Dict[str, object]) -> DiagnosticArray:
    """One DiagnosticStatus for this node, stamped with its clock.

    A SerializedNode's values also get `published <topic>`: messages it published so far
    (not counting this one).
    """
    status = DiagnosticStatus(level=LEVELS[level], name=name, message=message,
                              hardware_id=node.get_name())
    values = {**values, **{f'published {topic}': count
                           for topic, count in sorted(getattr(node, 'published', {}).items())}}
    status.values = [KeyValue(key=key, value=str(value)) for key, value in values.items()]
    array = DiagnosticArray()
    array.header.stamp = node.get_clock().now().to_msg()
    array.status = [status]
    return array
