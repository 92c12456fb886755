"""ROS-shaped, ROS-free interfaces between the core and the nodes, bags and tools.

* :mod:`bathy_fix.interfaces.params`: the nodes' parameter tables (one type for every node),
  their validation, parameter files, the generated ``config/*.yaml`` and
  ``docs/parameters.md``;
* :mod:`bathy_fix.interfaces.messages`: ROS messages <-> arrays (duck-typed on field names,
  so rclpy and rosbags messages read alike) and the one description of every message
  bathy_fix writes, which the nodes and the bag writer fill;
* :mod:`bathy_fix.interfaces.feed`: how fix_node's input messages reach the per-ping
  pipeline, shared by the node and the replay.

Nothing here imports rclpy, rosbags or a ``*_msgs`` package (a test checks it).
"""
