"""
The parameter contract shared by ``config/beam.yaml``, the nodes and the CLI.

`SCHEMA` holds one `Param` per parameter: its dotted name (``beam.length``,
``observer.gains``), default, type, unit, range, description, the nodes that
own it, whether it can change at run time and what a change rebuilds.
Everything else is generated from it: each node's declared parameters and
run-time set (`owned`, `runtime_names`), the range check (`coerce`, the only
place where a single value is checked), the ROS descriptors
(`beam_observer.ros.params`) and the README table (`readme_table`,
``python -m beam_observer.config.settings``).  `load_parameter_file` reads the
``ros__parameters`` blocks of a ROS 2 parameter file into a flat dict;
`Settings` checks a flat dict (each value against its range, then the
checks across parameters) and builds the model objects from it.  No ROS
import here.
"""

from dataclasses import dataclass, field, KW_ONLY, replace
import math
import sys

from beam_observer.core.beam import BeamParameters
from beam_observer.core.checks import check_system, ERROR
from beam_observer.core.command_policy import LIMIT_MIN
from beam_observer.core.errors import ParameterError, translated
from beam_observer.core.modal import build_system, validate_gains
from beam_observer.core.observers import METHODS as OBSERVER_METHODS
from beam_observer.core.plant import InputSignal, SIGNAL_KINDS
import numpy as np
import yaml

FLOATS = 'float[]'
PLANT, OBSERVER, MONITOR = 'plant', 'observer', 'monitor'
NODES = (PLANT, OBSERVER, MONITOR)
_KIND_NAMES = {bool: 'bool', int: 'int', float: 'float', str: 'string', FLOATS: 'float[]'}


# The argument names of the observer model (`beam_observer.core.observers.build_observer`,
# `beam_observer.core.kalman`) and of the streaming estimator's rules
# (`beam_observer.core.estimator.StreamingEstimator.configure`) as parameter keys: a
# refusal is translated to the key the user set (`beam_observer.core.errors.translated`).
OBSERVER_ARGUMENTS = {
    'gains': 'observer.gains',
    'method': 'observer.method',
    'measurement_sigma': 'observer.kalman.measurement_sigma',
    'sigma_v': 'observer.kalman.measurement_sigma',
    'process_sigma': 'observer.kalman.process_sigma',
    'sigma_w': 'observer.kalman.process_sigma',
    **{name: f'observer.{name}' for name in (
        'reorder_window', 'max_future', 'input_wait', 'sensor_timeout', 'stale_behavior',
        'publish', 'wall_timeout', 'predict_to_current_time')},
}


def _default_owners(name):
    """Nodes that declare `name` when its entry does not say: by the name's first part."""
    head = name.split('.', 1)[0]
    return (head,) if head in NODES else NODES


@dataclass(frozen=True)
class Param:
    """
    One parameter of the schema.

    The first five fields are positional (``Param(name, default, kind,
    description, choices)``); the rest are keyword-only.

    Attributes
    ----------
    name : str
        Dotted name (``observer.gains``).
    default : object
        Default value.
    kind : type or str
        ``bool``, ``int``, ``float``, ``str`` or `FLOATS` (a list of floats).
    description : str
        One line, without the unit.
    choices : tuple of str
        The allowed strings (empty: any).
    unit : str
        SI unit of the value (of each element for lists); empty if none.
    low, high : float or None
        Range of a number (of each element of a list); None: unbounded on
        that side (only for the model's own checks, e.g. sensor positions
        inside the beam).
    low_open, high_open : bool
        The bound itself is excluded.
    off : float or None
        One value outside the range that switches the feature off
        (``marker.rate: 0``).
    owners : tuple of str
        The nodes (`NODES`) that declare it; the CLI reads every parameter.
        Default: the node its name starts with, else all three.
    runtime : bool
        It may change at run time through the parameter service; otherwise
        it is read-only in the node (restart to change it).
    rebuilds : str
        What a run-time change rebuilds (for the README).
    why : str
        The reason for the range (for the README).

    """

    name: str
    default: object
    kind: object
    description: str
    choices: tuple = ()
    _: KW_ONLY
    unit: str = ''
    low: float = None
    high: float = None
    low_open: bool = False
    high_open: bool = False
    off: float = None
    owners: tuple = None
    runtime: bool = False
    rebuilds: str = ''
    why: str = field(default='', compare=False)

    def __post_init__(self):
        if self.owners is None:
            object.__setattr__(self, 'owners', _default_owners(self.name))

    @property
    def numeric(self) -> bool:
        """Return True for ``int``, ``float`` and ``float[]`` parameters."""
        return self.kind in (int, float, FLOATS)

    def in_range(self, x) -> bool:
        """Return True if the number `x` is allowed (finite, within the range, or `off`)."""
        if self.off is not None and (x == self.off or math.isnan(self.off) and math.isnan(x)):
            return True
        if not math.isfinite(x):
            return False
        if self.low is not None and (x < self.low or self.low_open and x == self.low):
            return False
        if self.high is not None and (x > self.high or self.high_open and x == self.high):
            return False
        return True

    def range_text(self) -> str:
        """Return the range as text: ``1 .. 1e+05``, ``(0, 1e+06]``, ``0 or 0.01 .. 1000``."""
        if not self.numeric:
            return ' \\| '.join(self.choices) if self.choices else ''
        if self.low is None and self.high is None:
            return 'finite'
        lo = '-inf' if self.low is None else f'{self.low:g}'
        hi = 'inf' if self.high is None else f'{self.high:g}'
        if self.low_open or self.high_open:
            text = f'{"(" if self.low_open else "["}{lo}, {hi}{")" if self.high_open else "]"}'
        else:
            text = f'{lo} .. {hi}'
        return text if self.off is None else f'{self.off:g} or {text}'

    def allowed(self) -> str:
        """Return what a refusal says is expected, e.g. ``a number in 1 .. 1e+05 Hz``."""
        unit = f' {self.unit}' if self.unit else ''
        rng = self.range_text().replace(' \\| ', ' | ')
        if self.off is not None:
            rng = rng.split(' or ', 1)[1]
        if self.kind is FLOATS:
            return f'a list of numbers, each in {rng}{unit}'
        what = 'an integer' if self.kind is int else 'a number'
        text = f'{what} in {rng}{unit}'
        if self.off is None:
            return text
        return f'{self.off:g} ({"inherit" if math.isnan(self.off) else "off"}) or {text}'


