# running_load's two nodes, their parameters by tier (generated from the package's declarations: edit those,
# then `python -m running_load.pipeline.config > config/params.yaml`). Load with:
#   ros2 run running_load stance_detector --ros-args --params-file config/params.yaml
# The offline tools (reprocess_bag, calibrate_athlete --params-file) read the same file. What you set is
# active; below it every other parameter with its default, commented out: uncomment a line to change it.

stance_detector:
  ros__parameters:

    # ---- What you set
    # auto: detect g in the warm-up and convert it (a warning says so); mps2: REP-145, a stream in g is refused; g:
    # always converted. one of: auto, mps2, g.
    accel_units: "auto"
    # the sensor's range: samples within 1 % of it mark the stance CLIPPED. [1.0, 200.0] g.
    accel_range_g: 16.0
    # take the vertical from the Imu orientation (where its covariance is reported) instead of the signal.
    use_orientation: false
    # auto: the vertical is gravity as estimated from the signal; or the sensor axis along the trunk, used as recorded
    # (no tilt correction). one of: auto, x, -x, y, -y, z, -z.
    vertical_axis: "auto"
    # auto: forward is the horizontal direction of propulsion minus braking; or the sensor axis that points forward,
    # used as recorded. one of: auto, x, -x, y, -y, z, -z.
    ap_axis: "auto"
    # where the IMU is worn: pelvis (sacrum, lower back), upper_back, or auto (the feet labelled only where both
    # sites' rules agree). one of: auto, pelvis, upper_back.
    sensor_site: "auto"
    # subscription reliability. one of: best_effort, reliable. Read-only (restart to change).
    qos_reliability: "best_effort"
    # log one INFO line per stance or step (at most one per second); false: the start, exit and link (matched) lines
    # only.
    log_steps: true

    # ---- Advanced tuning (the defaults are the validated ones)
    # samples used to learn units, rate, gravity and levels, then processed. [0.2, 10.0] s.
    # warmup_s: 1.0
    # time constant of the running gravity estimate. [0.5, 60.0] s.
    # gravity_tau_s: 4.0
    # causal low-pass of the vertical signal for detection. [2.0, 100.0] Hz.
    # detect_cutoff_hz: 15.0
    # zero-phase low-pass of the window that times the events. [2.0, 100.0] Hz.
    # event_cutoff_hz: 20.0
    # hysteresis ON level, fraction of the flight-to-peak range. [0.01, 0.99].
    # on_fraction: 0.35
    # hysteresis OFF level, fraction of the range (below on_fraction). [0.01, 0.99].
    # off_fraction: 0.25
    # shortest plausible contact. [0.02, 1.0] s.
    # min_contact_s: 0.08
    # longest plausible contact. [0.05, 2.0] s.
    # max_contact_s: 0.45
    # shortest step (touch-down to touch-down), also the refractory time. [0.05, 2.0] s.
    # min_step_s: 0.2
    # longest step that still gives a step time. [0.1, 5.0] s.
    # max_step_s: 1.0
    # smallest flight-to-peak range of the vertical signal that counts as running. [0.05, 10.0] g.
    # min_range_g: 0.8
    # block over which the flight minimum and stance maximum are taken (it must hold a whole step). [0.1, 5.0] s.
    # level_block_s: 0.5
    # samples this late are still put in order; every sample waits this long. [0.0, 0.5] s.
    # reorder_window_s: 0.004
    # a gap longer than this many sample periods (and 20 ms) aborts the open stance. [1.5, 100.0].
    # gap_factor: 5.0
    # a stamp this much older than the newest resets the detector. [0.01, 60.0] s.
    # time_jump_reset_s: 0.5
    # samples kept in memory: memory is bounded by time, not by the session. [1.0, 60.0] s.
    # buffer_s: 3.0
    # the running flag drops after this long without a valid stance. [0.1, 600.0] s.
    # running_timeout_s: 2.0
    # free_fall_edges: the loading edges' tangents to free fall; ap_extrema: the AP extrema; vertical_levels:
    # crossings of the vertical near its flight level. one of: free_fall_edges, ap_extrema, vertical_levels.
    # event_method: "free_fall_edges"
    # free_fall_edges: the loading edge is the first rise through this fraction of the stance's peak. [0.05, 0.95].
    # td_edge_fraction: 0.3
    # free_fall_edges: the unloading edge is the last fall through this fraction of the stance's peak. [0.05, 0.95].
    # to_edge_fraction: 0.4
    # free_fall_edges toe-off: auto (per stream, the cue whose contact times vary least; the unloading edge at the
    # upper back), edge, ap_minimum, or free_fall_level (the pelvis' centre falling through level_toeoff_g). one of:
    # auto, edge, ap_minimum, free_fall_level.
    # toeoff_cue: "auto"
    # free_fall_edges at the pelvis' centre: a toe-off cue where its vertical specific force falls through this level
    # after the stance's peak; 0: none. [0.0, 1.0] g.
    # level_toeoff_g: 0.3
    # the toe-off lags' rhythm is the median of this many step times, the stance's own and those before it. [1, 9].
    # rhythm_steps: 4
    # free_fall_edges at the pelvis, with a gyro: time the events at the point this far forward of the sensor, the
    # pelvis' centre (half the PSIS-ASIS distance); 0: at the sensor. [0.0, 0.3] m.
    # pelvis_lever_arm_m: 0.08
    # vertical_levels: the touch-down level, fraction of the range. [0.01, 0.99].
    # td_level_fraction: 0.05
    # vertical_levels: the toe-off level, fraction of the range. [0.01, 0.99].
    # to_level_fraction: 0.08
    # samples kept before the touch-down in the stance window (the models' filter). [0.005, 0.5] s.
    # pad_s: 0.04
    # how far before the rising anchor a touch-down may lie. [0.005, 0.3] s.
    # td_search_s: 0.05
    # how far after it. [0.0, 0.1] s.
    # td_search_after_s: 0.01
    # how far after the falling anchor a toe-off may lie; a stance is declared this (and 0.05 / event_cutoff_hz) after
    # it. [0.005, 0.3] s.
    # to_search_s: 0.04
    # subscription queue depth (a 500-1000 Hz stream needs about 1 s). [1, 100000]. Read-only (restart to change).
    # qos_depth: 1000
    # period of /diagnostics. [0.1, 60.0] s. Read-only (restart to change).
    # diagnostics_period_s: 1.0
    # after handling the queued IMU messages, wait this long so that one wake-up serves several, except while a
    # stance's toe-off search runs; 0: one wake-up per message. [0.0, 0.05] s. Read-only (restart to change).
    # batch_period_s: 0.005

    # ---- Calibration (population values; calibrate_athlete writes the athlete's)
    # added to the free_fall_edges touch-down: the pelvis' lag behind the force's 20 N contact (population: Hamner
    # 2013, 7 runners). [-0.15, 0.15] s.
    # td_offset_s: -0.012
    # added to td_offset_s when sensor_site is upper_back: the force reaches the upper trunk later (population).
    # [-0.15, 0.15] s.
    # upper_back_td_shift_s: -0.006
    # added to the free_fall_edges toe-off: 0 for the population, the athlete's from calibrate_athlete. [-0.15, 0.15]
    # s.
    # to_offset_s: 0.0
    # added to the toe-off per second of the stream's rhythm away from 0.35 s: 0 for the population, the athlete's
    # from calibrate_athlete. [-1.0, 1.0] s/s.
    # to_offset_step_gain: 0.0
    # free_fall_edges: the unloading edge's foot lies this much before the force's toe-off at a 0.35 s step
    # (population). [-0.15, 0.15] s.
    # edge_toeoff_lag_s: 0.031
    # the unloading edge's lag grows this much per second of step time (population; the rhythm clamped to 0.25-0.45
    # s). [-1.0, 1.0] s/s.
    # edge_toeoff_lag_step_gain: 0.3
    # the free-fall level crossing lies this much before the force's toe-off at a 0.35 s step (population). [-0.15,
    # 0.15] s.
    # level_toeoff_lag_s: 0.033
    # the level crossing's lag grows this much per second of step time (population). [-1.0, 1.0] s/s.
    # level_toeoff_lag_step_gain: 0.51
    # added to td_offset_s when the events are timed at the pelvis' centre (population). [-0.15, 0.15] s.
    # pelvis_centre_td_shift_s: -0.003
    # added to edge_toeoff_lag_s at the pelvis' centre (population). [-0.15, 0.15] s.
    # pelvis_centre_edge_lag_shift_s: -0.004
    # added to edge_toeoff_lag_step_gain at the pelvis' centre (population). [-1.0, 1.0] s/s.
    # pelvis_centre_edge_gain_shift: 0.24

