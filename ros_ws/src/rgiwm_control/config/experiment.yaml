# The paper's experiment (sec. V, Fig. 8): before the run "minute minus motor torque
# is inputted and the motor side and load side are meshed with each other", then the ramps of
# the simulation (paper_start.yaml). Run with the experiment plant, whose teeth start in the
# middle of the gap (rgiwm_sim/config/plant_experiment.yaml):
#   scripts/sim.sh --scenario ros_ws/src/rgiwm_control/config/experiment.yaml \
#                  --plant ros_ws/src/rgiwm_sim/config/plant_experiment.yaml
#
# The profiles' t = 0 is the end of the pre-meshing hold (detection + hold_s), per wheel
# (rgiwm_control.premesh, docs/control.md "The pre-meshing start"). duration_s is the whole run
# on the simulation clock, pre-meshing included: 0.15 s to the flank from the middle of the gap,
# 0.5 s hold, then the 10 s ramp (starting smoothly over 0.1 s, so it ends 50 ms later than
# 10 s after the hold: rgiwm_control.premesh.REFERENCE_ONSET_S) and ~0.8 s at saturation.
#
# Limits of the file: as paper_start.yaml, and for pre_mesh (rgiwm_control.reference):
#   motor_torque_nm                [-20, 0) N m and |x| <= max_abs_torque_nm
#   velocity_damping_nm_per_radps  [0, 100] N m/(rad/s)
#   max_abs_torque_nm              (0, 20] N m
#   tolerance_rad                  [0, 0.01] rad and below controller.nominal_backlash_width_rad / 2
#   debounce_samples               1..100
#   hold_s                         [0, 10] s
#   timeout_s                      (0, 60] s
rgiwm_reference:
  ros__parameters:
    scenario:
      name: experiment
      duration_s: 11.5            # [s] run length, pre-meshing included
      pre_mesh:
        enabled: true
        motor_torque_nm: -1.5              # N m, the "minute minus motor torque" (< 0: the coast flank)
        velocity_damping_nm_per_radps: 10.0 # N m/(rad/s), Tm = -1.5 - D w^_m: no rebound from the flank (D = Cp, Table III)
        max_abs_torque_nm: 5.0             # N m, hard limit on |Tm| during the phase, whatever the noise
        tolerance_rad: 0.001               # rad, dtheta <= -L_n/2 + 1 mrad counts as the flank (encoder noise margin)
        debounce_samples: 5                # 1, consecutive samples at the flank (5 ms of a ~30 ms contact)
        hold_s: 0.5                        # s, the torque held after the detection
        timeout_s: 2.0                     # s, no detection by then: zero torque, fault
      proposed:
        rear_left:  {profile: ramp, initial_nm: 0.0, final_nm: 64.0, ramp_time_s: 10.0}
        rear_right: {profile: ramp, initial_nm: 0.0, final_nm: 64.0, ramp_time_s: 10.0}
      conventional:
        rear_left:  {profile: ramp, initial_nm: 0.0, final_nm: 70.0, ramp_time_s: 10.0}
        rear_right: {profile: ramp, initial_nm: 0.0, final_nm: 70.0, ramp_time_s: 10.0}
