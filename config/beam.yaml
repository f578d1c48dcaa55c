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
        # per output (one value: all), in output units.  Not only sensor noise: the plant's
        # modes beyond `modes` put 0.03 RMS into curvature_1..4 under the 1 N sine and 0.08
        # after a 2 N step (1e-5 into body_displacement); a filter told 1e-3 there feeds that
        # spillover into the estimate (issue 23.4, docs/noise.md)
        measurement_sigma: [0.001, 0.3, 0.3, 0.3, 0.3]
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
      wait_for_subscribers: 1    # first sample only once outputs, inputs, true_state have one each
      wait_timeout: 10.0         # s (wall): then start anyway, with a warning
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
# What controller_node alone needs from this file (`ros2 run beam_observer controller_node
# --ros-args --params-file config/beam.yaml`; `ros2 launch ... controller:=true` sets the
# same for it and for the observer and the plant, issue 23.5): the observer answering each
# sample at once, and the model's damping (beam.damping_ratio: the controller designs
# and checks on the model, not on the plant).  On the lossless model above
# (beam.damping_ratio 0) the check refuses every design.  The plant and the observer
# should then run with the same damping: `ros2 run beam_observer plant_node --ros-args
# --params-file config/beam.yaml -p plant.damping_ratio:=0.002` (and the observer with
# -p observer.publish:=sample -p beam.damping_ratio:=0.002).  rcl applies a node's own
# block after /** and after every -p: to change these two for the controller, edit this
# block or give a later --params-file with its own /**/controller_node block (the launch
# file does that).
/**/controller_node:
  ros__parameters:
    observer:
      publish: sample
    beam:
      damping_ratio: 0.002
