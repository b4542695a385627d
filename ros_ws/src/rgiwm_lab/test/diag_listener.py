"""Test helper (a process): prints every /can_bridge/diagnostics array as one JSON line
(``event: diagnostics``, each status with its values). Run with the project's environment,
inside the private network namespace; SIGINT ends it."""

import json
import sys

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import ExternalShutdownException

from rgiwm_common.contract import CAN_BRIDGE_DIAGNOSTICS
from rgiwm_common.contract_ros import topic_qos


def main():
    rclpy.init(args=sys.argv)
    node = rclpy.create_node('diag_listener')

    def on_diag(msg):
        print(json.dumps({'event': 'diagnostics', 'status': [
            {'name': s.name, 'level': int.from_bytes(s.level, 'little')
             if isinstance(s.level, bytes) else int(s.level),
             'message': s.message, 'values': {kv.key: kv.value for kv in s.values}}
            for s in msg.status]}), flush=True)

    node.create_subscription(DiagnosticArray, CAN_BRIDGE_DIAGNOSTICS.name(), on_diag,
                             topic_qos(CAN_BRIDGE_DIAGNOSTICS))
    print(json.dumps({'event': 'ready'}), flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
