# Parameters of running_load's nodes, with their defaults (generated from running_load.pipeline.config;
# test_params_yaml.py keeps the two in step). Load with:
#   ros2 run running_load stance_detector --ros-args --params-file config/params.yaml
# Offline tools (reprocess_bag --params-file) read the same file.

stance_detector:
  ros__parameters:
    # auto: detect g at start and convert (warning); mps2: REP-145, refuse g; g: convert. one of: auto, mps2, g.
    accel_units: "auto"
    # sensor range (g); samples within 1 % of it mark the stance CLIPPED. [1.0, 200.0]
    accel_range_g: 16.0
    # take the vertical from the Imu orientation (when its covariance is reported) instead of the signal.
    use_orientation: false
    # auto: gravity estimated from the signal; or the sensor axis along the trunk. one of: auto, x, -x, y, -y, z, -z.
    vertical_axis: "auto"
    # auto: the horizontal direction of propulsion minus braking; or the sensor axis pointing forward. one of: auto, x, -x, y, -y, z, -z.
    ap_axis: "auto"
    # free_fall_edges: tangents of the vertical loading edges to free fall; ap_extrema: AP extrema; vertical_levels: vertical crossings. one of: free_fall_edges, ap_extrema, vertical_levels.
    event_method: "free_fall_edges"
    # added to the free_fall_edges touch-down (s): the pelvis lag behind the force (population default; calibrate_athlete fits the athlete's). [-0.15, 0.15]
    td_offset_s: -0.012
    # added to td_offset_s when sensor_site is upper_back (s): the force reaches the upper trunk later (population). [-0.15, 0.15]
    upper_back_td_shift_s: -0.006
    # free_fall_edges at the pelvis, with a gyro: time the events at the point this far forward of the sensor (m), the pelvis' centre; 0: at the sensor. [0.0, 0.3]
    pelvis_lever_arm_m: 0.08
    # added to td_offset_s when the events are timed at the pelvis' centre (s, population). [-0.15, 0.15]
    pelvis_centre_td_shift_s: -0.003
    # added to edge_toeoff_lag_s when the events are timed at the pelvis' centre (s, population). [-0.15, 0.15]
    pelvis_centre_edge_lag_shift_s: -0.004
    # added to edge_toeoff_lag_step_gain when the events are timed at the pelvis' centre (s/s, population). [-1.0, 1.0]
    pelvis_centre_edge_gain_shift: 0.24
    # added to the free_fall_edges toe-off (s): 0 for the population, the athlete's from calibrate_athlete. [-0.15, 0.15]
    to_offset_s: 0.0
    # added to the free_fall_edges toe-off per second of the stream's step time away from 0.35 s (s/s): 0 for the population, the athlete's from calibrate_athlete when its bags span rhythms. [-1.0, 1.0]
    to_offset_step_gain: 0.0
    # free_fall_edges: the unloading edge's foot lies this much before the force's toe-off at a 0.35 s step (s, population). [-0.15, 0.15]
    edge_toeoff_lag_s: 0.031
    # free_fall_edges: the unloading edge's lag grows this much per second of the stream's step time (s/s, population; rhythm clamped to 0.25-0.45 s; 0: one lag). [-1.0, 1.0]
    edge_toeoff_lag_step_gain: 0.3
    # free_fall_edges toe-off: auto (per stream, the cue with steadier contact times; the unloading edge when sensor_site is upper_back), edge (unloading edge), ap_minimum (AP minimum) or free_fall_level (the pelvis' centre's fall through level_toeoff_g). one of: auto, edge, ap_minimum, free_fall_level.
    toeoff_cue: "auto"
    # free_fall_edges at the pelvis' centre: a toe-off cue where its vertical specific force falls through this level after the stance's peak (g; 0: none). [0.0, 1.0]
    level_toeoff_g: 0.3
    # free_fall_edges: the free-fall level crossing lies this much before the force's toe-off at a 0.35 s step (s, population). [-0.15, 0.15]
    level_toeoff_lag_s: 0.033
    # free_fall_edges: the level crossing's lag grows this much per second of the stream's step time (s/s, population). [-1.0, 1.0]
    level_toeoff_lag_step_gain: 0.51
    # free_fall_edges: the toe-off lags' rhythm is the median of this many step times, the stance's own and those before it. [1, 9]
    rhythm_steps: 4
    # free_fall_edges: the loading edge is the first rise through this fraction of the stance peak. [0.05, 0.95]
    td_edge_fraction: 0.3
    # free_fall_edges: the unloading edge is the last fall through this fraction of the stance peak. [0.05, 0.95]
    to_edge_fraction: 0.4
    # where the IMU is worn, for the foot labels: pelvis (sacrum, lower back), upper_back, or auto (label only where both rules agree). one of: auto, pelvis, upper_back.
    sensor_site: "auto"
    # samples used to learn units, rate, gravity and levels (s). [0.2, 10.0]
    warmup_s: 1.0
    # time constant of the gravity estimate (s). [0.5, 60.0]
    gravity_tau_s: 4.0
    # causal low-pass for detection (Hz). [2.0, 100.0]
    detect_cutoff_hz: 15.0
    # zero-phase low-pass for event timing (Hz). [2.0, 100.0]
    event_cutoff_hz: 20.0
    # hysteresis ON level, fraction of the flight-to-peak range. [0.01, 0.99]
    on_fraction: 0.35
    # hysteresis OFF level, fraction of the range (< on_fraction). [0.01, 0.99]
    off_fraction: 0.25
    # shortest plausible contact (s). [0.02, 1.0]
    min_contact_s: 0.08
    # longest plausible contact (s). [0.05, 2.0]
    max_contact_s: 0.45
    # shortest step, also the refractory time (s). [0.05, 2.0]
    min_step_s: 0.2
    # longest step that still gives a step time (s). [0.1, 5.0]
    max_step_s: 1.0
    # smallest flight-to-peak range that counts as running (g). [0.05, 10.0]
    min_range_g: 0.8
    # samples this late are still put in order (s); adds as much latency. [0.0, 0.5]
    reorder_window_s: 0.004
    # a stamp this much older than the newest resets the detector (s). [0.01, 60.0]
    time_jump_reset_s: 0.5
    # subscription queue depth (a 500-1000 Hz stream needs about 1 s). [1, 100000] Read-only (restart to change).
    qos_depth: 1000
    # subscription reliability. one of: best_effort, reliable. Read-only (restart to change).
    qos_reliability: "best_effort"
    # period of /diagnostics (s). [0.1, 60.0] Read-only (restart to change).
    diagnostics_period_s: 1.0
    # log one INFO line per stance or step (at most one per second); false: the start, exit and link (matched) lines only.
    log_steps: true
    # after handling the queued IMU messages, wait this long so that one wake-up serves several (s), except while a stance's toe-off search runs; 0: one wake-up per message. [0.0, 0.05] Read-only (restart to change).
    batch_period_s: 0.005

