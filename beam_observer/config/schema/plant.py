"""
The plant node's entries (``plant.*``).

The sampling, the signal generator and noise, the actuators, the simulated
beam and its damping.

`check_plant_inputs` is the cross-check that `beam_observer.config.settings.Settings`
calls for the plant.
"""

from beam_observer.config.schema import beam
from beam_observer.config.schema.beam import BEAM_KEYS
from beam_observer.config.schema.param import FLOATS, MONITOR, Param, PLANT, RATE
from beam_observer.core.errors import ParameterError
from beam_observer.core.plant import SIGNAL_KINDS
import numpy as np

_BEAM = {p.name: p for p in beam.SCHEMA}

SAMPLING = (
    Param('plant.rate', 1000.0, float, 'plant sample rate', **RATE),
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
)

# -- the actuators: limits, commands, catch-up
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
ACTUATORS = (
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

# The plant's start: simulated time waits for the subscribers of the per-sample
# topics, as a simulator starts paused (beam_observer.ros.plant_node).
START = (
    Param('plant.wait_for_subscribers', 0, int,
          'before its first sample the plant waits until each of outputs, inputs and '
          'true_state has at least this many matched subscriptions (0 = start at once)',
          low=0, high=100,
          why='1 for the observer and the monitor of the launch file and the demo'),
    Param('plant.wait_timeout', 10.0, float,
          'most wall seconds the plant waits for plant.wait_for_subscribers; then it logs '
          'which topics lack subscribers and starts anyway', unit='s', low=0.1, high=3600.0),
)

# -- the simulated plant: richer than the observer's model
# plant.beam.* default to NaN (a list: [NaN]), meaning "the same as beam.*"; a
# given value overrides beam.* for the plant only.
PLANT_MODELS = ('modal', 'fem')
_INHERIT = float('nan')
SIMULATED = (
    Param('plant.modes', 100, int,
          'modes the plant simulates exactly (>= modes); true_state has this many', low=1,
          high=2000, owners=(PLANT, MONITOR)),
    Param('plant.model', 'modal', str,
          'modal: exact modal beam; fem: independent finite elements (physical outputs only)',
          PLANT_MODELS),
    Param('plant.fem.elements', 200, int, 'fem: number of Hermite-cubic elements', low=8,
          high=5000),
) + tuple(
    Param(f'plant.beam.{key}', [_INHERIT] if _BEAM[f'beam.{key}'].kind == FLOATS else _INHERIT,
          _BEAM[f'beam.{key}'].kind,
          f'plant only: {_BEAM[f"beam.{key}"].description}; NaN (default): as beam.{key}',
          unit=_BEAM[f'beam.{key}'].unit, low=_BEAM[f'beam.{key}'].low,
          high=_BEAM[f'beam.{key}'].high, low_open=_BEAM[f'beam.{key}'].low_open,
          off=_INHERIT, owners=(PLANT,))
    for key in BEAM_KEYS)

DAMPING = (
    Param('plant.damping_ratio', 0.0, float,
          'structural damping: modal damping 2 zeta omega_j on every plant mode (0: the '
          "paper's lossless beam)", low=0.0, high=1.0, high_open=True, owners=(PLANT,),
          why='underdamped modes (below 1, critical damping); structures: 0.001 .. 0.05'),
)

SCHEMA = SAMPLING + ACTUATORS + START + SIMULATED + DAMPING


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


def inherits(value):
    """Whether a ``plant.beam.*`` value is the NaN that means "as beam.*"."""
    if isinstance(value, list):
        return len(value) == 1 and np.isnan(value[0])
    return np.isnan(value)
