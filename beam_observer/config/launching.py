"""
What ``launch/beam_observer.launch.py`` starts, decided without launch (issue 23.5, 23.6).

``ros2 launch beam_observer beam_observer.launch.py ARG:=VALUE ...`` hands
its arguments (strings) to `launch_plan`, which checks them and returns the
nodes to start with their parameter overrides and the lines to log; the
launch file only turns the plan into ``launch_ros`` actions.  Everything
that can be wrong is refused here, at once, in one line (`LaunchArgumentError`,
which ``ros2 launch`` prints as ``Caught exception in launch ...: <line>``
and exits 1 before any node starts):

* ``params_file``: a file that does not exist, cannot be read, is not YAML
  or is not a ROS 2 parameter file (node names over ``ros__parameters``).
  Without this check the nodes started on their built-in defaults, which
  differ from ``config/beam.yaml`` (issue 23.6).
* ``use_sim_time``, ``publish_clock``, ``controller``, ``composed``: ``true``
  or ``false``.
* ``damping_ratio``: empty, or a number in the range of ``plant.damping_ratio``.
* ``monitor_nice``: an integer 0 .. 19, how much nicer than the launch
  ``monitor_node`` runs (``nice -n N`` adds N; default 10; `node_prefix`).
  The monitor is off the control loop; on a loaded machine it would
  otherwise take the core a loop node needs at each sample
  (``bench/bench_control_delay.py --monitor``, docs/control.md).

With ``controller:=true`` the controller gets what it needs (issue 23.5):
simulated time unless ``use_sim_time`` is given (the plant drives ``/clock``;
on the wall clock a plant that falls behind on a loaded machine stamps its
samples late, and the controller then finds every estimate stale and sends
nothing), the observer publishes on each sample (``observer.publish: sample``, for the
observer and the controller, which checks it), and the plant and the model
share one modal damping: ``damping_ratio:=Z`` if given sets the plant's
``plant.damping_ratio`` and the model's ``beam.damping_ratio`` (observer and
controller: the controller designs and checks on the model's damping, not the
plant's).  Without it the model's damping is the first above 0 of the file's
``beam.damping_ratio`` for the observer (``/**``), for the controller (its own
block), the file's ``plant.damping_ratio``, and `CONTROLLER_DAMPING` (on the
paper's lossless beam the controller's spillover check refuses every design:
it would destabilise residual modes); a damped plant keeps its own, a
lossless one gets the model's.  Without the controller, ``damping_ratio:=Z``
sets the plant's damping only.

With ``composed:=true`` the same nodes run as one ``composed_node``
process (`beam_observer.ros.composed`) with the same parameters: the file,
then each node's overrides in a block of its own (`composed_parameters`,
``/**/<node>``), so that every node gets what it would get alone.

This module is ROS-free (the ``config`` layer): ``test/test_launching.py``
tests it, and ``test/ros/test_install.py`` evaluates the installed launch
file against stand-ins for ``launch`` and ``launch_ros``.
"""

from typing import Dict, Mapping, NamedTuple, Optional, Tuple

from beam_observer.config.settings import coerce, load_parameter_file
from beam_observer.core.errors import ParameterError