_B = BeamParameters()
_BEAM = (PLANT, OBSERVER)
# beam.*, output_model: every node (the monitor evaluates the observer beam's
# mode shapes for deflection_error)
_RATE = {'unit': 'Hz', 'low': 1.0, 'high': 1e5, 'why': '1 Hz .. 100 kHz: a step of 10 us .. 1 s'}
_PERIOD = {'unit': 's', 'low': 1e-3, 'high': 3600.0, 'why': '1 ms .. 1 h'}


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
    Param('modes', 16, int, 'number of modes N', low=1, high=1000),
    Param('output_model', 'paper', str, 'paper: y = C1 xi as printed; physical: y in m and 1/m',
          ('paper', 'physical'), owners=NODES),
    Param('allow_unobservable', False, bool,
          'start even if some mode is seen by no output (Assumption 4 fails)',
          owners=(OBSERVER,)),
    Param('observer.method', 'sampled', str,
          "sampled: exact flow and implicit injection; zoh: the paper's observer with y held; "
          'kalman: steady-state Kalman filter', OBSERVER_METHODS, runtime=True,
          rebuilds='the model observer (the state carries over)'),
    Param('observer.rate', 1000.0, float, 'observer update rate', **_RATE),
    Param('observer.gains', [6.0] * (1 + len(_B.sensor_positions)), FLOATS,
          'gains gamma_s, one per output', low=1e-6, high=1e6, runtime=True,
          rebuilds='the injection matrix (state kept)',
          why='gamma > 0 (Theorem 1), at least 1e-6 (no subnormal arithmetic in the '
              "injection); at most 1e6, far beyond the paper's 0.8 .. 12: "
              'h gamma |C1 C1^T| stays below 1e22 (default beam, N = 1000, 1 Hz), no '
              'overflow, and the injection matrix is finite and near its infinite-gain '
              'limit'),
    Param('observer.kalman.measurement_sigma', [1e-3], FLOATS,
          'kalman: measurement noise standard deviation per output, in output units '
          '(one value: all outputs)', low=1e-9, high=1e6, runtime=True,
          rebuilds='the Kalman gain (Riccati solution; the state carries over)',
          why='sigma^2 finite and normal; the Riccati solution is checked when it is built'),
    Param('observer.kalman.process_sigma', 0.1, float,
          'kalman: standard deviation of the random body force held over each sample',
          unit='N', low=1e-9, high=1e6, runtime=True,
          rebuilds='the Kalman gain (Riccati solution; the state carries over)',
          why='sigma^2 finite and normal; the Riccati solution is checked when it is built'),
    Param('observer.predict_to_current_time', False, bool,
          'publish the estimate predicted to the current time instead of the last sample time',
          runtime=True),
    Param('observer.reorder_window', 0.002, float,
          'samples wait this long before they are folded in, so late ones keep their order',
          unit='s', low=0.0, high=10.0, runtime=True),
    Param('observer.input_wait', 3.5, float,
          'an output waits this long (from arrival) for the input stream to reach its stamp, '
          'longer than a reliable repair after an outage (Fast DDS heartbeat: 3 s); 0 = never',
          unit='s', low=0.0, high=3600.0, runtime=True),
    Param('observer.max_future', 0.5, float,
          'reject samples stamped more than this far ahead of the clock', runtime=True,
          **_PERIOD),
    Param('observer.sensor_timeout', 0.1, float, 'no sample for this long: stale', runtime=True,
          **_PERIOD),
    Param('observer.stale_behavior', 'predict', str,
          'when stale: predict (open loop, flagged) or hold the last estimate',
          ('predict', 'hold'), runtime=True),
    Param('observer.publish', 'timer', str,
          'timer: fold in and publish at observer.rate; sample: fold in each in-order sample '
          'on arrival and publish its corrected estimate at once (the timer still drives '
          'predictions and staleness)', ('timer', 'sample'), runtime=True),
    Param('plant.rate', 1000.0, float, 'plant sample rate', **_RATE),
    Param('plant.publish_clock', False, bool, 'drive /clock (simulated time)'),
    Param('plant.real_time_factor', 1.0, float,
          'simulated seconds per wall second (with plant.publish_clock)',
          low=1e-3, high=1e3),
    Param('plant.initial_condition', 'paper', str,
          'paper: Delta_j = delta_j = 1/(j omega_j) (observer starts at 0); zero',
          ('paper', 'zero')),
    Param('plant.input.kind', 'sine', str, 'the input signal generator', SIGNAL_KINDS,
          runtime=True, rebuilds='the input signal'),
    Param('plant.input.channel', 0, int,
          'input index (0 body force in N, p piezo patch p in N m)', low=0, high=1000,
          runtime=True, rebuilds='the input signal'),
    Param('plant.input.amplitude', 1.0, float, 'amplitude', unit='N or N m', low=-1e4,
          high=1e4, runtime=True, rebuilds='the input signal'),
    Param('plant.input.frequency', 2.0, float, 'frequency; chirp start', unit='Hz', low=0.0,
          high=1e5, runtime=True, rebuilds='the input signal'),
    Param('plant.input.frequency_end', 50.0, float, 'chirp end frequency', unit='Hz', low=0.0,
          high=1e5, runtime=True, rebuilds='the input signal'),
    Param('plant.input.duration', 10.0, float, 'chirp sweep time', unit='s', low=1e-3,
          high=1e6, runtime=True, rebuilds='the input signal'),
    Param('plant.noise.sigma', [0.0], FLOATS,
          'measurement noise standard deviation per output (one value: all outputs), '
          'in output units', low=0.0, high=1e6),
    Param('plant.noise.seed', 0, int, 'noise seed', low=0, high=2 ** 32 - 1),
    Param('qos.samples', 'sensor_data', str, 'QoS of outputs and true_state',
          ('sensor_data', 'reliable')),
    Param('qos.inputs', 'reliable', str,
          'QoS of inputs: a lost input corrupts the estimate (a lost output does not)',
          ('sensor_data', 'reliable'), owners=_BEAM),
    Param('qos.depth', 1000, int, 'history depth of sample and result topics', low=1,
          high=100_000, why='at most 100 s of samples at 1 kHz kept per topic'),
    Param('qos.inputs_depth', 10000, int,
          'history depth of inputs (reliable: covers a link outage this many samples long)',
          low=1, high=100_000, owners=_BEAM,
          why='at most 100 s of samples at 1 kHz kept per topic'),
    Param('monitor.log_period', 1.0, float, 'time between ||e||^2 log lines', runtime=True,
          **_PERIOD),
    Param('marker.rate', 20.0, float, 'deflection marker publish rate; 0 = off', unit='Hz',
          low=0.01, high=1000.0, off=0.0, owners=_BEAM, runtime=True),
    Param('marker.points', 64, int, 'points along the beam in the deflection marker', low=2,
          high=10_000, owners=_BEAM),
    Param('diagnostics.period', 1.0, float, 'time between /diagnostics messages (wall time)',
          runtime=True, rebuilds='the diagnostics timer', **_PERIOD),
    Param('executor', 'events', str,
          'what spins the node (beam_observer.ros.runner), read once at start: events: '
          'rclpy.experimental.EventsExecutor (C++); single: SingleThreadedExecutor',
          ('events', 'single')),
)
BY_NAME = {p.name: p for p in SCHEMA}


