"""The launcher's own ROS node: it only looks at the graph of its domain (imports rclpy).

It publishes and subscribes nothing (no rosout, no parameter services), so it never appears as
a publisher on a graph topic. Graph queries (``get_publishers_info_by_topic``,
``get_subscriptions_info_by_topic``) read the middleware's discovery cache: no spinning needed.
"""

from __future__ import annotations

import rclpy
from rclpy.signals import SignalHandlerOptions

from rgiwm_launch.policy import UNKNOWN_NODE

__all__ = ['RclpyGraphView']


def _fqn(info) -> str:
    if info.node_name == '_NODE_NAME_UNKNOWN_':
        return UNKNOWN_NODE
    ns = info.node_namespace.rstrip('/')
    return f'{ns}/{info.node_name}'


class RclpyGraphView:
    """A GraphView (rgiwm_launch.runner) on the ROS domain ``domain_id``."""

    def __init__(self, domain_id: int, node_name: str = 'rgiwm_launch') -> None:
        self._rclpy = rclpy
        self._context = rclpy.Context()
        rclpy.init(context=self._context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self._node = rclpy.create_node(node_name, context=self._context, enable_rosout=False,
                                       start_parameter_services=False)

    def publishers(self, topic: str) -> list[str]:
        return [_fqn(i) for i in self._node.get_publishers_info_by_topic(topic)]

    def subscriptions(self, topic: str) -> list[str]:
        return [_fqn(i) for i in self._node.get_subscriptions_info_by_topic(topic)]

    def close(self) -> None:
        """Destroy the node and shut the context down."""
        self._node.destroy_node()
        self._rclpy.try_shutdown(context=self._context)
