"""
The parameter contract shared by ``config/beam.yaml``, the nodes and the CLI.

Every parameter has a dotted name (``beam.length``, ``observer.gains``), a
default, a type and a description.  `load_parameter_file` reads the
``ros__parameters`` blocks of a ROS 2 parameter file into a flat dict;
`Settings` checks a flat dict against the schema and builds the model
objects from it.  No ROS import here: the nodes declare `SCHEMA` as ROS
parameters (see `beam_observer.params`), the CLI reads the file directly.
"""

from dataclasses import dataclass

from beam_observer.model.beam import BeamParameters
from beam_observer.model.checks import check_system, ERROR
from beam_observer.model.errors import ParameterError
from beam_observer.model.modal import build_system, validate_gains
from beam_observer.model.observer import METHODS
from beam_observer.model.plant import InputSignal, SIGNAL_KINDS
import numpy as np
import yaml

FLOATS = 'float[]'
# observer.method: the two Luenberger integrators of observer.py plus the
# steady-state Kalman filter of beam_observer.model.kalman.
OBSERVER_METHODS = METHODS + ('kalman',)


@dataclass(frozen=True)
class Param:
    """One parameter: dotted ``name``, ``default``, ``kind``, ``description``, ``choices``."""

    name: str
    default: object
    kind: object
    description: str
    choices: tuple = ()


_B = BeamParameters()
SCHEMA = (
    Param('beam.length', _B.length, float, 'beam length l (m)'),
    Param('beam.body_position', _B.body_position, float, 'body attachment point l0 (m)'),
    Param('beam.linear_density', _B.linear_density, float, 'linear density rho (kg/m)'),
    Param('beam.bending_stiffness', _B.bending_stiffness, float, 'bending stiffness EI (N m^2)'),
    Param('beam.body_mass', _B.body_mass, float, 'body mass m (kg)'),
    Param('beam.spring_stiffness', _B.spring_stiffness, float, 'spring stiffness kappa (N/m)'),
    Param('beam.sensor_positions', list(_B.sensor_positions), FLOATS,
          'curvature sensor positions l_1..l_{r-1} (m)'),
    Param('beam.patch_starts', list(_B.patch_starts), FLOATS, 'piezo patch starts a_p (m)'),
    Param('beam.patch_ends', list(_B.patch_ends), FLOATS, 'piezo patch ends e_p (m)'),
    Param('modes', 16, int, 'number of modes N'),
    Param('output_model', 'paper', str, 'paper: y = C1 xi as printed; physical: y in m and 1/m',
          ('paper', 'physical')),
    Param('allow_unobservable', False, bool,
          'start even if some mode is seen by no output (Assumption 4 fails)'),
    Param('observer.method', 'sampled', str, 'sampled | zoh | kalman', OBSERVER_METHODS),
    Param('observer.rate', 1000.0, float, 'observer update rate (Hz)'),
    Param('observer.gains', [6.0] * (1 + len(_B.sensor_positions)), FLOATS,
          'gains gamma_s > 0, one per output'),
    Param('observer.kalman.measurement_sigma', [1e-3], FLOATS,
          'kalman: measurement noise standard deviation per output, in output units '
          '(one value: all outputs), > 0'),
    Param('observer.kalman.process_sigma', 0.1, float,
          'kalman: standard deviation of the random body force held over each sample (N), > 0'),
    Param('observer.predict_to_current_time', False, bool,
          'publish the estimate predicted to the current time instead of the last sample time'),
    Param('observer.reorder_window', 0.002, float,
          'samples wait this long before they are folded in, so late ones keep their order (s)'),
    Param('observer.input_wait', 3.5, float,
          'an output waits this long (from arrival) for the input stream to reach its stamp, '
          'longer than a reliable repair after an outage (Fast DDS heartbeat: 3 s) '
          '(s, 0 = never)'),
    Param('observer.max_future', 0.5, float,
          'reject samples stamped more than this far ahead of the clock (s)'),
    Param('observer.sensor_timeout', 0.1, float, 'no sample for this long: stale (s)'),
    Param('observer.stale_behavior', 'predict', str,
          'when stale: predict (open loop, flagged) or hold the last estimate',
          ('predict', 'hold')),
    Param('plant.rate', 1000.0, float, 'plant sample rate (Hz)'),
    Param('plant.publish_clock', False, bool, 'drive /clock (simulated time)'),
    Param('plant.real_time_factor', 1.0, float, 'simulated seconds per wall second'),
    Param('plant.initial_condition', 'paper', str,
          'paper: Delta_j = delta_j = 1/(j omega_j) (observer starts at 0); zero',
          ('paper', 'zero')),
    Param('plant.input.kind', 'sine', str, 'zero | step | sine | chirp', SIGNAL_KINDS),
    Param('plant.input.channel', 0, int, 'input index (0 body force in N, p piezo p in N m)'),
    Param('plant.input.amplitude', 1.0, float, 'amplitude (N or N m)'),
    Param('plant.input.frequency', 2.0, float, 'frequency (Hz); chirp start'),
    Param('plant.input.frequency_end', 50.0, float, 'chirp end frequency (Hz)'),
    Param('plant.input.duration', 10.0, float, 'chirp sweep time (s)'),
    Param('plant.noise.sigma', [0.0], FLOATS,
          'measurement noise standard deviation per output (one value: all outputs)'),
    Param('plant.noise.seed', 0, int, 'noise seed'),
    Param('qos.samples', 'sensor_data', str, 'QoS of outputs and true_state',
          ('sensor_data', 'reliable')),
    Param('qos.inputs', 'reliable', str,
          'QoS of inputs: a lost input corrupts the estimate (a lost output does not)',
          ('sensor_data', 'reliable')),
    Param('qos.depth', 1000, int, 'history depth of sample and result topics'),
    Param('qos.inputs_depth', 10000, int,
          'history depth of inputs (reliable: covers a link outage this many samples long)'),
    Param('monitor.log_period', 1.0, float, 'seconds between ||e||^2 log lines'),
    Param('marker.rate', 20.0, float, 'deflection marker publish rate (Hz, 0 = off)'),
    Param('marker.points', 64, int, 'points along the beam in the deflection marker'),
    Param('diagnostics.period', 1.0, float, 'seconds between /diagnostics messages (wall time)'),
)
# The executor the node executables spin with (beam_observer.runner), read
# once at start.  (A separate block, to be merged into the schema above.)
EXECUTOR_SCHEMA = (
    Param('executor', 'events', str,
          'events: rclpy.experimental.EventsExecutor (C++); single: SingleThreadedExecutor. '
          'Read once at start', ('events', 'single')),
)
SCHEMA = SCHEMA + EXECUTOR_SCHEMA
BY_NAME = {p.name: p for p in SCHEMA}