load_estimator:
  ros__parameters:

    # ---- What you set
    # load model. one of: msd, direct, direct_balanced, spring_mass, linear_transfer, three_mass, clark_impulse,
    # msd_impact, ks, ksas, ksaa.
    model: "msd"
    # runner's mass for newtons; 0 = unknown: only N/kg and BW are published. [20.0, 300.0] kg or 0 (unknown).
    body_mass_kg: 0.0
    # standing leg length, great trochanter to the ground: the leg stiffness and the segmented-leg models ks, ksas,
    # ksaa (segment lengths by Winter's ratios; required by them); 0 = unknown. [0.4, 1.4] m or 0 (unknown).
    leg_length_m: 0.0
    # running speed (a treadmill's) for the leg stiffness and the session; 0 = unknown (a geometry_msgs/TwistStamped
    # on the 'speed' topic overrides it live). [0.5, 12.0] m/s or 0 (unknown).
    running_speed_mps: 0.0
    # subscription reliability. one of: best_effort, reliable. Read-only (restart to change).
    qos_reliability: "best_effort"
    # log one INFO line per stance or step (at most one per second); false: the start, exit and link (matched) lines
    # only.
    log_steps: true

    # ---- Advanced tuning (the defaults are the validated ones)
    # zero-phase low-pass of the trunk signal before fitting. [1.0, 100.0] Hz.
    # cutoff_hz: 10.0
    # rate of the model's uniform grid and of the grf output. [20.0, 2000.0] Hz.
    # grid_rate_hz: 250.0
    # msd objective: constrained (physics added) or seed (the paper's). one of: constrained, seed.
    # objective: "constrained"
    # grid points refined by the local fit. [1, 20].
    # n_starts: 1
    # evaluation budget of each local fit: bounds a step's worst-case fit time. [4, 200].
    # max_nfev: 12
    # weight of the impulse balance (constrained). [0.0, 1000.0].
    # impulse_weight: 3.0
    # weight of zero force at touch-down and toe-off (constrained). [0.0, 1000.0].
    # edges_weight: 1.0
    # weight of negative force while searching (constrained). [0.0, 1000.0].
    # nonnegativity_weight: 3.0
    # weight of negative force in the final solve (constrained). [0.0, 10000.0].
    # nonnegativity_final_weight: 30.0
    # lower bound of m1/m2. [0.01, 1000.0].
    # lam_min: 1.0
    # upper bound of m1/m2. [0.01, 1000.0].
    # lam_max: 20.0
    # lower bound of k1/m1. [1.0, 1000000.0] s^-2.
    # w1_sq_min: 40.0
    # upper bound of k1/m1. [1.0, 1000000.0] s^-2.
    # w1_sq_max: 3000.0
    # lower bound of k2/m2. [1.0, 10000000.0] s^-2.
    # w2_sq_min: 300.0
    # upper bound of k2/m2. [1.0, 10000000.0] s^-2.
    # w2_sq_max: 80000.0
    # lower bound of the damping ratio. [0.001, 100.0].
    # zeta_min: 0.02
    # upper bound of the damping ratio. [0.001, 100.0].
    # zeta_max: 3.0
    # linear_transfer: rescale each step so its impulse balances body weight.
    # lt_balance_impulse: false
    # linear_transfer: zero-phase low-pass of the trunk signal. [1.0, 100.0] Hz.
    # lt_cutoff_hz: 10.0
    # three_mass: weight of the prior on its six dynamic parameters (0: none). [0.0, 100.0].
    # three_mass_prior_weight: 0.1
    # clark_impulse, msd_impact: lower limb's vertical touch-down velocity the impact stops (m/s). [0.0, 20.0].
    # impact_velocity_mps: 1.0
    # clark_impulse, msd_impact: lower limb's share of body mass (Clark et al. 2017). [0.0, 0.5].
    # lower_limb_fraction: 0.08
    # clark_impulse, msd_impact: smallest trunk peak prominence (g) taken as an impact transient. [0.0, 10.0].
    # trunk_prominence_bw: 0.2
    # clark_impulse, msd_impact: impact half-width over its peak time (Clark et al. 2017: 1). [0.1, 1.0].
    # half_width_ratio: 1.0
    # clark_impulse, msd_impact: low-pass of the trunk signal before its transient is searched (Hz). [1.0, 1000.0].
    # trunk_cutoff_hz: 30.0
    # period of the 'session' summary (wall clock; sent only when steps came). [0.1, 3600.0] s. Read-only (restart to
    # change).
    # session_period_s: 10.0
    # a bout of running ends after this long without a running step. [0.5, 600.0] s. Read-only (restart to change).
    # running_timeout_s: 5.0
    # subscription queue depth (a 500-1000 Hz stream needs about 1 s). [1, 100000]. Read-only (restart to change).
    # qos_depth: 1000
    # period of /diagnostics. [0.1, 60.0] s. Read-only (restart to change).
    # diagnostics_period_s: 1.0

    # ---- Calibration (population values; calibrate_athlete writes the athlete's)
    # weight of the prior on the dynamic parameters (0: none). [0.0, 100.0].
    # prior_weight: 0.1
    # prior centre of m1/m2 (Clark et al. 2017; calibrate_athlete sets the athlete's). [0.01, 1000.0].
    # prior_lam: 11.5
    # prior centre of k1/m1 (Morin et al. 2005). [1.0, 1000000.0] s^-2.
    # prior_w1_sq: 400.0
    # prior centre of k2/m2. [1.0, 10000000.0] s^-2.
    # prior_w2_sq: 10000.0
    # prior centre of the damping ratio. [0.001, 100.0].
    # prior_zeta: 0.7
    # prior spread of (lam, w1_sq, w2_sq, zeta) in natural-log units (4 values > 0).
    # prior_log_sd: [0.7, 1.1, 1.1, 1.1]
    # msd: use the prior centre as the dynamics and fit the initial state only (linear, fast).
    # fixed_dynamics: false
    # linear_transfer: coefficients from calibrate_athlete (empty: not calibrated).
    # lt_coefficients: []  (written by calibrate_athlete)
    # linear_transfer: FIR taps on each side of a sample. [0, 200].
    # lt_half_taps: 10
    # linear_transfer: sine harmonics of the stance shape. [0, 50].
    # lt_harmonics: 6
    # linear_transfer: step time over contact time when no step time is known. [1.01, 20.0].
    # lt_step_ratio_nominal: 2.5
    # linear_transfer: rate the coefficients were fitted at. [20.0, 2000.0] Hz.
    # lt_grid_rate_hz: 250.0
    # body mass at calibration; 0: not a calibration file. [20.0, 300.0] kg or 0 (unknown).
    # calibration_body_mass_kg: 0.0
    # calibrate_athlete's record: inputs, stance count, date, cross-validated metrics (JSON).
    # calibration_provenance: ""
