# Configuration of the simulated CESR-like ring, its soft IOC and the tuner.
# Every key is documented in docs/; unknown keys are refused with an error.
ring:
  # The simulated ring (docs/ring.md).  SI units: m, rad, 1/m, eV, V.
  lattice:
    energy_ev: 5.3e+9
    circumference_m: 768.0
    n_cells: 50               # FODO cells, one sector dipole each
    dipole_length_m: 6.16     # sets rho = 49 m, hence the energy spread
    dipole_gradient_per_m2: 1.0e-3   # a weak focusing gradient: J_x < 1 raises eps_x
    quad_length_m: 0.6
    sext_length_m: 0.25
    tunes: [11.29, 8.79]      # fitted with the QF/QD families
    chromaticity: [1.0, 1.0]  # fitted with the SF/SD families
    vbsm_cell: 1              # the VBSM source point is in this cell's dipole
    vbsm_fraction: 0.85       # ... at this fraction of its length
    vbsm_beta_m: [4.8, 15.5]  # matched with the four nearest quadrupoles
    undulator_cell: 26
    undulator_length_m: 2.0
    n_extra_vkicks: 7         # 50 kickers by the QDs plus these by QFs = 57
    n_skew_quads: 24
    rf_voltage_v: 6.0e+6
    harmonic_number: 1281
  # The elements that play each role (docs/rings.md): selectors with keys class (pyAT class name), name
  # (regular expression matching the whole FamName), every (every k-th), index (0-based positions) and
  # place: after (insert a thin element for the role after each selected one).  Counts come from these.
  families:
    vertical_correctors: {name: 'VKICK\d+'}
    horizontal_correctors: {name: 'HCOR\d+'}
    skew_quads: {name: 'SKQ\d+'}
    bpms: {name: 'BPM\d+'}
    vbsm: {name: VBSM}        # exactly one element: the beam size is computed at its entrance
    undulator_bpms: {name: 'UNDBPM\d+'}
  errors:
    # rms values of Gaussian errors, truncated (redrawn) beyond truncation_sigma
    truncation_sigma: 2.5
    quad_offset_m: [200.0e-6, 200.0e-6]   # [x, y]
    quad_roll_rad: 200.0e-6
    quad_strength_rel: 1.0e-3
    sext_offset_m: [200.0e-6, 300.0e-6]
    sext_roll_rad: 200.0e-6
    sext_strength_rel: 1.0e-3
    dipole_roll_rad: 150.0e-6
    dipole_strength_rel: 2.0e-4
    bpm_offset_m: [100.0e-6, 100.0e-6]
    bpm_gain_rel: 0.01
    bpm_roll_rad: 2.0e-4                  # after beam-based calibration
    bpm_resolution_m: 2.0e-6              # one reading
  orbit_correction:
    iterations: 4
    svd_cut: 1.0e-3            # singular values kept relative to the largest
    error_ramp: [0.25, 0.5, 1.0]
  coupling_correction:
    iterations: 3
    rf_shift_hz: 500.0         # dispersion measurement
    coupling_noise: 5.0e-3     # phase-resolved local coupling, rms per value
    measurement_averages: 4    # BPM readings averaged per orbit
    weight_orbit_m: 50.0e-6    # weight of the vertical orbit in the fit
    lm_damping: 1.0e-3
  surrogate:
    kick_step_rad: 2.0e-5       # finite-difference steps
    skew_step_per_m: 2.0e-4
    max_kick_change_rad: 50.0e-6   # validated range from the linearisation point
    max_skew_change_per_m: 5.0e-4
    relinearise: false          # beyond the range: re-linearise, or refuse
    feed_down_kick_rad: 2.9e-5  # rms kick change whose sextupole feed-down is linearised (50 urad / sqrt 3)
ioc:
  # Soft IOC (docs/iocsim.md).  Times in s, rates in Hz, current in mA.
  settle_time: 0.5        # magnet ramp time; --settle-time overrides
  vbsm_rate: 10.0         # beam-size monitor updates; --rate overrides
  orbit_rate: 5.0         # BPM updates
  beam_current: 200.0
  current_noise: 0.05
  # PV names; {n} is the 1-based index within the family.
  pv: {kicker_sp: "CESR:VKICK:{n:02d}:SP", kicker_rb: "CESR:VKICK:{n:02d}:RB",
       skew_sp: "CESR:SKQ:{n:02d}:SP", skew_rb: "CESR:SKQ:{n:02d}:RB",
       vbsm: "CESR:VBSM:SIGY", bpm: "CESR:BPM:{n:03d}:Y", undulator_bpm: "CESR:UND:BPM:{n}:Y",
       current: "CESR:BEAM:CURRENT", sim_prefix: "CESR:SIM:"}
  # Operator units and drive limits (DRVL/DRVH) of the magnet setpoints.
  kickers: {egu: urad, precision: 3, drvl: -2000.0, drvh: 2000.0}
  skew_quads: {egu: 1/m, precision: 6, drvl: -0.05, drvh: 0.05}
  bpm: {egu: mm, precision: 4}
  vbsm: {egu: um, precision: 2}
  # VBSM noise [m]: Gaussian core (relative, absolute floor) plus a high-side exponential tail.
  vbsm_noise: {relative_resolution: 0.04, absolute_resolution: 5.0e-7, tail_probability: 0.3, tail_scale: 6.0e-6}
