# The paper's simulation conditions (sec. IV-B): vehicle start from rest, 10 s.
# Proposed method: joint-torque reference, ramp to 64 N m in 10 s, saturated at 64 N m.
# Conventional method: motor-torque reference, ramp to 70 N m in 10 s, saturated at 70 N m
# (the paper chose 70 N m so that both methods reach the same vehicle speed).
rgiwm_reference:
  ros__parameters:
    scenario:
      name: paper_start
      duration_s: 10.0            # [s] run length
      proposed:
        rear_left:  {profile: ramp, initial_nm: 0.0, final_nm: 64.0, ramp_time_s: 10.0}
        rear_right: {profile: ramp, initial_nm: 0.0, final_nm: 64.0, ramp_time_s: 10.0}
      conventional:
        rear_left:  {profile: ramp, initial_nm: 0.0, final_nm: 70.0, ramp_time_s: 10.0}
        rear_right: {profile: ramp, initial_nm: 0.0, final_nm: 70.0, ramp_time_s: 10.0}
