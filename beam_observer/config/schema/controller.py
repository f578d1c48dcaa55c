"""
The controller node's entries (``controller.*``) and what it reads of the other nodes'.

`check_controller` is the cross-check that `beam_observer.config.settings.Settings`
calls for the controller.
"""

from dataclasses import replace

from beam_observer.config.schema.beam import BEAM_KEYS
from beam_observer.config.schema.param import CONTROLLER, FLOATS, Param
from beam_observer.config.schema.plant import INPUT_LIMIT_MAX, input_limits
from beam_observer.core.command_policy import LIMIT_MIN
from beam_observer.core.errors import ParameterError
import numpy as np

# controller_node (beam_observer.ros.controller_node) reads u = -K zbar off `estimate`;
# K is the discrete LQR of beam_observer.core.control.design_lqr on the observer's
# N-mode model at the observer's sample period.  It also reads, at start, the
# parameters below that other nodes own (`CONTROLLER_READS`): the beam and the
# observer it designs for, and the plant's actuator limits its own must stay within
# (the same parameter file feeds every node).  In controller_node those are
# read-only: a run-time change on the observer or the plant is not seen by it.
CONTROLLER_READS = frozenset(
    [f'beam.{key}' for key in BEAM_KEYS]
    + ['modes', 'output_model', 'observer.rate', 'observer.method', 'observer.gains',
       'observer.publish', 'plant.input_limits', 'beam.damping_ratio'])
# ... and, like every node, these (run-time ones stay run-time in the controller)
CONTROLLER_GENERIC = frozenset(('qos.depth', 'diagnostics.period', 'executor', 'autostart'))
# Range of the LQR weights: at most 1e9, input weights at least 1e-9 (R > 0), so that
# the Riccati equation's data stay 18 orders apart at most, inside what
# scipy.linalg.solve_discrete_are solves in double precision; a mode weight may be 0
# (the mode is left out of the design: its columns of K are zero).
WEIGHT_MIN, WEIGHT_MAX = 1e-9, 1e9
_WHY = 'no two more than 18 orders apart (what scipy.linalg.solve_discrete_are solves)'
SCHEMA = (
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


def with_controller(schema):
    """Return `schema` with the controller added to the owners of what it reads."""
    return tuple(replace(p, owners=p.owners + (CONTROLLER,))
                 if p.name in CONTROLLER_READS | CONTROLLER_GENERIC else p for p in schema)


_OWNED_COPIES = {}


def as_owned(p, node):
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
