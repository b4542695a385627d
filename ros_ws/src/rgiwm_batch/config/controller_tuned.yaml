# Controller parameters tuned by rgiwm_batch.tune (docs/tuning.md) on the simulator
# with the car effects: plant ros_ws/src/rgiwm_sim/config/plant_car.yaml, scenario ros_ws/src/rgiwm_control/config/paper_start.yaml,
# 8 cars (seed 1), coordinate search, weights 0.4/0.4/0.2.
# Score 0.6662 (base values: 1.0000). Same layout as rgiwm_control/config/controller.yaml;
# the gains follow from these design inputs (rgiwm_control.design).
rgiwm_controller:
  ros__parameters:
    controller:
      method: proposed  # as the base file
      control_period_s: 0.001  # as the base file
      nominal_motor_inertia_kgm2: 0.3  # as the base file
      nominal_joint_stiffness_nm_per_rad: 600.0  # as the base file
      nominal_gear_ratio: 4.1739  # as the base file
      motor_velocity_p_gain_nm_per_radps: 10.0  # as the base file
      joint_torque_pi_pole_hz: 5.0  # as the base file
      joint_torque_reference_filter_hz: 10.0  # tuned (Q_TsOB [Hz]; base 50), rgiwm_batch.tune
      reaction_force_observer_cutoff_hz: 10.0  # tuned (Q_RFOB [Hz]; base 50), rgiwm_batch.tune
      velocity_filter_cutoff_hz: 10.0  # tuned (Q_wmOB [Hz]; base 50), rgiwm_batch.tune
      joint_torque_feedforward_filter_hz: 120.0  # tuned (Q_TsFF [Hz]; base 50), rgiwm_batch.tune
      motor_velocity_feedforward_filter_hz: 50.0  # as the base file
      sigmoid_gain_rad: 0.05  # tuned (Ksig [rad]; base 0.025), rgiwm_batch.tune
      sigmoid_similarity_per_rad: 10000.0  # tuned (a [1/rad]; base 10000), rgiwm_batch.tune
      reaction_torque_compensation: true  # as the base file
      motor_torque_limit_nm: 100.0  # as the base file
      motor_torque_rate_limit_nm_per_s: 100000.0  # as the base file