def owned(node: str) -> tuple:
    """Return the `Param` entries that `node` (``plant``, ``observer``, ``monitor``) declares."""
    # (copies another node's parameters read at start are read-only there: `_as_owned`)
    return tuple(_as_owned(p, node) for p in SCHEMA if node in p.owners)


def runtime_names(node: str) -> frozenset:
    """Return the names `node` accepts changes of at run time (the others are read-only)."""
    return frozenset(p.name for p in owned(node) if p.runtime)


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
    from beam_observer.config.options import read_parameter_text   # size, UTF-8, depth
    text = read_parameter_text(path)
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as err:
        line = getattr(getattr(err, 'problem_mark', None), 'line', None)
        where = f' (line {line + 1})' if line is not None else ''
        raise ParameterError('--config', str(path), f'valid YAML{where}') from None
    except (ValueError, TypeError, RecursionError) as err:     # (e.g. an unhashable key)
        raise ParameterError('--config', str(path), f'valid YAML ({type(err).__name__})'
                             ) from None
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


_LOOKUP = {}


def param(name: str) -> Param:
    """Return the schema entry `name` (entries appended to `SCHEMA` later included)."""
    if _LOOKUP.get('schema') is not SCHEMA:
        _LOOKUP.clear()
        _LOOKUP.update({p.name: p for p in SCHEMA}, schema=SCHEMA)
    p = _LOOKUP.get(name) if name != 'schema' else None
    if p is None:
        raise ParameterError(name, '...', 'a known parameter (see README, "Parameters")')
    return p