knobs:
  # Knobs taken by KnobSet.subset() without an argument (the paper's 8).
  count: 8
  # Corrector families, matched by name prefix.  scale is the physical size of
  # one scaled unit, the space in which the Hessian is diagonalised (docs/knobs.md);
  # fd_step is the finite-difference step of the full-Hessian check.
  families:
    kicker: {prefix: VKICK, unit: rad, scale: 1.0e-5, fd_step: 2.0e-5}
    skew: {prefix: SKQ, unit: 1/m, scale: 3.0e-5, fd_step: 2.0e-4}
  # k15 raises the model emittance by emittance_increase [m rad]; scan step = step_fraction * k15.
  step_rule: {emittance_increase: 15.0e-12, step_fraction: 0.2857142857142857}
algorithms:
  # Beam-size averaging rule (docs/algorithms.md): readings per set, acceptance
  # window above the set's minimum [m], fewest good readings, fresh sets at most.
  measurement: {n_readings: 10, window: 4.0e-6, min_good: 5, max_retries: 3}
  # Target orbit at the undulator BPMs [m]; null means zero.
  orbit: {target: null}
  # RCDS in unit-box coordinates (Huang's MATLAB defaults).
  rcds: {step: 0.02, tol: 1.0e-5, max_iter: 100, max_eval: 1500, n_points: 6,
         step_shrink: 1.2, max_step: 0.1, accept_sigma: 3.0, fit_window: 6.0}
  # Trust-region Bayesian optimisation (docs/algorithms.md): budget, initial design, acquisition,
  # trust-region side (unit box) and its rules, lost-beam exclusion, candidates, modelled power of the value.
  bo: {max_eval: 100, n_init: 4, acquisition: ei, beta: 2.0, length_init: 0.4, length_min: 0.01,
       length_max: 0.4, success_tol: 2, failure_tol: 3, lost_radius: 0.5, n_candidates: 1000, output_power: 2.0,
       ard: false, prior_mean: max}
  # One-pass knob scan: per-side range ends n_sigma noise above the lowest value.
  scan: {n_sigma: 5.0, min_points: 6, max_points: 25, fit_window: 6.0}
  # SPEA2 with resampling; variation parameters are the paper's (its "SPEA2 Parameters" table).
  spea2: {population: 30, archive: null, generations: 30, resample_every: 7, resample_mode: mean,
          p_var_swap: 0.0, p_indiv_mut: 1.0, p_var_mut: 0.1, p_indiv_recomb: 1.0, p_var_recomb: 1.0,
          eta_mut: 20.0, eta_recomb: 15.0}
