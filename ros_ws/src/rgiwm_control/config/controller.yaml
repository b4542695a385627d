# Controller parameters of one rear wheel (node rgiwm_controller, one process per wheel in the
# namespaces rear_left and rear_right): the paper's simulation case, Table III of Wakui et al.,
# "Gear Collision Reduction of In-wheel-motor by Joint Torque Control Using Load-side
# High-resolution Encoder", sec. III and IV-B.
#
# Read by rgiwm_control.design.load_controller_params: only the `controller` namespace below;
# unknown keys, wrong types and out-of-range values stop the node with the field's name, and so
# do values for which the design rules cannot be met (Ksig * a <= 4, a filter at or above the
# Nyquist frequency of the control period). Gains are not typed in here: Kp, Ki (pole placement),
# x1 (slope-one point of the sigmoid) and the discrete filters follow from these values
# (rgiwm_control.design.design, docs/control.md). The test suite checks that this file equals
# ControllerParams() (test_design.py).
rgiwm_controller:
  ros__parameters:
    controller:
      method: proposed                            # proposed (sec. III) | conventional (sec. IV-A, Tm* applied directly)
      control_period_s: 0.001                     # s, T, one step per encoder sample, 1 kHz; filters are discretised for it
      nominal_motor_inertia_kgm2: 0.3             # kg m^2, Jmn (Table III)
      nominal_joint_stiffness_nm_per_rad: 600.0   # N m/rad, Kn (Table III)
      nominal_gear_ratio: 4.1739                  # 1, g in w_m* = dw* + g w_l, eq. (15) (Table III)
      nominal_backlash_width_rad: 0.0366          # rad, L_n, motor side (Table III); pre-meshing detects dtheta <= -L_n/2 + tolerance; the launcher checks it against the plant's
      torsion_angle_offset_rad: 0.0               # rad, theta_m - g_n theta_l in the middle of the gap: 0 in the simulator (theta_m = theta_l = 0 there); a car's calibration
      motor_velocity_p_gain_nm_per_radps: 10.0    # N m/(rad/s), Cp, P gain of the w_m minor loop (Table III "Gain of P controller")
      joint_torque_pi_pole_hz: 5.0                # Hz, double pole of the joint-torque PI loop: Kp = 2 w/Kn, Ki = w^2/Kn (Table III)
      joint_torque_reference_filter_hz: 50.0      # Hz, Q_TsOB, applied to the joint-torque reference (Table III, sec. III)
      reaction_force_observer_cutoff_hz: 50.0     # Hz, Q_RFOB, reaction-force observer of the joint torque (Table III)
      velocity_filter_cutoff_hz: 50.0             # Hz, Q_wmOB, pseudo-derivative of both encoder angles (Table III)
      joint_torque_feedforward_filter_hz: 50.0    # Hz, Q_TsFF, makes s bl^-1(Ts*/Kn) proper, eq. (11) (Table III)
      motor_velocity_feedforward_filter_hz: 50.0  # Hz, Q_wmFF of the minor loop's feedforward Jmn s Q_wmFF (Table II; no value in Table III: our choice, 50 Hz like the others)
      sigmoid_gain_rad: 0.025                     # rad, Ksig of the sigmoid, eq. (12) (Table III, Fig. 6)
      sigmoid_similarity_per_rad: 10000.0         # 1/rad, a of the sigmoid, eq. (12) (Table III); needs Ksig * a > 4
      reaction_torque_compensation: true          # bool, add the RFOB estimate to Tm (our reading of Fig. 5, docs/control.md)
      motor_torque_limit_nm: 100.0                # N m, |Tm| limit, both methods (not in the paper: our choice, above the 70 N m the scenario needs; must be <= the CAN bridge's safety.max_abs_torque_nm, checked at start-up)
      motor_torque_rate_limit_nm_per_s: 100000.0  # N m/s, |dTm/dt| limit, both methods (100 N m per 1 ms period; not in the paper)
    # The node's own settings (rgiwm_control.design.ControllerNodeSettings; no design input).
    # -p recorder_batch_steps:=N on the command line overrides.
    node:
      recorder_batch_steps: 10                    # controller states per <wheel>/controller_state message (1..100); the last of a run (sent before the node exits) may hold fewer
