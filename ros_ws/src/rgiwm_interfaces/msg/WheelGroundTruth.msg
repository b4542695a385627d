# Simulator ground truth of one rear wheel, one sample per control step, published on
# <wheel>/ground_truth as samples of a WheelGroundTruthArray (recorder_batch_steps samples per
# message) by rgiwm_sim and the lab car only (the car has no such topic). Values are the true,
# unquantised plant state at header.stamp. Units are in every field name: _nm = newton metre
# (N m), _rad = radian, _radps = radian per second, _n = newton.

std_msgs/Header header

float64 motor_angle_rad          # theta_m, motor side
float64 load_angle_rad           # theta_l, load (wheel) side
float64 motor_velocity_radps     # omega_m
float64 load_velocity_radps      # omega_l
float64 torsion_angle_rad        # dtheta = theta_m - g*theta_l, origin in the middle of the gap
float64 torsional_velocity_radps # dw = omega_m - g*omega_l
float64 joint_torque_nm          # Ts = K*bl(dtheta) (+ contact damping if configured)
float64 motor_torque_nm          # motor torque applied over the step that ended here
float64 slip_ratio               # lambda, eq. (8) [1]
float64 friction_coefficient     # mu(lambda), eq. (9) [1]
float64 driving_force_n          # Fd = mu*N [N]
float64 backlash_width_rad       # L of this wheel, so a viewer can draw the borders +-L/2

uint8 CONTACT_GAP = 0            # -L/2 <= dtheta <= L/2: teeth apart, Ts = 0
uint8 CONTACT_POSITIVE = 1       # dtheta > L/2: driving flank in contact
uint8 CONTACT_NEGATIVE = 2       # dtheta < -L/2: coast flank in contact
uint8 contact
