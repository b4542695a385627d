"""rgiwm_can_bridge: the encoder/inverter CAN bridge of the two rear RG-IWMs.

Pure cores (no ROS import): ``codec`` (DBC frames, CRC, alive counters, angles), ``safety``
(command watchdog, encoder staleness), ``params`` (validated parameter files). The ROS node
is ``rgiwm_can_bridge.node`` (imported on its own, so that importing this package never pulls
in rclpy). The car side of the lab (the fake car) is package rgiwm_lab.
"""

from rgiwm_can_bridge.codec import (WHEELS, EncoderFrame, FrameCodec, FrameReceiver,
                                    InverterStatusFrame, MultiTurnUnwrapper, TorqueCommandFrame)
from rgiwm_can_bridge.errors import CodecError
from rgiwm_can_bridge.params import BridgeParams, load_bridge_params
from rgiwm_can_bridge.safety import CommandWatchdog, EncoderSampler, SafetyParams

__all__ = ['WHEELS', 'EncoderFrame', 'FrameCodec', 'FrameReceiver', 'InverterStatusFrame',
           'MultiTurnUnwrapper', 'TorqueCommandFrame', 'CodecError', 'BridgeParams',
           'load_bridge_params', 'CommandWatchdog', 'EncoderSampler', 'SafetyParams']