def flatten(tree, prefix=''):
    """Flatten nested dicts into dotted names: ``{'beam': {'length': 1}}`` -> ``beam.length``."""
    flat = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            flat.update(flatten(value, name + '.'))
        else:
            flat[name] = value
    return flat


def load_parameter_file(path, node_name='observer_node'):
    """
    Read a ROS 2 parameter YAML file into a flat dict of dotted names.

    The ``ros__parameters`` of the wildcard blocks (``/**``, ``**``) are read
    first, then those of blocks whose name ends with `node_name` (e.g.
    ``/beam/observer_node``), which override them.

    Raises
    ------
    ParameterError
        If the file cannot be read or parsed or has no ``ros__parameters``.

    """
    try:
        with open(path, encoding='utf-8') as fh:
            doc = yaml.safe_load(fh)
    except OSError as err:
        raise ParameterError('--config', str(path), f'a readable file ({err.strerror})') from None
    except yaml.YAMLError as err:
        line = getattr(getattr(err, 'problem_mark', None), 'line', None)
        where = f' (line {line + 1})' if line is not None else ''
        raise ParameterError('--config', str(path), f'valid YAML{where}') from None
    if not isinstance(doc, dict):
        raise ParameterError('--config', str(path), 'a mapping of node names to ros__parameters')
    wild, specific = {}, {}
    for key, block in doc.items():
        if not isinstance(block, dict) or 'ros__parameters' not in block:
            raise ParameterError(f'{key}', '...', 'a block with a ros__parameters mapping')
        params = block['ros__parameters'] or {}
        if not isinstance(params, dict):
            raise ParameterError(f'{key}.ros__parameters', params, 'a mapping')
        key = str(key)
        if key.strip('/') in ('**', '*'):
            wild.update(flatten(params))
        elif key.rstrip('/').split('/')[-1] == node_name:
            specific.update(flatten(params))
    wild.update(specific)
    return wild


def coerce(name, value):
    """Convert `value` to the schema type of `name`, or raise `ParameterError`."""
    p = BY_NAME.get(name)
    if p is None:
        raise ParameterError(name, value, 'a known parameter (see README, "Parameters")')
    kind = p.kind
    try:
        if kind is bool:
            if not isinstance(value, (bool, np.bool_)):
                raise TypeError
            out = bool(value)
        elif kind is int:
            if isinstance(value, bool) or int(value) != value:
                raise TypeError
            out = int(value)
        elif kind is float:
            if isinstance(value, bool):
                raise TypeError
            out = float(value)
        elif kind is str:
            if not isinstance(value, str):
                raise TypeError
            out = value
        else:
            if isinstance(value, (str, bytes, dict)) or isinstance(value, bool):
                raise TypeError
            values = list(value) if np.ndim(value) else [value]
            if any(isinstance(v, (bool, str)) for v in values):
                raise TypeError
            out = [float(v) for v in values]
    except (TypeError, ValueError):
        names = {bool: 'true or false', int: 'an integer', float: 'a number', str: 'a string'}
        raise ParameterError(name, value, names.get(kind, 'a list of numbers')) from None
    if p.choices and out not in p.choices:
        raise ParameterError(name, out, ' | '.join(p.choices))
    return out


