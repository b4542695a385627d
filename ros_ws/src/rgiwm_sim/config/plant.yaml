# Plant parameters of the simulator (node rgiwm_sim), the paper's simulation case: Table III of
# Wakui et al., "Gear Collision Reduction of In-wheel-motor by Joint Torque Control Using
# Load-side High-resolution Encoder", and the values its section IV-B gives in the text.
#
# Read by rgiwm_common.plant_params.load_plant_params (docs/model.md): only the `plant` namespace below;
# unknown keys, wrong types and out-of-range values stop the node with the field's name.
# Layout: top-level fields; `wheel` = the parameters shared by every wheel; one namespace per
# wheel name (`rear_left`, `rear_right`) overrides single fields for that wheel only, e.g.
#     rear_right:
#       backlash_width_rad: 0.05      # an asymmetric study
# The test suite checks that this file equals PlantParams.table3() (test_plant_params.py).
rgiwm_sim:
  ros__parameters:
    plant:
      wheel_names: [rear_left, rear_right]  # the two driven rear wheels (docs/topics.md namespaces)
      slip_epsilon_mps: 1.0e-5      # m/s, epsilon of eq. (8), the smallest slip denominator (sec. IV-B)
      control_period_s: 0.001       # s, motor torque held over each period, 1 kHz
      substeps: 10                  # 1, integrator steps per control period, h = 0.1 ms (docs/model.md error table)
      encoder_resolution_bits: 20   # bit/rev, motor- and load-side encoders (sec. II-B)
      encoder_noise_seed: 0         # 1, seed of the encoder noise (used only when a *_encoder_noise_counts > 0)
      wheel:
        motor_inertia_kgm2: 0.3             # kg m^2, Jm (Table III; printed "kgm/s^2", a typo)
        load_inertia_kgm2: 1.13             # kg m^2, Jl (Table III; printed "kgm/s^2", a typo)
        joint_stiffness_nm_per_rad: 600.0   # N m/rad, K, joint elasticity (Table III)
        backlash_width_rad: 0.0366          # rad, L, motor-side torsion angle (Table III, eq. 6)
        gear_ratio: 4.1739                  # 1, g (Table III)
        contact_damping_nms_per_rad: 0.0    # N m s/rad, 0 = the paper's undamped contact (eq. 3)
        tire_radius_m: 0.3                  # m, r (Table III)
        normal_force_n: 6370.0              # N, N, half of the vehicle normal force (Table III)
        vehicle_mass_share_kg: 650.0        # kg, M, half of the vehicle mass (Table III)
        magic_b: 11.43                      # 1, B of eq. (9) (sec. IV-B)
        magic_c: 1.314                      # 1, C of eq. (9) (sec. IV-B)
        magic_d: 1.0                        # 1, D of eq. (9), peak friction, dry road (sec. IV-B)
        magic_e: -0.225                     # 1, E of eq. (9) (sec. IV-B)
        tire_enabled: true                  # bool, false removes the tyre (analytic tests only)
        rolling_resistance_coefficient: 0.0 # 1, Fr neglected as in the paper (sec. II-D)
        aero_drag_n_per_mps2: 0.0           # N s^2/m^2, Fr neglected as in the paper (sec. II-D)
        # What the real car adds (docs/model.md "Car effects"): all off here, the paper's simulation.
        road_surface: custom                # custom = magic_b..magic_e above | dry_asphalt | wet_asphalt | snow | ice (presets; then remove magic_*)
        motor_encoder_noise_counts: 0.0     # counts RMS, white noise before the count (car: ~1, est.)
        load_encoder_noise_counts: 0.0      # counts RMS, white noise before the count (car: ~1, est.)
        motor_encoder_eccentricity_arcsec: 0.0      # arcsec, once per motor revolution (car: 10-20, Heidenhain 412 e/D)
        motor_encoder_eccentricity_phase_rad: 0.0   # rad, error = A sin(theta_m + phase)
        load_encoder_eccentricity_arcsec: 0.0       # arcsec, once per wheel revolution (car: 10-20)
        load_encoder_eccentricity_phase_rad: 0.0    # rad, error = A sin(theta_l + phase)
        inverter_dead_time_periods: 0       # control periods, command of k acts from k + n (car: 1, est.; max 8)
        inverter_lag_time_constant_s: 0.0   # s, first-order torque lag tau (car: 1.6e-4 = 1 kHz current loop, TI SPRACO3)
      rear_left:
        initial_gap_position: -1.0  # 1, in units of L/2: torsion angle -L/2, on the coast flank, at rest (sec. IV-B)
      rear_right:
        initial_gap_position: -1.0  # 1, in units of L/2: torsion angle -L/2, on the coast flank, at rest (sec. IV-B)
    # Scheduling of the simulator node (rgiwm_sim.node.SimSettings); -p mode:=..., -p
    # duration_s:=..., -p expected_recorders:=... on the command line override these.
    sim:
      mode: lockstep                # lockstep (deterministic, as fast as the graph) | realtime (wall clock)
      duration_s: 10.0              # s of simulation time, then the node ends the run; 0 = run until stopped
      lockstep_timeout_s: 5.0       # s wall time to wait for a wheel's command before ending the run with an error
      startup_timeout_s: 30.0       # s wall time to wait for controllers (and recorders) before step 0
      expected_recorders: 0         # recorders that must listen before step 0 (scripts/sim.sh sets 1)
      clock_period_s: 0.01          # s of simulation time between /clock messages (100 Hz)
      progress_period_s: 1.0        # s of simulation time between progress lines on stderr; 0 = none
      recorder_batch_steps: 10      # ground-truth samples per <wheel>/ground_truth message (1..100); the last of a run may hold fewer