daemon:
  # Control PV prefix; the run archives and the model-knob cache go to data_dir (absolute, or from ~
  # of the daemon's user; the TUNER_DATA_DIR environment variable overrides it).
  prefix: "TUNER:"
  data_dir: ~/.local/share/tuner/runs
  # Empty: build knobs at start-up from this misaligned model lattice (not the machine).
  knob_file: ""
  model: {seed: 2024, state: corrected, count: 16}
  # Write access to the control PVs: empty lists allow every host / user.
  access: {hosts: [], users: []}
  # The machine's PVs: setpoint name patterns ({n} counts from 1 in each family, {name} is the element's
  # device name in the ring model), the corrector names of the knob files, counts (null: what
  # ring.families selects; a number must agree with it), and the PV-unit to SI scales (kicker urad, skew 1/m, VBSM um, BPM mm);
  # connect_timeout and write_timeout in s (a write must complete and be read back held within it);
  # kicker_tolerance [urad] and skew_tolerance [1/m]: largest difference between a value written and the
  # value the IOC then holds (more is a fault: the IOC clamped or changed the setpoint).
  # ca_priority: the Channel Access priority of the daemon's channels (0-99; clients default to 0). An
  # EPICS base IOC serves a higher priority's circuit first: the daemon's put completions and readings
  # then leave ahead of the updates to archivers, alarm servers and panels (docs/operators.md).
  machine:
    kicker_setpoint: "CESR:VKICK:{n:02d}:SP"
    kicker_name: "VKICK{n:02d}"
    kicker_count: null
    kicker_scale: 1.0e-6
    skew_setpoint: "CESR:SKQ:{n:02d}:SP"
    skew_name: "SKQ{n:02d}"
    skew_count: null
    skew_scale: 1.0
    vbsm: "CESR:VBSM:SIGY"
    vbsm_scale: 1.0e-6
    vbsm_units: um
    undulator_bpms: ["CESR:UND:BPM:1:Y", "CESR:UND:BPM:2:Y", "CESR:UND:BPM:3:Y"]
    bpm_scale: 1.0e-3
    bpm_units: mm
    beam_current: "CESR:BEAM:CURRENT"
    connect_timeout: 5.0
    write_timeout: 5.0
    kicker_tolerance: 1.0e-3
    skew_tolerance: 1.0e-7
    ca_priority: 50
  # Setpoint limits and largest change per write, in PV units (urad, 1/m).
  limits:
    kicker: {low: -1000.0, high: 1000.0, max_step: 50.0}
    skew: {low: -0.05, high: 0.05, max_step: 0.005}
  # Faults that pause a run: current below min_current [mA], VBSM older than vbsm_max_age [s]
  # or outside [vbsm_low, vbsm_high] [um], or with an alarm severity of vbsm_alarm (INVALID or MAJOR) or
  # worse; the fault after max_faults ends the run in FAULT.
  watch: {min_current: 1.0, vbsm_max_age: 2.0, vbsm_low: 0.1, vbsm_high: 1000.0, vbsm_alarm: INVALID,
          max_faults: 3}
  # Beam-size averaging: n_readings, mean of those within window [um] of the minimum, min_good needed.
  measure: {settle_time: 0.5, n_readings: 10, window: 4.0, min_good: 5, max_retries: 3}
  # Defaults of the run parameter PVs (docs/pvs.md): algorithm RCDS, GA, BO, SCAN or CHAIN (the stages
  # in chain, separated by commas); knob ranges in units of each knob's k15 (rcds_range also bounds BO,
  # SCAN and chains), the RCDS and SCAN step in units of the paper's 2/7 k15; orbit_target [mm] one per
  # undulator BPM.  on_finish: best (apply the best setting) or keep; on_abort: restore (the initial
  # setpoints), keep or best.  BO's and SCAN's other options are the algorithms section's.  bo_prior:
  # MODEL gives BO (runs and chain stages) the knobs' model Hessian of the squared beam size as its prior
  # (docs/algorithms.md), NONE not.
  run:
    algorithm: RCDS
    n_knobs: 8
    rcds_step: 1.0
    rcds_range: 5.0
    rcds_max_evals: 300
    ga_population: 30
    ga_generations: 11
    ga_resample: 7
    ga_bound: 1.0
    bo_max_evals: 100
    bo_prior: MODEL
    chain: "SCAN,RCDS"
    orbit_target: [0.0, 0.0, 0.0]
    on_finish: best
    on_abort: restore
    # The largest beam size a run may provoke, as a multiple of its initial one: a setting measured
    # above it is told to the algorithm as lost and the magnets go back to the best setting.
    max_size_ratio: 3.0
    # Seed of each run's random generator (GA, BO): null draws one from the clock at START; an integer
    # (0 to 2**32 - 1) makes every run's draws the same.  The seed used is kept in the run's archive.
    seed: null
  # pvAccess beside Channel Access: every control PV also as a normative type, served on TCP port
  # `port` (clients find it by UDP search or with EPICS_PVA_NAME_SERVERS=host:port) on the interfaces
  # the CA server uses (EPICS_CAS_INTF_ADDR_LIST).  A port another server holds: pvxs serves on a free
  # one instead and the log names it.
  pva: {enabled: true, port: 5075}
  # HEARTBEAT and ELAPSED update period [s].
  heartbeat_period: 1.0
  # Shortest time between two posts of a run's progress PVs (NEVAL, PERCENT, BEST, KNOBS, HIST:*, STAGE,
  # GA:*) [s]: each client gets the newest values at most this often, not one update per evaluation.
  display_period: 0.5
studies:
  # Paper simulation studies (docs/studies.md).  Results go to out_dir/<study>/; trials are cached there.
  out_dir: data/studies
  seed: 2024              # study seed: per-trial generators from SeedSequence(seed, spawn_key=(lattice,))
  model_seed: 10000       # knobs come from this separate model lattice
  # Figs. 3/4: 1-D searches along knob j within +-min(half_width_k15 * k15_j, max_half_width) [knob units].
  knob_count: {lattices: 20, first_lattice: 1, states: [uncorrected, corrected],
               half_width_k15: 3.0, max_half_width: 10.0, xatol: 1.0e-3}
  # Tables II/III: every gene within +-half_width scaled units times the range factor (paper: 179 lattices).
  ga_genes: {lattices: 20, first_lattice: 1, state: uncorrected,
             gene_sets: [knobs8, mixed8, knobs16, knobs81, magnets81],
             half_width: 3.0, ranges: {narrow: 1.0, wide: 10.0}, population: 30, generations: 30, noise: true}
  # The range sweep (docs/studies.md): factors times ga_genes.half_width, `lattices` at every factor and
  # `table_lattices` at the two of ga_genes.ranges; suspects each alone on `suspect_lattices` at
  # suspect_factor (null: the swept factor whose 8 knobs vs 81 magnets fraction is nearest the paper's
  # narrow 0.64); k15-proportional gene boxes capped at k15_cap times the scaled box.
  ga_range: {factors: "0.1,0.3,1,3,10,30", lattices: 60, table_lattices: 179, suspect_lattices: 60,
             suspect_factor: null, k15_cap: 10.0}
  # flag: lift the surrogate's limits and flag trials beyond them; relinearise: re-linearise there (slow).
  surrogate: {validity: flag}
