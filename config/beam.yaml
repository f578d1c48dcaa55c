# beam_observer parameters: one file for every node and for the CLI.
# Units: SI (m, kg, N, s, Hz).  See README.md, "Parameters", for every name.
# The mechanical values are illustrative (the paper does not print them):
# an aluminium strip 50 mm x 5 mm carrying a 0.5 kg body on a spring.
/**:
  ros__parameters:
    beam:
      length: 1.875              # l, m
      body_position: 1.378       # l0, m
      linear_density: 0.675      # rho, kg/m
      bending_stiffness: 36.46   # EI, N m^2
      body_mass: 0.5             # m, kg
      spring_stiffness: 100.0    # kappa, N/m
      damping_ratio: 0.0         # zeta of the model, modal damping 2 zeta omega_j (identify writes it)
      sensor_positions: [0.075, 0.716, 1.128, 1.555]   # l_1..l_4, m
      patch_starts: [0.20, 1.60] # a_p, m
      patch_ends: [0.35, 1.75]   # e_p, m
    modes: 16                    # N
    output_model: paper          # paper | physical
    observer:
      method: sampled            # sampled | zoh | kalman
      rate: 1000.0               # Hz
      gains: [6.0, 6.0, 6.0, 6.0, 6.0]   # gamma_s, one per output
      kalman:                    # used when method: kalman
        measurement_sigma: [0.001]   # per output (one value: all), in output units
        process_sigma: 0.1       # random body force held over each sample, N
    plant:
      # The simulated beam is richer than the observer's model: 100 exact modes
      # (the observer keeps `modes`), so ||e||^2 stops at the spillover floor
      # instead of falling to round-off.  plant.modes: 16 (= modes) is the
      # matched case; plant.model: fem (with output_model: physical) is an
      # independent finite-element beam; plant.beam.KEY overrides beam.KEY for
      # the plant only.  See docs/spillover.md.
      modes: 100                 # plant.modes, >= modes
      model: modal               # modal | fem
      rate: 1000.0               # Hz
      publish_clock: false
      real_time_factor: 1.0
      input_limits: [44.5, 0.34] # |u|: shaker body force N, then each piezo patch N m
      command_timeout: 0.0       # s of plant time a command holds (0 = until the next)
      max_catch_up: 1            # samples a late tick may publish (wall clock; 1 = none)
      damping_ratio: 0.0         # zeta: modal damping 2 zeta omega_j (0: the paper's lossless beam)
      input:
        kind: sine               # zero | step | sine | chirp (added to commands) | command
        channel: 0               # 0 = body force (N); p = piezo patch p (N m)
        amplitude: 1.0
        frequency: 2.0           # Hz
    controller:                  # controller_node (launch controller:=true): u = -K zbar
      mode_weights: [10.0, 10.0, 10.0, 10.0]  # 1/J on modes 1-4, the others 0 (docs/control.md)
      input_weights: [5.05e-4, 86500.0]  # 1/N^2, then 1/(N m)^2 per patch
      limits: [44.5, 0.34]       # N, N m: within plant.input_limits
      enabled: true
      check_modes: 100           # plant modes of the spillover check at start
      estimate_timeout: 0.05     # s: older estimates are stale (command zero once)
      max_delay: 3               # periods: later commands are replaced by zero (checked 1 .. 3)