def coerce(name: str, value):
    """
    Convert `value` to the schema type of `name` and check its range, or raise.

    This is the one place where a single value is checked: type (integers
    are accepted for floats, lists of integers for float lists), choices,
    and the range of every number.

    Raises
    ------
    ParameterError
        Naming the parameter, its value and what is allowed.

    """
    p = param(name)
    kind = p.kind
    try:
        if kind is bool:
            if not isinstance(value, (bool, np.bool_)):
                raise TypeError
            out = bool(value)
        elif kind is int:
            if isinstance(value, (bool, np.bool_, str, bytes)) or int(value) != value:
                raise TypeError
            out = int(value)
        elif kind is float:
            if isinstance(value, (bool, np.bool_, str, bytes)):
                raise TypeError
            out = float(value)
        elif kind is str:
            if not isinstance(value, str):
                raise TypeError
            out = value
        else:
            if isinstance(value, (str, bytes, dict, bool)):
                raise TypeError
            values = list(value) if np.ndim(value) else [value]
            if any(isinstance(v, (bool, np.bool_, str, bytes)) for v in values):
                raise TypeError
            out = [float(v) for v in values]
    except (TypeError, ValueError, OverflowError):
        names = {bool: 'true or false', str: 'a string'}
        raise ParameterError(name, shorten(value), names.get(kind) or p.allowed()) from None
    if p.choices and out not in p.choices:
        raise ParameterError(name, shorten(out), ' | '.join(p.choices))
    if p.numeric and not all(p.in_range(x) for x in (out if kind is FLOATS else [out])):
        raise ParameterError(name, shorten(out), p.allowed())
    return out


def shorten(value, limit=200):
    """Return `value` itself, or its repr cut to `limit` characters (for messages)."""
    text = repr(value)
    return value if len(text) <= limit else text[:limit] + '...'


class Settings:
    """
    Validated parameter values and the model objects they describe.

    Parameters
    ----------
    values : dict
        Dotted names to values; missing names take their defaults, unknown
        names are an error.
    node : str, optional
        ``plant``, ``observer`` or ``monitor``: `values` are that node's own
        parameters (the others keep their defaults) and only the checks
        across its own parameters run.  None (the CLI): every check.

    Raises
    ------
    ParameterError
        On the first invalid value, naming it.

    """

    def __init__(self, values: dict = None, node: str = None):
        merged = {p.name: p.default for p in SCHEMA}
        for name, value in (values or {}).items():
            merged[name] = coerce(name, value)
        self.values = merged
        self.node = node
        try:
            self._check()
        except ParameterError as err:      # the model echoes whole lists: cut them
            raise ParameterError(err.name, shorten(err.value), err.allowed) from None

    def _check(self):
        v = self.values
        with translated(lambda field: f'beam.{field}'):
            self.beam = BeamParameters(
                length=v['beam.length'], body_position=v['beam.body_position'],
                linear_density=v['beam.linear_density'],
                bending_stiffness=v['beam.bending_stiffness'],
                body_mass=v['beam.body_mass'], spring_stiffness=v['beam.spring_stiffness'],
                sensor_positions=tuple(v['beam.sensor_positions']),
                patch_starts=tuple(v['beam.patch_starts']),
                patch_ends=tuple(v['beam.patch_ends']))
        # Ranges were checked by coerce; what follows needs more than one parameter.
        if self._owns('observer.gains'):
            with translated(OBSERVER_ARGUMENTS):
                validate_gains(v['observer.gains'], self.n_outputs)
        if self._owns('plant.noise.sigma') and len(v['plant.noise.sigma']) not in (
                1, self.n_outputs):
            raise ParameterError('plant.noise.sigma', v['plant.noise.sigma'],
                                 f'1 or {self.n_outputs} values')
        sigma = v['observer.kalman.measurement_sigma']
        if self._owns('observer.kalman.measurement_sigma') and len(sigma) not in (
                1, self.n_outputs):
            raise ParameterError('observer.kalman.measurement_sigma', sigma,
                                 f'1 or {self.n_outputs} values')
        if self._owns('plant.input.channel'):
            if not v['plant.input.channel'] < self.n_inputs:
                raise ParameterError('plant.input.channel', v['plant.input.channel'],
                                     f'an input index 0..{self.n_inputs - 1}')
            self.input_signal()
        if self._owns('plant.input_limits'):
            check_plant_inputs(self)
        if self._owns('controller.limits'):
            check_controller(self)

    def _owns(self, name):
        return self.node is None or self.node in param(name).owners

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

    def input_limits(self):
        """Return the actuator limits, one per input (`input_limits`): N, then N m per patch."""
        return input_limits(self)

    @property
    def gains(self):
        """``gamma_s`` as an array."""
        return np.array(self.values['observer.gains'])

    def input_signal(self):
        """Return the plant's `InputSignal` from ``plant.input.*``."""
        v = self.values
        with translated(lambda field: f'plant.input.{field}'):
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

    def plant_beam(self):
        """
        Return the plant's `BeamParameters`: ``beam.*`` with ``plant.beam.*`` overrides.

        Raises
        ------
        ParameterError
            Naming the ``plant.beam.*`` parameter that makes the plant's beam
            invalid (for example a plant sensor outside the beam), or
            ``plant.beam.length`` if it differs from ``beam.length`` (the
            projection on the observer's modes needs one span).

        """
        v = self.values
        fields = {}
        for key in _BEAM_KEYS:
            value = v[f'plant.beam.{key}']
            if inherits(value):
                value = v[f'beam.{key}']
            fields[key] = tuple(value) if isinstance(value, list) else value
        if fields['length'] != v['beam.length']:
            raise ParameterError('plant.beam.length', fields['length'],
                                 f'the observer\'s beam.length = {v["beam.length"]:g} m '
                                 '(NaN: the same)')
        with translated(lambda field: f'plant.beam.{field}'):
            return BeamParameters(**fields)

    def check_plant(self):
        """
        Check the plant parameters against the observer's; raise `ParameterError` naming one.

        ``plant.modes >= modes``; ``plant.model: fem`` needs ``output_model:
        physical``; the plant's beam must be valid and have as many sensors and
        patches as the observer's.  Called by `plant_system` (not by the
        constructor: commands that never build a plant accept any ``modes``).
        """
        v = self.values
        if v['plant.modes'] < v['modes']:
            raise ParameterError('plant.modes', v['plant.modes'],
                                 f'an integer >= modes = {v["modes"]}')
        if v['plant.model'] == 'fem' and v['output_model'] != 'physical':
            raise ParameterError('plant.model', 'fem',
                                 'output_model: physical (the finite-element plant has physical '
                                 'outputs only), or plant.model: modal')
        if v['plant.fem.elements'] < 8:
            raise ParameterError('plant.fem.elements', v['plant.fem.elements'],
                                 'an integer >= 8')
        beam = self.plant_beam()
        if len(beam.sensor_positions) != len(self.beam.sensor_positions):
            raise ParameterError('plant.beam.sensor_positions', list(beam.sensor_positions),
                                 f'{len(self.beam.sensor_positions)} positions, as beam.*')
        if len(beam.patch_starts) != len(self.beam.patch_starts):
            raise ParameterError('plant.beam.patch_starts', list(beam.patch_starts),
                                 f'{len(self.beam.patch_starts)} patches, as beam.*')
        return beam

    def plant_system(self, n_modes=None):
        """
        Build the plant's `ModalSystem` (``plant.modes`` modes of the plant's beam).

        With ``plant.modes == modes`` and no ``plant.beam.*`` override it is
        `system` itself.
        """
        beam = self.check_plant()
        return build_system(beam, n_modes or self.values['plant.modes'],
                            self.values['output_model'])


