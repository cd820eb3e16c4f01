"""SCHED_FIFO for a loop process, asked for by its realtime_priority parameter."""

import os

from rclpy.node import Node

from uwr_msgs_json.ros.parameters import declare_parameter

__all__ = ['REALTIME_PRIORITY', 'declare_realtime_priority', 'use_fifo_scheduling',
           'apply_realtime_priority']


#: The parameter by which a loop node asks for real-time scheduling (applied by run_node).
REALTIME_PRIORITY = 'realtime_priority'



def declare_realtime_priority(node: Node) -> None:
    """Declare realtime_priority: SCHED_FIFO for the whole process, as ros2_control offers."""
    declare_parameter(node, REALTIME_PRIORITY, 0,
                      'SCHED_FIFO priority of every thread of the process, DDS threads '
                      'included (1-99; 0: normal scheduling); needs root, CAP_SYS_NICE or an '
                      'rtprio limit, else a warning and normal scheduling', 0, 99,
                      read_only=True)



def use_fifo_scheduling(priority: int) -> int:
    """Put every thread of this process under SCHED_FIFO at priority (threads started later
    inherit it); the number of threads. PermissionError if the OS refuses."""
    tids = [int(tid) for tid in os.listdir('/proc/self/task')]
    for tid in tids:
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    return len(tids)



def apply_realtime_priority(node: Node) -> None:
    """SCHED_FIFO at the node's realtime_priority, if it declares one above 0 (a warning
    and normal scheduling where the OS refuses)."""
    if not node.has_parameter(REALTIME_PRIORITY):
        return
    priority = node.get_parameter(REALTIME_PRIORITY).value
    if priority == 0:
        return
    try:
        threads = use_fifo_scheduling(priority)
    except PermissionError:
        node.get_logger().warning(
            f'{REALTIME_PRIORITY} {priority}: SCHED_FIFO not permitted (needs root, '
            f'CAP_SYS_NICE or an rtprio limit in /etc/security/limits.conf); running with '
            f'normal scheduling')
        return
    node.get_logger().info(f'SCHED_FIFO priority {priority} for the {threads} threads of '
                           f'this process')