class Settings:
    """
    Validated parameter values and the model objects they describe.

    Parameters
    ----------
    values : dict
        Dotted names to values; missing names take their defaults, unknown
        names are an error.

    Raises
    ------
    ParameterError
        On the first invalid value, naming it.

    """

    def __init__(self, values=None):
        merged = {p.name: p.default for p in SCHEMA}
        for name, value in (values or {}).items():
            merged[name] = coerce(name, value)
        self.values = merged
        v = merged
        self.beam = BeamParameters(
            length=v['beam.length'], body_position=v['beam.body_position'],
            linear_density=v['beam.linear_density'], bending_stiffness=v['beam.bending_stiffness'],
            body_mass=v['beam.body_mass'], spring_stiffness=v['beam.spring_stiffness'],
            sensor_positions=tuple(v['beam.sensor_positions']),
            patch_starts=tuple(v['beam.patch_starts']), patch_ends=tuple(v['beam.patch_ends']))
        if v['modes'] < 1:
            raise ParameterError('modes', v['modes'], 'an integer >= 1')
        for name in ('observer.rate', 'plant.rate', 'plant.real_time_factor'):
            if not (np.isfinite(v[name]) and v[name] > 0):
                raise ParameterError(name, v[name], 'a finite number > 0')
        for name in ('observer.max_future', 'observer.sensor_timeout', 'monitor.log_period',
                     'diagnostics.period'):
            if not (np.isfinite(v[name]) and v[name] > 0):
                raise ParameterError(name, v[name], 'a finite number of seconds > 0')
        for name in ('observer.reorder_window', 'observer.input_wait'):
            if not (np.isfinite(v[name]) and v[name] >= 0):
                raise ParameterError(name, v[name], 'a finite number of seconds >= 0')
        if not (np.isfinite(v['marker.rate']) and v['marker.rate'] >= 0):
            raise ParameterError('marker.rate', v['marker.rate'], 'a finite rate >= 0 Hz')
        if v['marker.points'] < 2:
            raise ParameterError('marker.points', v['marker.points'], 'an integer >= 2')
        for name in ('qos.depth', 'qos.inputs_depth'):
            if v[name] < 1:
                raise ParameterError(name, v[name], 'an integer >= 1')
        validate_gains(v['observer.gains'], self.n_outputs)
        sigma = v['plant.noise.sigma']
        bad = any(not np.isfinite(s) or s < 0 for s in sigma)
        if len(sigma) not in (1, self.n_outputs) or bad:
            raise ParameterError('plant.noise.sigma', sigma,
                                 f'1 or {self.n_outputs} finite values >= 0')
        sigma = v['observer.kalman.measurement_sigma']
        bad = any(not np.isfinite(s) or s <= 0 for s in sigma)
        if len(sigma) not in (1, self.n_outputs) or bad:
            raise ParameterError('observer.kalman.measurement_sigma', sigma,
                                 f'1 or {self.n_outputs} finite values > 0')
        sigma = v['observer.kalman.process_sigma']
        if not (np.isfinite(sigma) and sigma > 0):
            raise ParameterError('observer.kalman.process_sigma', sigma,
                                 'a finite number > 0 (N)')
        if not 0 <= v['plant.input.channel'] < self.n_inputs:
            raise ParameterError('plant.input.channel', v['plant.input.channel'],
                                 f'an input index 0..{self.n_inputs - 1}')
        self.input_signal()

    def __getitem__(self, name):
        return self.values[name]

    @property
    def n_outputs(self):
        """``r = 1 + number of curvature sensors``."""
        return 1 + len(self.beam.sensor_positions)

    @property
    def n_inputs(self):
        """``k + 1 = 1 + number of piezo patches``."""
        return 1 + len(self.beam.patch_starts)

    @property
    def gains(self):
        """``gamma_s`` as an array."""
        return np.array(self.values['observer.gains'])

    def input_signal(self):
        """Return the plant's `InputSignal` from ``plant.input.*``."""
        v = self.values
        return InputSignal(kind=v['plant.input.kind'], channel=v['plant.input.channel'],
                           amplitude=v['plant.input.amplitude'],
                           frequency=v['plant.input.frequency'],
                           frequency_end=v['plant.input.frequency_end'],
                           duration=v['plant.input.duration'])

    def system(self, n_modes=None):
        """Build the `ModalSystem` (``modes`` modes unless `n_modes` is given)."""
        return build_system(self.beam, n_modes or self.values['modes'],
                            self.values['output_model'])

    def checked_system(self, dt=None):
        """
        Build the system and run the checks; refuse unobservable modes unless allowed.

        Returns
        -------
        system : ModalSystem
        report : CheckReport

        Raises
        ------
        ParameterError
            If a check fails at level error (Assumption 4 only when
            ``allow_unobservable`` is false).

        """
        system = self.system()
        report = check_system(system, self.gains, dt)
        for c in report.checks:
            if c.level != ERROR:
                continue
            if c.name == 'assumption_4':
                if self.values['allow_unobservable']:
                    continue
                raise ParameterError(
                    'allow_unobservable', False,
                    f'true, or sensors that see every mode: {c.message}')
            raise ParameterError(c.name, '-', c.message)
        return system, report