# -- the plant's actuators (issues 9.5, 10.3, 10.7): limits, commands, catch-up ------
# `check_plant_inputs` is the cross-check that `Settings` calls for the plant.
#
# Default limits (the aluminium strip 50 mm x 5 mm of the default beam):
# - body force 44.5 N: the rated sine force (peak, 10 lbf) of a Brüel & Kjær
#   Type 4809 electrodynamic vibration exciter, a usual laboratory shaker for
#   a beam of this size;
# - piezo moment 0.34 N m per patch: a PZT-5A patch pair (E_p = 61 GPa,
#   d31 = -171 pm/V, 0.5 mm thick, 50 mm wide, one on each face) driven at
#   200 V (0.4 kV/mm, inside the usual bipolar field limit) on the 5 mm
#   aluminium strip (E = 70 GPa): Crawley & de Luis (1987) uniform-strain
#   model, M = psi / (psi + 6) E_p d31 V b t_b with psi = E t_b / (E_p t_p) =
#   11.5, i.e. 0.657 * 0.522 N m = 0.343 N m.
# Upper bound of any limit: INPUT_LIMIT_MAX (N or N m), two orders of
# magnitude beyond any laboratory actuator for this beam, so that a held
# input at the limit keeps the outputs many decades inside the observer's
# +-1e12 range (a lossless beam forced at a resonance still grows linearly in
# time at any amplitude; only damping bounds that).
INPUT_LIMIT_MAX = 1e4
ACTUATOR_SCHEMA = (
    Param('plant.input_limits', [44.5, 0.34], FLOATS,
          'actuator limits |u_i|: body force, then each piezo patch moment; one value per '
          'input, or two (the force, then one value for every patch); the input (generator '
          'plus command) is clipped to them', unit='N or N m', low=0.0, high=INPUT_LIMIT_MAX,
          low_open=True, runtime=True, rebuilds='the clipping limits',
          why='a 44.5 N shaker and a 0.34 N m patch pair by default; at most 1e4 keeps a held '
              "input at the limit far inside the observer's +-1e12 output range"),
    Param('plant.command_timeout', 0.0, float,
          'a command holds until the next one or for this long in plant time, then its part '
          'of the input returns to zero; 0 = until the next command', unit='s', low=1e-3,
          high=3600.0, off=0.0, runtime=True),
    Param('plant.max_catch_up', 1, int,
          'without /clock: samples one late timer tick may publish to catch up with the clock '
          '(1 = none: a plant that falls behind stays behind)', low=1, high=1000,
          runtime=True),
)
SCHEMA = SCHEMA + ACTUATOR_SCHEMA
BY_NAME.update({p.name: p for p in ACTUATOR_SCHEMA})


def input_limits(settings):
    """
    Return the actuator limits, one per input, from ``plant.input_limits``.

    Parameters
    ----------
    settings : Settings
        Validated settings.

    Returns
    -------
    numpy.ndarray
        Shape ``(settings.n_inputs,)``: the body force limit (N), then one
        moment limit (N m) per piezo patch.

    """
    from beam_observer.core.command_policy import per_input_values    # the one broadcast
    return per_input_values(settings['plant.input_limits'], settings.n_inputs)


