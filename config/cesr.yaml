# Configuration of the simulated CESR-like ring, its soft IOC and the tuner.
# Every key is documented in docs/; unknown keys are refused with an error.
ring: {}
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
  # One-pass knob scan: per-side range ends n_sigma noise above the lowest value.
  scan: {n_sigma: 5.0, min_points: 6, max_points: 25, fit_window: 6.0}
  # SPEA2 with resampling; variation parameters are the paper's Table IV.
  spea2: {population: 30, archive: null, generations: 30, resample_every: 7, resample_mode: mean,
          p_var_swap: 0.0, p_indiv_mut: 1.0, p_var_mut: 0.1, p_indiv_recomb: 1.0, p_var_recomb: 1.0,
          eta_mut: 20.0, eta_recomb: 15.0}
daemon:
  # Control PV prefix and run archive directory ($TUNER_DATA_DIR overrides data_dir).
  prefix: "TUNER:"
  data_dir: data/runs
  # Empty: build knobs at start-up from this misaligned model lattice (not the machine).
  knob_file: ""
  model: {seed: 2024, state: corrected, count: 16}
  # Write access to the control PVs: empty lists allow every host / user.
  access: {hosts: [], users: []}
  # Setpoint limits and largest change per write, in PV units (urad, 1/m).
  limits:
    kicker: {low: -1000.0, high: 1000.0, max_step: 50.0}
    skew: {low: -0.05, high: 0.05, max_step: 0.005}
  # Faults that pause a run: current below min_current [mA], VBSM older than vbsm_max_age [s]
  # or outside [vbsm_low, vbsm_high] [um]; the fault after max_faults ends the run in FAULT.
  watch: {min_current: 1.0, vbsm_max_age: 2.0, vbsm_low: 0.1, vbsm_high: 1000.0, max_faults: 3}
  # Beam-size averaging: n_readings, mean of those within window [um] of the minimum, min_good needed.
  measure: {settle_time: 0.5, n_readings: 10, window: 4.0, min_good: 5, max_retries: 3}
  run: {algorithm: RCDS, n_knobs: 8, on_finish: best, on_abort: restore}