#: The launch arguments, their defaults (None: computed) and descriptions.
ARGUMENTS = (
    ('use_sim_time', '', 'Use simulated time from /clock (true/false; empty: true with '
                         'controller:=true, the plant driving /clock, else false).'),
    ('params_file', None, 'Parameter file for all nodes (ros__parameters under /**); '
                          'checked at once: a missing or unparsable file stops the launch.'),
    ('overlay_file', '', 'A second parameter file taken on top of params_file (its values '
                         'win), e.g. the calibrated.yaml of beam-observer identify; empty: '
                         'none. Checked as params_file is.'),
    ('publish_clock', None, 'The plant drives /clock (default: the value of use_sim_time).'),
    ('controller', 'false', 'Also start controller_node: u = -K zbar on commands (true/false).'),
    ('damping_ratio', '', 'Modal damping zeta of the plant, and with controller:=true of the '
                          'model too (beam.damping_ratio: observer and controller); empty: '
                          "the file's, or 0.002 with controller:=true on a lossless file."),
    ('composed', 'false', 'Run the nodes as one composed_node process, one executor, the '
                          'estimate handed to the controller in process (true/false).'),
    ('monitor_nice', '10', 'How much nicer than the other nodes monitor_node runs (an '
                           'integer 0 .. 19, 0: as the others): the monitor is off the loop '
                           'and yields the CPU to it (nice -n N as its launch prefix; ignored '
                           'with composed:=true).'),
)
#: The niceness range of ``monitor_nice`` (what an unprivileged ``nice -n N`` can set).
NICE_RANGE = (0, 19)
#: The nodes, in start order; the controller only with ``controller:=true``.
NODES = ('plant_node', 'observer_node', 'monitor_node', 'controller_node')
#: The damping the controller is given on a lossless parameter file (docs/control.md:
#: the default design against 100 plant modes is predicted stable at 0.002 for delays 1-3).
CONTROLLER_DAMPING = 0.002
_TRUE, _FALSE = ('true', '1', 'yes', 'on'), ('false', '0', 'no', 'off')


class LaunchArgumentError(ValueError):
    """A launch argument that cannot work; ``str()`` is one line naming it."""


class LaunchPlan(NamedTuple):
    """
    What the launch file starts.

    Attributes
    ----------
    params_file : str
        The checked parameter file, given to every node.
    overlay_file : str or None
        The checked ``overlay_file``, given to every node after
        `params_file` (its values win); None: none.
    nodes : dict
        ``{executable: overrides}`` in start order; the overrides are given
        after the file (they win).
    notes : tuple of str
        Lines to log at start (what the launch chose for the user).
    composed : bool
        Start `nodes` as one ``composed_node`` (`composed_parameters`).
    prefixes : dict or None
        ``{executable: command prefix}`` for the nodes that get one (the
        monitor's ``nice -n N``, `node_prefix`); None or absent: none.

    """

    params_file: str
    nodes: Dict[str, Dict[str, object]]
    notes: Tuple[str, ...]
    composed: bool = False
    overlay_file: Optional[str] = None
    prefixes: Optional[Dict[str, str]] = None

    @property
    def files(self) -> Tuple[str, ...]:
        """Return the parameter files every node takes, in order: params_file, overlay_file."""
        return (self.params_file,) + ((self.overlay_file,) if self.overlay_file else ())


def _short(text, limit=200):
    """Return `text` as one printable line of at most `limit` characters (controls escaped)."""
    text = ''.join(c if c.isprintable() else repr(c)[1:-1] for c in str(text))
    return text if len(text) <= limit else text[:limit - 3] + '...'


def check_params_file(path: str, argument: str = 'params_file') -> Dict[str, Dict[str, object]]:
    """
    Read the parameter file `path`; return each launched node's flat view of it.

    Parameters
    ----------
    path : str
        ``params_file:=`` (or ``overlay_file:=``).
    argument : str
        The launch argument's name, for the message.

    Returns
    -------
    dict
        ``{executable: {dotted name: value}}`` for every executable in
        `NODES` (the wildcard blocks, then the node's own).

    Raises
    ------
    LaunchArgumentError
        One line: the file does not exist, cannot be read, is not YAML, or
        is not a mapping of node names over ``ros__parameters``.

    """
    shown = _short(path)
    if not str(path).strip():
        raise LaunchArgumentError(f'{argument}:= is empty: give a ROS 2 parameter file '
                                  '(default: the installed config/beam.yaml)')
    try:
        views = {node: load_parameter_file(path, node) for node in NODES}
    except ParameterError as err:
        allowed = _short(err.allowed, 160)
        if err.name == '--config':
            raise LaunchArgumentError(f'{argument}:={shown}: expected {allowed}') from None
        raise LaunchArgumentError(f'{argument}:={shown}: block {_short(err.name, 60)}: '
                                  f'expected {allowed}') from None
    return views


def _flag(name, value):
    text = str(value).strip().lower()
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    raise LaunchArgumentError(f'{name}:={_short(value, 60)}: expected true or false')