def check_plant_inputs(settings):
    """
    Cross-check ``plant.input_limits``, ``plant.command_timeout`` and the generator.

    Parameters
    ----------
    settings : Settings
        The settings being built.

    Raises
    ------
    ParameterError
        If the limits have the wrong length or a value outside
        ``(0, INPUT_LIMIT_MAX]``, the timeout is not a finite number >= 0,
        ``plant.max_catch_up`` is outside 1..1000, or the generator's
        amplitude exceeds the limit of its channel.

    """
    v = settings.values
    limits = v['plant.input_limits']
    n = settings.n_inputs
    if (len(limits) not in {n, 2} or len(limits) < min(n, 2)
            or not all(np.isfinite(x) and 0 < x <= INPUT_LIMIT_MAX for x in limits)):
        raise ParameterError(
            'plant.input_limits', limits,
            f'{n} values (the body force in N, then one moment in N m per piezo patch) or 2 '
            f'(the force, then one value for every patch), each finite, > 0 and '
            f'<= {INPUT_LIMIT_MAX:g}')
    if not 1 <= v['plant.max_catch_up'] <= 1000:
        raise ParameterError('plant.max_catch_up', v['plant.max_catch_up'],
                             'an integer from 1 (no catching up) to 1000')
    timeout = v['plant.command_timeout']
    if not (np.isfinite(timeout) and timeout >= 0):
        raise ParameterError('plant.command_timeout', timeout,
                             'a finite number of seconds >= 0 (0 = until the next command)')
    if v['plant.input.kind'] in ('step', 'sine', 'chirp'):
        channel = v['plant.input.channel']
        limit = input_limits(settings)[channel]
        if abs(v['plant.input.amplitude']) > limit:
            unit = 'N' if channel == 0 else 'N m'
            raise ParameterError(
                'plant.input.amplitude', v['plant.input.amplitude'],
                f'|amplitude| <= plant.input_limits of input {channel}: {limit:g} {unit}')


# -- the simulated plant (issue 12): richer than the observer's model ----------
# plant.beam.* default to NaN (a list: [NaN]), meaning "the same as beam.*"; a
# given value overrides beam.* for the plant only.
PLANT_MODELS = ('modal', 'fem')
_BEAM_KEYS = ('length', 'body_position', 'linear_density', 'bending_stiffness', 'body_mass',
              'spring_stiffness', 'sensor_positions', 'patch_starts', 'patch_ends')
_INHERIT = float('nan')
SIM_PLANT_SCHEMA = (
    Param('plant.modes', 100, int,
          'modes the plant simulates exactly (>= modes); true_state has this many', low=1,
          high=2000, owners=(PLANT, MONITOR)),
    Param('plant.model', 'modal', str,
          'modal: exact modal beam; fem: independent finite elements (physical outputs only)',
          PLANT_MODELS),
    Param('plant.fem.elements', 200, int, 'fem: number of Hermite-cubic elements', low=8,
          high=5000),
) + tuple(
    Param(f'plant.beam.{key}', [_INHERIT] if param(f'beam.{key}').kind == FLOATS else _INHERIT,
          param(f'beam.{key}').kind,
          f'plant only: {param(f"beam.{key}").description}; NaN (default): as beam.{key}',
          unit=param(f'beam.{key}').unit, low=param(f'beam.{key}').low,
          high=param(f'beam.{key}').high, low_open=param(f'beam.{key}').low_open,
          off=_INHERIT, owners=(PLANT,))
    for key in _BEAM_KEYS)
SCHEMA = SCHEMA + SIM_PLANT_SCHEMA
BY_NAME.update((p.name, p) for p in SIM_PLANT_SCHEMA)


def inherits(value):
    """Whether a ``plant.beam.*`` value is the NaN that means "as beam.*"."""
    if isinstance(value, list):
        return len(value) == 1 and np.isnan(value[0])
    return np.isnan(value)


# -- the README's parameter table, generated ----------------------------------
README_BEGIN = '<!-- generated by `python -m beam_observer.config.settings`: do not edit -->'
README_END = '<!-- end of generated parameter table -->'


def _cell(text):
    return str(text).replace('|', '\\|') if '\\|' not in str(text) else str(text)


def _default_text(p):
    if p.kind is bool:
        return 'true' if p.default else 'false'
    if p.kind is FLOATS:
        return '[' + ', '.join(f'{x:g}' for x in p.default) + ']'
    if p.kind is float:
        return f'{p.default:g}'
    return str(p.default)


def readme_table() -> str:
    """
    Return the README's "Parameters" block: the run-time list and the table.

    Generated from `SCHEMA`; ``test_params.py`` checks that README.md holds
    exactly this text between `README_BEGIN` and `README_END`.
    """
    lines = [README_BEGIN, '']
    for node in NODES:
        names = ', '.join(f'`{n}`' for n in sorted(runtime_names(node)))
        lines.append(f'- `{node}_node` changes at run time: {names}.')
    lines += ['', 'Every other parameter is read-only in the running node (`ros2 param describe` '
              'says so): restart the node to change it.', '',
              '| name | type | default | range | unit | nodes | run time | meaning |',
              '|---|---|---|---|---|---|---|---|']
    for p in SCHEMA:
        run = ('yes' + (f': rebuilds {p.rebuilds}' if p.rebuilds else '')) if p.runtime \
            else 'no'
        meaning = p.description + (f' (range: {p.why})' if p.why else '')
        lines.append('| ' + ' | '.join(_cell(c) for c in (
            f'`{p.name}`', _KIND_NAMES.get(p.kind, str(p.kind)), _default_text(p),
            p.range_text(), p.unit, ', '.join(p.owners), run, meaning)) + ' |')
    lines += ['', README_END]
    return '\n'.join(lines) + '\n'


