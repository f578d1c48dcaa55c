"""The beam the observer models (``beam.*``), the number of modes and the output model."""

from beam_observer.config.schema.param import ESTIMATION_NODES, FLOATS, OBSERVER, Param
from beam_observer.core.beam import BeamParameters

_B = BeamParameters()
# beam.*, output_model: every node (the monitor evaluates the observer beam's
# mode shapes for deflection_error; the controller designs for them)
NODES = ESTIMATION_NODES
# The fields of `BeamParameters` as beam.* keys (plant.beam.* repeats them).
BEAM_KEYS = ('length', 'body_position', 'linear_density', 'bending_stiffness', 'body_mass',
             'spring_stiffness', 'sensor_positions', 'patch_starts', 'patch_ends')

SCHEMA = (
    Param('beam.length', _B.length, float, 'beam length l', unit='m', low=0.01, high=100.0,
          owners=NODES, why='a 1 cm strip .. a 100 m span'),
    Param('beam.body_position', _B.body_position, float, 'body attachment point l0, inside (0, l)',
          unit='m', low=0.0, high=100.0, low_open=True, owners=NODES),
    Param('beam.linear_density', _B.linear_density, float, 'linear density rho', unit='kg/m',
          low=1e-3, high=1e4, owners=NODES),
    Param('beam.bending_stiffness', _B.bending_stiffness, float, 'bending stiffness EI',
          unit='N m^2', low=1e-3, high=1e9, owners=NODES),
    Param('beam.body_mass', _B.body_mass, float, 'body mass m', unit='kg', low=0.0, high=1e4,
          owners=NODES),
    Param('beam.spring_stiffness', _B.spring_stiffness, float, 'spring stiffness kappa',
          unit='N/m', low=0.0, high=1e9, owners=NODES),
    Param('beam.sensor_positions', list(_B.sensor_positions), FLOATS,
          'curvature sensor positions l_1..l_{r-1}, inside (0, l), not at l0', unit='m',
          low=0.0, high=100.0, low_open=True, owners=NODES),
    Param('beam.patch_starts', list(_B.patch_starts), FLOATS, 'piezo patch starts a_p',
          unit='m', low=0.0, high=100.0, low_open=True, owners=NODES),
    Param('beam.patch_ends', list(_B.patch_ends), FLOATS, 'piezo patch ends e_p', unit='m',
          low=0.0, high=100.0, low_open=True, owners=NODES),
    Param('beam.damping_ratio', 0.0, float,
          "the model's modal damping: 2 zeta omega_j on every model mode, used by every "
          "observer method, and the controller's design and check (0: the paper's lossless "
          "beam; identify writes it); the plant's own damping is plant.damping_ratio",
          low=0.0, high=1.0, high_open=True,
          owners=(OBSERVER,),
          why='underdamped modes (below 1, critical damping); structures: 0.001 .. 0.05'),
    Param('modes', 16, int, 'number of modes N', low=1, high=1000),
    Param('output_model', 'paper', str, 'paper: y = C1 xi as printed; physical: y in m and 1/m',
          ('paper', 'physical'), owners=NODES),
)
