"""rgiwm_bags: run recording (rosbag2 MCAP via rosbags), run metrics, report, rerun export.

Importing the package imports no ROS module: the metrics (:mod:`rgiwm_bags.metrics`) are pure
numpy, the bag tools use rosbags; only :mod:`rgiwm_bags.recorder` imports rclpy.
"""

__all__ = ['metrics']