def readme_block(text: str) -> str:
    """Return the generated block as it stands in `text` (README.md), or '' if absent."""
    if README_BEGIN not in text or README_END not in text:
        return ''
    start = text.index(README_BEGIN)
    end = text.index(README_END) + len(README_END)
    return text[start:end] + '\n'


def update_readme(path: str) -> bool:
    """Rewrite the generated block of the README at `path`; return True if it changed."""
    with open(path, encoding='utf-8') as fh:
        text = fh.read()
    old = readme_block(text)
    if not old:
        raise ValueError(f'{path}: no generated parameter block ({README_BEGIN})')
    new_text = text.replace(old, readme_table())
    if new_text != text:
        with open(path, 'w', encoding='utf-8') as fh:
            fh.write(new_text)
    return new_text != text


# -- the controller (issue 14): controller_node, plant damping ----------------------
# controller_node (beam_observer.ros.controller_node) reads u = -K zbar off `estimate`;
# K is the discrete LQR of beam_observer.core.control.design_lqr on the observer's
# N-mode model at the observer's sample period.  It also reads, at start, the
# parameters below that other nodes own (`CONTROLLER_READS`): the beam and the
# observer it designs for, and the plant's actuator limits its own must stay within
# (the same parameter file feeds every node).  In controller_node those are
# read-only: a run-time change on the observer or the plant is not seen by it.
CONTROLLER = 'controller'
NODES = NODES + (CONTROLLER,)
CONTROLLER_READS = frozenset(
    [f'beam.{key}' for key in _BEAM_KEYS]
    + ['modes', 'output_model', 'observer.rate', 'observer.method', 'observer.gains',
       'observer.publish', 'plant.input_limits', 'plant.damping_ratio'])
# ... and, like every node, these (run-time ones stay run-time in the controller)
_CONTROLLER_GENERIC = frozenset(('qos.depth', 'diagnostics.period', 'executor'))
# Range of the LQR weights: at most 1e9, input weights at least 1e-9 (R > 0), so that
# the Riccati equation's data stay 18 orders apart at most, inside what
# scipy.linalg.solve_discrete_are solves in double precision; a mode weight may be 0
# (the mode is left out of the design: its columns of K are zero).
WEIGHT_MIN, WEIGHT_MAX = 1e-9, 1e9
_WHY = 'no two more than 18 orders apart (what scipy.linalg.solve_discrete_are solves)'
CONTROLLER_SCHEMA = (
    Param('controller.mode_weights', [10.0, 10.0, 10.0, 10.0], FLOATS,
          'LQR weight w_j on the energy E_j = (xi_j^2 + eta_j^2) / 2 of observer mode j, in '
          '1/J: one value weights every mode; a list weights modes 1, 2, ... and the modes '
          'after it get 0 (left out of the design), values beyond modes are not used; the '
          'cost is sum_k sum_j w_j E_j + sum_i r_i u_i^2 (default: modes 1-4, 3 to 52 Hz, '
          'docs/control.md)', unit='1/J', owners=(CONTROLLER,), low=0.0, high=WEIGHT_MAX,
          why=f'>= 0, one at least > 0; {_WHY}'),
    Param('controller.input_weights', [5.05e-4, 86500.0], FLOATS,
          'LQR weight r_i on u_i^2: body force in 1/N^2, then each piezo patch in 1/(N m)^2 '
          '(one value per input, or two: the force, then every patch; one: every input); '
          'default 1 / limit^2 for the force and 1e4 / limit^2 for the patches',
          unit='1/N^2 or 1/(N m)^2', owners=(CONTROLLER,), low=WEIGHT_MIN, high=WEIGHT_MAX,
          why=f'> 0 (R positive definite); {_WHY}'),
    Param('controller.limits', [44.5, 0.34], FLOATS,
          'limits |u_i| the controller clips its commands to (counted): body force, then each '
          'piezo patch; as plant.input_limits, and each at most that limit',
          unit='N or N m', low=LIMIT_MIN, high=INPUT_LIMIT_MAX,
          owners=(CONTROLLER,), runtime=True, rebuilds='the clipping limits',
          why='within the actuators (plant.input_limits, checked at start and on a change); '
          'at least 1e-6: below it the clipped loop commands nothing while it says it does'),
    Param('controller.enabled', True, bool,
          'command u = -K zbar; false: publish zeros once, then nothing', owners=(CONTROLLER,),
          runtime=True),
    Param('controller.check_modes', 100, int,
          'plant modes of the closed-loop spillover check made at start (>= modes); an '
          'unstable prediction refuses to start', low=1, high=500, owners=(CONTROLLER,),
          why='the check solves an eigenproblem of order 2 (check_modes + modes) + inputs at '
              'start: a few seconds at 500 (with 2000 plant modes: minutes)'),
    Param('controller.estimate_timeout', 0.05, float,
          'an estimate older than this (its stamp against the clock), or none for this long '
          '(wall time, at least 1 s), is stale: command zero once, then nothing until fresh',
          unit='s', low=1e-3, high=10.0, owners=(CONTROLLER,), runtime=True,
          why='1 sample at 1 kHz .. 10 s'),
    Param('controller.max_delay', 3, int,
          'largest command delay d (periods of observer.rate) the controller accepts: at start '
          '(and on an increase) the closed-loop check must predict a stable loop for every '
          'delay 1 .. max_delay, else it refuses; a command that would reach the plant more '
          'than max_delay periods after its output (floor((clock - stamp) / h) + 1) is not '
          'sent: zero once instead, counted as late', unit='periods', low=1, high=20,
          owners=(CONTROLLER,), runtime=True, rebuilds='the closed-loop check of the new delays',
          why='the default design (modes 1-4) against 100 plant modes at zeta 0.002 is '
              'predicted stable for delays 1, 2, 3 (spectral abscissa -0.88, -0.84, -0.83 1/s) '
              'and unstable from 4 (+8.8 1/s: modes 3-6 grow); a lossless beam '
              '(zeta 0) is refused at every delay; 20 periods: the check is an eigenproblem of '
              'order 2 (check_modes + modes) + 3 d'),
)
DAMPING_SCHEMA = (
    Param('plant.damping_ratio', 0.0, float,
          'structural damping: modal damping 2 zeta omega_j on every plant mode (0: the '
          "paper's lossless beam)", low=0.0, high=1.0, high_open=True, owners=(PLANT,),
          why='underdamped modes (below 1, critical damping); structures: 0.001 .. 0.05'),
)
SCHEMA = SCHEMA + CONTROLLER_SCHEMA + DAMPING_SCHEMA
SCHEMA = tuple(replace(p, owners=p.owners + (CONTROLLER,))
               if p.name in CONTROLLER_READS | _CONTROLLER_GENERIC else p for p in SCHEMA)