load_estimator:
  ros__parameters:
    # load model. one of: msd, direct, direct_balanced, spring_mass, linear_transfer, three_mass, clark_impulse, msd_impact, ks, ksas, ksaa.
    model: "msd"
    # runner's mass (kg) for newtons; 0 = unknown: only N/kg and BW are published. [20.0, 300.0] or 0 (unknown)
    body_mass_kg: 0.0
    # zero-phase low-pass of the trunk signal before fitting (Hz). [1.0, 100.0]
    cutoff_hz: 10.0
    # rate of the model's uniform grid and of the grf output (Hz). [20.0, 2000.0]
    grid_rate_hz: 250.0
    # msd objective: constrained (physics added) or seed (the paper's). one of: constrained, seed.
    objective: "constrained"
    # grid points refined by the local fit. [1, 20]
    n_starts: 1
    # evaluation budget of each local fit: bounds a step's worst-case fit time. [4, 200]
    max_nfev: 12
    # weight of the impulse balance (constrained). [0.0, 1000.0]
    impulse_weight: 3.0
    # weight of zero force at touch-down and toe-off (constrained). [0.0, 1000.0]
    edges_weight: 1.0
    # weight of negative force while searching (constrained). [0.0, 1000.0]
    nonnegativity_weight: 3.0
    # weight of negative force in the final solve (constrained). [0.0, 10000.0]
    nonnegativity_final_weight: 30.0
    # weight of the prior on the dynamic parameters (0: none). [0.0, 100.0]
    prior_weight: 0.1
    # prior centre of m1/m2 (literature default; calibrate_athlete sets the athlete's). [0.01, 1000.0]
    prior_lam: 11.5
    # prior centre of k1/m1 (s^-2). [1.0, 1000000.0]
    prior_w1_sq: 400.0
    # prior centre of k2/m2 (s^-2). [1.0, 10000000.0]
    prior_w2_sq: 10000.0
    # prior centre of the damping ratio. [0.001, 100.0]
    prior_zeta: 0.7
    # prior spread of (lam, w1_sq, w2_sq, zeta) in natural-log units (4 values > 0).
    prior_log_sd: [0.7, 1.1, 1.1, 1.1]
    # msd: use the prior centre as the dynamics and fit the initial state only (linear, fast).
    fixed_dynamics: false
    # lower bound of m1/m2. [0.01, 1000.0]
    lam_min: 1.0
    # upper bound of m1/m2. [0.01, 1000.0]
    lam_max: 20.0
    # lower bound of k1/m1 (s^-2). [1.0, 1000000.0]
    w1_sq_min: 40.0
    # upper bound of k1/m1 (s^-2). [1.0, 1000000.0]
    w1_sq_max: 3000.0
    # lower bound of k2/m2 (s^-2). [1.0, 10000000.0]
    w2_sq_min: 300.0
    # upper bound of k2/m2 (s^-2). [1.0, 10000000.0]
    w2_sq_max: 80000.0
    # lower bound of the damping ratio. [0.001, 100.0]
    zeta_min: 0.02
    # upper bound of the damping ratio. [0.001, 100.0]
    zeta_max: 3.0
    # linear_transfer: coefficients from calibrate_athlete (empty: not calibrated).
    # lt_coefficients: [] (set by calibrate_athlete)
    # linear_transfer: FIR taps on each side of a sample. [0, 200]
    lt_half_taps: 10
    # linear_transfer: sine harmonics of the stance shape. [0, 50]
    lt_harmonics: 6
    # linear_transfer: step time over contact time when no step time is known. [1.01, 20.0]
    lt_step_ratio_nominal: 2.5
    # linear_transfer: rescale each step so its impulse balances body weight.
    lt_balance_impulse: false
    # linear_transfer: zero-phase low-pass of the trunk signal (Hz). [1.0, 100.0]
    lt_cutoff_hz: 10.0
    # linear_transfer: rate the coefficients were fitted at (Hz). [20.0, 2000.0]
    lt_grid_rate_hz: 250.0
    # three_mass: weight of the prior on its six dynamic parameters (0: none). [0.0, 100.0]
    three_mass_prior_weight: 0.1
    # clark_impulse, msd_impact: lower limb's vertical touch-down velocity the impact stops (m/s). [0.0, 20.0]
    impact_velocity_mps: 1.0
    # clark_impulse, msd_impact: lower limb's share of body mass (Clark et al. 2017). [0.0, 0.5]
    lower_limb_fraction: 0.08
    # clark_impulse, msd_impact: smallest trunk peak prominence (g) taken as an impact transient. [0.0, 10.0]
    trunk_prominence_bw: 0.2
    # clark_impulse, msd_impact: impact half-width over its peak time (Clark et al. 2017: 1). [0.1, 1.0]
    half_width_ratio: 1.0
    # clark_impulse, msd_impact: low-pass of the trunk signal before its transient is searched (Hz). [1.0, 1000.0]
    trunk_cutoff_hz: 30.0
    # body mass at calibration (kg); 0: not a calibration file. [20.0, 300.0] or 0 (unknown)
    calibration_body_mass_kg: 0.0
    # calibrate_athlete's record: inputs, stance count, date, cross-validated metrics (JSON).
    calibration_provenance: ""
    # standing leg length, great trochanter to the ground (m): the leg stiffness and the segmented-leg models ks, ksas, ksaa (segment lengths by Winter's ratios; required by them); 0 = unknown. [0.4, 1.4] or 0 (unknown)
    leg_length_m: 0.0
    # running speed (m/s, a treadmill's) for the leg stiffness and the session; 0 = unknown (a geometry_msgs/TwistStamped on the 'speed' topic overrides it live). [0.5, 12.0] or 0 (unknown)
    running_speed_mps: 0.0
    # period of the 'session' summary (s, wall clock; sent only when steps came). [0.1, 3600.0] Read-only (restart to change).
    session_period_s: 10.0
    # a bout of running ends after this long without a running step (s). [0.5, 600.0] Read-only (restart to change).
    running_timeout_s: 5.0
    # subscription queue depth (a 500-1000 Hz stream needs about 1 s). [1, 100000] Read-only (restart to change).
    qos_depth: 1000
    # subscription reliability. one of: best_effort, reliable. Read-only (restart to change).
    qos_reliability: "best_effort"
    # period of /diagnostics (s). [0.1, 60.0] Read-only (restart to change).
    diagnostics_period_s: 1.0
    # log one INFO line per stance or step (at most one per second); false: the start, exit and link (matched) lines only.
    log_steps: true