def launch_plan(arguments: Mapping[str, str]) -> LaunchPlan:
    """
    Check the launch arguments and return what to start (module docstring).

    Parameters
    ----------
    arguments : mapping
        The launch configurations by name (strings, as ``ros2 launch``
        gives them): ``use_sim_time`` (empty: true with the controller, else
        false), ``params_file``, ``overlay_file`` (empty: none),
        ``publish_clock`` (default: ``use_sim_time``), ``controller``,
        ``damping_ratio``, ``composed``, ``monitor_nice`` (default ``10``).

    Raises
    ------
    LaunchArgumentError
        One line naming the first argument that cannot work.

    """
    params_file = str(arguments['params_file'])
    views = check_params_file(params_file)
    overlay_file = str(arguments.get('overlay_file') or '')
    if overlay_file:     # on top of params_file: its values win, in the plan's view too
        overlay = check_params_file(overlay_file, 'overlay_file')
        views = {node: {**views[node], **overlay[node]} for node in NODES}
    controller = _flag('controller', arguments.get('controller', 'false'))
    sim_text = str(arguments.get('use_sim_time') or '').strip()
    # A simulated closed loop runs on the plant's /clock unless told otherwise: on the
    # wall clock a plant that falls behind (a loaded machine) stamps every sample late,
    # and the controller rightly finds every estimate stale and commands nothing.
    use_sim_time = _flag('use_sim_time', sim_text) if sim_text else controller
    publish_clock = _flag('publish_clock', arguments.get('publish_clock') or use_sim_time)
    composed = _flag('composed', arguments.get('composed', 'false'))
    nice = _nice(arguments.get('monitor_nice', '10'))
    damping_text = str(arguments.get('damping_ratio') or '').strip()
    damping: Optional[float] = None
    if damping_text:
        try:
            damping = coerce('plant.damping_ratio', float(damping_text))
        except ValueError as err:    # float() or the range (ParameterError)
            allowed = err.allowed if isinstance(err, ParameterError) else 'a number'
            raise LaunchArgumentError(f'damping_ratio:={_short(damping_text, 60)}: expected '
                                      f'{_short(allowed, 160)}') from None
    nodes = {name: {'use_sim_time': use_sim_time} for name in NODES
             if controller or name != 'controller_node'}
    nodes['plant_node']['plant.publish_clock'] = publish_clock
    notes = []
    if controller and not sim_text:
        source = ('plant_node drives /clock' if publish_clock else
                  '/clock from elsewhere (publish_clock:=false): nothing runs until it comes')
        notes.append(f'controller:=true: use_sim_time true, {source} (a plant slower than '
                     'real time then slows the loop instead of leaving every estimate stale); '
                     'use_sim_time:=false for the wall clock')
    if controller:
        for name in ('observer_node', 'controller_node'):
            nodes[name]['observer.publish'] = 'sample'
        files = {'observer_node': _file_damping(views['observer_node'], 'beam.damping_ratio'),
                 'controller_node': _file_damping(views['controller_node'],
                                                  'beam.damping_ratio'),
                 'plant_node': _file_damping(views['plant_node'], 'plant.damping_ratio')}
        if damping is None:
            # the model's damping as the file gives it to the observer (its /** value:
            # identify's, a user's edit), else the controller's (config/beam.yaml's own
            # block), else the plant's, else CONTROLLER_DAMPING
            model = next((z for z in (files['observer_node'], files['controller_node'],
                                      files['plant_node']) if z > 0), CONTROLLER_DAMPING)
            plant = files['plant_node'] if files['plant_node'] > 0 else model
            if (files['observer_node'], files['controller_node'], files['plant_node']) != (
                    model, model, plant):
                notes.append(
                    f'controller:=true: beam.damping_ratio {model:g} for observer_node and '
                    f'controller_node, plant.damping_ratio {plant:g} for plant_node (the '
                    f'model of {_short(params_file, 120)} is lossless or not the same for '
                    'both, and on the lossless model the controller refuses every design; '
                    'damping_ratio:=Z to choose)')
        else:
            model = plant = damping
        for name in ('observer_node', 'controller_node'):
            nodes[name]['beam.damping_ratio'] = model
        nodes['plant_node']['plant.damping_ratio'] = plant
    elif damping is not None:
        nodes['plant_node']['plant.damping_ratio'] = damping
    prefixes = {'monitor_node': f'nice -n {nice}'} if nice and not composed else {}
    return LaunchPlan(params_file, nodes, tuple(notes), composed, overlay_file or None,
                      prefixes)