BY_NAME = {p.name: p for p in SCHEMA}
_OWNED_COPIES = {}


def _as_owned(p, node):
    """`p` as `node` declares it: one of `CONTROLLER_READS` is read-only in the controller."""
    if node != CONTROLLER or p.name not in CONTROLLER_READS or not p.runtime:
        return p
    copy = _OWNED_COPIES.get(p.name)
    if copy is None or copy.default != p.default:
        copy = _OWNED_COPIES[p.name] = replace(p, runtime=False, rebuilds='')
    return copy


def per_input(settings, name):
    """
    Return the per-input values of `name`: n_inputs values, two (force, patches) or one.

    Parameters
    ----------
    settings : Settings
        Validated settings.
    name : str
        ``controller.limits``, ``controller.input_weights``.

    Returns
    -------
    numpy.ndarray
        Shape ``(settings.n_inputs,)``.

    """
    from beam_observer.core.command_policy import per_input_values    # the one broadcast
    return per_input_values(settings[name], settings.n_inputs)


def controller_limits(settings):
    """Return ``controller.limits`` as one limit per input (N, then N m per patch)."""
    return per_input(settings, 'controller.limits')


def mode_weights(settings):
    """Return ``controller.mode_weights`` per observer mode: one value for all, else 0 after."""
    from beam_observer.core.command_policy import mode_weight_vector
    return mode_weight_vector(settings['controller.mode_weights'], settings['modes'])


def check_controller(settings):
    """
    Cross-check the ``controller.*`` parameters (`Settings` calls it for the controller).

    Raises
    ------
    ParameterError
        ``controller.mode_weights`` without a positive weight on the modes;
        ``controller.input_weights`` or ``controller.limits`` not 1, 2 or
        ``n_inputs`` values; and in the controller node (where these are
        read from the parameter file every node reads): a limit above the
        plant's limit of that input (``plant.input_limits``),
        ``controller.check_modes`` below ``modes``, ``observer.publish`` not
        ``sample``.

    """
    v = settings.values
    n_modes, n = v['modes'], settings.n_inputs
    if not np.any(mode_weights(settings) > 0):
        raise ParameterError('controller.mode_weights', v['controller.mode_weights'],
                             f'a weight > 0 on at least one of the {n_modes} modes (one value: '
                             'every mode; a list: modes 1, 2, ..., the rest 0)')
    for name in ('controller.input_weights', 'controller.limits'):
        if len(v[name]) not in {1, 2, n}:
            raise ParameterError(name, v[name], f'{n} values (the body force, then one per '
                                 'piezo patch), 2 (the force, then every patch) or 1 (every '
                                 'input)')
    if settings.node != CONTROLLER:
        return          # the rest is about the controller node's view of the other nodes
    mine, plant = controller_limits(settings), input_limits(settings)
    over = [i for i in range(n) if mine[i] > plant[i]]
    if over:
        i = over[0]
        unit = 'N' if i == 0 else 'N m'
        raise ParameterError('controller.limits', v['controller.limits'],
                             f'each limit <= plant.input_limits (input {i}: {mine[i]:g} > '
                             f'{plant[i]:g} {unit})')
    if v['observer.publish'] != 'sample':
        raise ParameterError('observer.publish', v['observer.publish'],
                             'sample for controller_node (each sample answered at once; the '
                             'timer publishes after observer.reorder_window, samples later than '
                             'the one-sample delay the spillover check assumes)')
    if v['controller.check_modes'] < n_modes:
        raise ParameterError('controller.check_modes', v['controller.check_modes'],
                             f'an integer >= modes = {n_modes}')


if __name__ == '__main__':          # python -m beam_observer.config.settings [README.md]
    if len(sys.argv) > 1:
        print('updated' if update_readme(sys.argv[1]) else 'up to date', sys.argv[1])
    else:
        sys.stdout.write(readme_table())
