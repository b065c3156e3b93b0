"""Shared, ROS-free foundation: run configuration schema, physics constants, user errors.

Every core package (controller, servo_bridge, sim_node, tracking, sim2real) depends on this one
and on nothing ROS; the ROS layer (`sandswim_ros`) depends on all of them.
"""
