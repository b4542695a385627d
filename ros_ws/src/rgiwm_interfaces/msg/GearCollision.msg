# One gear collision: the torsion angle entered contact from inside the backlash gap (either
# flank). Published on /gear_collisions by rgiwm_sim from ground truth, with the one definition
# in rgiwm_bags.metrics. Units are in the field names (_radps = radian per second).

# stamp: first sample at which the torsion angle is outside the gap.
std_msgs/Header header
string wheel                      # "rear_left" or "rear_right"
uint32 index                      # 1 for the first collision of this wheel in this run, then 2, ...
int8 flank                        # +1: driving flank (dtheta > L/2), -1: coast flank (dtheta < -L/2)
float64 torsional_velocity_radps  # dw at that sample: the closing speed of the teeth
