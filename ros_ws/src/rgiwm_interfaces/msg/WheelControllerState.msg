# Internal state of one rear wheel's controller (rgiwm_control), published once per control
# step, right after the motor-torque command of that step; on <wheel>/controller_state as
# samples of a WheelControllerStateArray (recorder_batch_steps samples per message).
# Units are in every field name: _nm = newton metre (N m), _rad = radian,
# _radps = radian per second, _s = second.

# stamp: the stamp of the encoder sample this step answered (simulation or car time).
std_msgs/Header header

# "proposed" (joint-torque control, paper sec. III) or "conventional" (motor-torque control, IV-A).
string method

# Control step counter since the controller was armed (0 = first encoder sample answered).
uint64 step

# Reference sampled from <wheel>/torque_reference at this stamp [N m]: the joint-torque reference
# Ts* for "proposed", the motor-torque reference Tm* for "conventional".
float64 reference_nm

# Proposed method only (NaN for "conventional"):
# Q_TsOB-filtered joint-torque reference, what the PI compares the estimate with [N m].
float64 joint_torque_reference_filtered_nm
# Reaction-force-observer estimate of the joint torque, T^s [N m].
float64 joint_torque_estimate_nm
# Feedforward part of the torsional angular-velocity reference, s*Q_TsFF*zeta_p(Ts*/Kn) [rad/s].
float64 torsional_velocity_feedforward_radps
# Total torsional angular-velocity reference, feedforward plus PI feedback, dw* [rad/s].
float64 torsional_velocity_reference_radps
# Motor angular-velocity reference w_m* = dw* + g*w^_l, eq. (15) [rad/s].
float64 motor_velocity_reference_radps

# Both methods: angular velocities from the encoder angles (pseudo-derivative) [rad/s].
float64 motor_velocity_estimate_radps
float64 load_velocity_estimate_radps

# Motor torque before the torque and rate limits [N m].
float64 motor_torque_unlimited_nm
# Motor torque commanded on <wheel>/motor_torque_command at this step [N m].
float64 motor_torque_command_nm
# True when the torque limit or the rate limit changed the command at this step.
bool limited

# Phase of the run (rgiwm_control.premesh; docs/control.md "The pre-meshing start"). Without a
# pre-meshing phase in the scenario every step is PHASE_REFERENCE.
uint8 PHASE_REFERENCE=0
uint8 PHASE_PRE_MESH=1
uint8 PHASE_HOLD=2
uint8 PHASE_FAULT=3
uint8 phase
# Time of this stamp on the reference's own axis [s]: from the generator's start stamp, or with
# pre-meshing from the phase end (t = 0 = detection + hold_s); NaN before the detection, < 0 in
# the hold.
float64 reference_time_s
# Torsion angle from the two encoders, theta_m - g_n theta_l - torsion_angle_offset_rad [rad].
float64 torsion_angle_measured_rad
# Stamp of the pre-meshing detection [s] and the measured torsion angle then [rad]; NaN until
# the detection (and always without pre-meshing).
float64 mesh_detected_time_s
float64 torsion_angle_at_mesh_rad
