# The beam of `make calibrate` (docs/identify.md): a finite-element plant whose
# parameters differ from config/beam.yaml (EI +3 %, linear density -2 %, body mass
# -8 %, spring +6 %, damping ratio 0.002) driven by a chirp on the body force.
# Taken on top of config/beam.yaml (--params-file).
/**:
  ros__parameters:
    output_model: physical       # the finite-element plant measures physical outputs
    plant:
      model: fem
      fem:
        elements: 800            # the mesh's own error (O(h^2) in the beam's compliance) is
                                 # 7e-6 here, 1e-4 at the default 200: below what the floor
                                 # check resolves (docs/identify.md, "The mesh")
      damping_ratio: 0.002
      beam:
        bending_stiffness: 37.5538   # 36.46 x 1.03
        linear_density: 0.6615       # 0.675 x 0.98
        body_mass: 0.46              # 0.5 x 0.92
        spring_stiffness: 106.0      # 100 x 1.06
      input:
        kind: chirp
        channel: 0
        amplitude: 1.0
        frequency: 2.0           # Hz: the sweep starts below mode 1 (3 Hz); spillover: its sine
        frequency_end: 120.0     # Hz: above mode 6 (108 Hz): modes 1-6 excited
        duration: 10.0           # s per sweep
