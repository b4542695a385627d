# Parameters of the CAN bridge node (rgiwm_can_bridge/node.py), ROS convention.
# Read by rgiwm's own validating loader: a typo or a bad value stops the node with the field name.
# Units are in the names (_s seconds, _nm newton metres, _n counts). See docs/can.md.
can_bridge:
  ros__parameters:
    bus:
      interface: socketcan      # python-can interface: socketcan (car), udp_multicast (tests), virtual
      channel: can0             # socketcan: interface name; udp_multicast: multicast group
      bitrate: 1000000          # bit/s, for interfaces that set it (socketcan: set with `ip link`)
    dbc_file: ''                # '' = the package's config/rgiwm.dbc
    wheels: [rear_left, rear_right]
    max_counter_delta: 1        # alive counter must advance by exactly 1 (E2E strict)
    safety:
      # every timeout: 0.001 .. 0.1 s (docs/can.md, "Parameter bounds")
      command_timeout_s: 0.02   # no valid command for 20 periods -> zero torque, fault latched
      command_max_age_s: 0.02   # a command answering a sample published longer ago -> fault
      max_abs_torque_nm: 100.0  # |T_m| beyond this -> zero torque, fault latched (not clamped)
      recovery_good_commands_n: 10  # consecutive valid commands that clear a latched fault
      encoder_timeout_s: 0.005  # a sample older than this is never published; no sample -> fault
      answer_window_n: 100      # a command must answer one of the last 100 samples published
    time_source:                # docs/can.md, "Time": stamps = epoch + n * T, n from the alive counter
      mode: realtime            # realtime: safety checks on the monotonic clock; lockstep (lab bus only): on virtual time
      stamp_epoch: wall         # wall: receive time of the first sample (the car); zero: 0 (lab: the fake car's plant time)
      sample_period_s: 0.001    # T, the car's encoder sample period
      max_offset_s: 0.005       # wall epoch: re-anchor when stamp and receive time drift apart this far
      lockstep_encoder_subscribers: 0  # lockstep only: hold samples until the encoder publisher matched this many readers (the launcher sets 2)
    fault_frame_period_s: 0.01  # zero-torque frames at 100 Hz while a wheel is faulted
    shutdown_zero_frames_n: 3   # zero-torque frames per wheel on shutdown
    diagnostics_period_s: 1.0   # /can_bridge/diagnostics
    idle_bus_s: 1.0             # no encoder frame for this long = idle bus (reported)
    log_throttle_s: 10.0        # the same warning at most once per 10 s
    encoders_before_commands_s: 0.0  # > 0 (car.sh: 2): commands listened to only after encoder samples of every wheel; none within this long -> exit 2
