"""The suite's ROS fixtures work: private context, isolated domain, bounded spinning."""

from __future__ import annotations

import os

import pytest

from ros_helpers import spin_until, wait_for_match


def test_environment_is_isolated():
    assert 1 <= int(os.environ['ROS_DOMAIN_ID']) <= 101
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert os.environ['AMENT_PREFIX_PATH']


def test_spin_until_rejects_negative_timeout():
    with pytest.raises(ValueError, match='timeout_sec'):
        spin_until(None, lambda: False, -1.0)


def test_pub_sub_round_trip_in_private_context(ros_context, ros_executor):
    import rclpy
    from rclpy.node import Node
    from std_msgs.msg import String

    assert ros_context.ok()
    assert rclpy.ok(context=ros_context)
    pub_node = Node('helpers_pub', context=ros_context)
    sub_node = Node('helpers_sub', context=ros_context)
    ros_executor.add_node(pub_node)
    ros_executor.add_node(sub_node)
    received: list[str] = []
    sub = sub_node.create_subscription(
        String, 'helpers_chatter', lambda msg: received.append(msg.data), 10)
    pub = pub_node.create_publisher(String, 'helpers_chatter', 10)
    assert wait_for_match(ros_executor, pub, 1, timeout_sec=10.0)
    assert wait_for_match(ros_executor, sub, 1, timeout_sec=10.0)
    pub.publish(String(data='ping'))
    assert spin_until(ros_executor, lambda: received, timeout_sec=10.0)
    assert received == ['ping']


def test_spin_until_times_out_false(ros_context, ros_executor):
    from rclpy.node import Node

    ros_executor.add_node(Node('helpers_idle', context=ros_context))
    assert spin_until(ros_executor, lambda: False, timeout_sec=0.2) is False
