"""config/fastdds.xml, the Fast DDS profile every uwr process gets: what it changes, seen
through real rclpy and a reader in another process."""

import os
import subprocess
import sys
import time
import xml.etree.ElementTree as ElementTree

from conftest import REPO, wait_for
import pytest
from rclpy.duration import Duration
from ros_helpers import RosContext, interrupt

pytestmark = pytest.mark.ros

PROFILE = os.path.join(REPO, 'config', 'fastdds.xml')
FAST_DDS_DEFAULT_HEARTBEAT_S = 3.0  # a writer's heartbeat period without the profile
READER = """
import rclpy
from rclpy.executors import SingleThreadedExecutor
from uwr_msgs_json import contract
from uwr_msgs_json.ros.qos import qos_profile
from uwr_msgs_json.ros.messages import encode_state
rclpy.init()
node = rclpy.create_node('profile_reader')
node.create_subscription(type(encode_state(0, 0.0, 0.0)), contract.STATE.endpoint_name,
                         lambda message: None, qos_profile(contract.STATE, 'consumer'))
executor = SingleThreadedExecutor()
executor.add_node(node)
print('ready', flush=True)
executor.spin()
"""


def test_the_profile_is_the_one_the_tests_and_the_launcher_give():
    """The suite's processes get config/fastdds.xml, whose writers heartbeat every 0.1 s."""
    assert os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] == PROFILE
    namespace = {'dds': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    writer = ElementTree.parse(PROFILE).getroot().find("dds:data_writer[@is_default_profile="
                                                       "'true']", namespace)
    period = writer.find('dds:times/dds:heartbeatPeriod', namespace)
    seconds = (int(period.find('dds:sec', namespace).text)
               + int(period.find('dds:nanosec', namespace).text) * 1e-9)
    assert seconds == pytest.approx(0.1)


def test_a_stopping_writer_learns_its_reader_has_everything_well_within_the_default_period():
    """What a node's stop waits for (SerializedNode.destroy_node): every sample acknowledged
    by a reader in another process. With Fast DDS's default heartbeat (3 s) that took
    2.8-2.9 s in every node; with the profile's 0.1 s it must take well under half of 3 s."""
    from uwr_msgs_json import contract
    from uwr_msgs_json.ros.messages import encode_state
    from uwr_msgs_json.ros.qos import qos_profile
    ros = RosContext()
    reader = subprocess.Popen([sys.executable, '-c', READER], stdout=subprocess.PIPE, text=True,
                              env={**os.environ, 'ROS_DOMAIN_ID': str(ros.domain_id),
                                   'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'})
    node = None
    try:
        assert reader.stdout.readline().strip() == 'ready'
        import rclpy
        node = rclpy.create_node('profile_writer', context=ros.context)
        message = encode_state(0, 0.0, 0.0)
        publisher = node.create_publisher(type(message), contract.STATE.endpoint_name,
                                          qos_profile(contract.STATE))
        assert wait_for(lambda: publisher.get_subscription_count() == 1, 30.0)
        waits = []
        for _ in range(3):
            for _ in range(10):
                publisher.publish(message)
            start = time.monotonic()
            assert publisher.wait_for_all_acked(Duration(seconds=10))
            waits.append(time.monotonic() - start)
        assert max(waits) < FAST_DDS_DEFAULT_HEARTBEAT_S / 2, waits
    finally:
        if node is not None:
            node.destroy_node()
        ros.close()
        interrupt(reader)