def _nice(value):
    text = str(value).strip()
    low, high = NICE_RANGE
    try:
        nice = int(text)
    except ValueError:
        nice = None
    if nice is None or not low <= nice <= high:
        raise LaunchArgumentError(f'monitor_nice:={_short(value, 60)}: expected an integer '
                                  f'{low} .. {high} (0: the monitor runs at the priority of the '
                                  'others)')
    return nice


def node_prefix(plan: LaunchPlan, executable: str, launch_prefix: str = '',
                prefix_filter: str = '') -> Optional[str]:
    """
    Return the command prefix for `executable` (launch_ros ``Node(prefix=...)``), or None.

    None leaves launch's own rule (the ``--launch-prefix`` of ``ros2
    launch``, filtered by ``--launch-prefix-filter``).  A node of
    ``plan.prefixes`` gets its prefix (``nice -n 10``) followed by the
    user's launch prefix where launch would have applied it (the filter, a
    regular expression, matches the executable's name; empty matches all):
    ``nice -n 10 gdb -ex run --args monitor_node`` debugs the monitor, niced.
    """
    import re
    own = (plan.prefixes or {}).get(executable)
    if own is None:
        return None
    if launch_prefix.strip():
        try:
            applies = re.match(prefix_filter, executable) is not None
        except re.error:
            applies = True          # (launch itself would fail on that filter)
        if applies:
            return f'{own} {launch_prefix}'
    return own


def _file_damping(view, name):
    """Return the file's `name` in a node's `view` if valid, else 0 (the node refuses it)."""
    try:
        return coerce(name, view.get(name, 0.0))
    except ParameterError:
        return 0.0


def composed_parameters(plan: LaunchPlan) -> Dict[str, Dict[str, Dict[str, object]]]:
    """
    Return the parameter file (as a mapping) of `plan`'s overrides, one block per node.

    Given to ``composed_node`` after ``plan.files``: ``/**/<node>``
    blocks, so that each node of the one process gets its own overrides (a
    launch ``parameters`` dict would give every node all of them).
    """
    return {f'/**/{name}': {'ros__parameters': dict(overrides)}
            for name, overrides in plan.nodes.items()}


def write_composed_parameters(plan: LaunchPlan, directory: Optional[str] = None) -> str:
    """Write `composed_parameters` of `plan` to a new YAML file (in `directory`); its path."""
    import os
    import tempfile
    import yaml
    fd, path = tempfile.mkstemp(prefix='beam_observer_composed_', suffix='.yaml', dir=directory)
    with os.fdopen(fd, 'w') as fh:
        yaml.safe_dump(composed_parameters(plan), fh, default_flow_style=False)
    return path


def composed_exit_note(returncode: Optional[int]) -> Optional[str]:
    """Return the line the launch logs when ``composed_node`` has exited, or None (exit 0)."""
    if returncode == 0:
        return None
    return (f'composed_node exited with status {returncode}: no node of the loop runs (one '
            'of them refused to start: its one line above says why, e.g. '
            'damping_ratio:=0.002 or the controller.* values of params_file)')


def controller_exit_note(returncode: Optional[int]) -> Optional[str]:
    """
    Return the line the launch logs when ``controller_node`` has exited, or None (exit 0).

    Logged when it exits and again at the end of the launch: the controller
    refuses at start (exit 2, its one line: an unstable predicted loop, a
    bad ``controller.*`` value) while the other nodes keep running, and that
    line has scrolled away by the time the user stops the launch.
    """
    if returncode == 0:
        return None
    return (f'controller_node exited with status {returncode} at start: the loop is OPEN '
            '(plant, observer and monitor ran without it); its one line above says why '
            '(e.g. damping_ratio:=0.002, or the controller.* values of params_file)')
