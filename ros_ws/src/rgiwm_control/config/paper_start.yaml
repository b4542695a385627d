# The paper's simulation conditions (sec. IV-B): vehicle start from rest, 10 s.
# Proposed method: joint-torque reference, ramp to 64 N m in 10 s, saturated at 64 N m.
# Conventional method: motor-torque reference, ramp to 70 N m in 10 s, saturated at 70 N m
# (the paper chose 70 N m so that both methods reach the same vehicle speed).
#
# Read by rgiwm_control.reference.load_scenario (its module doc has the profiles). Limits, each
# checked when the file is read (one line naming the file and the field, exit 2, before any
# trajectory is generated):
#   file        at most 1 MiB, no YAML aliases (*name), at most 32 levels, 100 000 nodes
#   name        one path component: [A-Za-z0-9][A-Za-z0-9_.-]{0,63}, no ".." (it names the bags)
#   duration_s  and every profile time: finite, > 0 (start_s, hold_s: >= 0), at most 3600 s
#   *_nm        finite, |x| <= 10000 N m
#   sine        sample_period_s >= duration_s / 100000 (at most 100 000 points; 10 s at 0.1 ms),
#               frequency_hz <= 0.5 / sample_period_s and <= 5000 Hz (Nyquist of a 0.1 ms period)
#   methods     proposed, conventional; wheels under each: rear_left, rear_right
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
