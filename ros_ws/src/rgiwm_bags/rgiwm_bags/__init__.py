"""rgiwm_bags: run recording (rosbag2 MCAP via rosbags), report, rerun export.

Importing the package imports no ROS module: the bag tools use rosbags, the metrics come from
:mod:`rgiwm_common.metrics` (the one definition, shared with the simulator); only
:mod:`rgiwm_bags.recorder` and :mod:`rgiwm_bags.latency_probe` import rclpy.
"""
