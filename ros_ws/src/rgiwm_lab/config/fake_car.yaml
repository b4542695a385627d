# Parameters of the fake car (rgiwm_lab/fake_car.py, not a ROS node), ROS convention.
# The car side over CAN: inverters with their own watchdog, the plant, encoder frames at 1 kHz.
fake_car:
  ros__parameters:
    bus:
      interface: udp_multicast  # between processes: ONLY inside a private network namespace
      channel: 239.74.163.2
      bitrate: 0
    dbc_file: ''
    wheels: [rear_left, rear_right]
    period_s: 0.001             # control period = encoder frame period
    inverter_timeout_s: 0.05    # the inverter's own watchdog
    inverter_max_abs_torque_nm: 150.0
    status_every_n: 10          # inverter status at 100 Hz
    max_counter_delta: 1
    plant_factory: 'rgiwm_lab.fake_car:table3_plant'
    plant_file: ''              # '' = Table III; a plant file (the simulator's config/plant.yaml layout, e.g. plant_car.yaml)
    duration_s: 0.0             # 0 = until SIGINT
    max_lag_periods_n: 20
    lockstep_timeout_s: 30.0    # lockstep: wall s to wait for the answers to one sample
    recorder_batch_steps: 10    # lab car only: ground-truth samples per <wheel>/ground_truth message (1..100); the last of a run may hold fewer
