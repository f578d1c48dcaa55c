"""
The parameter contract shared by ``config/beam.yaml``, the nodes and the CLI.

`SCHEMA` (`beam_observer.config.schema`, one module per section) holds one
`Param` per parameter: its dotted name (``beam.length``, ``observer.gains``),
default, type, unit, range, description, the nodes that own it, whether it
can change at run time and what a change rebuilds.  Everything else is
generated from it: each node's declared parameters and run-time set
(`owned`, `runtime_names`), the range check (`coerce`, the only place where
a single value is checked), the ROS descriptors (`beam_observer.ros.params`)
and the table of docs/parameters.md (`beam_observer.config.table`).
`load_parameter_file` reads the ``ros__parameters`` blocks of a ROS 2
parameter file into a flat dict; `Settings` checks a flat dict (each value
against its range, then the checks across parameters) and builds the model
objects from it.  No ROS import here.
"""

# The schema's names its users import from here (the nodes, the CLI, the tests).
from beam_observer.config.schema import (  # noqa: F401
    BY_NAME, CONTROLLER, FLOATS, MONITOR, NODES, OBSERVER, owned, Param, PLANT,
    runtime_names, SCHEMA)
from beam_observer.config.schema.beam import BEAM_KEYS
from beam_observer.config.schema.controller import (  # noqa: F401
    check_controller, controller_limits, mode_weights, per_input)
from beam_observer.config.schema.observer import OBSERVER_ARGUMENTS  # noqa: F401
from beam_observer.config.schema.plant import (  # noqa: F401
    check_plant_inputs, inherits, input_limits)
from beam_observer.core.beam import BeamParameters
from beam_observer.core.checks import check_system, ERROR
from beam_observer.core.errors import ParameterError, translated
from beam_observer.core.modal import build_system, validate_gains
from beam_observer.core.plant import InputSignal
import numpy as np
import yaml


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


def param(name: str) -> Param:
    """Return the schema entry `name`, or raise `ParameterError`."""
    p = BY_NAME.get(name)
    if p is None:
        raise ParameterError(name, '...', 'a known parameter (see docs/parameters.md)')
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
        for key in BEAM_KEYS:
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
