"""Launch fix_node and ekf_node with the shipped parameter files, in a namespace.

    ros2 launch bathy_fix bathy_fix.launch.py namespace:=auv1
    ros2 launch bathy_fix bathy_fix.launch.py namespace:=auv2 params_file:=/path/auv2.yaml

Arguments:

* ``namespace`` (default ''): both nodes' namespace; every topic they use is relative
  (``sonar/scan``, ``odometry/filtered``, ``bathy_fix/fix``, ...), so ``auv1`` runs a whole
  vehicle's stack under ``/auv1`` beside ``/auv2``.  ``/tf`` and ``/diagnostics`` stay global
  by convention; set ``frame_prefix`` in a parameter file so that the vehicles' frames differ.
* ``params_file`` (default: none): a parameter file layered on the shipped
  ``config/fix_node.yaml`` and ``config/ekf_node.yaml`` (map, mounts, noise; ``/**:`` keys
  reach both nodes).
* ``use_sim_time`` (default false).

The nodes are the package's console scripts (``fix_node``, ``ekf_node``), unmanaged: they
configure and activate themselves (``managed: true`` in a parameter file leaves them to a
lifecycle manager).  ROS ``launch`` is not among the PyPI wheels this repository's venv uses;
test/ros/test_launch_file.py checks this file without it.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = "bathy_fix"
#: (executable = node name, its shipped parameter file) of every node this file starts
NODES = (("fix_node", "fix_node.yaml"), ("ekf_node", "ekf_node.yaml"))


def _nodes(context):
    namespace = LaunchConfiguration("namespace").perform(context)
    user_file = LaunchConfiguration("params_file").perform(context)
    sim_time = LaunchConfiguration("use_sim_time").perform(context).lower() == "true"
    config = os.path.join(get_package_share_directory(PACKAGE), "config")
    nodes = []
    for executable, shipped in NODES:
        params = [os.path.join(config, shipped)]
        if user_file:
            params.append(user_file)
        params.append({"use_sim_time": sim_time})
        nodes.append(Node(package=PACKAGE, executable=executable, name=executable,
                          namespace=namespace, output="screen", parameters=params))
    return nodes


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value="",
                              description="namespace of both nodes (e.g. auv1)"),
        DeclareLaunchArgument("params_file", default_value="",
                              description="parameter file layered on the shipped ones"),
        DeclareLaunchArgument("use_sim_time", default_value="false",
                              description="use /clock (replayed bags)"),
        OpaqueFunction(function=_nodes),
    ])
