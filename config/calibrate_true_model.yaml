# The observer given the true beam of config/calibrate_plant.yaml (make calibrate):
# the reference floor that the calibrated file should come back down to.
/**:
  ros__parameters:
    beam:
      bending_stiffness: 37.5538
      linear_density: 0.6615
      body_mass: 0.46
      spring_stiffness: 106.0
      damping_ratio: 0.002
