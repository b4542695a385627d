"""The launcher's own ROS node: it only looks at the graph of its domain (imports rclpy).

It subscribes nothing (no rosout, no parameter services) and publishes on no graph topic, so it
never appears as a publisher there. Its one publication, in the lab and car runs: the latched
"no stop pending" state on ``/emergency_stop`` (data=false, :meth:`RclpyGraphView.announce_no_stop`)
that lets a bridge with no persisted stop leave its start hold (docs/can.md, "Emergency stop").
Graph queries (``get_publishers_info_by_topic``,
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

    def announce_no_stop(self) -> None:
        """Publish ``/emergency_stop`` data=false, latched (transient local) for as long as this
        node lives: every bridge of the run that has no persisted stop gets it, also one that
        starts later. It never releases an engaged stop (rgiwm_can_bridge.safety.EmergencyStop);
        call it only after the state file said that no stop is persisted."""
        from std_msgs.msg import Bool  # noqa: PLC0415 - only lab and car runs need it

        from rgiwm_common.contract import EMERGENCY_STOP  # noqa: PLC0415
        from rgiwm_common.contract_ros import topic_qos  # noqa: PLC0415
        self._no_stop = self._node.create_publisher(Bool, EMERGENCY_STOP.name(),
                                                    topic_qos(EMERGENCY_STOP))
        self._no_stop.publish(Bool(data=False))

    def publishers(self, topic: str) -> list[str]:
        return [_fqn(i) for i in self._node.get_publishers_info_by_topic(topic)]

    def subscriptions(self, topic: str) -> list[str]:
        return [_fqn(i) for i in self._node.get_subscriptions_info_by_topic(topic)]

    def close(self) -> None:
        """Destroy the node and shut the context down."""
        self._node.destroy_node()
        self._rclpy.try_shutdown(context=self._context)
