"""rgiwm_lab: the car side of the lab, for tests and lab runs of the CAN bridge.

``fake_car`` (no ROS import: inverters with their own watchdog, the simulator's plant through
``SimPlantAdapter``, encoder frames over CAN; ``run_realtime`` and ``run_lockstep``),
``faults`` (its transmit fault injection) and ``lab_car`` (the ROS process of a lab run: the
fake car plus the plant's ground truth, through rgiwm_sim's publisher). It sits above both
rgiwm_sim and rgiwm_can_bridge, so that the bridge, which runs on the car, never depends on the
simulator (docs/architecture.md).
"""
